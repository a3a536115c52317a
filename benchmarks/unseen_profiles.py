"""Issue 2's acceptance on speed profiles that are not in the repository: random steps and ramps.

    python benchmarks/unseen_profiles.py [--profiles 8 9 10 ...] [--duration 240]
                                         [--speed-step 0.05] [--processes 2]
                                         [--table FILE.json] [--variability 0.005]

Profile k (``random.Random(k)``) holds segments of 30, 40 or 50 s at speeds drawn from 0.8-1.6
m/s in steps of ``--speed-step`` (0.05 m/s unless said: every figure quoted before session 31;
0.01 also draws the speeds between the gait table's rows, such as 1.41-1.44 between its 1.40,
1.42 and 1.5 rows; never the same speed twice in a row), each reached by a step or, half
of the time, by a ramp of 5, 10 or 15 s; it starts at its first speed from ``initial_state``.
Each profile runs in ``tune_walking.rollout`` (the scenarios' walker, control rate and fall
criteria, no logging) with ``step_variability`` 0.005 rad, the scenarios' default, seeded with
k. A stride (heel strike to the same leg's next heel strike, ``WalkingController.
stride_times_and_speeds``) is judged if it starts 10 s or more after the last change that began
before its end, against the mean commanded speed over it (late in a 15-s ramp: the ramped
command). Prints per profile its falls, strides judged and strides off by more than 5 % (with
their command), then the totals. 24 profiles take about 30 s on two cores.
"""
from __future__ import annotations

import argparse
import random
from multiprocessing import Pool

import numpy as np

from esc_testbed.controllers.gait_params import GaitTable
from esc_testbed.controllers.walking import mean_command
from esc_testbed.logs.summary import STRIDE_SPEED_TOLERANCE
from esc_testbed.scenarios.config import SpeedSegment, commanded_speed

from _walker_options import add_walker_options, walker_table  # benchmarks/, beside this script

SETTLE_S = 10.0                 # issue 2: strides are judged from 10 s after each change
SPEED_RANGE_M_S = (0.8, 1.6)
SEGMENT_S = (30.0, 40.0, 50.0)
RAMP_S = (5.0, 10.0, 15.0)


def profile(k: int, duration_s: float, speed_step_m_s: float = 0.05) -> list[SpeedSegment]:
    """Random profile ``k``: DESIGN.md §4.3 speed segments covering ``duration_s``, at speeds
    over `SPEED_RANGE_M_S` in steps of ``speed_step_m_s``."""
    low, high = SPEED_RANGE_M_S
    steps = int((high - low) / speed_step_m_s + 1e-9)  # none past ``high``
    speeds = [round(low + i * speed_step_m_s, 4) for i in range(steps + 1)]
    rng = random.Random(k)
    segments: list[SpeedSegment] = []
    until, speed = 0.0, None
    while until < duration_s:
        speed = rng.choice([v for v in speeds if v != speed])
        ramp = rng.choice(RAMP_S) if segments and rng.random() < 0.5 else 0.0
        until = min(until + rng.choice(SEGMENT_S), duration_s)
        segments.append(SpeedSegment(until=until, speed=speed, ramp=ramp))
    return segments


def describe(segments: list[SpeedSegment]) -> str:
    """``1.15 | ramp 10 s to 0.90 at 40 s | ...``: the profile in one line."""
    out, start = [], 0.0
    for i, s in enumerate(segments):
        how = "" if i == 0 else (f"ramp {s.ramp:g} s to " if s.ramp else "step to ")
        out.append(f"{how}{s.speed:.2f} at {start:g} s")
        start = s.until
    return " | ".join(out)


def judged_strides(segments: list[SpeedSegment], controller
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each judged stride's mean commanded speed (m/s), the ratio of its mean speed to it and
    its end time (s), from ``controller``'s step log (``WalkingController.
    stride_times_and_speeds``)."""
    changes = np.array([0.0] + [s.until for s in segments[:-1]])
    commands, ratios, ends = [], [], []
    for t0, t1, speed in zip(*controller.stride_times_and_speeds()):
        if t0 - changes[changes <= t1].max() < SETTLE_S:
            continue                    # within 10 s of a change, or across one
        command = mean_command(lambda t: commanded_speed(segments, t), t0, t1)
        commands.append(command)
        ratios.append(speed / command)
        ends.append(t1)
    return np.array(commands), np.array(ratios), np.array(ends)


def _run(args: tuple[GaitTable, float, float, float, int]
         ) -> tuple[int, float | None, np.ndarray, np.ndarray]:
    from esc_testbed.controllers.tune_walking import rollout, scene_model
    from esc_testbed.controllers.walking import WalkingController
    table, variability, duration_s, speed_step_m_s, k = args
    segments = profile(k, duration_s, speed_step_m_s)
    model = scene_model()
    ctl = WalkingController(model, np.random.default_rng(k), variability, table=table)
    r = rollout(model, ctl, lambda t: commanded_speed(segments, t), duration_s)
    commands, ratios, _ = judged_strides(segments, ctl)
    return k, (r.time_s if r.fell else None), commands, ratios


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--profiles", type=int, nargs="+", default=list(range(8, 14)),
                        help="profile seeds (default 8-13)")
    parser.add_argument("--duration", type=float, default=240.0, help="seconds per profile")
    parser.add_argument("--speed-step", type=float, default=0.05,
                        help="grid of the drawn speeds, m/s (default %(default)s)")
    add_walker_options(parser)
    parser.add_argument("--show", action="store_true", help="print each profile's segments")
    args = parser.parse_args()
    widest = SPEED_RANGE_M_S[1] - SPEED_RANGE_M_S[0]
    if not 0.001 <= args.speed_step <= widest:
        parser.error(f"--speed-step {args.speed_step:g}: want 0.001 to {widest:g} m/s")
    table = walker_table(args)
    jobs = [(table, args.variability, args.duration, args.speed_step, k)
            for k in args.profiles]
    with Pool(args.processes) as pool:
        results = pool.map(_run, jobs)
    falls = strides = off = 0
    for k, fell_at, commands, ratios in results:
        bad = np.abs(ratios - 1.0) > STRIDE_SPEED_TOLERANCE
        falls += fell_at is not None
        strides += len(ratios)
        off += int(bad.sum())
        fell = "no fall" if fell_at is None else f"FELL at {fell_at:.1f} s"
        where = ", ".join(f"{x:.3f} at {c:.2f} m/s" for c, x in zip(commands[bad], ratios[bad]))
        print(f"profile {k:3d}: {fell}, {len(ratios)} strides judged, {bad.sum()} off by > 5 %"
              + (f": {where}" if where else ""))
        if args.show:
            print(f"             {describe(profile(k, args.duration, args.speed_step))}")
    print(f"total: {falls} of {len(results)} profiles fell; "
          f"{off} of {strides} strides off by > 5 %")


if __name__ == "__main__":
    main()

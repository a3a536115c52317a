"""Issue 2's stride criterion through speed ramps: strides off by more than 5 % during and after.

    python benchmarks/ramps.py [--ramps 10 15] [--seeds 1] [--first-seed 0] [--processes 2]
                               [--table FILE.json] [--variability 0.005]

Each case walks 15 s at one speed, ramps the command to another over ``--ramps`` seconds and walks
15 s more there; every ordered pair of 0.8-1.6 m/s (steps of 0.1) at least 0.3 m/s apart, with
``--seeds`` seeds each (case i, seed s: ``first_seed + seeds * i + s``). Above 1.0 m/s the start is
a speed-up from 1.0 m/s (``walking.START_SPEED_MAX_M_S``). Strides are judged as in
``unseen_profiles.py``: from 10 s after the last change that began before a stride's end (here
from 10 s into the ramp, so late in a 15-s ramp against the ramped command), which makes the
ramps the hardest part of issue 2's "every stride within ±5 %". Prints the cases with a fall or
an off stride, then the totals, the off strides split into those that end within the ramp, within
5 s after it and later. 84 cases of 10 and 15 s take about 25 s on two cores.
"""
from __future__ import annotations

import argparse
import itertools
from multiprocessing import Pool

import numpy as np

from esc_testbed.controllers.gait_params import GaitTable
from esc_testbed.logs.summary import STRIDE_SPEED_TOLERANCE
from esc_testbed.scenarios.config import SpeedSegment, commanded_speed

from _walker_options import add_walker_options, walker_table  # benchmarks/, beside this script
from unseen_profiles import judged_strides

HOLD_S = 15.0                   # at each end of the ramp
SPEEDS_M_S = np.round(np.arange(0.8, 1.601, 0.1), 2)
MIN_CHANGE_M_S = 0.3
AFTER_RAMP_S = 5.0              # "just after the ramp" in the printed split


def ramp_cases(ramps_s: list[float]) -> list[tuple[float, float, float]]:
    """(from, to, ramp duration) of every case."""
    return [(a, b, r) for a, b in itertools.permutations(SPEEDS_M_S.tolist(), 2)
            if abs(a - b) > MIN_CHANGE_M_S - 1e-9 for r in ramps_s]


def segments(a: float, b: float, ramp_s: float) -> list[SpeedSegment]:
    """DESIGN.md §4.3 speed segments of one case."""
    return [SpeedSegment(until=HOLD_S, speed=a, ramp=0.0),
            SpeedSegment(until=2 * HOLD_S + ramp_s, speed=b, ramp=ramp_s)]


def _run(args: tuple[GaitTable, float, float, float, float, int]
         ) -> tuple[float | None, np.ndarray, np.ndarray, np.ndarray]:
    from esc_testbed.controllers.tune_walking import rollout, scene_model
    from esc_testbed.controllers.walking import WalkingController
    table, variability, a, b, ramp_s, seed = args
    segs = segments(a, b, ramp_s)
    model = scene_model()
    ctl = WalkingController(model, np.random.default_rng(seed), variability, table=table)
    r = rollout(model, ctl, lambda t: commanded_speed(segs, t), segs[-1].until)
    return (r.time_s if r.fell else None, *judged_strides(segs, ctl))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ramps", type=float, nargs="+", default=[10.0, 15.0],
                        help="ramp durations, s (default 10 15)")
    parser.add_argument("--seeds", type=int, default=1, help="seeds per case (default 1)")
    parser.add_argument("--first-seed", type=int, default=0)
    add_walker_options(parser)
    args = parser.parse_args()
    table = walker_table(args)
    cases = [(a, b, r, args.first_seed + args.seeds * i + s)
             for i, (a, b, r) in enumerate(ramp_cases(args.ramps)) for s in range(args.seeds)]
    with Pool(args.processes) as pool:
        results = pool.map(_run, [(table, args.variability, *c) for c in cases])
    falls = strides = 0
    just_after = f"within {AFTER_RAMP_S:g} s after it"
    split = {"within the ramp": 0, just_after: 0, "later": 0}
    for (a, b, ramp_s, seed), (fell_at, commands, ratios, ends) in zip(cases, results):
        bad = np.abs(ratios - 1.0) > STRIDE_SPEED_TOLERANCE
        falls += fell_at is not None
        strides += len(ratios)
        ramp_end = HOLD_S + ramp_s
        for t1 in ends[bad]:
            key = ("within the ramp" if t1 <= ramp_end else
                   just_after if t1 <= ramp_end + AFTER_RAMP_S else "later")
            split[key] += 1
        if fell_at is not None or bad.any():
            fell = "no fall" if fell_at is None else f"FELL at {fell_at:.1f} s"
            where = ", ".join(f"{x:.3f} at {c:.2f}" for c, x in zip(commands[bad], ratios[bad]))
            print(f"{a:.1f} -> {b:.1f} m/s over {ramp_s:g} s, seed {seed}: {fell}, "
                  f"{len(ratios)} strides judged, {bad.sum()} off" + (f": {where}" if where else ""))
    off = sum(split.values())
    print(f"total: {falls} of {len(cases)} cases fell; {off} of {strides} strides off by > 5 % ("
          + ", ".join(f"{n} {k}" for k, n in split.items()) + ")")


if __name__ == "__main__":
    main()

"""Issue 2's stride criterion in steady walks: strides off by more than 5 % and stride-speed SD.

    python benchmarks/steady_walks.py 1.02 1.05 1.1 [--duration 300] [--seeds 24] [--first-seed 0]
                                      [--processes 2] [--table FILE.json] [--variability 0.005]

Each walk starts from ``initial_state`` at one speed and holds it. A speed above 1.0 m/s is
reached by a speed-up (``walking.START_SPEED_MAX_M_S``; about 7 s to 1.5 m/s, 9 s to 1.8 m/s).
The walks run in ``tune_walking.rollout`` (the scenarios' walker, control rate and fall criteria,
no logging) with ``step_variability`` 0.005 rad, the scenarios' default, and seeds
``--first-seed`` onwards. Strides (``WalkingController.stride_times_and_speeds``) that start
``--settle`` s or more into the walk are judged against the command. Per speed it prints the
falls, the seeds with a stride off, the strides off of those judged, the slowest and fastest
stride over the command, and the mean of each walk's stride-speed SD over the command. The
walker tuning log's tables of "300-s steady walks, 24 seeds" are these; 24 walks of 300 s take
about 40 s on two cores.
"""
from __future__ import annotations

import argparse
from multiprocessing import Pool

import numpy as np

from esc_testbed.controllers.gait_params import GaitTable
from esc_testbed.logs.summary import STRIDE_SPEED_TOLERANCE

from _walker_options import add_walker_options, walker_table  # benchmarks/, beside this script


def _run(args: tuple[GaitTable, float, float, float, float, int]
         ) -> tuple[float, float | None, np.ndarray]:
    """One walk: (speed, the time of its fall or None, its judged strides over the command)."""
    from esc_testbed.controllers.tune_walking import rollout, scene_model
    from esc_testbed.controllers.walking import WalkingController
    table, variability, duration_s, settle_s, speed, seed = args
    model = scene_model()
    ctl = WalkingController(model, np.random.default_rng(seed), variability, table=table)
    r = rollout(model, ctl, lambda t: speed, duration_s)
    start, _, stride_speed = ctl.stride_times_and_speeds()
    return speed, (r.time_s if r.fell else None), stride_speed[start >= settle_s] / speed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("speeds", type=float, nargs="+", help="commanded speeds, m/s")
    parser.add_argument("--duration", type=float, default=300.0, help="seconds per walk")
    parser.add_argument("--seeds", type=int, default=24, help="walks per speed")
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--settle", type=float, default=10.0,
                        help="judge strides that start this many seconds into the walk")
    add_walker_options(parser)
    args = parser.parse_args()
    table = walker_table(args)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    jobs = [(table, args.variability, args.duration, args.settle, v, s)
            for v in args.speeds for s in seeds]
    with Pool(args.processes) as pool:
        results = pool.map(_run, jobs)
    for v in args.speeds:
        walks = [(fell_at, ratios) for speed, fell_at, ratios in results if speed == v]
        off = [int(np.sum(np.abs(r - 1.0) > STRIDE_SPEED_TOLERANCE)) for _, r in walks]
        judged = np.concatenate([r for _, r in walks])
        falls = [f"{fell_at:.1f} s" for fell_at, _ in walks if fell_at is not None]
        spread = (f", slowest {judged.min():.3f}, fastest {judged.max():.3f}, stride-speed SD "
                  f"{np.mean([np.std(r) for _, r in walks if len(r)]):.2%}" if len(judged) else "")
        print(f"{v:.2f} m/s: {len(falls)} of {len(walks)} fell"
              + (f" (at {', '.join(falls)})" if falls else "")
              + f"; {sum(x > 0 for x in off)} walks with strides off, {sum(off)} of {len(judged)}"
              f" strides off by > 5 %{spread}")


if __name__ == "__main__":
    main()

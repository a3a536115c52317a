"""Robustness battery of the walking controller: falls in short closed loops across speed steps.

    python benchmarks/walker_battery.py [--seed-set 0 1 2] [--processes 2] [--table FILE.json]
                                        [--variability 0.005]

Each case starts from ``initial_state`` at one speed (above 1.0 m/s reached by a speed-up from it,
``walking.START_SPEED_MAX_M_S``), steps the command to another at 12 s and walks to 28 s
(``tune_walking.rollout``: the scenarios' fall criteria, no logging), with ``step_variability``
0.005 rad, the scenarios' default (``--variability``: another, e.g. 0.01, the scenario key's bound,
where the packaged table falls often enough to rank tables on a few hundred cases); the starts walk
18 s at one speed. Seed set k uses seeds offset by 20 k. Prints the falls per class and which cases
fell (start->end/seed@time). These are the batteries behind the fall tables of
``models/walker/TUNING_LOG.md``; seed sets 0-5 take about 1.5 min on two cores.
"""
from __future__ import annotations

import argparse
from multiprocessing import Pool

import numpy as np

from esc_testbed.controllers.gait_params import GaitTable

from _walker_options import add_walker_options, walker_table  # benchmarks/, beside this script

STEP_AT_S, STEP_RUN_S, START_RUN_S = 12.0, 28.0, 18.0
#: (from, to) m/s per class; seeds per class and seed set: slowdowns 9, others 6 and 4
STEPS = {
    "slowdowns": ([(1.5, 1.0), (1.6, 0.8), (1.45, 1.0), (1.45, 0.9)], 3, 9),
    "speed-ups": ([(1.0, 1.5), (0.8, 1.3), (0.8, 1.6), (0.9, 1.45)], 0, 6),
    "mixed": ([(1.3, 0.9), (0.9, 1.4), (1.55, 1.2), (1.2, 1.55), (1.2, 0.8), (1.6, 1.3)], 0, 4),
    # above the table's last row (1.6 m/s), which the controller then uses: issue 2 asks for
    # 0.8-1.8 m/s
    "above 1.6": ([(1.6, 1.8), (1.8, 1.0), (1.0, 1.8), (1.8, 0.8)], 0, 4),
}
START_SPEEDS = np.round(np.arange(0.8, 1.81, 0.05), 2)


def cases(seed_sets: list[int]) -> list[tuple[str, float, float, int]]:
    """(class, from, to, seed) of every step case, then the starts (from == to, two seeds)."""
    out = []
    for k in seed_sets:
        for name, (pairs, first, n) in STEPS.items():
            out += [(name, a, b, first + 20 * k + s) for a, b in pairs for s in range(n)]
    out += [("starts", v, v, s) for v in START_SPEEDS for s in range(2)]
    return out


def _run(args: tuple[GaitTable, float, tuple[str, float, float, int]]) -> str | None:
    from esc_testbed.controllers.tune_walking import rollout, scene_model
    from esc_testbed.controllers.walking import WalkingController
    table, variability, (name, a, b, seed) = args
    model = scene_model()
    ctl = WalkingController(model, np.random.default_rng(seed), variability, table=table)
    duration = START_RUN_S if name == "starts" else STEP_RUN_S
    r = rollout(model, ctl, lambda t: a if t < STEP_AT_S else b, duration)
    return f"{a}->{b}/{seed}@{r.time_s:.1f}" if r.fell else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed-set", type=int, nargs="+", default=[0, 1, 2])
    add_walker_options(parser)
    args = parser.parse_args()
    table = walker_table(args)
    todo = cases(args.seed_set)
    with Pool(args.processes) as pool:
        fell = pool.map(_run, [(table, args.variability, c) for c in todo], chunksize=1)
    for name in (*STEPS, "starts"):
        mine = [f for c, f in zip(todo, fell) if c[0] == name]
        falls = [f for f in mine if f]
        print(f"{name:10s} falls {len(falls):3d} / {len(mine):3d}  {' '.join(falls)}")


if __name__ == "__main__":
    main()

"""Falls of the walking controller in closed loops of your choice, alone or wearing the ankle exo.

    python benchmarks/closed_loops.py 40 0.8 0.9 "1.0>0.8" --device ankle_exo [--seeds 100 101]
        [--levers 0.17 0.21 0.25] [--step-at 6] [--table FILE.json]

Each case is ``SPEED`` (steady, from ``initial_state``), ``FROM>TO`` (a step at ``--step-at`` s;
a FROM above 1.0 m/s is reached by a speed-up from ``initial_state``, about 8 s to 1.6 m/s, so step
later than the default 6 s to start the step from it) or ``FROM>TO/RAMP`` (a ramp over RAMP s
from ``--step-at``, walked to at least 8 s after it), walked for DURATION s with
``step_variability`` 0.005 rad and no logging (``tune_walking.cost``: the scenarios' fall
criteria), for every seed and, with the exo, every lever (fixed, no ESC). Prints one line per loop
and the falls in all. The held-out loops of ``models/ankle_exo/TUNING_LOG.md`` ("Rows for 0.8,
1.25 and 1.8 m/s") and the loops outside 0.8-1.8 m/s of ``models/walker/TUNING_LOG.md`` ("Above the table")
were run this way; for the walker's fixed classes use ``walker_battery.py``.
"""
from __future__ import annotations

import argparse

from esc_testbed.controllers.gait_params import GaitTable, load_table
from esc_testbed.controllers.tune_walking import (Case, DeviceModels, cost, device_model,
                                                  scene_model)
from esc_testbed.scenarios.config import ANKLE_EXO_CABLE_SLACK_M, AnkleExoConfig, WalkerConfig

STEP_VARIABILITY_RAD = WalkerConfig().step_variability    # the scenarios' default


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("duration", type=float, help="length of each loop, s")
    parser.add_argument("cases", nargs="+", type=Case.parse,
                        help="SPEED, FROM>TO or FROM>TO/RAMP (m/s, s)")
    parser.add_argument("--device", choices=["ankle_exo"], default=None)
    parser.add_argument("--levers", type=float, nargs="+", default=[0.17, 0.21, 0.25],
                        help="ankle exo: lever lengths, m")
    parser.add_argument("--seeds", type=int, nargs="+", default=[100, 101, 102, 103])
    parser.add_argument("--step-at", type=float, default=6.0, help="time of the step, s")
    parser.add_argument("--table", default=None, help="gait table JSON (default: packaged)")
    args = parser.parse_args()
    table = (load_table(args.device) if args.table is None
             else GaitTable.from_json(open(args.table).read()))
    if args.device is None:
        models = [("walker", scene_model())]
    else:
        models = [(f"lever {lever:g} m", DeviceModels([device_model(AnkleExoConfig(
            kind=args.device, lever_length_m=lever, cable_slack_m=ANKLE_EXO_CABLE_SLACK_M))]))
            for lever in args.levers]
    falls = loops = 0
    for label, model in models:
        for case in args.cases:
            for seed in args.seeds:
                _, rollout = cost(model, table, case.to_m_s, args.duration, from_speed=case.from_m_s,
                                  seed=seed, reflex_ankle=table.reflex_ankle,
                                  variability=STEP_VARIABILITY_RAD, step_at_s=args.step_at,
                                  ramp_s=case.ramp_s)
                loops += 1
                falls += rollout.fell
                start = "" if case.from_m_s is None else f"{case.from_m_s:g} -> "
                over = f" over {case.ramp_s:g} s" if case.ramp_s else ""
                ending = f"fell at {rollout.time_s:.1f} s" if rollout.fell else "walked"
                print(f"{label}: {start}{case.to_m_s:g} m/s{over}, seed {seed}: {ending}", flush=True)
    print(f"falls {falls} of {loops}")


if __name__ == "__main__":
    main()

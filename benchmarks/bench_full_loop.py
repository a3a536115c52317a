"""Full closed loop (controller + physics + sensors + EMG + MCAP logging) vs raw `mj_step`.

Both on the same compiled model, in one process, one core:
    python benchmarks/bench_full_loop.py [--seconds 20]
Prints the real-time factor of each and their ratio (issue 2 target: full loop ≥ 10× real time,
ratio ≤ 3, aims 50× and 1.5). Building the simulation (model compilation, loading the numba
kernels) is outside the timings. Measured numbers: models/walker/README.md.
"""
from __future__ import annotations

import argparse
import io
import time

import mujoco

from esc_testbed.envs.environment import build_simulation
from esc_testbed.scenarios.config import load_scenario
from esc_testbed.scenarios.runner import run_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement")
    args = parser.parse_args()
    scenario, text = load_scenario("walk-smoke", [f"speed.0.until={args.seconds / 2}",
                                                  f"speed.1.until={args.seconds}"])

    result = run_scenario(scenario, text, io.BytesIO(), progress=False)
    full_rtf = result.real_time_factor

    simulation = build_simulation(scenario)
    controls = []
    start = time.perf_counter()
    for _ in range(int(round(args.seconds / simulation.control_dt_s))):
        simulation.tick()
        controls.append(simulation.data.ctrl.copy())
    loop_rtf = args.seconds / (time.perf_counter() - start)

    # Raw stepping replays the same controls from the same start: the same trajectory.
    model, data = simulation.model, simulation.data
    simulation.reset()
    start = time.perf_counter()
    for ctrl in controls:
        data.ctrl[:] = ctrl
        mujoco.mj_step(model, data, nstep=simulation.substeps)
    raw_rtf = args.seconds / (time.perf_counter() - start)

    print(f"simulated {args.seconds:g} s ({result.message}), physics dt {model.opt.timestep * 1e3:g} ms, "
          f"control dt {simulation.control_dt_s * 1e3:g} ms")
    print(f"raw mj_step replaying the loop's controls: {raw_rtf:8.1f}x real time")
    print(f"closed loop without logging:              {loop_rtf:8.1f}x real time")
    print(f"full loop with MCAP logging (walk-smoke): {full_rtf:8.1f}x real time")
    print(f"ratio raw / full loop:                     {raw_rtf / full_rtf:8.2f}")


if __name__ == "__main__":
    main()

"""Full closed loop (controller + physics + sensors + EMG + MCAP logging) vs raw `mj_step`.

Both on the same compiled model, in one process, one core:
    python benchmarks/bench_full_loop.py [--seconds 20] [--repeats 3]
Prints the real-time factor of each and their ratio (issue 2 target: full loop ≥ 10× real time,
ratio ≤ 3, aims 50× and 1.5), in CPU time (`time.process_time`), best of `--repeats`: on a
shared machine wall time measures the other jobs too. Building the simulation (model
compilation, loading the numba kernels) is outside the timings. Measured (20 s of walk-smoke,
best of 3, shared 2-core machine): full loop 16×, without logging 21–22×, raw 46–48×, ratio 2.8–3.0
(before the compiled logging read-outs: 12.5×, 21×, 47×, ratio 3.8); after the swing-knee
change, three runs: full loop 14.7–20.7×, raw 42–55×, ratio 2.0–3.7; models/walker/README.md.
2026-12-15 (session 9), three runs: full loop 24–36×, without logging 42–52×, raw 78–107×,
ratio 2.95–3.27 (logging ≈ 35 µs and the controller ≈ 40 µs per 4-ms tick over raw stepping's 37).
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
    parser.add_argument("--repeats", type=int, default=3, help="measurements of each, the best kept")
    args = parser.parse_args()
    scenario, text = load_scenario("walk-smoke", [f"speed.0.until={args.seconds / 2}",
                                                  f"speed.1.until={args.seconds}"])

    full_cpu = []
    for _ in range(args.repeats):
        result = run_scenario(scenario, text, io.BytesIO(), progress=False)
        full_cpu.append(result.cpu_time_s)
    full_rtf = result.sim_time_s / min(full_cpu)

    simulation = build_simulation(scenario)
    model, data = simulation.model, simulation.data
    loop_cpu, raw_cpu = [], []
    for _ in range(args.repeats):
        simulation.reset()
        controls = []
        start = time.process_time()
        for _ in range(int(round(args.seconds / simulation.control_dt_s))):
            simulation.tick()
            controls.append(simulation.data.ctrl.copy())
        loop_cpu.append(time.process_time() - start)

        # Raw stepping replays the same controls from the same start: the same trajectory.
        simulation.reset()
        start = time.process_time()
        for ctrl in controls:
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, nstep=simulation.substeps)
        raw_cpu.append(time.process_time() - start)
    loop_rtf = args.seconds / min(loop_cpu)
    raw_rtf = args.seconds / min(raw_cpu)
    ticks = args.seconds / simulation.control_dt_s

    print(f"simulated {args.seconds:g} s ({result.message}), physics dt {model.opt.timestep * 1e3:g} ms, "
          f"control dt {simulation.control_dt_s * 1e3:g} ms; CPU time, best of {args.repeats}")
    print(f"raw mj_step replaying the loop's controls: {raw_rtf:8.1f}x real time "
          f"({min(raw_cpu) / ticks * 1e6:.0f} us per control tick)")
    print(f"closed loop without logging:              {loop_rtf:8.1f}x real time "
          f"({min(loop_cpu) / ticks * 1e6:.0f} us)")
    print(f"full loop with MCAP logging (walk-smoke): {full_rtf:8.1f}x real time "
          f"({min(full_cpu) / ticks * 1e6:.0f} us)")
    print(f"ratio raw / full loop:                     {raw_rtf / full_rtf:8.2f}")


if __name__ == "__main__":
    main()

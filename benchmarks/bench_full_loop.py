"""Full closed loop (controller + physics + sensors + EMG + MCAP logging) vs raw `mj_step`.

Both on the same compiled model, in one process, one core:
    python benchmarks/bench_full_loop.py [--seconds 20] [--repeats 5]
Prints the real-time factor of each and their ratio (issue 2 target: full loop ≥ 10× real time,
ratio ≤ 3, aims 50× and 1.5), in CPU time (`time.process_time`): on a shared machine wall time
measures the other jobs too. Each repeat runs the full loop, the loop without logging and the
raw replay back to back; the RTFs are the best of the repeats, and the ratio is given both from
those bests, per repeat (its median and range), since the load on a shared machine changes
between repeats, and from the per-chunk bests (`ChunkClock`), which vary least. Building the
simulation (model compilation, loading the numba kernels) is outside the timings.

Measured 2026-12-25 (session 39; MuJoCo 4.2.0, numba 0.68.1): raw 33-34 us per tick (119x), loop
without logging 80-81 us, full loop 109-115 us (35-36x); ratio 3.20-3.29 from the per-chunk bests,
3.25-3.40 from the best whole runs, over issue 2's 3. Session 26's commit gave the same that day
(3.12-3.35): the machine and libraries changed, not the code (walker README, "Benchmark").
Measured 2026-12-24 (session 26; 20 s of walk-smoke, 5 repeats, a shared 2-core AMD EPYC VM):
raw 18-19 us per tick (207-217x), loop without logging 31-33 us, full loop 42-43 us (94-96x);
ratio 2.19-2.20 from the per-chunk bests, 2.22-2.26 from the best whole runs. Session 12
(2026-12-17, the same settings, a slower phase of the machine): raw 46-47 us per 4-ms tick
(85-87x), loop without logging 95-100 us, full loop 124-133 us (30-31x); ratio 2.73-2.75 from
the per-chunk bests, 2.78-2.82 from the best whole runs, 2.73-2.81 per repeat (median; range
2.12-3.37). Session 11 on the same kind of machine: full
loop 157-167 us, ratio 3.3-3.5 (the logging now gathers rows and encodes them in blocks;
walker README, "Benchmark").
"""
from __future__ import annotations

import argparse
import io
import statistics
import time

import mujoco
import numpy as np

from esc_testbed.envs.environment import build_simulation
from esc_testbed.envs.simulation import Simulation
from esc_testbed.scenarios.config import load_scenario
from esc_testbed.scenarios.runner import run_scenario

#: Control ticks per timed chunk (0.4 s simulated at the 4-ms control period).
TICKS_PER_CHUNK = 100


class ChunkClock:
    """CPU time of every `TICKS_PER_CHUNK` ticks of a run, kept per run.

    The three loops replay one deterministic trajectory, so chunk k of every repeat does the
    same work; the smallest time of each chunk over the repeats, summed, is the run's cost with
    the least interference from other jobs on the machine (the per-chunk analogue of
    `timeit`'s best of).
    """

    def __init__(self) -> None:
        self.runs: list[np.ndarray] = []

    def start(self) -> None:
        self._count = 0
        self._stamps: list[float] = []

    def tick(self) -> None:
        """Call before each tick: stamps at ticks 0, `TICKS_PER_CHUNK`, 2 x `TICKS_PER_CHUNK`, …"""
        if self._count % TICKS_PER_CHUNK == 0:
            self._stamps.append(time.process_time())
        self._count += 1

    def stop(self) -> None:
        self.runs.append(np.diff(self._stamps))

    def best_per_tick_s(self) -> float:
        chunks = np.min(np.array(self.runs), axis=0)
        return float(chunks.sum() / (len(chunks) * TICKS_PER_CHUNK))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per measurement")
    parser.add_argument("--repeats", type=int, default=5, help="measurements of each, the best kept")
    args = parser.parse_args()
    scenario, text = load_scenario("walk-smoke", [f"speed.0.until={args.seconds / 2}",
                                                  f"speed.1.until={args.seconds}"])

    simulation = build_simulation(scenario)
    model, data = simulation.model, simulation.data
    ticks = int(round(args.seconds / simulation.control_dt_s))
    full_cpu, loop_cpu, raw_cpu = [], [], []
    full_clock, loop_clock, raw_clock = ChunkClock(), ChunkClock(), ChunkClock()
    tick = Simulation.tick

    def clocked_tick(self):  # the full loop's simulation is run_scenario's own: clock it here
        full_clock.tick()
        return tick(self)

    for _ in range(args.repeats):  # the three back to back, so each repeat's ratio sees one load
        Simulation.tick = clocked_tick
        full_clock.start()
        try:
            result = run_scenario(scenario, text, io.BytesIO(), progress=False)
        finally:
            Simulation.tick = tick
        full_clock.stop()
        full_cpu.append(result.cpu_time_s)

        simulation.reset()
        controls = []
        loop_clock.start()
        start = time.process_time()
        for _ in range(ticks):
            loop_clock.tick()
            simulation.tick()
            controls.append(simulation.data.ctrl.copy())
        loop_cpu.append(time.process_time() - start)
        loop_clock.stop()

        # Raw stepping replays the same controls from the same start: the same trajectory.
        simulation.reset()
        raw_clock.start()
        start = time.process_time()
        for ctrl in controls:
            raw_clock.tick()
            data.ctrl[:] = ctrl
            mujoco.mj_step(model, data, nstep=simulation.substeps)
        raw_cpu.append(time.process_time() - start)
        raw_clock.stop()
    full_rtf = result.sim_time_s / min(full_cpu)
    loop_rtf = args.seconds / min(loop_cpu)
    raw_rtf = args.seconds / min(raw_cpu)
    ratios = sorted(f / r for f, r in zip(full_cpu, raw_cpu))
    raw_tick, loop_tick, full_tick = (c.best_per_tick_s() for c in (raw_clock, loop_clock, full_clock))

    print(f"simulated {args.seconds:g} s ({result.message}), physics dt {model.opt.timestep * 1e3:g} ms, "
          f"control dt {simulation.control_dt_s * 1e3:g} ms; CPU time, best of {args.repeats}")
    print(f"raw mj_step replaying the loop's controls: {raw_rtf:8.1f}x real time "
          f"({min(raw_cpu) / ticks * 1e6:.0f} us per control tick; per-chunk best {raw_tick * 1e6:.0f} us)")
    print(f"closed loop without logging:              {loop_rtf:8.1f}x real time "
          f"({min(loop_cpu) / ticks * 1e6:.0f} us; per-chunk best {loop_tick * 1e6:.0f} us)")
    print(f"full loop with MCAP logging (walk-smoke): {full_rtf:8.1f}x real time "
          f"({min(full_cpu) / ticks * 1e6:.0f} us; per-chunk best {full_tick * 1e6:.0f} us)")
    print(f"ratio raw / full loop, best of each:       {raw_rtf / full_rtf:8.2f}")
    print(f"ratio per repeat (full / raw CPU time):    {statistics.median(ratios):8.2f} median, "
          f"{ratios[0]:.2f}-{ratios[-1]:.2f}")
    print(f"ratio of the per-chunk bests:              {full_tick / raw_tick:8.2f}")


if __name__ == "__main__":
    main()

"""Play a scenario's speed profile through the simulation and record it (DESIGN.md §3).

The run ends when the profile ends, the walker falls, the physics diverges, or the user
interrupts it (Ctrl-C / SIGTERM); in every case the MCAP is closed cleanly with everything up to
that moment, a `run_end` metadata record says why, and the exit code says it too.
"""
from __future__ import annotations

import enum
import math
import os
import platform
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import mujoco
from tqdm import tqdm

import esc_testbed
from esc_testbed.envs.environment import build_simulation
from esc_testbed.envs.simulation import Simulation, SimulationDiverged, WalkerFell
from esc_testbed.logs import Recorder
from esc_testbed.models import BODY_MASS_KG, CONTACT_PREFIXES, JOINT_NAMES
from esc_testbed.scenarios.config import Scenario

#: Simulated seconds between progress-bar updates.
PROGRESS_INTERVAL_S = 0.5


class StopReason(enum.Enum):
    """Why a run ended, with the process exit code that reports it."""

    COMPLETED = 0
    FELL = 3
    DIVERGED = 4
    INTERRUPTED = 130  # Ctrl-C (128 + SIGINT)
    TERMINATED = 143  # SIGTERM (128 + SIGTERM)


class _Terminated(Exception):
    """Raised from the SIGTERM handler so that the run unwinds through its finally blocks."""


@dataclass
class RunResult:
    stop_reason: StopReason
    message: str
    sim_time_s: float
    wall_time_s: float
    output: str
    cpu_time_s: float = float("nan")  # this process's CPU time over the same span

    @property
    def real_time_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("nan")

    @property
    def cpu_real_time_factor(self) -> float:
        """Simulated seconds per CPU second: the load-independent real-time factor."""
        return self.sim_time_s / self.cpu_time_s if self.cpu_time_s > 0 else float("nan")


class LiveViewUnavailable(RuntimeError):
    """The live Rerun view (`--rerun`) could not be started or reached."""


class _Tee:
    """Forwards every `write_*` call to several sinks (the MCAP recorder and a live Rerun view)."""

    def __init__(self, *sinks) -> None:
        self._sinks = sinks

    def __getattr__(self, name: str):
        methods = [getattr(sink, name) for sink in self._sinks]

        def call(*args, **kwargs):
            for method in methods:
                method(*args, **kwargs)
        return call


class _Decimator:
    """Due every `every` control ticks: the longest period that still logs at ≥ `rate_hz`."""

    def __init__(self, rate_hz: float, control_dt_s: float) -> None:
        self.every = max(1, math.floor(1.0 / (rate_hz * control_dt_s) + 1e-9))

    def due(self, tick: int) -> bool:
        return tick % self.every == 0


def run_metadata(scenario: Scenario, scenario_text: str) -> dict[str, str]:
    """The MCAP `run` metadata record (DESIGN.md §4.2)."""
    return {
        "scenario": scenario.name,
        "scenario_toml": scenario_text,
        "scenario_resolved": scenario.model_dump_json(),
        "seed": str(scenario.seed),
        "esc_testbed_version": esc_testbed.__version__,
        "mujoco_version": mujoco.__version__,
        "python_version": platform.python_version(),
        "body_mass_kg": f"{BODY_MASS_KG:.6g}",
        "device": scenario.device.kind,
    }


def _show_progress() -> bool:
    return sys.stderr.isatty() and not os.environ.get("CI")


def run_scenario(scenario: Scenario, scenario_text: str, output: str | os.PathLike | BinaryIO,
                 progress: bool | None = None, rerun: str | None = None) -> RunResult:
    """Simulate `scenario` and record it to `output` (a path or a binary file).

    `rerun`: also stream live to Rerun — "spawn" starts a viewer on 127.0.0.1, anything else is
    the URL of a running viewer.
    """
    sweep_speed = None
    if scenario.baseline is not None:
        from esc_testbed.scenarios.ankle_exo_protocol import SweepSpeed
        sweep_speed = SweepSpeed(scenario.baseline.speeds_m_s[0])
    simulation = build_simulation(scenario, speed_profile=sweep_speed)
    dt = simulation.control_dt_s
    log = scenario.log
    transforms, state, muscles, emg, torques, contacts = (
        _Decimator(rate, dt) for rate in (log.transforms_hz, log.state_hz, log.muscles_hz,
                                          log.emg_hz, log.torques_hz, log.contacts_hz))
    total_ticks = int(round(scenario.duration_s / dt))
    show = _show_progress() if progress is None else progress
    bar = tqdm(total=round(scenario.duration_s, 1), unit="sim s", disable=not show,
               bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}{postfix}]")
    progress_every = max(1, int(round(PROGRESS_INTERVAL_S / dt)))

    previous_handler = signal.getsignal(signal.SIGTERM)

    def on_sigterm(signum, frame):
        raise _Terminated()

    signal.signal(signal.SIGTERM, on_sigterm)
    reason, message = StopReason.COMPLETED, "completed"
    wall_start = time.perf_counter()
    cpu_start = time.process_time()
    metadata = run_metadata(scenario, scenario_text)
    mcap = Recorder(output, run_metadata=metadata, model_xml=simulation.model_xml)
    recorder = mcap
    if rerun is not None:
        from esc_testbed.logs.rerun_live import LiveRerunSink
        try:
            live = LiveRerunSink(scenario.device.kind, spawn=rerun == "spawn",
                                 url=None if rerun == "spawn" else rerun)
        except Exception as error:  # a viewer that won't start, a malformed or unreachable URL
            mcap.close()
            raise LiveViewUnavailable(f"--rerun {rerun}: {error}") from None
        live.write_metadata("run", metadata)
        recorder = _Tee(mcap, live)
    try:
        recorder.write_scene(simulation.model)
        protocol = None
        if simulation.device is not None:
            from esc_testbed.scenarios.ankle_exo_protocol import AnkleExoProtocol
            protocol = AnkleExoProtocol(scenario, simulation, recorder, sweep_speed)
        # tuples: the recorder encodes a tuple of names once and then knows it by identity
        muscle_names = tuple(simulation.muscle_names)
        contact_names = tuple(CONTACT_PREFIXES)
        body_names = tuple(simulation.body_names)
        joint_names = tuple(JOINT_NAMES)
        # which topics are due, per tick modulo the common period; None: nothing to log
        decimators = (emg, transforms, state, muscles, torques, contacts)
        period = math.lcm(*(d.every for d in decimators))
        schedule = [tuple(d.due(k) for d in decimators) for k in range(period)]
        schedule = [flags if any(flags) else None for flags in schedule]
        # views of the body poses, taken once (they follow the MjData)
        body_xpos, body_xquat = simulation.data.xpos[1:], simulation.data.xquat[1:]
        for tick in range(total_ticks):
            try:
                events = simulation.tick()
            except (WalkerFell, SimulationDiverged) as fault:
                fell = isinstance(fault, WalkerFell)
                reason = StopReason.FELL if fell else StopReason.DIVERGED
                message = f"{'walker fell' if fell else 'simulation diverged'}: {fault}"
                _record_fall(recorder, simulation)
                break
            t = simulation.time
            for event in events:
                recorder.write_gait_event(event.time, event.leg, event.kind, event.stride)
            if protocol is not None:
                protocol.after_tick(events)
                if protocol.done:
                    message = "completed the baseline sweep"
                    break
            due = schedule[tick % period]
            if due is not None:
                emg_due, transforms_due, state_due, muscles_due, torques_due, contacts_due = due
                if emg_due:
                    simulation.update_emg()
                    recorder.write_emg(t, muscle_names, simulation.emg.envelope)
                if transforms_due:
                    recorder.write_transforms(t, body_names, body_xpos, body_xquat)
                if state_due:
                    x, z, pitch = simulation.pelvis
                    recorder.write_walker_state(t, simulation.commanded_speed, x, z, pitch,
                                                simulation.com_velocity_x(), joint_names,
                                                simulation.joint_angles_rad,
                                                simulation.joint_velocities_rad_s)
                    if protocol is not None:
                        protocol.record_state(t)
                if muscles_due:
                    m = simulation.muscle_state()
                    recorder.write_muscles(t, muscle_names, m["excitation"], m["activation"], m["force"])
                if torques_due:
                    q = simulation.joint_torques()
                    recorder.write_torques(t, joint_names, q["muscle"], q["device"], q["reserve"], q["net"])
                if contacts_due:
                    recorder.write_contacts(t, contact_names, simulation.contact_normal_n,
                                            simulation.contact_tangential_n)
            if show and tick % progress_every == 0:
                elapsed = time.perf_counter() - wall_start
                bar.n = round(t, 1)
                iteration = f", ESC iteration {protocol.esc.iteration}" if protocol and protocol.esc else ""
                bar.set_postfix_str(f"{t / max(elapsed, 1e-9):.1f}x real time, speed "
                                    f"{simulation.commanded_speed:.2f} m/s{iteration}", refresh=True)
    except KeyboardInterrupt:
        reason, message = StopReason.INTERRUPTED, "interrupted (Ctrl-C)"
    except _Terminated:
        reason, message = StopReason.TERMINATED, "terminated (SIGTERM)"
    finally:
        signal.signal(signal.SIGTERM, previous_handler)
        bar.close()
        wall = time.perf_counter() - wall_start
        cpu = time.process_time() - cpu_start
        result = RunResult(reason, message, simulation.time, wall,
                           str(output) if isinstance(output, (str, os.PathLike)) else "<stream>", cpu)
        recorder.write_metadata("run_end", {
            "stop_reason": reason.name.lower(), "message": message, "exit_code": str(reason.value),
            "sim_time_s": f"{simulation.time:.6f}", "wall_time_s": f"{wall:.3f}",
            "real_time_factor": f"{result.real_time_factor:.3f}",
        })
        recorder.close()
    return result


def _record_fall(recorder: Recorder, simulation: Simulation) -> None:
    """A `fall` gait event where it fell, on the leg whose foot was last in stance."""
    stance = simulation.gait.in_stance
    leg = "left" if stance[1] and not stance[0] else "right"
    recorder.write_gait_event(simulation.time, leg, "fall", simulation.gait.stride[0 if leg == "right" else 1])


def default_output(scenario: Scenario, folder: Path = Path("runs")) -> Path:
    """`runs/<scenario>-<local time>.mcap`."""
    return folder / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"

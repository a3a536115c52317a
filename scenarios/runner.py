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
import numpy as np
from tqdm import tqdm

import esc_testbed
from esc_testbed.envs.environment import build_simulation
from esc_testbed.envs.simulation import Simulation, SimulationDiverged, WalkerFell
from esc_testbed.logs import Recorder
from esc_testbed.logs.recorder import (TOPIC_CONTACTS, TOPIC_EMG, TOPIC_MUSCLES, TOPIC_TORQUES,
                                      TOPIC_WALKER, RowBuffer)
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


#: the signals that stop a run, and how it then ends
_STOP_SIGNALS = {signal.SIGINT: (StopReason.INTERRUPTED, "interrupted (Ctrl-C)"),
                 signal.SIGTERM: (StopReason.TERMINATED, "terminated (SIGTERM)")}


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

    reason, message = StopReason.COMPLETED, "completed"
    wall_start = time.perf_counter()
    cpu_start = time.process_time()
    metadata = run_metadata(scenario, scenario_text)
    mcap = Recorder(output, run_metadata=metadata, model_xml=simulation.model_xml)
    recorder = mcap
    buffers: list = []  # the logging buffers, flushed however the run ends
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
    # Ctrl-C and SIGTERM only set a flag that the tick loop reads: an exception raised from the
    # handler could land inside a logging buffer's flush and leave it half written
    stop_signals: list[int] = []
    previous_handlers = {number: signal.getsignal(number) for number in _STOP_SIGNALS}

    def on_stop_signal(signum, frame):
        stop_signals.append(signum)

    for number in previous_handlers:
        signal.signal(number, on_stop_signal)
    try:
        recorder.write_scene(simulation.model)
        protocol = None
        if simulation.device is not None:
            from esc_testbed.scenarios.ankle_exo_protocol import AnkleExoProtocol
            protocol = AnkleExoProtocol(scenario, simulation, recorder, sweep_speed)
        nj, nm, nc = len(JOINT_NAMES), len(simulation.muscle_names), len(CONTACT_PREFIXES)
        # Logged values are gathered tick by tick and encoded in blocks of 20-50 messages per
        # topic: cheaper than one message at a time between physics steps (walker README,
        # "Benchmark"); the file holds the same messages
        state_rows, muscle_rows, torque_rows, contact_rows = (
            RowBuffer(recorder, topic, names) for topic, names in (
                (TOPIC_WALKER, JOINT_NAMES), (TOPIC_MUSCLES, simulation.muscle_names),
                (TOPIC_TORQUES, JOINT_NAMES), (TOPIC_CONTACTS, CONTACT_PREFIXES)))
        emg_rows = _EmgRows(recorder, simulation)
        poses = _Poses(recorder, simulation)
        buffers[:] = state_rows, muscle_rows, torque_rows, contact_rows, emg_rows, poses
        # which topics are due, per tick modulo the common period; None: nothing to log
        decimators = (emg, transforms, state, muscles, torques, contacts)
        period = math.lcm(*(d.every for d in decimators))
        schedule = [tuple(d.due(k) for d in decimators) for k in range(period)]
        schedule = [flags if any(flags) else None for flags in schedule]
        for tick in range(total_ticks):
            if stop_signals:
                reason, message = _STOP_SIGNALS[stop_signals[0]]
                break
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
                    simulation.update_emg(defer=True)
                    emg_rows.add(t, simulation.ticks)
                if transforms_due:
                    poses.add(t)
                if state_due:
                    row = state_rows.next_row()
                    row[0], row[1] = t, simulation.commanded_speed
                    simulation.walker_state(out=row[2:])
                    state_rows.commit()
                    if protocol is not None:
                        protocol.record_state(t)
                if muscles_due:
                    row = muscle_rows.next_row()
                    row[0] = t
                    simulation.muscle_state(out=row[1:].reshape(3, nm))
                    muscle_rows.commit()
                if torques_due:
                    row = torque_rows.next_row()
                    row[0] = t
                    simulation.joint_torques(out=row[1:].reshape(4, nj))
                    torque_rows.commit()
                if contacts_due:
                    row = contact_rows.next_row()
                    row[0], row[1:1 + nc] = t, simulation.contact_normal_n
                    row[1 + nc:] = simulation.contact_tangential_n
                    contact_rows.commit()
            if show and tick % progress_every == 0:
                elapsed = time.perf_counter() - wall_start
                bar.n = round(t, 1)
                iteration = f", ESC iteration {protocol.esc.iteration}" if protocol and protocol.esc else ""
                bar.set_postfix_str(f"{t / max(elapsed, 1e-9):.1f}x real time, speed "
                                    f"{simulation.commanded_speed:.2f} m/s{iteration}", refresh=True)
    finally:
        for number, handler in previous_handlers.items():
            signal.signal(number, handler)
        for buffer in buffers:  # what was gathered up to the end, a fall or an interrupt
            buffer.flush()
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


class _EmgRows:
    """`/walker/emg` in blocks: the times of the ticks that log it, filled with those ticks'
    envelopes when written. The runner defers its `update_emg` calls to then, so that the EMG
    model runs in one go per block rather than right after a physics step."""

    def __init__(self, recorder, simulation: Simulation, capacity: int = 50) -> None:
        self._recorder, self._simulation, self._capacity = recorder, simulation, capacity
        self._names = tuple(simulation.muscle_names)
        simulation.keep_emg_envelopes()
        self._next_kept_tick = simulation.ticks + 1  # the tick of the next kept envelope
        self._times: list[float] = []
        self._ticks: list[int] = []

    def add(self, t: float, tick: int) -> None:
        """Log tick number ``tick`` (`Simulation.ticks` after it), at simulation time ``t``."""
        self._times.append(t)
        self._ticks.append(tick)
        if len(self._times) == self._capacity:
            self.flush()

    def flush(self) -> None:
        envelopes = self._simulation.kept_emg_envelopes()
        first, self._next_kept_tick = self._next_kept_tick, self._next_kept_tick + len(envelopes)
        if self._times:
            rows = np.column_stack((self._times, envelopes[np.array(self._ticks) - first]))
            self._times.clear()
            self._ticks.clear()
            self._recorder.write_rows(TOPIC_EMG, self._names, rows)


class _Poses:
    """`/world/transforms` in blocks: every body's pose copied at the ticks that log it, the
    messages encoded when the block is written."""

    def __init__(self, recorder, simulation: Simulation, capacity: int = 20) -> None:
        self._recorder, self._capacity = recorder, capacity
        self._names = tuple(simulation.body_names)
        self._xpos_now, self._xquat_now = simulation.data.xpos[1:], simulation.data.xquat[1:]
        self._xpos = np.empty((capacity, *self._xpos_now.shape))
        self._xquat = np.empty((capacity, *self._xquat_now.shape))
        self._times: list[float] = []

    def add(self, t: float) -> None:
        i = len(self._times)
        self._xpos[i], self._xquat[i] = self._xpos_now, self._xquat_now
        self._times.append(t)
        if i + 1 == self._capacity:
            self.flush()

    def flush(self) -> None:
        times, self._times = self._times, []
        for i, t in enumerate(times):
            self._recorder.write_transforms(t, self._names, self._xpos[i], self._xquat[i])


def _record_fall(recorder: Recorder, simulation: Simulation) -> None:
    """A `fall` gait event where it fell, on the leg whose foot was last in stance."""
    stance = simulation.gait.in_stance
    leg = "left" if stance[1] and not stance[0] else "right"
    recorder.write_gait_event(simulation.time, leg, "fall", simulation.gait.stride[0 if leg == "right" else 1])


def default_output(scenario: Scenario, folder: Path = Path("runs")) -> Path:
    """`runs/<scenario>-<local time>.mcap`."""
    return folder / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}.mcap"

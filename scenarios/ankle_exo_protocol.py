"""What happens to the ankle exoskeleton's lever during a run (paper 000 §III).

- ESC (§III-C): `DiscreteESC` commands a lever change; once the slider has stopped, the EMG area
  of soleus + tibialis anterior of the exo leg over `cycles_per_iteration` gait cycles is the
  objective of that iteration (§II-E). Cycles during which the slider moved do not count.
- Fixed: the lever stays where the scenario puts it; every cycle is still recorded.
- Baseline sweep (§III-B): at each speed, `trials` × (every lever length for
  `cycles_per_position` cycles) and then as many cycles without the spring (NS control); the
  run ends when the sweep does, and the walking speed follows the sweep, not a clock.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import numpy as np

from esc_testbed.controllers.ankle_exo import AnkleExoController
from esc_testbed.envs.gait_cycle_objective import GaitCycle, GaitCycleObjective
from esc_testbed.envs.gait_events import GaitEvent
from esc_testbed.envs.simulation import Simulation
from esc_testbed.esc import DiscreteESC
from esc_testbed.logs import Recorder
from esc_testbed.logs.recorder import objective_topic
from esc_testbed.logs.schemas import MESSAGES
from esc_testbed.scenarios.config import (LEVER_MAX_M, LEVER_MIN_M, AnkleExoConfig,
                                          BaselineConfig, DiscreteEscConfig, Scenario)

#: The exo is worn on the right leg; its objective muscles (paper 000 §III-A).
EXO_LEG = "right"
OBJECTIVE_MUSCLES = ("soleus_r", "tibialis_anterior_r")
DEVICE = "ankle_exo"


class SweepSpeed:
    """Speed profile set by the baseline sweep as it goes (m/s), with a linear ramp."""

    RAMP_S = 2.0

    def __init__(self, speed_m_s: float) -> None:
        self._from = self._to = speed_m_s
        self._since = 0.0

    def set(self, speed_m_s: float, time_s: float) -> None:
        self._from, self._to, self._since = self(time_s), speed_m_s, time_s

    def __call__(self, time_s: float) -> float:
        share = min(1.0, max(0.0, (time_s - self._since) / self.RAMP_S))
        return self._from + (self._to - self._from) * share


@dataclass(frozen=True)
class _Condition:
    speed_m_s: float
    trial: int
    lever_length_m: float
    spring: bool
    cycles: int


def _sweep(baseline: BaselineConfig) -> Iterator[_Condition]:
    for speed in baseline.speeds_m_s:
        for trial in range(baseline.trials):
            for lever in baseline.lever_lengths_m:
                yield _Condition(speed, trial, lever, True, baseline.cycles_per_position)
            if baseline.no_spring:
                yield _Condition(speed, trial, baseline.lever_lengths_m[-1], False,
                                 baseline.cycles_per_position)


class AnkleExoProtocol:
    """Drives the lever (ESC, fixed or sweep) and records cycles, iterations and device state."""

    def __init__(self, scenario: Scenario, simulation: Simulation, recorder: Recorder,
                 sweep_speed: SweepSpeed | None = None) -> None:
        device = simulation.device
        assert isinstance(device, AnkleExoController)
        self.device, self.simulation, self.recorder = device, simulation, recorder
        config: AnkleExoConfig = scenario.device
        self.esc_config = scenario.esc if isinstance(scenario.esc, DiscreteEscConfig) else None
        emg_step = self.esc_config.emg_step_s if self.esc_config else 0.033
        names = simulation.muscle_names
        self.objective = GaitCycleObjective(np.array([names.index(m) for m in OBJECTIVE_MUSCLES]), emg_step)
        self.esc: DiscreteESC | None = None
        self._iteration_cycles: list[GaitCycle] = []
        if self.esc_config is not None:
            c = self.esc_config
            self.esc = DiscreteESC(config.lever_length_m, c.a, c.gamma, c.omega, c.h,
                                   bounds=(LEVER_MIN_M, LEVER_MAX_M), quantum=device.quantum_m,
                                   structure=c.structure, demodulation_phase=c.demodulation_phase,
                                   theta_margin=c.theta_margin)
            self.esc.ask()
            device.command_change(float(self.esc.state["change"][0]))
        self.condition = "esc" if self.esc else "fixed"
        self._sweep_speed = sweep_speed
        self._sweep = _sweep(scenario.baseline) if scenario.baseline else None
        self._settle_s = scenario.baseline.settle_s if scenario.baseline else 0.0
        self._current: _Condition | None = None
        self._counted = 0
        self._settle_until = self._settle_s
        self.done = False
        if self._sweep is not None:
            self._next_condition(0.0)

    # ------------------------------------------------------------------------------------------
    def _next_condition(self, time_s: float) -> None:
        previous = self._current
        self._current = next(self._sweep, None)
        self._counted = 0
        if self._current is None:
            self.done = True
            return
        current = self._current
        if previous is not None and current.speed_m_s != previous.speed_m_s:
            self._sweep_speed.set(current.speed_m_s, time_s)
            self._settle_until = time_s + self._settle_s
        self.device.set_spring(self.simulation.model, current.spring)
        self.device.command_change(current.lever_length_m - self.device.lever_command_m)
        self.condition = "baseline" if current.spring else "no_spring"

    def after_tick(self, events: list[GaitEvent]) -> None:
        simulation, device, objective = self.simulation, self.device, self.objective
        t = simulation.time
        if device.slider_moving:
            objective.mark_moving()
        if objective.sample_due(t):
            simulation.update_emg()
            objective.add_sample(t, simulation.emg.envelope)
        for event in events:
            if event.leg == EXO_LEG and event.kind == "heel_strike":
                cycle = objective.heel_strike(event.time, event.stride)
                if cycle is not None:
                    self._on_cycle(cycle)

    def _on_cycle(self, cycle: GaitCycle) -> None:
        settling = self._sweep is not None and cycle.end_time_s < self._settle_until
        excluded = cycle.excluded or settling
        current = self._current
        self.recorder.write_message(objective_topic(DEVICE), cycle.end_time_s, MESSAGES["GaitCycleObjective"](
            time=cycle.end_time_s, leg=EXO_LEG, stride=cycle.stride, duration_s=cycle.duration_s,
            commanded_speed=self.simulation.commanded_speed, condition=self.condition,
            trial=current.trial if current else 0, lever_length_m=self.device.lever_length_m,
            excluded=excluded, esc_iteration=self.esc.iteration if self.esc else 0,
            names=list(OBJECTIVE_MUSCLES), areas=cycle.areas.tolist(), emg_area=cycle.emg_area))
        if excluded:
            return
        if self._sweep is not None:
            self._counted += 1
            if self._counted >= current.cycles:
                self._next_condition(cycle.end_time_s)
        elif self.esc is not None:
            self._iteration_cycles.append(cycle)
            if len(self._iteration_cycles) >= self.esc_config.cycles_per_iteration:
                self._esc_iteration(cycle.end_time_s)

    def _esc_iteration(self, time_s: float) -> None:
        esc = self.esc
        objective = float(sum(c.emg_area for c in self._iteration_cycles))
        self._iteration_cycles.clear()
        applied = esc.ask()
        iteration = esc.iteration
        esc.tell(objective)
        self.recorder.write_esc(DEVICE, time_s, iteration, ["lever_length_m"], esc.theta,
                                applied, objective, esc.state["gradient"])
        esc.ask()
        self.device.command_change(float(esc.state["change"][0]))

    def record_state(self, time_s: float) -> None:
        device = self.device
        readout = device.readout(self.simulation.model, self.simulation.data)
        self.recorder.write_ankle_exo(time_s, device.lever_length_m, device.lever_command_m,
                                      device.slider_moving, readout["spring_force_n"],
                                      readout["exo_torque_nm"], readout["ankle_angle_rad"])

"""`dm_env.Environment` view of the world: the human is part of the environment.

The action is the device's command (an empty vector when the walker wears no device); the
walking controller inside the environment moves the human at the commanded speed. With the
ankle exo the action is the commanded lever length (m, 0.17–0.25, paper 000 §II-B): the stepper
moves the slider toward it at its own rate, as it does for the ESC, and the observation adds the
device's read-outs (`/device/ankle_exo`'s fields). One `step` is one control period
(`Simulation.control_dt_s`). The reward is the negative muscle effort of that period,
Σ activation² · dt (a common metabolic proxy; Ackermann & van den Bogert 2010), so that RL users
can train a device to reduce it; episodes end at the profile's end (truncation, discount 1) or
when the walker falls or the physics diverges (termination, discount 0).
"""
from __future__ import annotations

import functools
from typing import Callable

import dm_env
import numpy as np
from dm_env import specs

from esc_testbed.envs.simulation import Simulation, SimulationDiverged, WalkerFell
from esc_testbed.models import JOINT_NAMES
from esc_testbed.models.devices import LEVER_LENGTH_MAX_M, LEVER_LENGTH_MIN_M
from esc_testbed.scenarios.config import AnkleExoConfig, Scenario, commanded_speed


def device_attacher(device: AnkleExoConfig | None):
    """`Simulation`'s `attach_device` for `device`: composes it onto the world MJCF and returns
    the factory of its controller (None without a device)."""
    if device is None:
        return None
    from esc_testbed.controllers.ankle_exo import AnkleExoController
    from esc_testbed.models.devices import attach_ankle_exo

    def attach(world):
        attach_ankle_exo(world, device.lever_length_m, device.cable_slack_m)

        def controller(model):
            exo = AnkleExoController(model, device.lever_length_m)
            exo.set_spring(model, device.spring)
            return exo
        return controller
    return attach


def build_simulation(scenario: Scenario, seed: int | None = None,
                     speed_profile: Callable[[float], float] | None = None) -> Simulation:
    """The scenario's world: speed profile, walker, device and EMG settings.

    `seed` overrides the scenario's seed, `speed_profile` its [[speed]] profile.
    """
    profile = speed_profile or functools.partial(commanded_speed, scenario.speed)
    device = scenario.device if isinstance(scenario.device, AnkleExoConfig) else None
    return Simulation(profile, scenario.seed if seed is None else seed,
                      scenario.walker.step_variability, scenario.emg,
                      device_attacher(device), scenario.walker.soleus_shares_device_torque)


class WalkerEnvironment(dm_env.Environment):
    """A scenario's walker as a dm_env environment; `seed` defaults to the scenario's."""

    def __init__(self, scenario: Scenario, seed: int | None = None) -> None:
        if scenario.baseline is not None:
            raise ValueError(f"scenario {scenario.name!r} is a lever sweep ([baseline]), which "
                             "sets the lever itself: the environment needs a [[speed]] profile "
                             "and leaves the lever to the action (e.g. exo-sfs, exo-fsf)")
        self.simulation = build_simulation(scenario, seed)
        self._last_tick = int(round(scenario.duration_s / self.simulation.control_dt_s))
        self._ankle_exo = isinstance(scenario.device, AnkleExoConfig)
        if self._ankle_exo:
            self._action_spec = specs.BoundedArray(
                (1,), np.float64, minimum=[LEVER_LENGTH_MIN_M], maximum=[LEVER_LENGTH_MAX_M],
                name="lever_command_m")
        else:
            self._action_spec = specs.BoundedArray((0,), np.float64, minimum=[], maximum=[],
                                                   name="device_command")
        self.fault: str | None = None

    def reset(self) -> dm_env.TimeStep:
        self.simulation.reset()
        self.fault = None
        return dm_env.restart(self._observation())

    def step(self, action: np.ndarray) -> dm_env.TimeStep:
        if self.simulation.ticks >= self._last_tick or self.fault is not None:
            return self.reset()
        action = np.asarray(action, dtype=float)
        spec = self._action_spec
        if action.shape != spec.shape:
            raise ValueError(f"action shape {action.shape}: expected {spec.shape}")
        if not np.all((action >= spec.minimum) & (action <= spec.maximum)):  # NaN fails too
            raise ValueError(f"action {spec.name} = {action.tolist()}: allowed "
                             f"{spec.minimum.tolist()}–{spec.maximum.tolist()}")
        simulation = self.simulation
        if self._ankle_exo:
            simulation.device.command_lever_length(float(action[0]))
        try:
            simulation.tick()
        except (WalkerFell, SimulationDiverged) as fault:
            self.fault = str(fault)
            return dm_env.termination(-1.0, self._observation())
        activation = simulation.data.act[simulation.muscle_act]
        reward = -float(np.sum(activation**2) * simulation.control_dt_s)
        if simulation.ticks >= self._last_tick:
            return dm_env.truncation(reward, self._observation())
        return dm_env.transition(reward, self._observation())

    def _observation(self) -> dict[str, np.ndarray]:
        """Named read-outs; `gait_phase` is NaN for a leg before its first full stride."""
        simulation = self.simulation
        simulation.update_emg()  # also drains the activation buffer, which else grows per step
        x, z, pitch = simulation.pelvis
        observation = {
            "commanded_speed": np.array([simulation.commanded_speed]),
            "pelvis": np.array([x, z, pitch]),
            "joint_angles": simulation.joint_angles_rad,
            "joint_velocities": simulation.joint_velocities_rad_s,
            "muscle_activation": simulation.data.act[simulation.muscle_act],
            "emg_envelope": simulation.emg.envelope.copy(),
            "foot_vertical_force": np.array(simulation.foot_vertical_force_n),
            "gait_phase": simulation.gait.phase(simulation.time),
        }
        if self._ankle_exo:
            readout = simulation.device.readout(simulation.model, simulation.data)
            for name in _ANKLE_EXO_OBSERVATIONS:
                observation[name] = np.array([float(readout[name])])
        return observation

    def observation_spec(self) -> dict[str, specs.Array]:
        n_muscles = len(self.simulation.muscle_ids)
        shapes = {"commanded_speed": 1, "pelvis": 3, "joint_angles": len(JOINT_NAMES),
                  "joint_velocities": len(JOINT_NAMES), "muscle_activation": n_muscles,
                  "emg_envelope": n_muscles, "foot_vertical_force": 2, "gait_phase": 2}
        if self._ankle_exo:
            shapes.update((name, 1) for name in _ANKLE_EXO_OBSERVATIONS)
        return {name: specs.Array((size,), np.float64, name) for name, size in shapes.items()}

    def action_spec(self) -> specs.BoundedArray:
        """The device command (DESIGN.md §3): the ankle exo's lever length in metres, or an
        empty vector without a device."""
        return self._action_spec


#: The ankle exo's read-outs in the observation (`AnkleExoController.readout`; slider_moving
#: as 0/1), each a 1-vector: true lever length (m), commanded lever length (m), whether the
#: slider moves, cable tension (N), exo torque at the right ankle (N·m, + = dorsiflexion),
#: right ankle angle (rad).
_ANKLE_EXO_OBSERVATIONS = ("lever_length_m", "lever_command_m", "slider_moving",
                           "spring_force_n", "exo_torque_nm", "ankle_angle_rad")

"""Device controller of the quasi-passive ankle exoskeleton (paper
``ankle_exo_variable_lever_esc.md`` §II): the stepper-driven lever and the device's read-outs.

The ESC commands a *change* of lever length, Δθ(k) of eqs. (6)-(7) — the integrator of the
classical ESC is the stepper itself (§II-D, Fig. 4). ``update`` runs the stepper model for one
control tick and writes its true position into the slider servo's ctrl; nothing else is actuated
(the spring is passive: MuJoCo applies the cable force as a tendon spring). Reads and writes only
the ``model``/``data`` it is handed, found by the names in ``esc_testbed.models.devices``.

Sign convention (the walker's): ankle angle and joint torques + = dorsiflexion. With the spring
engaged the cable resists dorsiflexion, so ``exo_torque_nm`` is negative (plantarflexor).
"""
from __future__ import annotations

import mujoco
import numpy as np

from esc_testbed.controllers.stepper import BallScrewSpec, BallScrewStepper
from esc_testbed.models import JOINT_NAMES
from esc_testbed.models.devices import (ANKLE_EXO_CABLE_TENDON, ANKLE_EXO_SLIDER_ACTUATOR,
                                        ANKLE_EXO_SLIDER_JOINT, ANKLE_EXO_WALKER_JOINT,
                                        SPRING_STIFFNESS_N_PER_M)

__all__ = ["AnkleExoController"]


class AnkleExoController:
    """Stepper-driven lever of the ankle exo, and its read-outs (the ``/device/ankle_exo`` fields).

    Args:
        model: the compiled world with the exo attached (``models.devices.attach_ankle_exo``).
        lever_length_m: the lever length the slider starts at (the one given to
            ``attach_ankle_exo``), in [0.17, 0.25] m; snapped to the stepper's 10-um grid.
        stepper_spec: the stepper + ball screw (paper §II-B numbers by default).
    """

    def __init__(self, model: mujoco.MjModel, lever_length_m: float,
                 stepper_spec: BallScrewSpec = BallScrewSpec()) -> None:
        def find(kind: mujoco.mjtObj, name: str) -> int:
            index = mujoco.mj_name2id(model, kind, name)
            if index < 0:
                raise ValueError(f"model has no {kind.name[6:].lower()} {name!r}: "
                                 "attach the exo with models.devices.attach_ankle_exo")
            return index

        self._stepper = BallScrewStepper(lever_length_m, stepper_spec)
        self._actuator = find(mujoco.mjtObj.mjOBJ_ACTUATOR, ANKLE_EXO_SLIDER_ACTUATOR)
        self._tendon = find(mujoco.mjtObj.mjOBJ_TENDON, ANKLE_EXO_CABLE_TENDON)
        find(mujoco.mjtObj.mjOBJ_JOINT, ANKLE_EXO_SLIDER_JOINT)
        joints = [find(mujoco.mjtObj.mjOBJ_JOINT, name) for name in JOINT_NAMES]
        self._walker_dofs = np.array([model.jnt_dofadr[j] for j in joints], dtype=int)
        self._ankle_qpos = int(model.jnt_qposadr[joints[JOINT_NAMES.index(ANKLE_EXO_WALKER_JOINT)]])
        self._ankle_index = JOINT_NAMES.index(ANKLE_EXO_WALKER_JOINT)
        # where the cable's sparse Jacobian row (a model constant in MuJoCo 4.x) holds the walker's
        # joints: slots in JOINT_NAMES order and their entries in data.ten_J
        start = int(model.ten_J_rowadr[self._tendon])
        columns = model.ten_J_colind[start:start + model.ten_J_rownnz[self._tendon]]
        entry_of = {int(column): start + k for k, column in enumerate(columns)}
        slots = [i for i, dof in enumerate(self._walker_dofs) if int(dof) in entry_of]
        self._jacobian_slots = np.array(slots, dtype=int)
        self._jacobian_entries = np.array([entry_of[int(self._walker_dofs[i])] for i in slots],
                                          dtype=int)
        # the spring to refit after set_spring(False); a model built with no_spring has k = 0
        fitted = float(model.tendon_stiffness[self._tendon])
        self._spring_stiffness_n_per_m = fitted if fitted > 0 else SPRING_STIFFNESS_N_PER_M

    # -- commands ------------------------------------------------------------------------------
    def command_change(self, delta_m: float) -> None:
        """Change the lever's commanded length by ``delta_m`` (m): Δθ(k), paper eq. (7)."""
        self._stepper.command_change(delta_m)

    def command_lever_length(self, lever_length_m: float) -> None:
        """Command an absolute lever length (m), clipped to 0.17-0.25 m (baseline sweep, §III-B)."""
        self._stepper.command_position(lever_length_m)

    def set_spring(self, model: mujoco.MjModel, fitted: bool) -> None:
        """Fit the spring (k_s, paper §II-B) or remove it (the no-spring control NS, §IV-A) by
        setting the cable's stiffness in the model handed; the cable, frame and masses stay."""
        model.tendon_stiffness[self._tendon] = self._spring_stiffness_n_per_m if fitted else 0.0

    def update(self, model: mujoco.MjModel, data: mujoco.MjData, dt_s: float) -> None:
        """Run the stepper for ``dt_s`` s and set the slider servo to its true position."""
        self._stepper.advance(dt_s)
        data.ctrl[self._actuator] = self._stepper.position_m

    # -- state ---------------------------------------------------------------------------------
    @property
    def lever_length_m(self) -> float:
        """True lever length (m): the stepper's position (open loop, as on the device)."""
        return self._stepper.position_m

    @property
    def lever_command_m(self) -> float:
        """Commanded lever length (m): the integral of the commanded changes, clipped."""
        return self._stepper.command_m

    @property
    def slider_moving(self) -> bool:
        """The slider moved in the last ``update`` or is still on its way (paper §III-B excludes
        the gait cycles taken while it moves)."""
        return self._stepper.moving

    @property
    def quantum_m(self) -> float:
        """Smallest lever change (m): one step of the ball screw, 2 mm / 200 = 10 um (§II-B)."""
        return self._stepper.spec.step_m

    @property
    def stepper(self) -> BallScrewStepper:
        return self._stepper

    # -- read-outs -----------------------------------------------------------------------------
    def spring_force_n(self, model: mujoco.MjModel, data: mujoco.MjData) -> float:
        """Cable tension (N, >= 0 when the cable pulls): MuJoCo's dead-band tendon spring, zero
        while the length is inside ``tendon_lengthspring``."""
        t = self._tendon
        low, high = model.tendon_lengthspring[t]
        length = data.ten_length[t]
        stretch = length - high if length > high else (length - low if length < low else 0.0)
        return float(model.tendon_stiffness[t] * stretch)

    def joint_torque(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        """Torque (N·m) the cable applies at hip_r, knee_r, ankle_r, hip_l, knee_l, ankle_l
        (``models.JOINT_NAMES`` order): -tension × d(length)/dq from the tendon Jacobian (sparse
        in MuJoCo 4.x). MuJoCo already applies it (a passive tendon force): this is a read-out."""
        jacobian = np.zeros(len(self._walker_dofs))
        jacobian[self._jacobian_slots] = data.ten_J[self._jacobian_entries]
        return -self.spring_force_n(model, data) * jacobian

    def readout(self, model: mujoco.MjModel, data: mujoco.MjData) -> dict:
        """The ``/device/ankle_exo`` fields: lever_length_m, lever_command_m, slider_moving,
        spring_force_n (N), exo_torque_nm (N·m at ankle_r, + = dorsiflexion), ankle_angle_rad."""
        return {
            "lever_length_m": self.lever_length_m,
            "lever_command_m": self.lever_command_m,
            "slider_moving": self.slider_moving,
            "spring_force_n": self.spring_force_n(model, data),
            "exo_torque_nm": float(self.joint_torque(model, data)[self._ankle_index]),
            "ankle_angle_rad": float(data.qpos[self._ankle_qpos]),
        }

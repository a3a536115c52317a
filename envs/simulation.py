"""The simulated world stepped at the control rate: walker (+ device), its controller, sensors.

Built with `dm_control.mjcf` (models.world_mjcf), stepped through the raw `mujoco` pointers in
the hot loop (DESIGN.md §7: dm_control's own step adds ~0.4 ms per control step). One `tick`:
human controller → muscle excitations + reserve torques → `mj_step` × n → contact forces →
gait events → EMG, fall and divergence checks.
"""
from __future__ import annotations

import math
import os
import tempfile
from typing import Callable, Protocol

import mujoco
import numpy as np
from dm_control import mjcf

from esc_testbed.controllers.walking import WalkingController
from esc_testbed.envs import _kernels
from esc_testbed.envs.emg import EmgModel
from esc_testbed.envs.gait_events import GaitEvent, GaitEventDetector
# JOINT_NAMES orders every per-joint array (controller, torques, recording); several foot
# contact geoms may share one of CONTACT_PREFIXES (heel_r, heel_r_2, …).
from esc_testbed.models import CONTACT_PREFIXES, JOINT_NAMES, STANDING_PELVIS_HEIGHT_M, world_mjcf
from esc_testbed.scenarios.config import EmgConfig

#: Issue 2 fall criterion: pelvis below this share of its standing height.
FALL_PELVIS_HEIGHT_SHARE = 0.6
#: Also a fall: the trunk (HAT) pitched past this, rad. Walking keeps it within about ±10°
#: (Winter 2009); a limp walker can fold at the hips over locked knees with the pelvis still high.
FALL_TRUNK_PITCH_RAD = np.radians(60.0)
_FALL_PELVIS_HEIGHT_M = FALL_PELVIS_HEIGHT_SHARE * STANDING_PELVIS_HEIGHT_M
FLOOR_GEOM = "floor"


class WalkerFell(Exception):
    """The walker fell (pelvis too low, or a non-foot geom on the floor)."""


class SimulationDiverged(Exception):
    """The physics produced non-finite state."""


class Device(Protocol):
    """What the simulation needs of a device controller (controllers/)."""

    def update(self, model: mujoco.MjModel, data: mujoco.MjData, dt_s: float) -> None: ...

    def joint_torque(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray: ...


#: MuJoCo warnings after which it has reset the state: the simulation diverged.
_DIVERGENCE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
                        mujoco.mjtWarning.mjWARN_BADQVEL)
_DIVERGENCE_WARNING_INDICES = np.array([int(w) for w in _DIVERGENCE_WARNINGS], dtype=np.int64)

_FOOT_FORCE_SENSOR = "floor_force_"
_NON_FOOT_SENSOR = "floor_contact_"


def _add_contact_sensors(world: mjcf.RootElement) -> None:
    """Floor-contact sensors: net force per foot contact geom, contact found per other body."""
    foot_bodies = set()
    for geom in world.worldbody.find_all("geom"):
        if geom.name and geom.name.startswith(CONTACT_PREFIXES):
            world.sensor.add("contact", name=_FOOT_FORCE_SENSOR + geom.name, geom1=geom,
                             geom2=FLOOR_GEOM, data="force", reduce="netforce", num=1)
            foot_bodies.add(geom.parent)
    for body in world.worldbody.find_all("body"):
        if body not in foot_bodies and body.find_all("geom", immediate_children_only=True):
            world.sensor.add("contact", name=_NON_FOOT_SENSOR + body.full_identifier.replace("/", "_"),
                             body1=body, geom2=FLOOR_GEOM, data="found", reduce="mindist", num=1)


def _as_slice(index: np.ndarray) -> slice | np.ndarray:
    """`index` as the equal slice where it is a non-empty ascending range, else itself."""
    index = np.asarray(index)
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


def _save_last_xml(model: mujoco.MjModel) -> str:
    """The composed model as MuJoCo compiled it (`mj_saveLastXML`), for the recording."""
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "model.xml")
        mujoco.mj_saveLastXML(path, model)
        with open(path, encoding="utf-8") as file:
            return file.read()


class Simulation:
    """Walker world stepped at `WalkingController.CONTROL_DT_S`, with named read-outs."""

    def __init__(self, speed_profile: Callable[[float], float], seed: int,
                 step_variability: float = 0.0, emg: EmgConfig = EmgConfig(),
                 attach_device: Callable[[mjcf.RootElement], Callable[[mujoco.MjModel], Device]] | None = None,
                 soleus_shares_device_torque: bool = True) -> None:
        """`attach_device(world)` composes a device onto the world MJCF and returns the factory
        of its controller, called with the compiled model at every reset;
        `soleus_shares_device_torque`: see `WalkingController`."""
        root = world_mjcf()
        self._device_factory = attach_device(root) if attach_device else None
        _add_contact_sensors(root)
        self.physics = mjcf.Physics.from_mjcf_model(root)
        self.model: mujoco.MjModel = self.physics.model.ptr
        self.data: mujoco.MjData = self.physics.data.ptr
        self.model_xml = _save_last_xml(self.model)
        # NumPy views of the MjData arrays read every tick, fetched once: each `data.<array>`
        # access builds a new view (≈ 0.25 µs), and an MjData's buffers stay put for its lifetime
        data = self.data
        self._qpos, self._qvel, self._act, self._ctrl = data.qpos, data.qvel, data.act, data.ctrl
        self._sensordata, self._xpos, self._actuator_force = data.sensordata, data.xpos, data.actuator_force
        self._subtree_linvel = data.subtree_linvel
        self._moment = (data.actuator_moment, data.moment_rownnz, data.moment_rowadr, data.moment_colind)
        self.speed_profile = speed_profile
        self._rng_seed = seed
        self._step_variability = step_variability
        self._emg_settings = emg
        self._soleus_shares_device_torque = soleus_shares_device_torque

        model = self.model
        self.control_dt_s = WalkingController.CONTROL_DT_S
        substeps = self.control_dt_s / model.opt.timestep
        if abs(substeps - round(substeps)) > 1e-9:
            raise ValueError(f"control dt {self.control_dt_s} s is not an integer multiple of the "
                             f"physics timestep {model.opt.timestep} s")
        self.substeps = int(round(substeps))

        def ids(kind: mujoco.mjtObj, names) -> np.ndarray:
            return np.array([mujoco.mj_name2id(model, kind, n) for n in names], dtype=int)

        joint_ids = ids(mujoco.mjtObj.mjOBJ_JOINT, JOINT_NAMES)
        self.joint_qpos = model.jnt_qposadr[joint_ids]
        self.joint_dof = model.jnt_dofadr[joint_ids]
        # The root joints (slide x, slide z, hinge pitch) sit on the first jointed body: the pelvis.
        self.root_body = int(model.jnt_bodyid[0])
        root_joints = [j for j in range(model.njnt) if model.jnt_bodyid[j] == self.root_body]
        self.root_qpos = model.jnt_qposadr[root_joints]  # x, z, pitch in the model's joint order
        self._pitch_qpos = int(self.root_qpos[2])

        self.muscle_ids = np.array([i for i in range(model.nu)
                                    if model.actuator_dyntype[i] == mujoco.mjtDyn.mjDYN_MUSCLE])
        self.muscle_names = [model.actuator(i).name for i in self.muscle_ids]
        self.reserve_ids = ids(mujoco.mjtObj.mjOBJ_ACTUATOR, [f"reserve_{j}" for j in JOINT_NAMES])
        self.device_ids = np.array([i for i in range(model.nu)
                                    if i not in set(self.muscle_ids) | set(self.reserve_ids)], dtype=int)
        # joint_torques: actuator -> row of the (muscle, device, reserve) sums, dof -> joint
        self._torque_group = np.full(model.nu, -1, dtype=np.int64)
        for row, members in enumerate((self.muscle_ids, self.device_ids, self.reserve_ids)):
            self._torque_group[members] = row
        self._dof_joint = np.full(model.nv, -1, dtype=np.int64)
        self._dof_joint[self.joint_dof] = np.arange(len(self.joint_dof))
        self._dof_shape = self.joint_dof.shape

        def sensors(prefix: str) -> list[tuple[str, int, int]]:
            """(name without ``prefix``, sensordata address, dimension) of each such sensor."""
            return [(model.sensor(i).name.removeprefix(prefix), int(model.sensor_adr[i]),
                     int(model.sensor_dim[i]))
                    for i in range(model.nsensor) if model.sensor(i).name.startswith(prefix)]

        foot_force = sensors(_FOOT_FORCE_SENSOR)  # (x, y, z) each
        # per contact name, the sensordata address of each of its geoms' force; -1 pads
        name_adr = [[adr for geom, adr, _ in foot_force if geom.startswith(p)] for p in CONTACT_PREFIXES]
        self._name_force_adr = np.full((len(name_adr), max(map(len, name_adr))), -1, dtype=np.int64)
        for row, adr in zip(self._name_force_adr, name_adr):
            row[:len(adr)] = adr
        self._non_foot_adr = np.array([a for _, adr, dim in sensors(_NON_FOOT_SENSOR)
                                       for a in range(adr, adr + dim)], dtype=np.int64)
        self.muscle_act = model.actuator_actadr[self.muscle_ids]
        # the same elements as the index arrays, as slices where they are ranges (a slice and a
        # copy cost ~0.4 µs, fancy indexing ~1.8 µs, on every tick and every logged read-out)
        self._act_sel = _as_slice(self.muscle_act)
        self._qpos_sel = _as_slice(self.joint_qpos)
        self._dof_sel = _as_slice(self.joint_dof)
        # the read-out kernels' index arrays, int64 as `_kernels.warm_up` compiles them
        self._kernel_index = tuple(np.asarray(a, np.int64) for a in (
            self.joint_qpos, self.joint_dof, self.muscle_ids, self.muscle_act))
        self.body_names = [model.body(i).name for i in range(1, model.nbody)]
        self.body_weight_n = float(sum(model.body_mass) * -model.opt.gravity[2])
        self._warning_number = self.data.warning.number  # a view: MjData keeps its buffers
        _kernels.warm_up()  # compile or load the read-out kernels now, not on the first logged tick
        self.reset()

    # ----------------------------------------------------------------------------------------
    def reset(self) -> None:
        rng = np.random.default_rng(self._rng_seed)
        controller_rng, emg_rng = rng.spawn(2)
        mujoco.mj_resetData(self.model, self.data)
        self.controller = WalkingController(
            self.model, controller_rng, self._step_variability,
            soleus_shares_device_torque=self._soleus_shares_device_torque)
        self.controller.initial_state(self.model, self.data, self.speed_profile(0.0))
        self.device: Device | None = self._device_factory(self.model) if self._device_factory else None
        mujoco.mj_forward(self.model, self.data)
        settings = self._emg_settings
        self.emg = EmgModel(len(self.muscle_ids), 1.0 / self.control_dt_s, emg_rng, settings.source,
                            settings.noise_ratio, settings.envelope_cutoff_hz)
        self.gait = GaitEventDetector(self.body_weight_n)
        self._read_step()
        self.gait.reset(tuple(bool(f > 0) for f in self.foot_vertical_force_n))
        self.device_joint_torque = np.zeros(len(JOINT_NAMES))
        self.ticks = 0
        self._activations: list[np.ndarray] = []
        self._deferred_emg_calls: list[int] = []  # sample counts of deferred update_emg calls
        self._deferred_emg_samples = 0  # their sum
        self._kept_envelopes: list[np.ndarray] | None = None

    # ----------------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def commanded_speed(self) -> float:
        return self.speed_profile(self.time)

    @property
    def foot_vertical_force_n(self) -> tuple[float, float]:
        """Vertical floor force under the right and left foot (N), heel plus toe."""
        heel_r, toe_r, heel_l, toe_l = self.contact_normal_n.tolist()
        return heel_r + toe_r, heel_l + toe_l

    @property
    def contact_tangential_n(self) -> np.ndarray:
        """Floor friction force per foot contact name (N), the magnitude of its (x, y)."""
        return np.array([math.hypot(fx, fy) for fx, fy in self._contact_force[:, :2].tolist()])

    @property
    def non_foot_floor_contact(self) -> bool:
        """Whether a non-foot geom touched the floor in the last step (a fall)."""
        return self._step_verdict == _kernels.STEP_NON_FOOT_CONTACT

    def _read_step(self) -> int:
        """Read the floor contacts after a step and check it; the verdict (`_kernels.STEP_*`).

        From MuJoCo `contact` sensors added at composition (`_add_contact_sensors`), computed in
        C during the step: the net force of each foot geom on the floor in the world frame, so
        −z is the normal (vertical) force on the foot (`contact_normal_n`, N, per contact name),
        and whether a non-foot geom touches the floor. The checks, in `_kernels.read_step`'s
        order: finite state, no MuJoCo divergence warning, pelvis above the fall height, trunk
        pitch within the fall limit, no non-foot geom on the floor.
        """
        self._contact_force = np.empty((len(CONTACT_PREFIXES), 3))
        self.contact_normal_n = np.empty(len(CONTACT_PREFIXES))
        qpos = self._qpos
        self._step_verdict = _kernels.read_step(
            self._sensordata, self._name_force_adr, self._non_foot_adr, qpos, self._qvel,
            self._warning_number, _DIVERGENCE_WARNING_INDICES, self._xpos[self.root_body, 2],
            _FALL_PELVIS_HEIGHT_M, qpos[self._pitch_qpos], FALL_TRUNK_PITCH_RAD,
            self._contact_force, self.contact_normal_n)
        return self._step_verdict

    def tick(self) -> list[GaitEvent]:
        """One control period: controller, physics sub-steps, sensors, checks; the new gait events."""
        model, data = self.model, self.data
        output = self.controller.compute(model, data, self.commanded_speed, self.device_joint_torque)
        output.write(self._ctrl)  # the walker's actuators; the device's are its controller's
        if self.device is not None:
            self.device.update(model, data, self.control_dt_s)
        mujoco.mj_step(model, data, nstep=self.substeps)
        if self.device is not None:
            self.device_joint_torque = self.device.joint_torque(model, data)
        self.ticks += 1
        self._activations.append(self._act[self._act_sel].copy())
        verdict = self._read_step()
        events = self.gait.update(self.time, self.foot_vertical_force_n)
        if verdict != _kernels.STEP_OK:
            self._raise_fault(verdict)
        return events

    def _raise_fault(self, verdict: int) -> None:
        """The exception for `_read_step`'s verdict, with what was found."""
        data, t = self.data, self.time
        if verdict == _kernels.STEP_NOT_FINITE:
            raise SimulationDiverged(f"non-finite state at t = {t:.3f} s")
        if verdict == _kernels.STEP_MUJOCO_WARNING:
            warning = next(w for w in _DIVERGENCE_WARNINGS if self._warning_number[w] > 0)
            raise SimulationDiverged(f"MuJoCo {warning.name} at t = {t:.3f} s")
        if verdict == _kernels.STEP_PELVIS_LOW:
            raise WalkerFell(f"pelvis at {data.xpos[self.root_body, 2]:.2f} m, below "
                             f"{FALL_PELVIS_HEIGHT_SHARE:.0%} of standing height, at t = {t:.2f} s")
        if verdict == _kernels.STEP_TRUNK_PITCHED:
            raise WalkerFell(f"trunk pitched {np.degrees(data.qpos[self._pitch_qpos]):.0f}°, past "
                             f"±{np.degrees(FALL_TRUNK_PITCH_RAD):.0f}°, at t = {t:.2f} s")
        raise WalkerFell(f"a non-foot geom touched the floor at t = {t:.2f} s")

    # ---- named read-outs for recording ------------------------------------------------------
    @property
    def joint_angles_rad(self) -> np.ndarray:
        return self._qpos[self._qpos_sel].copy()

    @property
    def joint_velocities_rad_s(self) -> np.ndarray:
        return self._qvel[self._dof_sel].copy()

    @property
    def pelvis(self) -> tuple[float, float, float]:
        """Pelvis (hip-joint centre) x and z in the world (m) and pitch (rad, root hinge)."""
        x, _, z = self._xpos[self.root_body].tolist()
        return x, z, float(self._qpos[self._pitch_qpos])

    def walker_state(self, out: np.ndarray | None = None) -> np.ndarray:
        """`pelvis`, the COM's forward velocity (m/s, MuJoCo's ``subtree_linvel`` of the root
        body), `joint_angles_rad` and `joint_velocities_rad_s` in one array (into ``out`` if
        given): the ``/walker/state`` fields after the commanded speed."""
        if out is None:
            out = np.empty(4 + 2 * len(self.joint_qpos))
        mujoco.mj_subtreeVel(self.model, self.data)
        joint_qpos, joint_dof, _, _ = self._kernel_index
        _kernels.walker_state(self._xpos, self.root_body, self._qpos, self._pitch_qpos,
                              self._subtree_linvel, joint_qpos, self._qvel, joint_dof, out)
        return out

    def joint_torques(self, out: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Muscle, device, reserve and net torque at each joint (N·m), views of the rows of
        ``out`` (4, joints; a new array if not given) in that order.

        Straight from the sparse `actuator_moment` rows, only the walker's joint columns: the
        same sums as densifying it with `mju_sparse2dense` (~25 µs less per call).
        """
        device = np.asarray(self.device_joint_torque, dtype=np.float64)
        if device.shape != self._dof_shape:
            raise ValueError(f"device joint torque of shape {device.shape}, not {self._dof_shape}")
        if out is None:
            out = np.empty((4, len(self.joint_dof)))
        _kernels.joint_torques(*self._moment, self._actuator_force, self._torque_group,
                               self._dof_joint, device, out)
        return {"muscle": out[0], "device": out[1], "reserve": out[2], "net": out[3]}

    def update_emg(self, defer: bool = False) -> np.ndarray | None:
        """Run the EMG model over the activations of the ticks since the last call.

        Returns the MVC-normalised envelope of each of those ticks, shape (ticks, muscles).
        ``defer``: the same call, run later, by the next call that is not deferred or by
        `kept_emg_envelopes` (returns None). The model's noise is laid out per call, so a
        deferred call gives the numbers the call would have given at once.
        """
        if defer:
            pending = len(self._activations) - self._deferred_emg_samples
            if pending:
                self._deferred_emg_calls.append(pending)
                self._deferred_emg_samples += pending
            return None
        self._run_deferred_emg()
        if not self._activations:
            return np.zeros((0, len(self.muscle_ids)))
        envelopes = self._run_emg(self._activations)
        self._activations.clear()
        return envelopes

    def _run_emg(self, activations: list[np.ndarray], calls: list[int] | None = None) -> np.ndarray:
        envelopes = self.emg.update(np.array(activations), calls)
        if self._kept_envelopes is not None:
            self._kept_envelopes.append(envelopes)
        return envelopes

    def _run_deferred_emg(self) -> None:
        """The deferred `update_emg` calls, in one pass of the EMG model."""
        if not self._deferred_emg_calls:
            return
        count = self._deferred_emg_samples
        self._run_emg(self._activations[:count], self._deferred_emg_calls)
        self._deferred_emg_calls = []
        self._deferred_emg_samples = 0
        del self._activations[:count]

    def keep_emg_envelopes(self) -> None:
        """From now on (until `reset`), keep the envelope of every tick that the EMG model has
        run over, for `kept_emg_envelopes`, whoever ran it (a recorder logging at its rate, an
        ESC objective sampling at its own)."""
        self._kept_envelopes = []

    def kept_emg_envelopes(self) -> np.ndarray:
        """The envelopes kept since `keep_emg_envelopes` or the last call, in tick order, shape
        (ticks, muscles), after running the deferred `update_emg` calls; ticks after the last
        call are not yet among them."""
        if self._kept_envelopes is None:
            raise RuntimeError("kept_emg_envelopes() before keep_emg_envelopes()")
        self._run_deferred_emg()
        kept, self._kept_envelopes = self._kept_envelopes, []
        return np.concatenate(kept) if kept else np.zeros((0, len(self.muscle_ids)))

    def muscle_state(self, out: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Excitation, activation and force (N, tension positive) of each muscle, views of the
        rows of ``out`` (3, muscles; a new array if not given) in that order."""
        if out is None:
            out = np.empty((3, len(self.muscle_ids)))
        _, _, muscle_ids, muscle_act = self._kernel_index
        _kernels.muscle_state(self._ctrl, self._act, self._actuator_force, muscle_ids, muscle_act, out)
        return {"excitation": out[0], "activation": out[1], "force": out[2]}

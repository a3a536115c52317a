"""The human's walking controller: commanded speed -> muscle excitations (+ small reserves).

Layers (DESIGN.md §5):
1. Balance at torque level, generalised SIMBICON (Yin et al. 2007; Coros et al. 2010): a
   stance/swing state machine per step, swing-thigh target with COM position/velocity feedback,
   swing-leg gravity compensation, torso PD through the stance hip, a push-off phase for the
   trailing leg, and a per-step integral on speed error for speed tracking.
2. Plantarflexors by reflex in stance (Geyer & Herr 2010): soleus and gastrocnemius positive
   force feedback, tibialis anterior length feedback inhibited by soleus force. The reflex muscles'
   torques are taken as given, the rest of the leg's muscles are allocated around them.
3. Allocation: one NNLS per leg per tick (``muscle_allocation``), then excitation from inverted
   activation dynamics.

The controller reads only the arrays it is handed (``data.qpos``, ``qvel``, ``act``,
``actuator_length``/``velocity``/``moment``/``force``, ``qfrc_bias``, ``sensordata``,
``subtree_com``) and writes nothing but ``initial_state``'s qpos/qvel/act.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from esc_testbed.controllers.gait_params import GaitParams, GaitTable, load_table
from esc_testbed.controllers.muscle_allocation import LegAllocator, MuscleModel
from esc_testbed.models import JOINT_NAMES, MUSCLE_GROUPS, RESERVE_NAMES

LEGS = ("r", "l")
# muscle indices within a leg's 9 (MUSCLE_GROUPS order)
GAS, SOL, TA = (MUSCLE_GROUPS.index(n) for n in ("gastrocnemius", "soleus", "tibialis_anterior"))

# PD gains (N m/rad, N m s/rad) not in GaitParams; untuned hand-set values, SIMBICON-like
# magnitudes for a 75 kg body.
SWING_KNEE_KP, SWING_KNEE_KD = 120.0, 8.0
SWING_ANKLE_KP, SWING_ANKLE_KD = 100.0, 5.0
PUSH_ANKLE_KP, PUSH_ANKLE_KD = 200.0, 10.0
HEEL_STRIKE_N = 40.0          # swing-foot load that counts as contact (untuned)
UNLOADED_N = 20.0             # trailing-foot load below which it counts as lifted (untuned)
SPEED_RATE_M_S2 = 0.15        # rate limit of the reference speed during changes (untuned)
SPEED_BIAS_LIMIT = 0.35       # |integral speed correction| bound (rad)

# Geyer & Herr (2010) stance reflexes (gains dimensionless, excitation per normalised force or
# length): SOL F+ G=1.2, GAS F+ G=1.1, TA L+ G=1.1 with offset 0.71 lopt, SOL->TA inhibition 0.3,
# pre-stimulation 0.01. Used when ``reflex_ankle`` is True.
REFLEX_SOL_G, REFLEX_GAS_G = 1.2, 1.1
REFLEX_TA_G, REFLEX_TA_LOFF, REFLEX_SOL_TA = 1.1, 0.71, 0.3
REFLEX_PRESTIM = 0.01


@dataclass
class ControlOutput:
    """What the human does this tick. ``excitation`` in actuator order of MUSCLE_NAMES."""
    excitation: np.ndarray               # (18,) in [0, 1]
    reserve_torque: np.ndarray           # (6,) N m, order JOINT_NAMES
    desired_torque: np.ndarray           # (6,) N m, balance layer output
    stance: tuple[bool, bool]            # (right, left) in stance
    phase: str                           # "ss_r", "ss_l" (single support on that leg), "ds_r"/"ds_l"
    muscle_ids: np.ndarray = field(repr=False, default=None)
    reserve_ids: np.ndarray = field(repr=False, default=None)
    reserve_gear: np.ndarray = field(repr=False, default=None)

    def write(self, ctrl: np.ndarray) -> None:
        """Write the walker's actuators into ``ctrl`` (e.g. ``data.ctrl``); others untouched."""
        ctrl[self.muscle_ids] = self.excitation
        ctrl[self.reserve_ids] = np.clip(self.reserve_torque / self.reserve_gear, -1.0, 1.0)

    def to_ctrl(self, model: mujoco.MjModel) -> np.ndarray:
        """A full ``model.nu`` control vector (non-walker actuators zero)."""
        ctrl = np.zeros(model.nu)
        self.write(ctrl)
        return ctrl


class WalkingController:
    CONTROL_DT_S: float = 0.004

    def __init__(self, model: mujoco.MjModel, rng: np.random.Generator,
                 step_variability: float = 0.0, table: GaitTable | None = None,
                 reflex_ankle: bool = False, account_for_device: bool = True):
        n_sub = self.CONTROL_DT_S / model.opt.timestep
        if abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
            raise ValueError(f"CONTROL_DT_S={self.CONTROL_DT_S} is not an integer multiple of "
                             f"the model timestep {model.opt.timestep}")
        self.rng = rng
        self.step_variability = float(step_variability)
        self.table = table if table is not None else load_table()
        self.reflex_ankle = reflex_ankle
        self.account_for_device = account_for_device
        self.muscle_ids = np.array([[model.actuator(f"{g}_{s}").id for g in MUSCLE_GROUPS]
                                    for s in LEGS])                     # (2, 9)
        self.reserve_ids = np.array([model.actuator(n).id for n in RESERVE_NAMES])
        self.reserve_gear = model.actuator_gear[self.reserve_ids, 0].copy()
        self.qadr = np.array([model.joint(j).qposadr[0] for j in JOINT_NAMES]).reshape(2, 3)
        self.dadr = np.array([model.joint(j).dofadr[0] for j in JOINT_NAMES]).reshape(2, 3)
        self.root_q = np.array([model.joint(j).qposadr[0] for j in ("root_x", "root_z", "root_pitch")])
        self.root_d = np.array([model.joint(j).dofadr[0] for j in ("root_x", "root_z", "root_pitch")])
        self.act_adr = model.actuator_actadr[self.muscle_ids]           # (2, 9)
        self.pelvis = model.body("pelvis").id
        self.foot_body = np.array([model.body(f"foot_{s}").id for s in LEGS])
        self.touch = np.array([[model.sensor(f"{p}_{s}_force").adr[0] for p in ("heel", "toe")]
                               for s in LEGS])
        self.muscles = MuscleModel(model, self.muscle_ids.ravel())
        self.alloc = [LegAllocator(len(MUSCLE_GROUPS)) for _ in LEGS]
        self.lopt = self.muscles.l0.reshape(2, 9)
        self._moment = np.zeros((model.nu, model.nv))
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        self.stance_leg = 0
        self.t_phase = 0.0
        self.time = 0.0
        self.v_ref: float | None = None
        self.speed_bias = 0.0
        self.prev_com: np.ndarray | None = None
        self.com_vel = 0.0
        self.step_start_time = 0.0
        self.step_start_x: float | None = None
        self.step_speeds: list[float] = []
        self.trailing_lifted = False
        self.swing_noise = 0.0
        self.reflex_force = np.zeros((2, 9))
        self._params: GaitParams | None = None
        self._params_speed = np.nan

    def initial_state(self, model: mujoco.MjModel, data: mujoco.MjData, speed_m_s: float) -> None:
        """A mid-stride posture on the right leg, moving at ``speed_m_s``; caller runs mj_forward."""
        self.reset()
        data.qpos[:] = 0.0
        data.qvel[:] = 0.0
        q = data.qpos
        # double support: right heel just down ahead, left trailing at push-off (untuned posture)
        q[self.root_q[2]] = -0.05
        q[self.qadr[0]] = (0.30 + 0.05, -0.05, -0.05)
        q[self.qadr[1]] = (-0.25 + 0.05, -0.15, 0.10)
        mujoco.mj_kinematics(model, data)
        # lower the body until the lowest foot contact touches z = 0
        zmin = np.inf
        for s in LEGS:
            for p in ("heel", "toe"):
                for suffix in ("", "_fore", "_ball"):
                    name = f"{p}_{s}{suffix}"
                    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
                    if gid >= 0:
                        zmin = min(zmin, data.geom_xpos[gid, 2] - model.geom_size[gid, 0])
        q[self.root_q[1]] -= zmin - 0.001
        data.qvel[self.root_d[0]] = speed_m_s
        data.act[self.act_adr.ravel()] = 0.05
        self.v_ref = float(speed_m_s)
        self.stance_leg = 0
        self.t_phase = 0.0

    # ------------------------------------------------------------------ helpers
    def _angles(self, data):
        q, v = data.qpos, data.qvel
        pitch, pitch_d = q[self.root_q[2]], v[self.root_d[2]]
        hip, hipd = q[self.qadr[:, 0]], v[self.dadr[:, 0]]
        knee, kneed = q[self.qadr[:, 1]], v[self.dadr[:, 1]]
        ankle, ankled = q[self.qadr[:, 2]], v[self.dadr[:, 2]]
        thigh, thighd = pitch + hip, pitch_d + hipd  # absolute thigh angle, + forward
        return pitch, pitch_d, thigh, thighd, knee, kneed, ankle, ankled

    # ------------------------------------------------------------------ main
    def compute(self, model: mujoco.MjModel, data: mujoco.MjData, commanded_speed_m_s: float,
                device_joint_torque: np.ndarray | None = None) -> ControlOutput:
        dt = self.CONTROL_DT_S
        # reference speed, rate limited
        if self.v_ref is None:
            self.v_ref = float(commanded_speed_m_s)
        dv = np.clip(commanded_speed_m_s - self.v_ref, -SPEED_RATE_M_S2 * dt, SPEED_RATE_M_S2 * dt)
        self.v_ref += float(dv)
        if self._params is None or self.v_ref != self._params_speed:
            self._params = self.table.at(self.v_ref)
            self._params_speed = self.v_ref
        p: GaitParams = self._params

        com = data.subtree_com[self.pelvis]
        if self.prev_com is None:
            self.com_vel = float(data.qvel[self.root_d[0]])
        else:
            self.com_vel = float(com[0] - self.prev_com) / dt
        self.prev_com = float(com[0])
        if self.step_start_x is None:
            self.step_start_x = float(com[0])
            self.step_start_time = self.time

        load = data.sensordata[self.touch].sum(axis=1)  # (2,) N per foot
        st, sw = self.stance_leg, 1 - self.stance_leg
        # heel strike of the swing leg ends the step
        ahead = data.xpos[self.foot_body[sw], 0] > data.xpos[self.foot_body[st], 0]
        if self.t_phase > p.min_step_time and load[sw] > HEEL_STRIKE_N and ahead:
            self._end_step(com[0], p)
            st, sw = sw, st
            self.stance_leg = st
            self.t_phase = 0.0
            self.trailing_lifted = False
            self.swing_noise = self.step_variability * self.rng.standard_normal()
        if load[sw] < UNLOADED_N and self.t_phase > 0.02:
            self.trailing_lifted = True
        double_support = not self.trailing_lifted

        pitch, pitch_d, thigh, thighd, knee, kneed, ankle, ankled = self._angles(data)
        tau = np.zeros((2, 3))

        # torso (pelvis pitch about -y; + pitch leans back)
        tau_torso = p.torso_kp * ((-p.lean - pitch) - 0.1 * pitch_d)

        # swing leg
        d = com[0] - data.xpos[self.foot_body[st], 0]
        target = (p.swing_hip + p.cd * d + p.cv * (self.com_vel - self.v_ref) + self.speed_bias
                  + self.swing_noise)
        tau[sw, 0] = p.swing_hip_kp * ((target - thigh[sw]) - 0.08 * thighd[sw])
        knee_t = p.swing_knee if self.t_phase < p.knee_switch else p.swing_knee_late
        tau[sw, 1] = SWING_KNEE_KP * (knee_t - knee[sw]) - SWING_KNEE_KD * kneed[sw]
        if double_support:
            tau[sw, 2] = PUSH_ANKLE_KP * (p.push_ankle - ankle[sw]) - PUSH_ANKLE_KD * ankled[sw]
        else:
            # swing foot held near level in the world (toe up by swing_ankle) for clearance
            shank_abs = thigh[sw] + knee[sw]
            ankle_t = float(np.clip(p.swing_ankle - shank_abs, -0.5, 0.5))
            tau[sw, 2] = SWING_ANKLE_KP * (ankle_t - ankle[sw]) - SWING_ANKLE_KD * ankled[sw]
        if not double_support:
            tau[sw] += data.qfrc_bias[self.dadr[sw]]  # swing-leg gravity compensation

        # stance leg
        tau[st, 1] = p.stance_knee_kp * ((p.stance_knee - knee[st]) - 0.07 * kneed[st])
        tau[st, 2] = p.stance_ankle_kp * ((p.stance_ankle - ankle[st]) - 0.06 * ankled[st])
        tau[st, 0] = -tau_torso - tau[sw, 0]

        # allocation
        mujoco.mju_sparse2dense(self._moment, data.actuator_moment, data.moment_rownnz,
                                data.moment_rowadr, data.moment_colind)
        length = data.actuator_length[self.muscle_ids.ravel()]
        vel = data.actuator_velocity[self.muscle_ids.ravel()]
        gain, bias = self.muscles.gain_bias(length, vel)
        gain, bias = gain.reshape(2, 9), bias.reshape(2, 9)
        act = data.act[self.act_adr]
        act_target = np.zeros((2, 9))
        reserve = np.zeros((2, 3))
        dev = np.zeros((2, 3)) if device_joint_torque is None or not self.account_for_device \
            else np.asarray(device_joint_torque, dtype=float).reshape(2, 3)
        for leg in range(2):
            arm = self._moment[np.ix_(self.muscle_ids[leg], self.dadr[leg])].T  # (3, 9)
            per_act = arm * gain[leg]
            passive = arm @ bias[leg]
            need = tau[leg] - passive - dev[leg]
            fixed = None
            if self.reflex_ankle and leg == st:
                u_ref = self._stance_reflex(data, leg)
                # reflex muscles' torque at their current activation is given; allocate the rest
                a_ref = u_ref  # target activation follows the reflex excitation
                act_target[leg, [GAS, SOL, TA]] = a_ref
                need = need - per_act[:, [GAS, SOL, TA]] @ act[leg, [GAS, SOL, TA]]
                need[2] = 0.0  # the ankle is the reflexes' alone in stance
                fixed = np.zeros(9, bool)
                fixed[[GAS, SOL, TA]] = True
                a, r = self.alloc[leg].solve(per_act, need, fixed)
                a[[GAS, SOL, TA]] = 0.0
                act_target[leg] += a
                r[2] = 0.0
            else:
                a, r = self.alloc[leg].solve(per_act, need)
                act_target[leg] = a
            reserve[leg] = r
        exc = self.muscles.excitation_for(act.ravel(), act_target.ravel(), dt)
        if self.reflex_ankle:
            # reflex excitations are excitations, not activation targets
            for leg in (st,):
                exc.reshape(2, 9)[leg, [GAS, SOL, TA]] = act_target[leg, [GAS, SOL, TA]]
        reserve = np.clip(reserve, -self.reserve_gear.reshape(2, 3), self.reserve_gear.reshape(2, 3))

        self.t_phase += dt
        self.time += dt
        phase = ("ds_" if double_support else "ss_") + LEGS[st]
        return ControlOutput(excitation=exc, reserve_torque=reserve.ravel(),
                             desired_torque=tau.ravel(), stance=(st == 0 or double_support,
                                                                 st == 1 or double_support),
                             phase=phase, muscle_ids=self.muscle_ids.ravel(),
                             reserve_ids=self.reserve_ids, reserve_gear=self.reserve_gear)

    def _stance_reflex(self, data, leg: int) -> np.ndarray:
        """Geyer & Herr (2010) stance reflexes: excitations of (GAS, SOL, TA)."""
        ids = self.muscle_ids[leg]
        f = -data.actuator_force[ids] / self.muscles.fmax.reshape(2, 9)[leg]
        L, _ = self.muscles.normalised(data.actuator_length[self.muscle_ids.ravel()],
                                       data.actuator_velocity[self.muscle_ids.ravel()])
        L = L.reshape(2, 9)[leg]
        u_gas = REFLEX_PRESTIM + REFLEX_GAS_G * f[GAS]
        u_sol = REFLEX_PRESTIM + REFLEX_SOL_G * f[SOL]
        u_ta = REFLEX_PRESTIM + REFLEX_TA_G * max(L[TA] - REFLEX_TA_LOFF, 0.0) - REFLEX_SOL_TA * f[SOL]
        return np.clip([u_gas, u_sol, u_ta], 0.0, 1.0)

    def _end_step(self, com_x: float, p: GaitParams) -> None:
        t = self.time - self.step_start_time
        if t > 0.1 and self.step_start_x is not None:
            v = (com_x - self.step_start_x) / t
            self.step_speeds.append(v)
            err = v - self.v_ref
            self.speed_bias = float(np.clip(self.speed_bias + p.speed_gain * err,
                                            -SPEED_BIAS_LIMIT, SPEED_BIAS_LIMIT))
        self.step_start_x = float(com_x)
        self.step_start_time = self.time

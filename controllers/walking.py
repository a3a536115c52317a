"""The human's walking controller: commanded speed -> muscle excitations (+ small reserves).

Layers (DESIGN.md §5):
1. Balance at torque level, generalised SIMBICON (Yin et al. 2007; Coros et al. 2010): a
   stance/swing state machine per step, swing-thigh target with COM position/velocity feedback
   (bounded forward by the rows' ``swing_thigh_max``), swing-leg gravity compensation, torso PD
   through the stance hip (its lean target fed back from the speed error in steady walking), a
   push-off phase for the trailing leg, and a per-step integral on speed error for speed
   tracking.
2. Ankle muscles by reflex in stance and pre-swing (Geyer & Herr 2010): soleus and
   gastrocnemius positive force feedback, tibialis anterior length feedback inhibited by soleus
   force, plus a soleus stretch (length) term; 20 ms delay. The reflex muscles' torques are taken
   as given and the rest of the leg's muscles are allocated around them. (A stance-ankle PD mode
   exists for comparison; it makes the soleus fire at heel strike, DESIGN.md §5.)
3. Allocation: one NNLS per leg per tick (``muscle_allocation``), then excitation from inverted
   activation dynamics. Each tick runs all three as one numba call (``_control_kernel``: layer 1
   in ``_balance_torques``, layers 2 and 3 in ``_allocate_kernel``).

The controller reads only the arrays it is handed (``data.qpos``, ``qvel``, ``act``,
``actuator_length``/``velocity``/``moment``/``force``, ``qfrc_bias``, ``sensordata``,
``subtree_com``) and writes nothing but ``initial_state``'s qpos/qvel/act.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
from numba import njit

from esc_testbed.controllers.gait_params import GaitParams, GaitTable, load_table
from esc_testbed.controllers.muscle_allocation import (NEG_FMAX, LegAllocator, MuscleModel,
                                                       excitation_for, muscle_curves, solve_leg)
from esc_testbed.models import JOINT_NAMES, MUSCLE_GROUPS, RESERVE_NAMES

LEGS = ("r", "l")
# muscle indices within a leg's 9 (MUSCLE_GROUPS order)
GAS, SOL, TA = (MUSCLE_GROUPS.index(n) for n in ("gastrocnemius", "soleus", "tibialis_anterior"))
assert [GAS, SOL, TA] == [6, 7, 8]  # the ankle muscles are the last three of each leg

# PD gains (N m/rad, N m s/rad) not in GaitParams; untuned hand-set values, SIMBICON-like
# magnitudes for a 75 kg body. numba compiles them into ``_balance_torques`` as constants:
# edit them here; assigning to them at run time changes nothing.
# Swing-knee PD gains per phase, (kp, kd); pre-swing is also scaled by ``trail_knee_scale``.
# Pre-swing and late swing are stiffer than early swing: with the early-swing gains throughout,
# the knee was still flexed by 35-65 deg at heel strike after a short step and the walker
# collapsed onto it (38 of 168 short closed loops fell against 2 of 252; walker tuning log,
# "Swing-knee gains per phase").
PRESWING_KNEE_PD = (200.0, 12.0)
EARLY_SWING_KNEE_PD = (120.0, 8.0)
LATE_SWING_KNEE_PD = (250.0, 12.0)
SWING_ANKLE_KP, SWING_ANKLE_KD = 100.0, 5.0
PUSH_ANKLE_KP, PUSH_ANKLE_KD = 200.0, 10.0
HEEL_STRIKE_N = 40.0          # swing-foot load that counts as contact (untuned)
UNLOADED_N = 20.0             # trailing-foot load below which it counts as lifted (untuned)
# ... but not before this time into double support (s). The trailing toe's contact drops out for
# single 4-ms ticks while it still carries 100-400 N, 28-56 ms after the other heel strikes (1.5
# m/s; 1.0 m/s with the ankle exo); with a 20-ms guard swing began on them, the push-off cut
# short, in about every other step (walker tuning log, "The trailing foot's lift-off")
EARLIEST_LIFT_OFF_S = 0.06
SPEED_RATE_M_S2 = 0.15        # rate limit of the reference speed when speeding up (untuned)
SLOWING_RATE_M_S2 = 0.10      # ... and when slowing down, gentler (untuned)
# While the reference speed follows a speed-up it waits whenever it is more than this ahead of
# the last step's speed (m/s; hand-set). Without it a walker that lagged a speed-up by 0.2-0.3
# m/s was given the 1.42-1.5 rows at 1.1-1.2 m/s and tripped. Waiting in slowdowns too fell
# more often (walker tuning log, "The reference waits for the walker").
REFERENCE_LEAD_M_S = 0.1
SPEED_BIAS_LIMIT = 0.35       # |integral speed correction| bound (rad)
# Foot-placement feedforward of a ramped command: rad of swing-hip target per m/s^2 of the
# command's rate (a ramp within the reference's rate limits above; low-passed over
# RAMP_RATE_TAU_S), minus when speeding up. Without it the per-step speed integral alone
# carried the walker along a ramp, lagging by 0.05-0.09 m/s and winding up past its steady
# value, so speed-ups to 1.5-1.6 m/s overshot by 5-6.5 % after the ramp (252 ramps of
# benchmarks/ramps.py: 53 strides off by > 5 %, 28 with it; walker tuning log, "The ramp
# feedforward"; hand-set there: 1.0 overshot after speed-ups, above 0.15 after slowdowns).
RAMP_FEEDFORWARD_UP = 0.5     # rad per m/s^2
RAMP_FEEDFORWARD_DOWN = 0.15  # rad per m/s^2
RAMP_RATE_TAU_S = 0.5
# While the command ramps (its filtered rate above RAMP_RATE_MIN_M_S2), the integral speed
# correction moves with the reference by this share of the table's change of
# ``steady_speed_bias``: the foot placement that the table's rows leave to the integral at each
# speed (in the packaged table 0.001 rad at 0.8 m/s, -0.076 at 1.2, -0.138 at 1.42, -0.071 at
# 1.5), which it otherwise reached only by lagging the ramp. 252 ramps of benchmarks/ramps.py
# (seed sets 1000, 3000): 28 and 25 strides off by > 5 % without it, 6 and 7 with it; shares of
# 0.3 and 0.7 did worse, the whole change overshot after the ramps (walker tuning log, "The ramp
# feedforward").
RAMP_BIAS_SHARE = 0.5
RAMP_RATE_MIN_M_S2 = 1e-3
# When the reference of a speed-up step (or of a ramp faster than its rate limit) reaches the
# command, the integral speed correction, wound past the table's ``steady_speed_bias`` at that
# speed while the walker lagged, gives back this share of its excess. Without it the walker
# overshot by 5-8 % 9-11 s after steps up to 1.55-1.6 m/s: unseen profiles 8-79 at 0.0025 rad of
# foot-placement noise had 5 of 24982 strides off by > 5 %, all of them those, and 0 of 24972
# with it. Not in the start's speed-up, where it made starts to 1.6 m/s fall (walker tuning log,
# "The wind-up after a step up").
ARRIVAL_RELEASE_SHARE = 0.5
# ``initial_state`` starts the walker at no more than this (m/s): its double-support posture is
# a step of about 1.0 m/s, whose first steps are 0.8-1.05 m/s whatever the command. Started at
# 1.25-1.35 m/s the integral speed correction wound up over those steps and the walker overshot
# to 1.5-1.7 m/s and fell in 9 of 600 8-s starts (walker tuning log, "Starts").
START_SPEED_MAX_M_S = 1.0
#: Commanded speeds the controller is measured to walk, m/s: issue 2's range. The walker's table
#: has rows over 0.8-1.9 m/s (`benchmarks/walker_battery.py`; walker tuning log, "The 1.7, 1.8
#: and 1.9 rows"); the ankle exo's table has rows over 0.8-1.8. Outside it (scenarios accept
#: 0.5-2.5 m/s) the exo walker falls below 0.8 m/s and both fall at 2.0 m/s (walker tuning log,
#: "Above the table").
WALKED_SPEED_RANGE_M_S = (0.8, 1.8)
#: The largest ``step_variability`` (rad) at which the walker has walked with a device: exo-sfs
#: completes at 0.0075 rad (seeds 0-2) and falls at 0.01 in all three, 21-237 s in, on the ankle
#: exo's table (ankle exo tuning log, "Foot-placement noise above the default"). Without a device
#: the walker is tested up to the scenarios' limit, 0.01 rad.
DEVICE_WALKED_STEP_VARIABILITY_RAD = 0.0075

# Stance-reflex delay: Geyer & Herr (2010) long-loop delay of the ankle muscles, 20 ms = 5 ticks.
REFLEX_DELAY_TICKS = 5
# GaitParams fields the stance reflexes read, in the order of ``_allocate_kernel``'s ``reflex``
_REFLEX_FIELDS = ("prestim", "gas_g", "sol_g", "sol_lg", "sol_loff", "ta_g", "ta_loff", "sol_ta")
# GaitParams fields the balance layer reads, in the order of ``_balance_torques``'s ``prm``
_BALANCE_FIELDS = ("torso_kp", "lean", "swing_hip", "cd", "cv", "swing_hip_kp", "swing_knee",
                   "swing_knee_late", "knee_switch", "push_ankle", "trail_hip_max",
                   "trail_knee_scale", "swing_ankle", "swing_ankle_max", "stance_knee_kp",
                   "stance_knee", "stance_ankle_kp", "stance_ankle", "preswing_knee_share",
                   "late_swing_knee_scale", "swing_thigh_max")
_FIELD_COLUMN = {name: column for column, name in enumerate(GaitParams.field_names())}
_REFLEX_COLUMNS = np.array([_FIELD_COLUMN[n] for n in _REFLEX_FIELDS])
_BALANCE_COLUMNS = np.array([_FIELD_COLUMN[n] for n in _BALANCE_FIELDS])
_MIN_STEP_TIME_COLUMN = _FIELD_COLUMN["min_step_time"]
_SPEED_GAIN_COLUMN = _FIELD_COLUMN["speed_gain"]
_STEADY_BIAS_COLUMN = _FIELD_COLUMN["steady_speed_bias"]
_LEAN_GAIN_COLUMN = _FIELD_COLUMN["lean_speed_gain"]


def fitted_device(model: mujoco.MjModel) -> str | None:
    """The name of the device ``model`` wears ("ankle_exo"), or None: it selects the gait table
    the human adapted to that device (``gait_params.load_table``)."""
    from esc_testbed.models.devices import ANKLE_EXO_CABLE_TENDON, ANKLE_EXO_MODEL
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TENDON, ANKLE_EXO_CABLE_TENDON) >= 0:
        return ANKLE_EXO_MODEL
    return None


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
        _write_ctrl(ctrl, self.muscle_ids, self.excitation, self.reserve_ids,
                    self.reserve_torque, self.reserve_gear)

    def to_ctrl(self, model: mujoco.MjModel) -> np.ndarray:
        """A full ``model.nu`` control vector (non-walker actuators zero)."""
        ctrl = np.zeros(model.nu)
        self.write(ctrl)
        return ctrl


class WalkingController:
    """Commanded speed -> muscle excitations and reserve torques, every ``CONTROL_DT_S``.

    ``step_variability``: standard deviation (rad) of a per-step perturbation of the swing-thigh
    target (foot placement), drawn from ``rng`` at each heel strike (0 = deterministic gait).
    ``table``: speed-indexed gait parameters (default: the packaged, CMA-tuned table; the device
    table when ``model`` wears a device that has one, see ``fitted_device``).
    ``reflex_ankle``: override the table's stance-ankle mode. ``account_for_device``: subtract
    ``device_joint_torque`` from the torque the muscles are asked for. ``soleus_shares_device_torque``
    (reflex mode): the soleus drive drops by the device's plantarflexing ankle torque, as a
    soleus-equivalent force, and its force feedback senses muscle plus device, so the device
    carries part of the ankle moment instead of adding to it (peak net moment within 3 % at
    0.25 m), as people do in ankle exoskeletons (Sawicki & Ferris 2008; Collins et al. 2015);
    False: the reflexes ignore the device, whose torque adds to theirs.
    """
    CONTROL_DT_S: float = 0.004

    def __init__(self, model: mujoco.MjModel, rng: np.random.Generator,
                 step_variability: float = 0.0, table: GaitTable | None = None,
                 reflex_ankle: bool | None = None, account_for_device: bool = True,
                 soleus_shares_device_torque: bool = True):
        n_sub = self.CONTROL_DT_S / model.opt.timestep
        if abs(n_sub - round(n_sub)) > 1e-9 or round(n_sub) < 1:
            raise ValueError(f"CONTROL_DT_S={self.CONTROL_DT_S} is not an integer multiple of "
                             f"the model timestep {model.opt.timestep}")
        self.rng = rng
        self.step_variability = float(step_variability)
        self.table = table if table is not None else load_table(fitted_device(model))
        # stance-ankle mode: the table's (it was tuned for one), unless overridden
        self.reflex_ankle = self.table.reflex_ankle if reflex_ankle is None else bool(reflex_ankle)
        self.account_for_device = account_for_device
        self.soleus_shares_device_torque = soleus_shares_device_torque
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
        # the same indices as Python ints, for scalar indexing in `compute`
        self._touch_adr = tuple(tuple(int(a) for a in leg) for leg in self.touch)
        self._foot_body_ids = tuple(int(b) for b in self.foot_body)
        self._bound_data: mujoco.MjData | None = None
        self.muscles = MuscleModel(model, self.muscle_ids.ravel())
        self.alloc = [LegAllocator(len(MUSCLE_GROUPS)) for _ in LEGS]
        self._mus = self.muscle_ids.ravel()
        # the 6 leg dofs as columns of the (6, 18) moment-arm matrix; -1: a dof not among them
        self._dof_col = np.full(model.nv, -1)
        self._dof_col[self.dadr.ravel()] = np.arange(6)
        self._act_flat = self.act_adr.ravel()
        self._q_all = np.concatenate([[self.root_q[2]], self.qadr.ravel()])
        self._d_all = np.concatenate([[self.root_d[2]], self.dadr.ravel()])
        self._no_device = np.zeros(6)
        # the NNLS matrices and weights of the legs' allocators (the same for both but ``a``)
        right, left = self.alloc
        self._nnls_a_right, self._nnls_a_left, self._nnls_b = right.a, left.a, right.b
        self._w_track, self._k_res = right.w_track, right.k_res
        self.reset()
        # load (or compile) the numba kernels now rather than in the first control tick
        scratch = mujoco.MjData(model)
        mujoco.mj_forward(model, scratch)
        self.compute(model, scratch, 1.0).write(scratch.ctrl)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget all internal state (gait phase, speed integral, reflex history, step log)."""
        self.stance_leg = 0
        self.t_phase = 0.0
        self.time = 0.0
        self.v_ref: float | None = None
        self.started = False  # the reference has reached the command once (the start is over)
        self._speeding_up = False  # the reference rises at its rate limit towards the command
        self.speed_bias = 0.0
        self.previous_command_m_s: float | None = None
        self.command_rate_m_s2 = 0.0  # low-passed; 0 in steps (`_follow_command_rate`)
        self.prev_com: np.ndarray | None = None
        self.com_vel = 0.0
        self.step_start_time = 0.0
        self.step_start_x: float | None = None
        self.step_speeds: list[float] = []   # mean COM speed of each completed step
        self.step_times: list[float] = []    # controller time of each heel strike
        self.step_legs: list[int] = []       # 0 right, 1 left
        self.step_speed_biases: list[float] = []  # integral speed correction after each step (rad)
        self.trailing_lifted = False
        self.swing_noise = 0.0
        # per leg: the last REFLEX_DELAY_TICKS + 1 reflex inputs (ring) and how many are held
        self._reflex_hist = np.zeros((2, REFLEX_DELAY_TICKS + 1, 5))
        self._reflex_count = np.zeros(2, dtype=np.int64)
        self._params_speed = np.nan  # the speed of the parameters in use; NaN before the first
        self._min_step_time = 0.0
        self._speed_gain = 0.0
        self._lean_speed_gain = 0.0
        self._reflex_prm = np.zeros(len(_REFLEX_FIELDS))
        self._balance_prm = np.zeros(len(_BALANCE_FIELDS))

    def initial_state(self, model: mujoco.MjModel, data: mujoco.MjData, speed_m_s: float) -> None:
        """A double-support posture (right heel just down, left trailing) moving forward at
        ``speed_m_s`` or ``START_SPEED_MAX_M_S``, the lower; from there the reference speed rises
        to the command as in any speed-up (``SPEED_RATE_M_S2``, waiting for the walker).
        Non-walker joints (a device's) are set to ``model.qpos0``. The caller runs
        ``mj_forward``."""
        self.reset()
        data.qpos[:] = model.qpos0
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
        start_speed = min(float(speed_m_s), START_SPEED_MAX_M_S)
        data.qvel[self.root_d[0]] = start_speed
        data.act[self.act_adr.ravel()] = 0.05
        self.v_ref = start_speed
        self.stance_leg = 0
        self.t_phase = 0.0

    # ------------------------------------------------------------------ main
    def compute(self, model: mujoco.MjModel, data: mujoco.MjData, commanded_speed_m_s: float,
                device_joint_torque: np.ndarray | None = None) -> ControlOutput:
        dt = self.CONTROL_DT_S
        # reference speed, rate limited, waiting for a walker that lags a speed-up; parameters
        # interpolated at it (at heel strikes when slowing)
        command = float(commanded_speed_m_s)
        if self.v_ref is None:
            self.v_ref = command
        gap = command - self.v_ref
        change = min(max(gap, -SLOWING_RATE_M_S2 * dt), SPEED_RATE_M_S2 * dt)
        lagging = self.step_speeds and self.v_ref - self.step_speeds[-1] > REFERENCE_LEAD_M_S
        if change > 0.0 and lagging:
            change = 0.0  # the walker lags the speed-up: the reference waits for it
        reaches_command = change == gap
        self._follow_command_rate(command, dt)
        ramping = abs(self.command_rate_m_s2) > RAMP_RATE_MIN_M_S2
        if change != 0.0 and ramping:
            self._move_bias_along_ramp(self.v_ref, self.v_ref + change)
        self.v_ref += change
        if change > 0.0 and not reaches_command:
            self._speeding_up = True
        elif reaches_command:
            if change > 0.0 and self._speeding_up and self.started and not ramping:
                self._release_wind_up()
            self._speeding_up = False
            self.started = True
        slowing = command < self.v_ref
        steady = reaches_command and not ramping  # the reference is on a command that holds
        if math.isnan(self._params_speed) or (not slowing and self.v_ref != self._params_speed):
            self._use_params_at(self.v_ref)

        (qpos, qvel, qfrc_bias, moment, moment_rownnz, moment_rowadr, moment_colind, length,
         velocity, force, act, sd, subtree_com, xpos) = self._views(data)
        com_x = float(subtree_com[self.pelvis, 0])
        if self.prev_com is None:
            self.com_vel = float(qvel[self.root_d[0]])
        else:
            self.com_vel = (com_x - self.prev_com) / dt
        self.prev_com = com_x
        if self.step_start_x is None:
            self.step_start_x = com_x
            self.step_start_time = self.time

        (heel_r, toe_r), (heel_l, toe_l) = self._touch_adr
        load = (sd[heel_r] + sd[toe_r], sd[heel_l] + sd[toe_l])
        foot_r, foot_l = self._foot_body_ids
        foot_x = (xpos[foot_r, 0], xpos[foot_l, 0])
        st, sw = self.stance_leg, 1 - self.stance_leg
        # heel strike of the swing leg (ahead of the stance foot) ends the step
        if self.t_phase > self._min_step_time and load[sw] > HEEL_STRIKE_N and foot_x[sw] > foot_x[st]:
            self._end_step(com_x)
            st, sw = sw, st
            self.stance_leg = st
            self.t_phase = 0.0
            self.trailing_lifted = False
            self.swing_noise = self.step_variability * self.rng.standard_normal()
            if self.v_ref != self._params_speed:  # slowing: a step's parameters are fixed during it
                self._use_params_at(self.v_ref)
        if load[sw] < UNLOADED_N and self.t_phase > EARLIEST_LIFT_OFF_S:
            self.trailing_lifted = True
        double_support = not self.trailing_lifted

        tau, exc, reserve = np.empty((2, 3)), np.empty(18), np.empty(6)
        if device_joint_torque is None or not self.account_for_device:
            device_joint_torque = self._no_device
        _control_kernel(self._balance_prm, qpos, qvel, qfrc_bias, self._q_all,
                        self._d_all, self.dadr, st, double_support, com_x - foot_x[st],
                        self.com_vel - self.v_ref, self.speed_bias + self.ramp_feedforward(),
                        self.swing_noise, self.t_phase, self._lean_offset(steady),
                        moment, moment_rownnz, moment_rowadr, moment_colind, length, velocity,
                        force, act, self._mus, self._act_flat, self._dof_col,
                        self.muscles.consts, np.asarray(device_joint_torque, float),
                        self.reflex_ankle, self.soleus_shares_device_torque, self._reflex_prm,
                        self._reflex_hist, self._reflex_count, self._nnls_a_right,
                        self._nnls_a_left, self._nnls_b, self._w_track, self._k_res,
                        self.CONTROL_DT_S, self.reserve_gear, tau, exc, reserve)

        self.t_phase += dt
        self.time += dt
        phase = ("ds_" if double_support else "ss_") + LEGS[st]
        return ControlOutput(excitation=exc, reserve_torque=reserve,
                             desired_torque=tau.ravel(), stance=(st == 0 or double_support,
                                                                 st == 1 or double_support),
                             phase=phase, muscle_ids=self._mus,
                             reserve_ids=self.reserve_ids, reserve_gear=self.reserve_gear)

    def _lean_offset(self, steady: bool) -> float:
        """Forward lean (rad) added to the torso's target: the row's ``lean_speed_gain`` times
        how much slower than the reference the COM moves, while the command holds and the
        reference is on it (``steady``); 0 otherwise. After a far foot placement the COM slows
        as it vaults over the longer lever, and the stance hip, turning the trunk forward,
        pushes it on within the step (walker tuning log, "The trunk-lean speed feedback")."""
        if not steady:
            return 0.0
        return self._lean_speed_gain * (self.v_ref - self.com_vel)

    def _follow_command_rate(self, commanded_speed_m_s: float, dt: float) -> None:
        """Low-pass the command's rate of change. A change faster than the reference's rate
        limits (a step, or a ramp the reference cannot follow) counts as none: the reference
        then moves at its limit, as after a step, and the speed integral carries the walker."""
        if self.previous_command_m_s is not None:
            rate = (commanded_speed_m_s - self.previous_command_m_s) / dt
            # (a ramp at the limit itself, e.g. walk-smoke's, computes to it within 1e-12)
            if not -SLOWING_RATE_M_S2 - 1e-9 <= rate <= SPEED_RATE_M_S2 + 1e-9:
                rate = 0.0
            self.command_rate_m_s2 += (rate - self.command_rate_m_s2) * dt / RAMP_RATE_TAU_S
        self.previous_command_m_s = commanded_speed_m_s

    def _move_bias_along_ramp(self, from_m_s: float, to_m_s: float) -> None:
        """Move the integral speed correction by ``RAMP_BIAS_SHARE`` of the table's change of
        ``steady_speed_bias`` as the reference moves from ``from_m_s`` to ``to_m_s`` in a ramp."""
        change = (self.table.row_at(to_m_s)[_STEADY_BIAS_COLUMN]
                  - self.table.row_at(from_m_s)[_STEADY_BIAS_COLUMN])
        self._add_to_speed_bias(RAMP_BIAS_SHARE * change)

    def _release_wind_up(self) -> None:
        """A speed-up's reference has reached the command: give back ``ARRIVAL_RELEASE_SHARE``
        of the integral speed correction's excess below the table's ``steady_speed_bias`` there
        (a shorter step than steady walking needs), if it has one."""
        if not self.table.has_steady_speed_bias:
            return
        steady = float(self.table.row_at(self.v_ref)[_STEADY_BIAS_COLUMN])
        if self.speed_bias < steady:
            self._add_to_speed_bias(ARRIVAL_RELEASE_SHARE * (steady - self.speed_bias))

    def _add_to_speed_bias(self, change_rad: float) -> None:
        """The integral speed correction plus ``change_rad``, within ±``SPEED_BIAS_LIMIT``."""
        self.speed_bias = float(np.clip(self.speed_bias + change_rad,
                                        -SPEED_BIAS_LIMIT, SPEED_BIAS_LIMIT))

    def ramp_feedforward(self) -> float:
        """Foot-placement offset (rad) for the command's ramp rate: ``RAMP_FEEDFORWARD_UP``
        or ``_DOWN`` times the filtered rate, a shorter step (minus) when speeding up."""
        rate = self.command_rate_m_s2
        return -(RAMP_FEEDFORWARD_UP if rate > 0.0 else RAMP_FEEDFORWARD_DOWN) * rate

    def _views(self, data: mujoco.MjData) -> tuple[np.ndarray, ...]:
        """The arrays of ``data`` that `compute` reads, fetched once per MjData: each attribute
        access builds a new NumPy view (≈ 0.25 µs, 14 of them per tick), and an MjData's buffers
        stay where they are for its lifetime."""
        if data is not self._bound_data:
            self._bound_data = data
            self._bound_views = (data.qpos, data.qvel, data.qfrc_bias, data.actuator_moment,
                                 data.moment_rownnz, data.moment_rowadr, data.moment_colind,
                                 data.actuator_length, data.actuator_velocity, data.actuator_force,
                                 data.act, data.sensordata, data.subtree_com, data.xpos)
        return self._bound_views

    def _use_params_at(self, speed_m_s: float) -> None:
        """Take the table's gait parameters at ``speed_m_s``: every tick while the reference
        holds or rises, at heel strikes only while it falls (per-step parameters as in SIMBICON,
        Yin et al. 2007). Slowing with per-tick parameters made 14 of 18 slowdowns from
        1.45-1.6 m/s fall (5 with per-step ones); speeding up with per-step ones, 3 of 24
        speed-ups (0 with per-tick ones). Measured in the walker tuning log ("The speed table's
        history")."""
        row = self.table.row_at(speed_m_s)
        self._params_speed = speed_m_s
        self._reflex_prm = row[_REFLEX_COLUMNS]
        self._balance_prm = row[_BALANCE_COLUMNS]
        self._min_step_time = float(row[_MIN_STEP_TIME_COLUMN])
        self._speed_gain = float(row[_SPEED_GAIN_COLUMN])
        self._lean_speed_gain = float(row[_LEAN_GAIN_COLUMN])

    def stride_times_and_speeds(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`stride_times_and_speeds` of this controller's step log so far."""
        return stride_times_and_speeds(self.step_times, self.step_speeds)

    def _end_step(self, com_x: float) -> None:
        """Heel strike of the swing leg: log the step, update the integral speed correction."""
        self.step_times.append(self.time)
        self.step_legs.append(1 - self.stance_leg)
        t = self.time - self.step_start_time
        if t > 0.1 and self.step_start_x is not None:
            v = (com_x - self.step_start_x) / t
            self.step_speeds.append(v)
            err = v - self.v_ref
            self._add_to_speed_bias(self._speed_gain * err)
            self.step_speed_biases.append(self.speed_bias)
        self.step_start_x = float(com_x)
        self.step_start_time = self.time


def stride_times_and_speeds(step_end_times_s, step_speeds_m_s
                            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start and end (s, controller time) and mean COM speed (m/s) of every stride of a step log
    (``WalkingController.step_times``, ``step_speeds``: each step's end and mean speed): two
    consecutive steps (heel strike to the same leg's next heel strike), their speeds weighted by
    their durations. Issue 2 judges walking speed on these, and the tuning cost charges them."""
    end = np.asarray(step_end_times_s, dtype=float)
    speed = np.asarray(step_speeds_m_s, dtype=float)
    if len(speed) != len(end):  # a step shorter than 0.1 s has no speed: none in practice
        raise RuntimeError("the step log has a step without a speed")
    start = np.concatenate([[0.0], end[:-1]])
    weighted = speed * (end - start)
    stride = (weighted[:-1] + weighted[1:]) / (end[1:] - start[:-1])
    return start[:-1], end[1:], stride


def mean_command(speed, start_s: float, end_s: float) -> float:
    """Mean of the commanded speed ``speed(t)`` (m/s) over a stride from ``start_s`` to ``end_s``
    (21 samples): what the stride is judged against where the command moves within it (a ramp)."""
    return float(np.mean([speed(t) for t in np.linspace(start_s, end_s, 21)]))


@njit(cache=True)
def _write_ctrl(ctrl, muscle_ids, excitation, reserve_ids, reserve_torque, reserve_gear):
    """``ctrl[muscle_ids] = excitation``; each reserve's ctrl its torque / gear within [-1, 1]
    (NaN passes, so that a diverging controller is caught downstream, not clipped away)."""
    for i in range(muscle_ids.shape[0]):
        ctrl[muscle_ids[i]] = excitation[i]
    for j in range(reserve_ids.shape[0]):
        x = reserve_torque[j] / reserve_gear[j]
        if x > 1.0:
            x = 1.0
        elif x < -1.0:
            x = -1.0
        ctrl[reserve_ids[j]] = x


@njit(cache=True)
def _balance_torques(prm, qpos, qvel, qfrc_bias, q_all, d_all, dadr, st, double_support,
                     com_ahead_m, speed_error_m_s, speed_bias, swing_noise, t_phase,
                     lean_offset_rad, tau):
    """The balance layer of one tick (generalised SIMBICON, Yin et al. 2007; Coros et al. 2010):
    the desired joint torques (N m) of both legs into ``tau`` (2, 3), rows (right, left),
    columns (hip, knee, ankle).

    ``prm``: the step's ``_BALANCE_FIELDS``. ``q_all``/``d_all``: qpos/dof addresses of the
    root pitch, then hip, knee, ankle of each leg; ``dadr`` (2, 3): the legs' dof addresses.
    ``com_ahead_m``: COM x minus stance foot x; ``speed_error_m_s``: COM velocity minus the
    reference speed; ``speed_bias``, ``swing_noise``: the integral speed correction (plus the
    ramp feedforward) and this step's foot-placement perturbation (rad); ``t_phase``: time
    since the step began (s); ``lean_offset_rad``: forward lean added to the row's ``lean``.
    """
    (torso_kp, lean, swing_hip, cd, cv, swing_hip_kp, swing_knee, swing_knee_late, knee_switch,
     push_ankle, trail_hip_max, trail_knee_scale, swing_ankle, swing_ankle_max, stance_knee_kp,
     stance_knee, stance_ankle_kp, stance_ankle, preswing_knee_share, late_swing_knee_scale,
     swing_thigh_max) = prm
    sw = 1 - st
    pitch, pitch_d = qpos[q_all[0]], qvel[d_all[0]]
    thigh_sw = pitch + qpos[q_all[1 + 3 * sw]]          # absolute thigh angle, + forward
    thigh_sw_d = pitch_d + qvel[d_all[1 + 3 * sw]]
    knee_sw, knee_sw_d = qpos[q_all[2 + 3 * sw]], qvel[d_all[2 + 3 * sw]]
    ankle_sw, ankle_sw_d = qpos[q_all[3 + 3 * sw]], qvel[d_all[3 + 3 * sw]]

    # torso (pelvis pitch about -y; + pitch leans back)
    tau_torso = torso_kp * ((-(lean + lean_offset_rad) - pitch) - 0.1 * pitch_d)

    # swing leg: SIMBICON foot placement on the thigh's world angle
    target = swing_hip + cd * com_ahead_m + cv * speed_error_m_s + speed_bias + swing_noise
    if swing_thigh_max > 0.0:
        target = min(target, swing_thigh_max)
    hip_torque = swing_hip_kp * ((target - thigh_sw) - 0.08 * thigh_sw_d)
    early_swing = t_phase < knee_switch
    knee_target = swing_knee if early_swing else swing_knee_late
    if double_support:
        kp, kd = PRESWING_KNEE_PD
        knee_target *= preswing_knee_share
    elif early_swing:
        kp, kd = EARLY_SWING_KNEE_PD
    else:
        kp, kd = LATE_SWING_KNEE_PD
        kp *= late_swing_knee_scale
        kd *= late_swing_knee_scale
    knee_torque = kp * (knee_target - knee_sw) - kd * knee_sw_d
    if double_support:
        ankle_torque = PUSH_ANKLE_KP * (push_ankle - ankle_sw) - PUSH_ANKLE_KD * ankle_sw_d
        hip_torque = min(max(hip_torque, -trail_hip_max), trail_hip_max)
        knee_torque *= trail_knee_scale
    else:
        # swing foot held near level in the world (toe up by swing_ankle) for clearance,
        # within what the tibialis anterior can reach
        shank_abs = thigh_sw + knee_sw
        ankle_target = min(max(swing_ankle - shank_abs, -0.5), swing_ankle_max)
        ankle_torque = SWING_ANKLE_KP * (ankle_target - ankle_sw) - SWING_ANKLE_KD * ankle_sw_d
        # swing-leg gravity compensation
        hip_torque += qfrc_bias[dadr[sw, 0]]
        knee_torque += qfrc_bias[dadr[sw, 1]]
        ankle_torque += qfrc_bias[dadr[sw, 2]]
    tau[sw, 0], tau[sw, 1], tau[sw, 2] = hip_torque, knee_torque, ankle_torque

    # stance leg: knee and ankle PD, hip keeps the torso
    knee_st, knee_st_d = qpos[q_all[2 + 3 * st]], qvel[d_all[2 + 3 * st]]
    ankle_st, ankle_st_d = qpos[q_all[3 + 3 * st]], qvel[d_all[3 + 3 * st]]
    tau[st, 0] = -tau_torso - hip_torque
    tau[st, 1] = stance_knee_kp * ((stance_knee - knee_st) - 0.07 * knee_st_d)
    tau[st, 2] = stance_ankle_kp * ((stance_ankle - ankle_st) - 0.06 * ankle_st_d)


@njit(cache=True)
def _stance_reflex(prm, force_gas, force_sol, inv_fmax_gas, inv_fmax_sol, L, hist, count, out):
    """Stance reflexes, Geyer & Herr (2010) with a soleus stretch term: excitations of
    (GAS, SOL, TA) into ``out`` from ``REFLEX_DELAY_TICKS``-delayed (20 ms) normalised force and
    length (``force_*``: actuator forces, ``L``: the leg's fibre lengths). ``hist``
    (REFLEX_DELAY_TICKS + 1, 5) rings over the inputs; ``count[0]`` ticks held so far."""
    n = count[0]
    now = hist[n % hist.shape[0]]
    now[0] = -force_gas * inv_fmax_gas
    now[1] = -force_sol * inv_fmax_sol
    now[2], now[3], now[4] = L[6], L[7], L[8]
    used = hist[(n - REFLEX_DELAY_TICKS) % hist.shape[0]] if n >= REFLEX_DELAY_TICKS else now
    count[0] = n + 1
    prestim, gas_g, sol_g, sol_lg, sol_loff, ta_g, ta_loff, sol_ta = prm
    f_gas, f_sol, l_sol, l_ta = used[0], used[1], used[3], used[4]
    u_gas = prestim + gas_g * f_gas
    u_sol = prestim + sol_g * f_sol + sol_lg * max(l_sol - sol_loff, 0.0)
    u_ta = prestim + ta_g * max(l_ta - ta_loff, 0.0) - sol_ta * f_sol
    out[0] = min(max(u_gas, 0.0), 1.0)
    out[1] = min(max(u_sol, 0.0), 1.0)
    out[2] = min(max(u_ta, 0.0), 1.0)


@njit(cache=True)
def _allocate_kernel(moment, rownnz, rowadr, colind, length, velocity, force, act_all, mus,
                     act_adr, dof_col, consts, tau, device, st, double_support, reflex_ankle,
                     soleus_shares_device, reflex_prm, reflex_hist, reflex_count, a_r, a_l, b,
                     w_track, k_res, dt, reserve_gear, exc, reserve):
    """The allocation layer of one tick, into ``exc`` (18,) and ``reserve`` (6,).

    Moment arms of the 18 muscles at the 6 leg dofs from MuJoCo's sparse ``actuator_moment``;
    torque per unit activation = arm x gain, needed torque = ``tau`` - arm . bias - ``device``.
    Per leg: a reflex-driven leg (stance or pre-swing with ``reflex_ankle``) gets its ankle
    muscles from ``_stance_reflex``, their torque at the current activation is given, the ankle
    joint is theirs alone and NNLS allocates the other 6; otherwise NNLS allocates all 9 and the
    reflex history restarts. With ``soleus_shares_device`` the device's plantarflexing ankle
    torque, as a soleus force at the soleus's moment arm, is added to the soleus force the reflex
    senses and its activation equivalent taken off the soleus excitation (``WalkingController``'s
    ``soleus_shares_device_torque``). Excitations from inverted activation dynamics, except the
    reflex outputs, which are excitations already; reserves clipped to their gear.
    """
    n_mus = mus.shape[0]
    arm = np.zeros((6, n_mus))
    for m in range(n_mus):
        i = mus[m]
        for k in range(rowadr[i], rowadr[i] + rownnz[i]):
            col = dof_col[colind[k]]
            if col >= 0:
                arm[col, m] = moment[k]
    ln, vel, act = np.empty(n_mus), np.empty(n_mus), np.empty(n_mus)
    for m in range(n_mus):
        ln[m], vel[m], act[m] = length[mus[m]], velocity[mus[m]], act_all[act_adr[m]]
    gain, bias, L = np.empty(n_mus), np.empty(n_mus), np.empty(n_mus)
    muscle_curves(consts, ln, vel, gain, bias, L)
    act_target = np.zeros(n_mus)
    need = np.empty(3)
    pa = np.empty((3, 9))
    a = np.empty(9)
    r = np.empty(3)
    reflexed = np.zeros(2, np.bool_)
    for leg in range(2):
        j0, m0 = 3 * leg, 9 * leg
        for j in range(3):
            s = 0.0
            for m in range(n_mus):
                s += arm[j0 + j, m] * bias[m]
            need[j] = tau[j0 + j] - s - device[j0 + j]
            for m in range(9):
                pa[j, m] = arm[j0 + j, m0 + m] * gain[m0 + m]
        reflexed[leg] = reflex_ankle and (leg == st or double_support)
        if reflexed[leg]:
            # the device's plantarflexing ankle torque as soleus-equivalent force (N, >= 0)
            arm_sol = arm[j0 + 2, m0 + 7]
            f_dev = 0.0
            if soleus_shares_device and arm_sol > 0.0 and device[j0 + 2] < 0.0:
                f_dev = -device[j0 + 2] / arm_sol
            _stance_reflex(reflex_prm, force[mus[m0 + 6]], force[mus[m0 + 7]] - f_dev,
                           1.0 / -consts[NEG_FMAX, m0 + 6], 1.0 / -consts[NEG_FMAX, m0 + 7], L[m0:m0 + 9],
                           reflex_hist[leg], reflex_count[leg:leg + 1], act_target[m0 + 6:m0 + 9])
            if f_dev > 0.0 and gain[m0 + 7] < 0.0:
                act_target[m0 + 7] = max(act_target[m0 + 7] - f_dev / -gain[m0 + 7], 0.0)
            for j in range(3):
                s = 0.0
                for m in range(6, 9):
                    s += pa[j, m] * act[m0 + m]
                need[j] -= s
                for m in range(6, 9):
                    pa[j, m] = 0.0
            need[2] = 0.0
        else:
            reflex_count[leg] = 0
        solve_leg(a_r if leg == 0 else a_l, b, pa, need, w_track, k_res, a, r)
        if reflexed[leg]:
            r[2] = 0.0
            for m in range(6):
                act_target[m0 + m] = a[m]
        else:
            for m in range(9):
                act_target[m0 + m] = a[m]
        for j in range(3):
            reserve[j0 + j] = min(max(r[j], -reserve_gear[j0 + j]), reserve_gear[j0 + j])
    excitation_for(consts, act, act_target, dt, exc)
    for leg in range(2):
        if reflexed[leg]:
            for m in range(9 * leg + 6, 9 * leg + 9):
                exc[m] = act_target[m]


@njit(cache=True)
def _control_kernel(prm, qpos, qvel, qfrc_bias, q_all, d_all, dadr, st, double_support,
                    com_ahead_m, speed_error_m_s, speed_bias, swing_noise, t_phase,
                    lean_offset_rad, moment,
                    rownnz, rowadr, colind, length, velocity, force, act_all, mus, act_adr,
                    dof_col, consts, device, reflex_ankle, soleus_shares_device, reflex_prm,
                    reflex_hist, reflex_count, a_r, a_l, b, w_track, k_res, dt, reserve_gear,
                    tau, exc, reserve):
    """One control tick in one call: `_balance_torques` into ``tau``, then `_allocate_kernel`
    of ``tau`` into ``exc`` and ``reserve`` (each call from Python costs ~0.1 µs per argument)."""
    _balance_torques(prm, qpos, qvel, qfrc_bias, q_all, d_all, dadr, st, double_support,
                     com_ahead_m, speed_error_m_s, speed_bias, swing_noise, t_phase,
                     lean_offset_rad, tau)
    _allocate_kernel(moment, rownnz, rowadr, colind, length, velocity, force, act_all, mus,
                     act_adr, dof_col, consts, tau.ravel(), device, st, double_support,
                     reflex_ankle, soleus_shares_device, reflex_prm, reflex_hist, reflex_count,
                     a_r, a_l, b, w_track, k_res, dt, reserve_gear, exc, reserve)

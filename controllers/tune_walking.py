"""Offline CMA-ES tuning of the walking controller's speed table (DESIGN.md §5).

``python -m esc_testbed.controllers.tune_walking [--speeds 0.8 1.0 ...] [--generations N]``
optimises one ``GaitParams`` row per speed (each starting from the current table's row at that
speed) and writes ``models/walker/walking_params.json``. Each evaluation is a real closed-loop
simulation of the muscle-driven walker (no harness): start from ``initial_state`` at a
neighbouring speed, then walk at the target speed; the cost punishes falls first, then per-step
speed error, then gait-quality deviations and reserve use.

``rollout`` is also the reference closed loop for quick checks (a few lines of ``mj_step``).

``--cases 1.5 1.42 "1.0>1.5" "0.9>1.5/10" ... --seeds 60 61 [--step-at 3] [--same-rows 1.42]
[--processes 2]`` scores every candidate on those closed loops instead (steady walking, a step
from one speed to another, or a ramp between them over so many seconds), averaged over seeds:
pick seeds that ``benchmarks/walker_battery.py`` does not use, and the battery stays a held-out
check of robustness.

``--device ankle_exo [--levers 0.17 0.25] [--slack 0.045]`` tunes the rows of the device table
(``models/walker/walking_params_ankle_exo.json``) with the exoskeleton fitted: every candidate is
scored at each lever length (mean cost), so the human adapts to the device, not to one stiffness.
The walker-only table is not touched.

``--measure-steady-bias --variability 0.005 --processes 2`` tunes nothing: it measures each row's
``steady_speed_bias`` (the integral speed correction in steady walking at the row's speed, which
the controller follows along ramps) and writes the table; run it after tuning rows.

``--bound swing_ankle_max=0:0.25`` narrows a tuned parameter's search range (repeatable), e.g. to
keep a gait feature within what people do while the rest of the row adapts.
"""
from __future__ import annotations

import argparse
import multiprocessing
import time
from dataclasses import dataclass, field
from typing import Callable

import mujoco
import numpy as np

from esc_testbed.controllers.gait_params import GaitParams, GaitTable, load_table, table_path
from esc_testbed.controllers.walking import (SLOWING_RATE_M_S2, WalkingController, mean_command,
                                             stride_times_and_speeds)
from esc_testbed.envs.gait_events import LEGS, GaitEventDetector
# the scenarios' fall criteria (issue 2), so that tuning counts falls as the runs do
from esc_testbed.envs.simulation import FALL_PELVIS_HEIGHT_SHARE, FALL_TRUNK_PITCH_RAD
from esc_testbed.logs.gait_check import NORMATIVE_PEAK_WINDOWS, phase_outside
from esc_testbed.models import BODY_MASS_KG, MUSCLE_GROUPS, STANDING_PELVIS_HEIGHT_M
from esc_testbed.scenarios.config import (ANKLE_EXO_CABLE_SLACK_M, AnkleExoConfig, SpeedSegment,
                                          commanded_speed)

#: Push-off: ankle at toe off at most this (rad, + dorsiflexion); normative toe off is at about
#: 15-20 deg plantarflexion (Winter 2009, Perry & Burnfield 2010). Cost per rad above it.
TOE_OFF_ANKLE_MAX_RAD = -0.17
TOE_OFF_WEIGHT = 10.0
#: Landing: knee flexion at heel strike above this (rad) is charged, per rad, averaged over steps;
#: people land within about 5 deg of extension (Perry & Burnfield 2010); this walker's late-swing
#: knee extension lands at 30-40 deg, and rows that landed on 50-60 deg fell after slowdowns.
HEEL_STRIKE_KNEE_FLEXION_MAX_RAD = 0.5
HEEL_STRIKE_KNEE_WEIGHT = 10.0
#: Crouch: mean knee flexion over the first half of stance above this (rad) is charged, per rad;
#: people flex the knee to about 15-20 deg in loading response and extend it to about 5 deg in
#: mid stance (Perry & Burnfield 2010); this walker's stance knee stays at 23-26 deg at 1.0 m/s
#: and reaches 62 deg at 1.5 m/s (walker tuning log, "A crouched stance").
LOADING_KNEE_FLEXION_MAX_RAD = 0.3
LOADING_KNEE_WEIGHT = 0.0  # not charged by default (``--loading-knee-weight``): the packaged rows were not
#: cost of the share of strides off the command by more than 5 % (issue 2's acceptance)
STRIDE_WEIGHT = 20.0
#: ramp cases (``Case`` FROM>TO/RAMP) are scored from this long after the ramp began (issue 2
#: judges strides from 10 s after each change, as benchmarks/ramps.py does) and walk at least
#: this long after it ends, s
RAMP_JUDGED_FROM_S = 10.0
RAMP_WALK_AFTER_S = 8.0
GRF_WEIGHT = 2.0             # cost per BW of GRF peak outside 1.0-1.4 (``--grf-weight``)
#: cost per unit of relative cadence error beyond 5 % of `target_cadence` (``--cadence-weight``)
CADENCE_WEIGHT = 10.0
#: cost per share of the gait cycle that activation peaks lie outside the normative windows
#: (``--timing-weight``; 0: not charged)
TIMING_WEIGHT = 0.0
#: cost per unit of the SD of stride speed / command (``--stride-sd-weight``; 0: not charged)
STRIDE_SD_WEIGHT = 0.0
# ``--device`` tuning starts from a row that falls: it counts a fall from the last heel strike
# (time walked, not time upright), so that standing still and falling late is no escape
FALL_FROM_LAST_STEP = False
G = 9.81
LEG_INDEX = {name: i for i, name in enumerate(LEGS)}


def scene_model() -> mujoco.MjModel:
    """The walker with a floor (models/walker/scene.xml)."""
    from importlib import resources
    path = resources.files("esc_testbed.models") / "walker" / "scene.xml"
    with resources.as_file(path) as p:
        return mujoco.MjModel.from_xml_path(str(p))


@dataclass
class Rollout:
    time_s: float = 0.0
    fell: bool = False
    wall_s: float = 0.0
    step_times: list[float] = field(default_factory=list)        # controller heel strikes
    step_legs: list[int] = field(default_factory=list)
    step_speeds: list[float] = field(default_factory=list)       # mean speed of each step
    stance_fraction: list[float] = field(default_factory=list)
    grf_peaks: list[tuple[float, float]] = field(default_factory=list)  # (first, second) in BW
    heel_fraction: list[float] = field(default_factory=list)   # stance share with heel loaded
    soleus_peak: list[float] = field(default_factory=list)     # SOL activation peak, stance share
    toe_off_ankle: list[float] = field(default_factory=list)   # ankle angle at toe off, rad
    heel_strike_knee: list[float] = field(default_factory=list)  # knee angle at heel strike, rad
    loading_knee: list[float] = field(default_factory=list)  # mean knee flexion, first half of stance
    # per stride (heel strike to heel strike, both legs): each muscle group's activation peak,
    # share of the stride, MUSCLE_GROUPS order
    activation_peaks: list[np.ndarray] = field(default_factory=list)
    reserve_sq: np.ndarray = field(default_factory=lambda: np.zeros(6))
    net_sq: np.ndarray = field(default_factory=lambda: np.zeros(6))
    n_ticks: int = 0

    @property
    def reserve_share(self) -> np.ndarray:
        return np.sqrt(self.reserve_sq / np.maximum(self.net_sq, 1e-9))

    def cadence(self, t0: float = 0.0, t1: float = np.inf) -> float:
        t = np.array([s for s in self.step_times if t0 <= s <= t1])
        return 60.0 * (len(t) - 1) / (t[-1] - t[0]) if len(t) > 2 else 0.0


def device_model(device: AnkleExoConfig) -> tuple[mujoco.MjModel, Callable]:
    """The world (walker + floor) wearing ``device``, composed as the scenarios compose it
    (``envs.environment.device_attacher``), and the factory of the device's controller."""
    from esc_testbed.envs.environment import device_attacher
    from esc_testbed.models import world_mjcf
    world = world_mjcf()
    make_controller = device_attacher(device)(world)
    model = mujoco.MjModel.from_xml_string(world.to_xml_string(), assets=world.get_assets())
    return model, make_controller


def _non_foot_floor_contact(model, data, floor: int, foot_geoms: np.ndarray) -> bool:
    for i in range(data.ncon):
        c = data.contact[i]
        if c.geom1 == floor and not foot_geoms[c.geom2]:
            return True
        if c.geom2 == floor and not foot_geoms[c.geom1]:
            return True
    return False


def rollout(model: mujoco.MjModel, controller: WalkingController,
            speed: Callable[[float], float], duration_s: float, start_speed: float | None = None,
            data: mujoco.MjData | None = None, stop_on_fall: bool = True,
            device=None) -> Rollout:
    """Closed loop: controller -> ctrl -> mj_step x n; gait metrics from contact sensors.
    ``device``: a device controller (``update``, ``joint_torque``) run every tick, its joint
    torque handed to the walking controller as in ``envs.simulation``."""
    data = data if data is not None else mujoco.MjData(model)
    mujoco.mj_resetData(model, data)
    controller.initial_state(model, data, speed(0.0) if start_speed is None else start_speed)
    mujoco.mj_forward(model, data)
    n = round(controller.CONTROL_DT_S / model.opt.timestep)
    floor = model.geom("floor").id
    foot = np.array([model.geom(i).name.startswith(("heel", "toe", "foot"))
                     for i in range(model.ngeom)])
    touch = np.array([[model.sensor(f"{p}_{s}_force").adr[0] for p in ("heel", "toe")]
                      for s in ("r", "l")])
    dofs = controller.dadr.ravel()
    fall_z = FALL_PELVIS_HEIGHT_SHARE * STANDING_PELVIS_HEIGHT_M
    bw = BODY_MASS_KG * G
    out = Rollout()
    detector = GaitEventDetector(bw)
    detector.reset(tuple(bool(f > 0) for f in data.sensordata[touch].sum(axis=1)))
    last_hs = np.full(2, np.nan)
    t_off = np.full(2, np.nan)
    grf: list[list[float]] = [[], []]
    heel: list[list[bool]] = [[], []]
    sol_act: list[list[float]] = [[], []]
    knee: list[list[float]] = [[], []]
    sol_adr = [model.actuator(f"soleus_{s}").actadr[0] for s in ("r", "l")]
    cycle_act: list[list[np.ndarray]] = [[], []]
    wall = time.perf_counter()
    k = 0
    device_torque = None if device is None else np.zeros(6)
    while data.time < duration_s:
        v = speed(data.time)
        ctl = controller.compute(model, data, v, device_torque)
        ctl.write(data.ctrl)
        if device is not None:
            device.update(model, data, controller.CONTROL_DT_S)
        mujoco.mj_step(model, data, nstep=n)
        if device is not None:
            device_torque = device.joint_torque(model, data)
        k += 1
        # torque bookkeeping (net = muscle + reserve at each joint)
        res = ctl.reserve_torque
        net = data.qfrc_actuator[dofs]
        out.reserve_sq += res * res
        out.net_sq += net * net
        out.n_ticks += 1
        # stances from the same gait-event detector as the recordings (envs.gait_events)
        load = data.sensordata[touch].sum(axis=1)
        for event in detector.update(float(data.time), load):
            leg = LEG_INDEX[event.leg]
            if event.kind == "heel_strike":
                if not np.isnan(last_hs[leg]) and len(cycle_act[leg]) > 20:
                    out.activation_peaks.append(np.argmax(np.array(cycle_act[leg]), axis=0)
                                                / len(cycle_act[leg]))
                cycle_act[leg] = []
                if not np.isnan(t_off[leg]) and t_off[leg] > last_hs[leg]:
                    out.stance_fraction.append((t_off[leg] - last_hs[leg]) / (event.time - last_hs[leg]))
                last_hs[leg] = event.time
                grf[leg], heel[leg], sol_act[leg], knee[leg] = [], [], [], []
                out.heel_strike_knee.append(float(data.qpos[controller.qadr[leg, 1]]))
            elif not np.isnan(last_hs[leg]):
                t_off[leg] = event.time
                g = np.array(grf[leg]) / bw
                if len(g) > 20:
                    half = len(g) // 2
                    out.grf_peaks.append((float(g[:half].max()), float(g[half:].max())))
                    out.heel_fraction.append(float(np.mean(heel[leg])))
                    out.soleus_peak.append(float(np.argmax(sol_act[leg])) / len(g))
                    out.toe_off_ankle.append(float(data.qpos[controller.qadr[leg, 2]]))
                    out.loading_knee.append(-float(np.mean(knee[leg][:half])))
        for leg in range(2):
            cycle_act[leg].append(data.act[controller.act_adr[leg]])  # MUSCLE_GROUPS order
            if detector.in_stance[leg]:
                grf[leg].append(load[leg])
                heel[leg].append(bool(data.sensordata[touch[leg, 0]] > 20.0))
                sol_act[leg].append(float(data.act[sol_adr[leg]]))
                knee[leg].append(float(data.qpos[controller.qadr[leg, 1]]))
        if k % 5 == 0:
            z = STANDING_PELVIS_HEIGHT_M + data.qpos[controller.root_q[1]]
            if (z < fall_z or not np.isfinite(z)
                    or abs(data.qpos[controller.root_q[2]]) > FALL_TRUNK_PITCH_RAD
                    or _non_foot_floor_contact(model, data, floor, foot)):
                out.fell = True
                if stop_on_fall:
                    break
    out.time_s = float(data.time)
    out.wall_s = time.perf_counter() - wall
    out.step_speeds = list(controller.step_speeds)
    out.step_times = list(controller.step_times)
    out.step_legs = list(controller.step_legs)
    return out


# ----------------------------------------------------------------------------------- tuning
TUNED_COMMON = ("swing_hip", "cd", "cv", "swing_knee", "swing_knee_late", "knee_switch",
                "swing_ankle", "stance_knee", "lean", "min_step_time", "torso_kp",
                "swing_hip_kp", "stance_knee_kp", "speed_gain")
TUNED_PD = TUNED_COMMON + ("push_ankle", "stance_ankle", "stance_ankle_kp")
TUNED_REFLEX = TUNED_COMMON + ("sol_g", "gas_g", "ta_g", "ta_loff", "sol_ta", "prestim", "sol_lg",
                               "sol_loff", "trail_knee_scale", "trail_hip_max",
                               "preswing_knee_share", "late_swing_knee_scale")
# with a device fitted the swing ankle's bound is tuned too (what the TA can hold against it)
TUNED_DEVICE = TUNED_REFLEX + ("swing_ankle_max",)
SIGMA = dict(speed_gain=0.03, swing_hip=0.08, cd=0.2, cv=0.1, swing_knee=0.15, swing_knee_late=0.05,
             knee_switch=0.05, swing_ankle=0.08, push_ankle=0.1, stance_knee=0.05,
             stance_ankle=0.05, lean=0.04, min_step_time=0.05, torso_kp=150.0,
             swing_hip_kp=60.0, stance_knee_kp=80.0, stance_ankle_kp=120.0,
             sol_g=0.2, gas_g=0.2, ta_g=0.3, ta_loff=0.05, sol_ta=0.1, prestim=0.03,
             sol_lg=0.8, sol_loff=0.03, trail_knee_scale=0.15, trail_hip_max=15.0,
             swing_ankle_max=0.08, preswing_knee_share=0.08, late_swing_knee_scale=0.08)
BOUNDS = dict(speed_gain=(0.0, 0.3), swing_hip=(0.0, 0.8), cd=(0.0, 2.0), cv=(0.0, 1.0), swing_knee=(-1.6, -0.4),
              swing_knee_late=(-0.4, 0.0), knee_switch=(0.05, 0.5), swing_ankle=(-0.2, 0.4),
              push_ankle=(-0.6, 0.2), stance_knee=(-0.4, 0.0), stance_ankle=(-0.3, 0.3),
              lean=(-0.1, 0.3), min_step_time=(0.15, 0.5), torso_kp=(200.0, 1500.0),
              swing_hip_kp=(80.0, 600.0), stance_knee_kp=(100.0, 800.0),
              stance_ankle_kp=(100.0, 1200.0), sol_g=(0.0, 3.0), gas_g=(0.0, 3.0),
              ta_g=(0.0, 4.0), ta_loff=(0.4, 1.2), sol_ta=(0.0, 2.0), prestim=(0.0, 0.3),
              sol_lg=(0.0, 12.0), sol_loff=(0.6, 1.2), trail_knee_scale=(0.0, 1.0),
              trail_hip_max=(10.0, 200.0), swing_ankle_max=(0.0, 0.35),
              preswing_knee_share=(0.2, 1.0), late_swing_knee_scale=(0.1, 1.0))


def timing_miss(peak_phase: np.ndarray) -> float:
    """Sum over the muscle groups (``MUSCLE_GROUPS`` order) of how far (share of the gait
    cycle, cyclic) each median activation peak lies outside its nearest normative window
    (``logs.gait_check.NORMATIVE_PEAK_WINDOWS``; Winter 2009, Perry & Burnfield 2010)."""
    return float(sum(phase_outside(phase, NORMATIVE_PEAK_WINDOWS[group])
                     for group, phase in zip(MUSCLE_GROUPS, peak_phase)))


def target_cadence(speed_m_s: float) -> float:
    """Mid-band of issue 2's cadence targets (90-125 at 1.0, 105-140 at 1.5 steps/min)."""
    return 107.5 + 30.0 * (speed_m_s - 1.0)


def _with(base: GaitParams, z: np.ndarray, names: tuple[str, ...]) -> GaitParams:
    kw = {}
    for n, zi in zip(names, z):
        lo, hi = BOUNDS[n]
        kw[n] = float(np.clip(getattr(base, n) + SIGMA[n] * zi, lo, hi))
    from dataclasses import replace
    return replace(base, **kw)


def score(r: Rollout, speed: Callable[[float], float], measure_from_s: float,
          duration_s: float) -> float:
    """Cost of a rollout: falls first, then per-step speed error, then gait quality, reserves."""
    upright = r.time_s
    if FALL_FROM_LAST_STEP and (r.fell or r.time_s < duration_s - 1e-6):
        upright = r.step_times[-1] if r.step_times else 0.0
    elif FALL_FROM_LAST_STEP and r.step_times:  # still up but no step for 1.5 s: stalled
        last = r.step_times[-1]
        upright = last if duration_s - last > 1.5 else r.time_s
    c = 100.0 * max(duration_s - upright, 0.0)
    stride_start, stride_end, stride_speed = stride_times_and_speeds(r.step_times, r.step_speeds)
    t, v = np.asarray(r.step_times, dtype=float), np.asarray(r.step_speeds, dtype=float)
    keep = t > measure_from_s  # steps that end after it, and the strides they begin
    t, v = t[keep], v[keep]
    if len(v) < 4:
        # standing still is no better than falling late
        return c + 300.0
    cmd = np.array([speed(x) for x in t])  # at each step's end
    c += 20.0 * float(np.mean(np.abs(v - cmd) / cmd))
    c += 100.0 * float(np.mean(np.abs(v - cmd) / cmd > 0.25))  # not walking at the command
    # issue 2: every stride (two steps, as the scenarios judge them) within 5 % of the mean
    # command over it (in a ramp it moves within the stride; in a step case, after
    # ``measure_from_s``, it does not)
    kept = keep[:-1]
    stride_cmd = [mean_command(speed, t0, t1)
                  for t0, t1 in zip(stride_start[kept], stride_end[kept])]
    stride = stride_speed[kept] / np.array(stride_cmd)
    c += STRIDE_WEIGHT * float(np.mean(np.abs(stride - 1.0) > 0.05))
    if STRIDE_SD_WEIGHT and len(v) > 4:
        c += STRIDE_SD_WEIGHT * float(np.std(stride))
    # gait quality (issue 2 targets)
    cad = 60.0 * (len(t) - 1) / (t[-1] - t[0])
    c += CADENCE_WEIGHT * max(abs(cad / target_cadence(float(cmd.mean())) - 1.0) - 0.05, 0.0)
    sf = np.array(r.stance_fraction[2:])
    if len(sf):
        c += 5.0 * max(abs(float(np.mean(sf)) - 0.62) - 0.03, 0.0)
    g = np.array(r.grf_peaks[2:])
    if len(g):
        c += GRF_WEIGHT * float(np.mean(np.maximum(g - 1.4, 0.0) + np.maximum(1.0 - g, 0.0)))
    c += 2.0 * float(np.mean(np.minimum(r.reserve_share, 1.0)))
    c += 20.0 * float(np.sum(np.maximum(r.reserve_share - 0.06, 0.0)))  # issue 2: <= 10 %
    # human-like stance: heel down through loading and mid stance (foot flat), soleus peaking in
    # mid/late stance rather than at heel strike (Perry & Burnfield 2010)
    if r.heel_fraction:
        c += 4.0 * max(0.35 - float(np.mean(r.heel_fraction[2:] or r.heel_fraction)), 0.0)
    if r.soleus_peak:
        c += 3.0 * max(0.5 - float(np.median(r.soleus_peak[2:] or r.soleus_peak)), 0.0)
    if len(r.heel_strike_knee) > 2:
        flexion = -np.array(r.heel_strike_knee[2:])
        c += HEEL_STRIKE_KNEE_WEIGHT * float(np.mean(np.maximum(
            flexion - HEEL_STRIKE_KNEE_FLEXION_MAX_RAD, 0.0)))
    if LOADING_KNEE_WEIGHT and len(r.loading_knee) > 2:
        c += LOADING_KNEE_WEIGHT * float(np.mean(np.maximum(
            np.array(r.loading_knee[2:]) - LOADING_KNEE_FLEXION_MAX_RAD, 0.0)))
    if TIMING_WEIGHT and len(r.activation_peaks) > 4:
        c += TIMING_WEIGHT * timing_miss(np.median(np.array(r.activation_peaks[4:]), axis=0))
    if r.toe_off_ankle:  # push-off: the foot leaves the ground plantarflexed (Winter 2009)
        toe_off = float(np.median(r.toe_off_ankle[2:] or r.toe_off_ankle))
        c += TOE_OFF_WEIGHT * max(toe_off - TOE_OFF_ANKLE_MAX_RAD, 0.0)
    return c


def cost(model, table: GaitTable, speed_m_s: float, duration_s: float = 8.0,
         from_speed: float | None = None, seed: int = 0,
         reflex_ankle: bool = True, variability: float = 0.0,
         step_at_s: float = 1.0, ramp_s: float = 0.0) -> tuple[float, Rollout]:
    """Steady walking at ``speed_m_s`` or, with ``from_speed``, a step change to it at
    ``step_at_s`` (1 s: still in the start's transient, a harsh test; the battery steps at 12 s).
    With ``ramp_s`` > 0 the change is a ramp over that many seconds, scored as issue 2 judges
    it, from ``RAMP_JUDGED_FROM_S`` after it began (``benchmarks/ramps.py``), and run to at
    least ``RAMP_WALK_AFTER_S`` after its end.
    ``initial_state`` starts at most at ``START_SPEED_MAX_M_S``: a faster ``from_speed`` is
    reached by a speed-up (5-6 s to 1.34 m/s, about 8 s to 1.6 m/s): step later to start from it.
    ``variability`` > 0 perturbs every step's foot placement, which rewards robust rows.
    ``model``: a model, or a list of (model, device factory) pairs (``DeviceModels``): the mean
    cost over them (the last rollout is returned)."""
    if isinstance(model, DeviceModels):
        results = [_cost(m, table, speed_m_s, duration_s, from_speed, seed, reflex_ankle,
                         variability, make_device=f, step_at_s=step_at_s, ramp_s=ramp_s)
                   for m, f in model]
        return float(np.mean([c for c, _ in results])), results[-1][1]
    return _cost(model, table, speed_m_s, duration_s, from_speed, seed, reflex_ankle, variability,
                 step_at_s=step_at_s, ramp_s=ramp_s)


class DeviceModels(list):
    """(model, device-controller factory) pairs, one per lever length: ``cost`` averages them."""


def _cost(model, table: GaitTable, speed_m_s: float, duration_s: float,
          from_speed: float | None, seed: int, reflex_ankle: bool, variability: float,
          make_device=None, step_at_s: float = 1.0, ramp_s: float = 0.0
          ) -> tuple[float, Rollout]:
    ctl = WalkingController(model, np.random.default_rng(seed), step_variability=variability,
                            table=table, reflex_ankle=reflex_ankle)
    if from_speed is None:
        prof = lambda t: speed_m_s  # noqa: E731
        measure = 2.0
    elif ramp_s > 0.0:
        segments = [SpeedSegment(until=step_at_s, speed=from_speed),
                    SpeedSegment(until=np.inf, speed=speed_m_s, ramp=ramp_s)]
        prof = lambda t: commanded_speed(segments, t)  # noqa: E731
        measure = step_at_s + RAMP_JUDGED_FROM_S
        duration_s = max(duration_s, step_at_s + ramp_s + RAMP_WALK_AFTER_S, measure + 4.0)
    else:
        prof = lambda t: from_speed if t < step_at_s else speed_m_s  # noqa: E731
        measure = step_at_s + abs(speed_m_s - from_speed) / SLOWING_RATE_M_S2 + 1.0
        duration_s = max(duration_s, measure + 4.0)
    r = rollout(model, ctl, prof, duration_s,
                device=None if make_device is None else make_device(model))
    return score(r, prof, measure, duration_s), r


@dataclass(frozen=True)
class Case:
    """One scored closed loop: steady walking at ``to_m_s`` or, with ``from_m_s``, a step
    change from it (``cost``'s ``from_speed``), or with ``ramp_s`` > 0 a ramp over that long."""
    to_m_s: float
    from_m_s: float | None = None
    ramp_s: float = 0.0

    @classmethod
    def parse(cls, text: str) -> "Case":
        """``"1.5"`` (steady), ``"1.0>1.5"`` (a step from 1.0 to 1.5 m/s) or ``"1.0>1.5/10"``
        (a ramp from 1.0 to 1.5 m/s over 10 s)."""
        usage = f"case {text!r}: want SPEED, FROM>TO or FROM>TO/RAMP (m/s, ramp s > 0)"
        change, _, ramp = text.partition("/")
        try:
            parts = [float(x) for x in change.split(">")]
            ramp_s = float(ramp) if ramp else 0.0
        except ValueError:
            raise argparse.ArgumentTypeError(usage) from None
        if len(parts) not in (1, 2) or (ramp and (len(parts) != 2 or not ramp_s > 0.0)):
            raise argparse.ArgumentTypeError(usage)
        return cls(parts[-1], parts[0] if len(parts) == 2 else None, ramp_s)


def with_rows(table: GaitTable, speeds, params: GaitParams) -> GaitTable:
    """``table`` with ``params`` as its row at every one of ``speeds``."""
    for s in speeds:
        table = table.with_row(s, params)
    return table


_EVALUATE: Callable[[np.ndarray], float] | None = None


def _evaluate(z: np.ndarray) -> float:
    """A forked worker's call of the candidate cost set before the pool started."""
    return _EVALUATE(z)


def tune_speed(model, table: GaitTable, speed_m_s: float, generations: int, popsize: int,
               duration_s: float, reflex_ankle: bool, seed: int = 1, sigma0: float = 1.0,
               checkpoint: Callable[[GaitParams], None] | None = None,
               variability: float = 0.0, midpoints: bool = False,
               names: tuple[str, ...] | None = None, transitions: bool = True,
               cases: list[Case] | None = None, seeds: tuple[int, ...] = (0,),
               same_rows: tuple[float, ...] = (), processes: int = 1,
               step_at_s: float = 1.0) -> GaitParams:
    """CMA-ES on the row at ``speed_m_s`` (and the ``same_rows``, kept equal to it).

    Default cost: steady walking plus step changes from the two neighbouring rows, seed 0.
    With ``cases``: the mean cost of every case for every seed (e.g. seeds disjoint from
    ``benchmarks/walker_battery.py``'s, so that the battery stays a held-out check).
    ``processes`` > 1 scores the candidates of a generation in forked workers."""
    import cma
    global _EVALUATE
    if names is None:
        names = TUNED_REFLEX if reflex_ankle else TUNED_PD
    base = table.at(speed_m_s)
    neighbours = [float(s) for s in table.speeds if abs(s - speed_m_s) > 1e-6]
    neighbours = sorted(neighbours, key=lambda s: abs(s - speed_m_s))[:2] if transitions else []

    def candidate_cost(z: np.ndarray) -> float:
        tab = with_rows(table, (speed_m_s, *same_rows), _with(base, np.asarray(z), names))
        if cases:
            return float(np.mean([cost(model, tab, case.to_m_s, duration_s, from_speed=case.from_m_s,
                                       seed=sd, reflex_ankle=reflex_ankle, variability=variability,
                                       step_at_s=step_at_s, ramp_s=case.ramp_s)[0]
                                  for sd in seeds for case in cases]))
        c, _ = cost(model, tab, speed_m_s, duration_s, reflex_ankle=reflex_ankle,
                    variability=variability)
        if c < 50.0 and neighbours:  # only walkers are worth the transition checks
            for nb in neighbours:
                c += cost(model, tab, speed_m_s, duration_s, from_speed=nb,
                          reflex_ankle=reflex_ankle, variability=variability)[0]
                if midpoints:  # the interpolated gait half-way to the neighbour row
                    c += cost(model, tab, 0.5 * (speed_m_s + nb), duration_s,
                              reflex_ankle=reflex_ankle, variability=variability)[0]
        else:
            c += 100.0 * len(neighbours) * (2 if midpoints else 1)
        return c

    es = cma.CMAEvolutionStrategy(np.zeros(len(names)), sigma0,
                                  {"popsize": popsize, "seed": seed, "verbose": -9})
    best = (np.inf, base)
    _EVALUATE = candidate_cost
    pool = multiprocessing.get_context("fork").Pool(processes) if processes > 1 else None
    try:
        for g in range(generations):
            zs = es.ask()
            if g == 0:
                zs[0] = np.zeros(len(names))  # the starting row itself
            cs = pool.map(_evaluate, zs) if pool else [candidate_cost(z) for z in zs]
            for z, c in zip(zs, cs):
                if c < best[0]:
                    best = (c, _with(base, np.asarray(z), names))
            es.tell(zs, cs)
            if checkpoint is not None:
                checkpoint(best[1])
            print(f"v={speed_m_s:.2f} gen {g:3d} best {min(cs):8.2f} overall {best[0]:8.2f}",
                  flush=True)
    finally:
        if pool is not None:
            pool.close()
    return best[1]


STEADY_BIAS_SEEDS = (1000, 1001, 1002)
STEADY_BIAS_DURATION_S = 40.0
STEADY_BIAS_FROM_S = 15.0


def measure_steady_bias(table: GaitTable, variability: float, processes: int = 1) -> GaitTable:
    """``table`` with each row's ``steady_speed_bias`` measured: the mean integral speed
    correction over the heel strikes from ``STEADY_BIAS_FROM_S`` of ``STEADY_BIAS_DURATION_S``
    steady walks at the row's speed, over ``STEADY_BIAS_SEEDS``. The field is not tuned: re-measure
    after tuning rows. Raises RuntimeError if a walk falls."""
    runs = [(table, float(v), seed, variability) for v in table.speeds for seed in STEADY_BIAS_SEEDS]
    with multiprocessing.Pool(processes) as pool:
        biases = np.array(pool.map(_steady_bias, runs)).reshape(len(table.speeds), -1)
    return table.with_column("steady_speed_bias", biases.mean(axis=1))


def _steady_bias(args: tuple[GaitTable, float, int, float]) -> float:
    table, speed_m_s, seed, variability = args
    model = scene_model()
    ctl = WalkingController(model, np.random.default_rng(seed), variability, table=table)
    r = rollout(model, ctl, lambda t: speed_m_s, STEADY_BIAS_DURATION_S)
    if r.fell:
        raise RuntimeError(f"the steady walk at {speed_m_s} m/s (seed {seed}) fell at "
                           f"{r.time_s:.1f} s")
    settled = np.array(ctl.step_times) > STEADY_BIAS_FROM_S  # a speed per step in practice
    return float(np.mean(np.array(ctl.step_speed_biases)[settled]))


def _bound(text: str) -> tuple[str, float, float]:
    """``NAME=LO:HI`` of ``--bound``: a tuned parameter's range, inside its default one."""
    try:
        name, span = text.split("=")
        lo, hi = (float(x) for x in span.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=LO:HI, e.g. swing_ankle_max=0:0.25")
    if name not in BOUNDS:
        raise argparse.ArgumentTypeError(f"{name!r}: not a tuned parameter ({', '.join(BOUNDS)})")
    low, high = BOUNDS[name]
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"{text!r}: LO must be below HI")
    if not (low <= lo and hi <= high):
        raise argparse.ArgumentTypeError(f"{text!r}: must lie within {name}'s range {low:g}:{high:g}")
    return name, lo, hi


def main(argv: list[str] | None = None) -> None:
    global GRF_WEIGHT, CADENCE_WEIGHT, LOADING_KNEE_WEIGHT, FALL_FROM_LAST_STEP
    global TIMING_WEIGHT, STRIDE_SD_WEIGHT
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", type=float, nargs="+", default=[0.8, 1.0, 1.2, 1.4, 1.6])
    ap.add_argument("--generations", type=int, default=30)
    ap.add_argument("--popsize", type=int, default=12)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--sigma", type=float, default=1.0, help="CMA step size (units of SIGMA)")
    ap.add_argument("--midpoints", action="store_true",
                    help="also score steady walking half-way to each neighbouring row")
    ap.add_argument("--variability", type=float, default=0.0,
                    help="per-step foot-placement noise (rad) during evaluation, for robustness")
    ap.add_argument("--pd-ankle", action="store_true", help="stance ankle PD instead of reflexes")
    ap.add_argument("--table", default=None, help="start from this table (default: packaged)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--grf-weight", type=float, default=GRF_WEIGHT)
    ap.add_argument("--cadence-weight", type=float, default=CADENCE_WEIGHT,
                    help="cost per unit of relative cadence error beyond 5 %% of the band's middle")
    ap.add_argument("--loading-knee-weight", type=float, default=LOADING_KNEE_WEIGHT,
                    help="cost per rad of mean knee flexion over the first half of stance above "
                         f"{LOADING_KNEE_FLEXION_MAX_RAD} rad (crouch; 0: not charged)")
    ap.add_argument("--timing-weight", type=float, default=TIMING_WEIGHT,
                    help="cost per share of the gait cycle that muscle activation peaks lie "
                         "outside the normative windows (logs/gait_check.py; 0: not charged)")
    ap.add_argument("--stride-sd-weight", type=float, default=STRIDE_SD_WEIGHT,
                    help="cost per unit of the SD of stride speed relative to the command "
                         "(0: not charged)")
    ap.add_argument("--device", default=None, choices=["ankle_exo"],
                    help="tune the device table with this device fitted (walker table untouched)")
    ap.add_argument("--levers", type=float, nargs="+", default=[0.17, 0.25],
                    help="ankle exo: lever lengths (m) every candidate is scored at (mean cost)")
    ap.add_argument("--slack", type=float, default=ANKLE_EXO_CABLE_SLACK_M,
                    help="ankle exo: cable slack (m; default the scenarios')")
    ap.add_argument("--no-transitions", action="store_true",
                    help="score steady walking only (no step changes from neighbouring rows)")
    ap.add_argument("--cases", type=Case.parse, nargs="+", default=None, metavar="CASE",
                    help="score these instead: SPEED (steady), FROM>TO (a step) or FROM>TO/RAMP "
                         "(a ramp over RAMP s), mean over --seeds")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0],
                    help="rollout seeds of --cases (pick ones the battery does not use)")
    ap.add_argument("--same-rows", type=float, nargs="*", default=[],
                    help="speeds whose rows are kept equal to the tuned one (e.g. 1.42 with 1.5)")
    ap.add_argument("--processes", type=int, default=1, help="score candidates in this many processes")
    ap.add_argument("--step-at", type=float, default=1.0,
                    help="time of the step in FROM>TO cases, s from the start (default 1; "
                         "starts above 1.0 m/s reach their speed by a speed-up: step later)")
    ap.add_argument("--cma-seed", type=int, default=1, help="seed of the CMA-ES sampler")
    ap.add_argument("--measure-steady-bias", action="store_true",
                    help="tune nothing: measure every row's steady_speed_bias (steady walks at "
                         "its speed, seeds 1000-1002, --variability) and write the table")
    ap.add_argument("--bound", type=_bound, action="append", default=[], metavar="NAME=LO:HI",
                    help="narrow a tuned parameter's range (repeatable), e.g. swing_ankle_max=0:0.25")
    a = ap.parse_args(argv)
    GRF_WEIGHT = a.grf_weight
    CADENCE_WEIGHT = a.cadence_weight
    LOADING_KNEE_WEIGHT = a.loading_knee_weight
    TIMING_WEIGHT = a.timing_weight
    STRIDE_SD_WEIGHT = a.stride_sd_weight
    for name, lo, hi in a.bound:  # read by _with, also in the forked workers
        BOUNDS[name] = (lo, hi)
    names = None
    if a.device is None:
        model = scene_model()
        table = load_table() if a.table is None else GaitTable.from_json(open(a.table).read())
    else:
        model = DeviceModels(device_model(AnkleExoConfig(kind=a.device, lever_length_m=L,
                                                         cable_slack_m=a.slack))
                             for L in a.levers)
        names = TUNED_DEVICE
        FALL_FROM_LAST_STEP = True
        if a.table is not None:
            table = GaitTable.from_json(open(a.table).read())
        elif table_path(a.device).is_file():
            table = load_table(a.device)
        else:  # a first device table: the walker's rows at the speeds to tune
            walker = load_table()
            table = GaitTable(np.array(sorted(a.speeds)),
                              np.array([walker.at(s).as_array() for s in sorted(a.speeds)]),
                              walker.reflex_ankle)
    path = a.out or str(table_path(a.device))

    def write(t: GaitTable) -> None:
        with open(path, "w") as f:
            f.write(GaitTable(t.speeds, t.rows, reflex_ankle=not a.pd_ankle).to_json())

    if a.measure_steady_bias:
        if a.device is not None:
            ap.error("--measure-steady-bias measures the walker's table only (no --device)")
        write(measure_steady_bias(table, a.variability, a.processes))
        print(f"wrote {path}", flush=True)
        return
    for s in a.speeds:
        tuned = (s, *a.same_rows)
        row = tune_speed(model, table, s, a.generations, a.popsize, a.duration,
                         reflex_ankle=not a.pd_ankle, seed=a.cma_seed, sigma0=a.sigma,
                         variability=a.variability, midpoints=a.midpoints, names=names,
                         transitions=not a.no_transitions, cases=a.cases, seeds=tuple(a.seeds),
                         same_rows=tuple(a.same_rows), processes=a.processes, step_at_s=a.step_at,
                         checkpoint=lambda p, tuned=tuned: write(with_rows(table, tuned, p)))
        table = with_rows(table, tuned, row)
        write(table)
        print(f"wrote {path}", flush=True)


if __name__ == "__main__":
    main()

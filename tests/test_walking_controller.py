"""The human's walking controller in short real closed-loop simulations (seeded, deterministic).

Each test steps plain MuJoCo itself (controller -> data.ctrl -> mj_step x n), with the fall
criterion of issue 2: pelvis below 60 % of standing height, or any non-foot geom on the floor.
"""
from __future__ import annotations

from esc_testbed import models  # first: sets MUJOCO_GL before dm_control picks a backend

import os

import mujoco
import numpy as np
import pytest

from esc_testbed.controllers import walking
from esc_testbed.controllers.tune_walking import scene_model
from esc_testbed.controllers.walking import (REFERENCE_LEAD_M_S, SLOWING_RATE_M_S2, SPEED_RATE_M_S2,
                                             ControlOutput, WalkingController)
from esc_testbed.scenarios.config import SpeedSegment, commanded_speed

G = 9.81


class Walk:
    """Minimal closed loop with the measurements the tests need."""

    def __init__(self, seed: int = 0, step_variability: float = 0.0):
        self.model = scene_model()
        self.data = mujoco.MjData(self.model)
        self.ctl = WalkingController(self.model, np.random.default_rng(seed), step_variability)
        self.n = round(self.ctl.CONTROL_DT_S / self.model.opt.timestep)
        m = self.model
        self.floor = m.geom("floor").id
        self.foot = np.array([m.geom(i).name.startswith(("heel", "toe", "foot")) for i in range(m.ngeom)])
        self.dofs = np.array([m.joint(j).dofadr[0] for j in models.JOINT_NAMES])
        self.touch = np.array([[m.sensor(f"{p}_{s}_force").adr[0] for p in ("heel", "toe")]
                               for s in ("r", "l")])
        self.fell_at: float | None = None
        self.reserve_sq = np.zeros(6)
        self.net_sq = np.zeros(6)
        self.min_z = np.inf
        self.load: list[np.ndarray] = []
        self.sol_act: list[float] = []

    def start(self, speed: float) -> None:
        self.ctl.initial_state(self.model, self.data, speed)
        mujoco.mj_forward(self.model, self.data)

    def fallen(self) -> bool:
        z = models.STANDING_PELVIS_HEIGHT_M + self.data.qpos[self.model.joint("root_z").qposadr[0]]
        self.min_z = min(self.min_z, z)
        if z < 0.6 * models.STANDING_PELVIS_HEIGHT_M or not np.isfinite(z):
            return True
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            other = c.geom2 if c.geom1 == self.floor else c.geom1 if c.geom2 == self.floor else -1
            if other >= 0 and not self.foot[other]:
                return True
        return False

    def run(self, speed, until_s: float, measure_from_s: float = 2.0) -> None:
        m, d = self.model, self.data
        sol = m.actuator("soleus_r").actadr[0]
        while d.time < until_s:
            out: ControlOutput = self.ctl.compute(m, d, speed(d.time))
            out.write(d.ctrl)
            mujoco.mj_step(m, d, nstep=self.n)
            if d.time >= measure_from_s:
                self.reserve_sq += out.reserve_torque ** 2
                self.net_sq += d.qfrc_actuator[self.dofs] ** 2
                self.load.append(d.sensordata[self.touch].sum(axis=1))
                self.sol_act.append(d.act[sol])
            if self.fallen():
                self.fell_at = float(d.time)
                return

    def step_speeds(self, t0: float, t1: float = np.inf) -> np.ndarray:
        """Mean speed of each step ending in (``t0``, ``t1``]."""
        t, v = np.array(self.ctl.step_times), np.array(self.ctl.step_speeds)
        return v[(t > t0) & (t <= t1)]

    def stride_speeds(self, t0: float, t1: float = np.inf) -> np.ndarray:
        """Mean speed of each stride (two consecutive steps) ending in (``t0``, ``t1``]."""
        _, end, speed = self.ctl.stride_times_and_speeds()
        return speed[(end > t0) & (end <= t1)]

    def cadence(self, t0: float) -> float:
        t = np.array(self.ctl.step_times)
        t = t[t > t0]
        return 60.0 * (len(t) - 1) / (t[-1] - t[0])

    @property
    def reserve_share(self) -> np.ndarray:
        return np.sqrt(self.reserve_sq / self.net_sq)


@pytest.fixture(scope="module")
def walk_1_0() -> Walk:
    w = Walk(seed=0)
    w.start(1.0)
    w.run(lambda t: 1.0, 15.0)
    return w


def test_control_dt_is_a_multiple_of_the_timestep():
    m = scene_model()
    ctl = WalkingController(m, np.random.default_rng(0))
    n = ctl.CONTROL_DT_S / m.opt.timestep
    assert n == pytest.approx(round(n)) and round(n) >= 1
    m.opt.timestep = 0.0015
    with pytest.raises(ValueError):
        WalkingController(m, np.random.default_rng(0))


def test_output_maps_onto_the_walker_actuators():
    m = scene_model()
    d = mujoco.MjData(m)
    ctl = WalkingController(m, np.random.default_rng(0))
    ctl.initial_state(m, d, 1.0)
    mujoco.mj_forward(m, d)
    out = ctl.compute(m, d, 1.0)
    assert out.excitation.shape == (18,) and out.reserve_torque.shape == (6,)
    assert np.all((out.excitation >= 0) & (out.excitation <= 1))
    ctrl = out.to_ctrl(m)
    for i, n in enumerate(models.MUSCLE_NAMES):
        assert ctrl[m.actuator(n).id] == out.excitation[i]
    for j, n in enumerate(models.RESERVE_NAMES):
        gear = m.actuator(n).gear[0]
        assert ctrl[m.actuator(n).id] * gear == pytest.approx(out.reserve_torque[j])
    # the controller wrote nothing into data
    assert np.all(d.ctrl == 0)


def test_walks_15_s_at_1_0_without_falling(walk_1_0):
    w = walk_1_0
    assert w.fell_at is None, f"fell at {w.fell_at} s"
    assert w.min_z > 0.6 * models.STANDING_PELVIS_HEIGHT_M


def test_speed_tracks_command_at_1_0(walk_1_0):
    v = walk_1_0.stride_speeds(5.0)
    assert len(v) >= 8
    # issue 2: every stride's mean speed within +-5 % of the command
    assert np.all(np.abs(v - 1.0) <= 0.05), v
    assert abs(v.mean() - 1.0) < 0.02


def test_reserves_are_small_at_1_0(walk_1_0):
    share = walk_1_0.reserve_share
    assert np.all(share <= 0.10), dict(zip(models.JOINT_NAMES, share.round(3)))


def test_speed_change_1_0_to_1_4_without_falling():
    w = Walk(seed=1)
    w.start(1.0)
    w.run(lambda t: 1.0 if t < 3.0 else 1.4, 18.0)
    assert w.fell_at is None, f"fell at {w.fell_at} s"
    v = w.stride_speeds(13.0)  # from 10 s after the change (issue 2)
    assert len(v) >= 4
    assert np.all(np.abs(v - 1.4) <= 0.05 * 1.4), v


def test_same_seed_same_trajectory_and_variability_is_seeded():
    def trace(seed, var):
        w = Walk(seed=seed, step_variability=var)
        w.start(1.0)
        w.run(lambda t: 1.0, 2.5)
        return w.data.qpos.copy()
    a, b = trace(3, 0.02), trace(3, 0.02)
    assert np.array_equal(a, b)
    c = trace(4, 0.02)
    assert not np.array_equal(a, c)


def _grf_peaks(load: np.ndarray) -> np.ndarray:
    """(first, second) vertical GRF peak of each complete stance, in body weights."""
    bw = models.BODY_MASS_KG * G
    out = []
    for leg in range(2):
        on = load[:, leg] > 20.0
        edges = np.flatnonzero(np.diff(on.astype(int)))
        for a, b in zip(edges[:-1], edges[1:]):
            if on[a + 1] and b - a > 30:
                f = load[a + 1:b + 1, leg] / bw
                h = len(f) // 2
                out.append((f[:h].max(), f[h:].max()))
    return np.array(out)


@pytest.mark.parametrize("speed,lo,hi", [(1.0, 90, 125), (1.5, 105, 140)])
def test_gait_quality_targets(speed, lo, hi):
    """Issue 2: cadence band per speed, stance fraction 0.55-0.70, two vertical-GRF peaks per
    stance of 0.95-1.5 body weights, judged as issue 2 judges strides: from 10 s after the
    speed is reached (a start at 1.5 m/s speeds up from 1.0 m/s for about 7 s). Over 2-12 s,
    the speed-up included, the first peak at 1.5 m/s averages 1.50 BW (1.45 from 17 s; session
    38)."""
    settled_s = 17.0  # 10 s after the start's speed-up (about 7 s to 1.5 m/s)
    w = Walk(seed=0)
    w.start(speed)
    w.run(lambda t: speed, settled_s + 10.0, measure_from_s=settled_s)
    assert w.fell_at is None
    cad = w.cadence(settled_s)
    load = np.array(w.load)
    stance = (load > 20.0).mean(axis=0)  # fraction of time each foot is loaded
    peaks = _grf_peaks(load).mean(axis=0)
    assert lo <= cad <= hi, f"cadence {cad:.0f} steps/min (target {lo}-{hi})"
    assert np.all((0.55 <= stance) & (stance <= 0.70)), f"stance fraction {stance.round(2)}"
    assert np.all((0.95 <= peaks) & (peaks <= 1.5)), f"GRF peaks {peaks.round(2)} BW (0.95-1.5)"


@pytest.mark.parametrize("speed", [1.0, 1.5])
def test_soleus_fires_in_mid_to_late_stance_not_at_heel_strike(speed):
    """Perry & Burnfield (2010): soleus activity rises through mid stance and peaks in terminal
    stance (~40-50 % of the gait cycle, i.e. past 65 % of a stance of 60 % of the cycle).
    Measured at seed 0 (session 38): 82 % of stance at 1.0 m/s, 84 % at 1.5 m/s (55 % with the
    1.5 row before session 22, which this test fails)."""
    w = Walk(seed=0)
    w.start(speed)
    w.run(lambda t: speed, 10.0)
    assert w.fell_at is None
    load = np.array(w.load)[:, 0]
    sol = np.array(w.sol_act)
    on = load > 20.0
    starts = np.flatnonzero(np.diff(on.astype(int)) == 1) + 1
    ends = np.flatnonzero(np.diff(on.astype(int)) == -1) + 1
    peaks = []
    for a in starts:
        b = ends[ends > a]
        if len(b) and b[0] - a > 30:
            peaks.append(np.argmax(sol[a:b[0]]) / (b[0] - a))
    assert len(peaks) >= 4
    share = float(np.median(peaks))
    assert share >= 0.65, f"soleus activation peaks at {share:.0%} of stance (terminal stance)"


def test_steps_1_0_1_5_1_0_for_65_s():
    """Issue 2 priority (a): walk at 1.0 and 1.5 m/s and through step changes between them,
    with every stride within +-5 % of the command from 10 s after each change."""
    w = Walk(seed=2)
    w.start(1.0)
    prof = lambda t: 1.0 if t < 20.0 else 1.5 if t < 45.0 else 1.0  # noqa: E731
    w.run(prof, 65.0)
    assert w.fell_at is None, f"fell at {w.fell_at} s"
    for t0, t1, v in ((3.0, 20.0, 1.0), (30.0, 45.0, 1.5), (55.0, 65.0, 1.0)):
        s = w.stride_speeds(t0, t1)
        assert len(s) >= 6
        assert np.all(np.abs(s / v - 1.0) <= 0.05), (v, s.round(3))


@pytest.mark.parametrize("speed,seed,duration,min_strides", [
    (1.5, 1, 130.0, 250), (1.4, 2, 40.0, 60), (1.4, 16, 40.0, 60), (1.4, 18, 40.0, 60),
    (1.2, 17, 50.0, 75), (1.2, 18, 50.0, 75), (1.7, 4, 40.0, 30), (1.8, 6, 40.0, 28),
    (0.8, 19, 60.0, 80), (0.8, 23, 60.0, 80)])
def test_every_stride_within_5_percent_in_steady_walks(speed, seed, duration, min_strides):
    """Issue 2: no fall and every stride within +-5 % of the command from 10 s, at the scenarios'
    foot-placement noise (0.005 rad). Each case failed with the table before session 23: at
    1.5 m/s (cv 0.367) seed 1 had a stride at 0.926 of the command at 122.5 s; at 1.4 m/s (the
    1.4 row a copy of the 1.2 row; 8 of 24 seeds fell within 300 s) seeds 2, 16 and 18 fell at
    about 33, 29 and 22 s. At 1.2 m/s (the 1.2 row before session 24) seeds 17 and 18 had
    strides at 0.869 and 0.861 of the command within 50 s. Above 1.6 m/s, on session 16's 1.62
    row (before session 25), 1.7-m/s seed 4 had 8 strides off (worst 0.895) and 1.8-m/s seed 6
    two (worst 1.062) within 40 s. At 0.8 m/s (the 0.8 row before session 25) seeds 19 and 23
    had two strides off each within 60 s (worst 0.940 and 1.066)."""
    w = Walk(seed=seed, step_variability=0.005)
    w.start(speed)
    w.run(lambda t: speed, duration, measure_from_s=duration)
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    s = w.stride_speeds(10.0)
    assert len(s) > min_strides
    worst = s[np.argmax(np.abs(s - speed))] / speed
    assert np.all(np.abs(s / speed - 1.0) <= 0.05), f"worst stride {worst:.3f} of the command"


def test_a_start_at_1_3_speeds_up_from_1_0_without_overshoot():
    """``initial_state`` at a 1.3-m/s command starts at ``START_SPEED_MAX_M_S`` and speeds up.
    Started at 1.3 m/s, seed 1 overshot to 1.68 m/s and fell at 6.5 s (walker tuning log, "Starts")."""
    from esc_testbed.controllers.walking import START_SPEED_MAX_M_S
    w = Walk(seed=1, step_variability=0.005)
    w.start(1.3)
    assert w.data.qvel[w.ctl.root_d[0]] == START_SPEED_MAX_M_S == w.ctl.v_ref
    w.run(lambda t: 1.3, 20.0, measure_from_s=20.0)
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    assert max(w.ctl.step_speeds) < 1.3 * 1.05
    s = w.stride_speeds(10.0)
    assert len(s) > 15 and np.all(np.abs(s / 1.3 - 1.0) <= 0.05), s.round(3)


def test_walks_1_5_at_one_and_a_half_times_the_default_noise():
    """``walker.step_variability`` 0.0075 rad for 100 s at 1.5 m/s. Seed 19 fell at about 87 s
    with the 1.5 row's velocity gain before session 23 (3 of 24 seeds fell in 300 s, none now)."""
    w = Walk(seed=19, step_variability=0.0075)
    w.start(1.5)
    w.run(lambda t: 1.5, 100.0, measure_from_s=100.0)
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"


def test_unseen_profile_through_the_middle_speeds():
    """Issue 2 acceptance on profiles that were not tuned for: 1.0 -> 1.55 m/s (2 s ramp), then a
    step down to 1.27 m/s, where the interpolated table rows are weakest."""
    w = Walk(seed=1)
    w.start(1.0)
    prof = lambda t: (1.0 + 0.55 * min(t / 2.0, 1.0)) if t < 35.7 else 1.27  # noqa: E731
    w.run(prof, 60.0)
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s ({w.fell_at - 35.7:.1f} s after the step)"
    s = w.stride_speeds(45.7)
    assert np.all(np.abs(s / 1.27 - 1.0) <= 0.05), s.round(3)


def test_step_between_the_prosthesis_paper_speeds():
    """1.34 -> 0.89 m/s (prosthesis paper App. B): the old table's blend at 1.34 m/s fell within
    9 s for every seed; strides within +-5 % from 10 s after the start and after the step."""
    w = Walk(seed=0)
    w.start(1.34)
    w.run(lambda t: 1.34 if t < 20.0 else 0.89, 38.0)  # noqa: E731
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    for t0, t1, v in ((10.0, 20.0, 1.34), (30.0, 38.0, 0.89)):
        s = w.stride_speeds(t0, t1)
        assert len(s) >= 6
        assert np.all(np.abs(s / v - 1.0) <= 0.05), (v, s.round(3))


def test_gait_parameters_change_only_at_heel_strikes_while_slowing():
    """Per-step gait parameters while slowing: as the reference ramps 1.3 -> 1.0 m/s the
    controller's parameters move, but only on the ticks where a step begins."""
    w = Walk(seed=0)
    w.start(1.3)
    w.run(lambda t: 1.3, 10.0)  # the start's speed-up from START_SPEED_MAX_M_S to 1.3 m/s
    m, d, ctl = w.model, w.data, w.ctl
    assert w.fell_at is None and ctl.v_ref == pytest.approx(1.3)
    changes, strikes_at_changes, previous = 0, 0, ctl._params_speed
    while d.time < 14.0:
        steps_before = len(ctl.step_times)
        ctl.compute(m, d, 1.0).write(d.ctrl)
        mujoco.mj_step(m, d, nstep=w.n)
        if ctl._params_speed != previous and ctl.v_ref > 1.0:  # still slowing
            changes += 1
            strikes_at_changes += len(ctl.step_times) > steps_before
        previous = ctl._params_speed
    assert changes >= 5  # one per step of the 3-s ramp
    assert strikes_at_changes == changes
    assert ctl._params_speed == 1.0  # and the command's own parameters once it is reached


@pytest.mark.parametrize("start,end,seed", [(0.9, 1.45, 1), (0.8, 1.3, 4)])
def test_reference_speed_waits_for_a_walker_that_lags_a_speed_up(start, end, seed):
    """The reference speed follows a speed-up at its rate limit, but holds while it is more than
    REFERENCE_LEAD_M_S ahead of the last step's speed: a walker that lagged a speed-up by
    0.2-0.3 m/s got the 1.5-m/s row at 1.1-1.2 m/s and tripped (walker tuning log, "The reference
    waits for the walker"); these two battery cases fell so. Step at 6 s: the reference holds on
    some ticks, moves only from within the lead, reaches the command, and the walker follows it
    without a fall."""
    w = Walk(seed=seed, step_variability=0.005)
    w.start(start)
    m, d, ctl = w.model, w.data, w.ctl
    held, moved_from_beyond, reached_at = 0, 0, None
    while d.time < 22.0 and w.fell_at is None:
        before = ctl.v_ref
        lead = before - ctl.step_speeds[-1] if ctl.step_speeds else 0.0  # ahead of the last step
        command = start if d.time < 6.0 else end
        ctl.compute(m, d, command).write(d.ctrl)
        mujoco.mj_step(m, d, nstep=w.n)
        if command > before:
            held += ctl.v_ref == before
            moved_from_beyond += ctl.v_ref != before and lead > REFERENCE_LEAD_M_S
        if reached_at is None and abs(ctl.v_ref - end) < 1e-12:
            reached_at = float(d.time)
        if w.fallen():
            w.fell_at = float(d.time)
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    assert held > 0 and moved_from_beyond == 0
    assert reached_at is not None and reached_at > 6.0 + (end - start) / SPEED_RATE_M_S2
    assert np.all(np.abs(w.step_speeds(reached_at + 3.0) / end - 1.0) <= 0.1)


@pytest.mark.parametrize("ramp_terms", [True, False])
def test_ramp_terms_stop_the_overshoot_after_a_ramped_speed_up(ramp_terms, monkeypatch):
    """0.8 -> 1.5 m/s over 10 s (a case of benchmarks/ramps.py, seed 1027): with the speed
    integral alone the walker lags the ramp, the integral winds up past its steady value and the
    strides after the ramp are up to 7.3 % fast. With the ramp feedforward and the integral
    moved along the table's ``steady_speed_bias``, every stride from 10 s into the ramp is within
    +-5 % of its mean command (largest 1.027); without them one is not, so the test sees their
    effect. Over seeds 1024-1029 the largest is 1.015-1.027 with them and 1.041-1.073 without
    (5 above 1.05; session 39). The case was 0.9 -> 1.5 m/s, seed 1056 (7.8 % without them),
    before the 1.5 and 1.6 rows got their soft swing knee and more velocity feedback (session
    37); with those rows it gave 1.037 without them. The constant command before the ramp leaves
    both at rest."""
    if not ramp_terms:
        for name in ("RAMP_FEEDFORWARD_UP", "RAMP_FEEDFORWARD_DOWN", "RAMP_BIAS_SHARE"):
            monkeypatch.setattr(walking, name, 0.0)
    segments = [SpeedSegment(until=15.0, speed=0.8, ramp=0.0),
                SpeedSegment(until=40.0, speed=1.5, ramp=10.0)]
    w = Walk(seed=1027, step_variability=0.005)
    w.start(0.8)
    w.run(lambda t: commanded_speed(segments, t), 15.0)
    assert w.ctl.ramp_feedforward() == 0.0  # a constant command after the start
    w.run(lambda t: commanded_speed(segments, t), 40.0)
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    start, end, speed = w.ctl.stride_times_and_speeds()
    judged = start >= 25.0  # strides that begin 10 s into the ramp or later
    command = np.array([walking.mean_command(lambda t: commanded_speed(segments, t), t0, t1)
                        for t0, t1 in zip(start[judged], end[judged])])
    ratio = speed[judged] / command
    assert len(ratio) >= 30
    assert np.all(np.abs(ratio - 1.0) <= 0.05) == ramp_terms, ratio.round(3)


@pytest.mark.parametrize("release", [True, False])
def test_wind_up_release_stops_the_overshoot_after_a_step_up(release, monkeypatch):
    """0.8 -> 1.55 m/s stepped at 10 s, seed 17 (the unseen profiles' fast strides at 1.55-1.6
    m/s followed such steps): the reference rises at its rate limit, waiting for the lagging
    walker, and the speed integral winds past its steady value. With ``ARRIVAL_RELEASE_SHARE``
    every stride from 10 s after the step is within +-5 % of the command (largest 1.041);
    without it (0) the walker overshoots and one is not (1.053), so the test sees the release's
    effect. Since the 1.5 and 1.6 rows got more velocity feedback (session 37) the release
    matters less: over seeds 0-23 the largest is 1.016-1.041 with it and 1.021-1.054 without it
    (2 above 1.05, session 39; with the rows before session 37, 15 of seeds 0-15 were above, at
    1.049-1.084). Seed 7, this test's case before, now gives 1.021 with the release and 1.034
    without it; seed 5, its case before session 32's swing thigh bound, gave 1.022 and 1.021 in
    session 37."""
    if not release:
        monkeypatch.setattr(walking, "ARRIVAL_RELEASE_SHARE", 0.0)
    w = Walk(seed=17, step_variability=0.005)
    w.start(0.8)
    w.run(lambda t: 0.8 if t < 10.0 else 1.55, 35.0)
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    start, _, speed = w.ctl.stride_times_and_speeds()
    ratio = speed[start >= 20.0] / 1.55
    assert len(ratio) >= 25
    assert np.all(np.abs(ratio - 1.0) <= 0.05) == release, ratio.round(3)


def test_packaged_steady_speed_bias_is_what_steady_walks_measure():
    """The table's ``steady_speed_bias`` (what the ramps and the arrival of a speed-up move the
    integral along) is, in every row, the measurement of ``tune_walking --measure-steady-bias
    --variability 0.005``: a row re-tuned without re-measuring it fails here (the 1.5/1.6 row of
    session 38 was 0.023 rad off). The rows differ by tens of mrad."""
    from esc_testbed.controllers.gait_params import load_table
    from esc_testbed.controllers.tune_walking import measure_steady_bias
    table = load_table()
    measured = measure_steady_bias(table, 0.005, processes=min(os.cpu_count() or 1, 4))
    for speed in table.speeds:
        assert measured.at(speed).steady_speed_bias == pytest.approx(
            table.at(speed).steady_speed_bias, abs=1e-9), f"the {speed:g}-m/s row"
    assert table.at(0.8).steady_speed_bias - table.at(1.42).steady_speed_bias > 0.1


@pytest.mark.parametrize("start,end,seed", [(1.5, 1.0, 5), (1.6, 0.8, 6), (1.45, 1.0, 4),
                                            (1.15, 1.55, 0)])
def test_large_speed_steps_that_fell_with_a_soft_swing_knee(start, end, seed):
    """With one soft swing-knee PD (120 N m/rad) these fell: the knee was still flexed 35-65 deg
    at heel strike after a short step (and the start at 1.15 m/s fell within 3 s). Step at 6 s,
    strides within +-5 % from 10 s after the reference reaches the new speed, over at least
    4 s (4 strides at 0.8 m/s and 106 steps/min). The step to 1.55 m/s missed that on a few
    strides until session 14's lift-off guard (walker tuning log)."""
    w = Walk(seed=seed, step_variability=0.005)
    w.start(start)
    settled_s = 6.0 + abs(end - start) / SLOWING_RATE_M_S2 + 10.0
    w.run(lambda t: start if t < 6.0 else end, max(26.0, settled_s + 5.0))  # noqa: E731
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    s = w.stride_speeds(settled_s)
    assert len(s) >= 4
    assert np.all(np.abs(s / end - 1.0) <= 0.05), s.round(3)


def test_walks_the_top_of_issue_2s_range():
    """Issue 2: 0.8-1.8 m/s. 1.0 -> 1.8 m/s at 6 s, back to 1.0 m/s at 30 s, strides within
    +-5 % from 10 s after the reference reaches each speed. Until session 15 the table ended at
    1.6 m/s (walker tuning log, "Above the table"); since session 25 it has a 1.8 row ("The 1.7,
    1.8 and 1.9 rows")."""
    w = Walk(seed=3, step_variability=0.005)
    w.start(1.0)
    w.run(lambda t: 1.8 if 6.0 <= t < 30.0 else 1.0, 52.0)  # noqa: E731
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    fast_from = 6.0 + 0.8 / SPEED_RATE_M_S2 + 10.0
    slow_from = 30.0 + 0.8 / SLOWING_RATE_M_S2 + 10.0
    for t0, t1, v in ((fast_from, 30.0, 1.8), (slow_from, 52.0, 1.0)):
        s = w.stride_speeds(t0, t1)
        assert len(s) >= 3
        assert np.all(np.abs(s / v - 1.0) <= 0.05), (v, s.round(3))


def test_unseen_240_s_profile_of_ramps_and_steps():
    """The 240-s profile over 0.8-1.6 m/s (models/walker/TUNING_LOG.md) that fell at 222.3 s, 6.8 s
    after its 1.45 -> 0.9 step, with the soft swing knee."""
    profile = [SpeedSegment(until=u, speed=v, ramp=r) for u, v, r in
               [(20, 1.0, 0), (60, 1.6, 30), (90, 0.8, 20), (120, 1.3, 0), (150, 1.55, 0),
                (180, 1.15, 0), (210, 1.45, 10), (240, 0.9, 0)]]
    w = Walk(seed=7, step_variability=0.005)
    w.start(1.0)
    w.run(lambda t: commanded_speed(profile, t), 240.0)
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    s = w.stride_speeds(230.0)  # from 10 s after the last step
    assert np.all(np.abs(s / 0.9 - 1.0) <= 0.05), s.round(3)


def test_tuning_cost_charges_flexed_landings_and_strides_off_the_command(monkeypatch):
    """The tuning cost (``tune_walking.score``) is higher, all else equal, for landings on a knee
    flexed past ``HEEL_STRIKE_KNEE_FLEXION_MAX_RAD`` and for a stride outside issue 2's ±5 %
    band (synthetic rollouts: 20 steps of 0.5 s at a command of 1.0 m/s)."""
    from esc_testbed.controllers import tune_walking as tw

    def cost(landing_knee_rad: float, step_speeds: list[float]) -> float:
        r = tw.Rollout(time_s=10.0, step_times=list(np.arange(1, 21) * 0.5),
                       step_speeds=step_speeds, heel_strike_knee=[landing_knee_rad] * 20)
        return tw.score(r, lambda t: 1.0, 0.0, 10.0)

    steady = [1.0] * 20
    assert cost(-0.8, steady) - cost(-0.3, steady) == pytest.approx(
        tw.HEEL_STRIKE_KNEE_WEIGHT * (0.8 - tw.HEEL_STRIKE_KNEE_FLEXION_MAX_RAD))
    # two slow steps (8 % off each): back to back they make one stride 8 % off, apart none
    # (their strides are 4 % off); the per-step speed error is the same
    back_to_back = [1.0] * 9 + [0.92, 0.92] + [1.0] * 9
    apart = [1.0] * 5 + [0.92] + [1.0] * 8 + [0.92] + [1.0] * 5
    assert cost(-0.3, back_to_back) - cost(-0.3, apart) == pytest.approx(tw.STRIDE_WEIGHT / 19)
    # strides are the scenarios' (`stride_times_and_speeds`): a 0.9-s step at 0.93 m/s and a
    # 0.1-s one at 1.07 m/s make a stride 5.6 % slow, though their plain mean is on the command
    durations = [0.5] * 9 + [0.9, 0.1] + [0.5] * 9
    uneven = tw.Rollout(time_s=10.0, step_times=list(np.cumsum(durations)),
                        step_speeds=[1.0] * 9 + [0.93, 1.07] + [1.0] * 9)
    charged, one_stride = tw.score(uneven, lambda t: 1.0, 0.0, 10.0), tw.STRIDE_WEIGHT / 19
    monkeypatch.setattr(tw, "STRIDE_WEIGHT", 0.0)
    assert charged - tw.score(uneven, lambda t: 1.0, 0.0, 10.0) == pytest.approx(one_stride)


def test_tuning_cost_charges_a_crouched_stance_only_when_asked(monkeypatch):
    """``--loading-knee-weight``: the mean knee flexion over the first half of stance above
    ``LOADING_KNEE_FLEXION_MAX_RAD`` costs that weight per rad; at the default 0 the packaged
    rows' cost is unchanged."""
    from esc_testbed.controllers import tune_walking as tw

    r = tw.Rollout(time_s=10.0, step_times=list(np.arange(1, 21) * 0.5), step_speeds=[1.0] * 20,
                   loading_knee=[0.45] * 20)
    base = tw.score(r, lambda t: 1.0, 0.0, 10.0)
    monkeypatch.setattr(tw, "LOADING_KNEE_WEIGHT", 10.0)
    assert tw.score(r, lambda t: 1.0, 0.0, 10.0) - base == pytest.approx(
        10.0 * (0.45 - tw.LOADING_KNEE_FLEXION_MAX_RAD))
    walk = tw.rollout(scene_model(), WalkingController(scene_model(), np.random.default_rng(0)),
                      lambda t: 1.0, 8.0)
    flexion_deg = np.degrees(walk.loading_knee[2:])  # measured on a real walk: one per stance
    assert not walk.fell and len(flexion_deg) >= 8 and np.all((flexion_deg > 5) & (flexion_deg < 60))


def test_tuning_cost_charges_activation_peaks_outside_the_normative_windows(monkeypatch):
    """``--timing-weight``: each muscle's median activation peak costs that weight per share of
    the gait cycle it lies outside its nearest normative window (``gait_check``, cyclic), and
    ``--stride-sd-weight`` the SD of stride speed over the command; at the default 0 neither is
    charged. The peaks are measured per stride on a real walk."""
    from esc_testbed.controllers import tune_walking as tw
    from esc_testbed.models import MUSCLE_GROUPS

    inside = {"hip_flexors": 0.6, "glutei": 0.05, "hamstrings": 0.95, "rectus_femoris": 0.6,
              "vasti": 0.1, "biceps_femoris_short": 0.75, "gastrocnemius": 0.45, "soleus": 0.45,
              "tibialis_anterior": 0.99}
    peaks = np.array([inside[g] for g in MUSCLE_GROUPS])
    assert tw.timing_miss(peaks) == 0.0
    late_vasti = peaks.copy()
    late_vasti[MUSCLE_GROUPS.index("vasti")] = 0.96  # 0.09 before its window, across heel strike
    assert tw.timing_miss(late_vasti) == pytest.approx(0.09)

    speeds = [1.0, 1.02] * 10
    r = tw.Rollout(time_s=10.0, step_times=list(np.arange(1, 21) * 0.5), step_speeds=speeds,
                   activation_peaks=[late_vasti] * 20)
    base = tw.score(r, lambda t: 1.0, 0.0, 10.0)
    monkeypatch.setattr(tw, "TIMING_WEIGHT", 10.0)
    assert tw.score(r, lambda t: 1.0, 0.0, 10.0) - base == pytest.approx(0.9)
    monkeypatch.setattr(tw, "TIMING_WEIGHT", 0.0)
    monkeypatch.setattr(tw, "STRIDE_SD_WEIGHT", 100.0)
    # every stride (two steps) at 1.01: no SD to charge
    assert tw.score(r, lambda t: 1.0, 0.0, 10.0) - base == pytest.approx(0.0, abs=1e-9)
    r.step_speeds = [1.0, 1.0, 1.04, 1.04] * 5
    stride = 0.5 * (np.array(r.step_speeds[1:]) + np.array(r.step_speeds[:-1]))
    monkeypatch.setattr(tw, "STRIDE_SD_WEIGHT", 0.0)
    base = tw.score(r, lambda t: 1.0, 0.0, 10.0)
    monkeypatch.setattr(tw, "STRIDE_SD_WEIGHT", 100.0)
    assert tw.score(r, lambda t: 1.0, 0.0, 10.0) - base == pytest.approx(100.0 * np.std(stride))

    walk = tw.rollout(scene_model(), WalkingController(scene_model(), np.random.default_rng(0)),
                      lambda t: 1.0, 8.0)
    measured = np.array(walk.activation_peaks)
    assert not walk.fell and measured.shape[0] >= 8 and measured.shape[1] == len(MUSCLE_GROUPS)
    assert np.all((measured >= 0.0) & (measured < 1.0))


def test_tuning_ramp_cases_judge_each_stride_against_the_ramped_command(monkeypatch):
    """``--cases FROM>TO/RAMP``: a ramp of the command, scored from 10 s after it began against
    the mean command over each stride (issue 2's judgement). Strides that follow a steep ramp
    exactly are not charged as off, though each ends 0.1 m/s below the command at its end; a
    real ramp walks and is scored without a fall."""
    import argparse
    from esc_testbed.controllers import tune_walking as tw

    assert tw.Case.parse("1.0>1.5/10") == tw.Case(1.5, 1.0, 10.0)
    assert tw.Case.parse("1.0>1.5") == tw.Case(1.5, 1.0) and tw.Case.parse("1.5") == tw.Case(1.5)
    for bad in ("1.0>1.5/0", "1.5/10", "1.0>x", "1.0>1.5/a"):
        with pytest.raises(argparse.ArgumentTypeError, match="FROM>TO/RAMP"):
            tw.Case.parse(bad)

    ramp = lambda t: 1.0 + 0.2 * t  # noqa: E731  (m/s; 0.1 m/s over a 0.5-s step)
    ends = np.arange(1, 21) * 0.5
    r = tw.Rollout(time_s=10.0, step_times=list(ends), step_speeds=list(ramp(ends - 0.25)))
    charged = tw.score(r, ramp, 0.0, 10.0)
    monkeypatch.setattr(tw, "STRIDE_WEIGHT", 0.0)
    assert charged == pytest.approx(tw.score(r, ramp, 0.0, 10.0))

    c, walk = tw.cost(scene_model(), tw.load_table(), 1.0, duration_s=8.0, from_speed=0.8,
                      variability=0.005, step_at_s=1.0, ramp_s=3.0)
    assert not walk.fell and walk.time_s >= 1.0 + 3.0 + tw.RAMP_WALK_AFTER_S - 1e-6
    assert c < 100.0  # no fall, no stall: what is left is gait quality


@pytest.mark.parametrize("text, message", [
    ("preswing_knee_share=1:1", "LO must be below HI"),
    ("preswing_knee_share=0.1:0.5", "must lie within preswing_knee_share's range 0.2:1"),
    ("knee=0:1", "not a tuned parameter"),
    ("speed_gain=0.1", "expected NAME=LO:HI"),
])
def test_tuning_bound_option_names_what_is_wrong(text, message):
    """``tune_walking --bound`` rejects a bad range with a message that says what is wrong."""
    import argparse
    from esc_testbed.controllers import tune_walking as tw
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        tw._bound(text)


class _OneDraw:
    """Stands in for the controller's generator: every foot-placement draw is 0 but the
    ``k``-th, which is ``z`` (in SDs of the step variability)."""

    def __init__(self, k: int, z: float):
        self.calls, self.k, self.z = 0, k, z

    def standard_normal(self) -> float:
        self.calls += 1
        return self.z if self.calls == self.k else 0.0


@pytest.mark.parametrize("lean_feedback", [True, False])
def test_trunk_lean_feedback_holds_the_stride_after_a_far_foot_placement(lean_feedback,
                                                                          monkeypatch):
    """One foot-placement draw of +4 SD (0.02 rad) at 1.05 m/s, every other draw 0: the foot
    lands about 2 cm further ahead, and the COM slows as it vaults over the longer lever. With
    the rows' ``lean_speed_gain`` the slowest stride after it is 1.9 % slow; with the feedback
    off it is 4.7 % slow, so the test sees the feedback's effect."""
    if not lean_feedback:
        monkeypatch.setattr(WalkingController, "_lean_offset", lambda self, steady: 0.0)
    w = Walk(step_variability=0.005)
    w.ctl.rng = _OneDraw(k=30, z=4.0)
    w.start(1.05)
    w.run(lambda t: 1.05, 25.0)
    assert w.fell_at is None, f"fell at {w.fell_at:.1f} s"
    start, _, speed = w.ctl.stride_times_and_speeds()
    slowest = speed[start >= 10.0].min() / 1.05
    assert (slowest > 0.975) == lean_feedback, slowest


@pytest.mark.parametrize("bounded", [True, False])
def test_swing_thigh_bound_recovers_from_a_short_step(bounded):
    """One foot-placement draw of -8 SD (-0.08 rad at 0.01 rad of variability) at 1.40 m/s, every
    other draw 0: the foot lands short, the COM runs ahead of the next stance foot, and the
    COM-position feedback asks the swing thigh for more and more flexion. With the rows'
    ``swing_thigh_max`` the walker takes the next steps and walks on; with the bound removed it
    falls about 4 s later, so the test sees the bound's effect."""
    w = Walk(step_variability=0.01)
    if not bounded:
        w.ctl.table = w.ctl.table.with_column("swing_thigh_max", 0.0)
    w.ctl.rng = _OneDraw(k=30, z=-8.0)
    w.start(1.40)
    w.run(lambda t: 1.40, 25.0)
    assert (w.fell_at is None) == bounded, w.fell_at

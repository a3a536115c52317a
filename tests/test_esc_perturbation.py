"""PerturbationESC (paper 001 eqs. (12)-(14)) on analytic maps scaled to the knee-ankle prosthesis.

Device map (paper 001): the quasi-steady tracking error is ``||Kp^-1 R||`` (eq. (40)), so
``J_err = (C/Kp)^2`` with ``C`` fitted to the fast-walking fixed-gain data of eq. (53) (knee
12.26 deg at Kp 1.8 and 6.17 deg at Kp 5; ankle 0.27 deg at 8 and 0.19 deg at 14), and the
objective is eq. (16) with the barrier eq. (15) at the stability limits Kp_bar = 7 (knee) and 17
(ankle) and the J_err scaling 0.01 (knee) and 1 (ankle) of §III-B. ESC time is in seconds; the
measured settling times are given in each test, the asserted limits leave margin.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from esc_testbed.esc import JointObjective, PerturbationESC
from esc_testbed.esc.objectives import PAPER001_ERR_SCALE_ANKLE, PAPER001_ERR_SCALE_KNEE
from esc_testbed.esc.perturbation import (
    PAPER001_ANKLE,
    PAPER001_KNEE,
    PAPER001_KP_ANKLE_RANGE,
    PAPER001_KP_KNEE_RANGE,
)

DT = 0.1  # s between tells (the paper ran at 1 kHz; 10 Hz is 50 samples per 0.2 Hz dither period)
C_KNEE_DEG = float(np.sqrt(12.26 * 1.8 * 6.17 * 5.0))  # geometric mean of the two fits, ~26 deg
C_ANKLE_DEG = float(np.sqrt(0.27 * 8.0 * 0.19 * 14.0))  # ~2.4 deg
W_ERR_KNEE, W_ERR_ANKLE = 0.3, 0.5  # paper 001 Figs. 7a-b
KNEE = JointObjective(PAPER001_KP_KNEE_RANGE[1], W_ERR_KNEE, PAPER001_ERR_SCALE_KNEE)
ANKLE = JointObjective(PAPER001_KP_ANKLE_RANGE[1], W_ERR_ANKLE, PAPER001_ERR_SCALE_ANKLE)
BOUNDS = [PAPER001_KP_KNEE_RANGE, PAPER001_KP_ANKLE_RANGE]


def joint_objectives(kp: np.ndarray, speed_gain: float = 1.0) -> np.ndarray:
    """(J_knee, J_ankle); ``speed_gain`` scales the tracking error (it grows with speed, §III-B)."""
    return np.array([
        KNEE((speed_gain * C_KNEE_DEG / kp[0]) ** 2, kp[0]),
        ANKLE((speed_gain * C_ANKLE_DEG / kp[1]) ** 2, kp[1]),
    ])


def optimum(speed_gain: float = 1.0) -> np.ndarray:
    knee = minimize_scalar(lambda x: KNEE((speed_gain * C_KNEE_DEG / x) ** 2, x), bounds=(1.6, 6.999), method="bounded")
    ankle = minimize_scalar(lambda x: ANKLE((speed_gain * C_ANKLE_DEG / x) ** 2, x), bounds=(4.0, 16.999), method="bounded")
    return np.array([knee.x, ankle.x])


def table1_esc(theta0) -> PerturbationESC:
    return PerturbationESC(
        theta0,
        a=[PAPER001_KNEE["a"], PAPER001_ANKLE["a"]],
        omega=[PAPER001_KNEE["omega"], PAPER001_ANKLE["omega"]],
        k=[PAPER001_KNEE["k"], PAPER001_ANKLE["k"]],
        omega_h=[PAPER001_KNEE["omega_h"], PAPER001_ANKLE["omega_h"]],
        omega_l=[PAPER001_KNEE["omega_l"], PAPER001_ANKLE["omega_l"]],
        dt=DT,
        bounds=BOUNDS,
    )


def settle_time(times: np.ndarray, trace: np.ndarray, target: np.ndarray, tol: np.ndarray) -> float | None:
    """Time after which every parameter stays within ``tol`` of ``target`` (None: never)."""
    bad = np.nonzero(np.any(np.abs(trace - target) > tol, axis=1))[0]
    if bad.size == 0:
        return float(times[0])
    return None if bad[-1] + 1 >= len(times) else float(times[bad[-1] + 1])


def run(esc: PerturbationESC, duration: float, speed_gain=lambda t: 1.0, noise_cv: float = 0.0,
        noise_period: float = 1.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    n = int(round(duration / DT))
    times, thetas, applied = np.arange(n) * DT, np.empty((n, esc.theta.size)), np.empty((n, esc.theta.size))
    held = np.zeros(esc.theta.size)
    per = int(round(noise_period / DT))
    for i in range(n):
        p = esc.ask()
        J = joint_objectives(p, speed_gain(times[i]))
        if noise_cv:
            if i % per == 0:  # one noise sample per gait cycle, held while the cycle lasts
                held = rng.standard_normal(J.size)
            J = J * (1.0 + noise_cv * held)
        esc.tell(J)
        thetas[i], applied[i] = esc.theta, p
    return times, thetas, applied


TOL = np.array([0.15, 0.3])  # Kp units: knee, ankle


def test_table1_parameters_converge_from_the_papers_two_starts_to_the_same_gains():
    # Paper 001 Fig. 7a-b: starts (2.3, 7) and (3.8, 13), weights 0.3 / 0.5, one objective per joint.
    # Measured: settled after 274 s and 92 s; final gains agree within 0.02 (the ankle's a = 1 dither
    # biases it by 0.04 below the optimum 10.91: the map is not symmetric).
    target = optimum()
    finals = []
    for theta0 in ((2.3, 7.0), (3.8, 13.0)):
        times, thetas, _ = run(table1_esc(theta0), 500.0)
        t_settle = settle_time(times, thetas, target, TOL)
        assert t_settle is not None and t_settle <= 400.0, t_settle
        finals.append(thetas[-200:].mean(axis=0))
    assert np.all(np.abs(finals[0] - finals[1]) < 0.05)
    assert np.all(np.abs(np.mean(finals, axis=0) - target) < TOL / 2)


def test_table1_parameters_track_a_speed_change():
    # The tracking error grows with speed (paper 001 Fig. 6b): at t = 300 s it rises by 30 %, the
    # optimum gains rise (knee 4.12 -> 4.41, ankle 10.91 -> 11.57). Measured: re-settled in 92 s.
    before, after = optimum(1.0), optimum(1.3)
    assert np.all(after > before)
    times, thetas, _ = run(table1_esc((3.0, 7.0)), 600.0, speed_gain=lambda t: 1.0 if t < 300.0 else 1.3)
    late = times >= 300.0
    t_settle = settle_time(times[late], thetas[late], after, TOL)
    assert t_settle is not None and t_settle - 300.0 <= 250.0, t_settle


def test_averaged_drift_matches_eq46_within_20_percent():
    # Small dither and gain, linear map J = s*theta: d(theta)/dt = (k*a^2/2)*J' (eq. (46)); with
    # the HPF corner a decade below the dither the filters change it by ~1 %. (With k = -40 the
    # ripple of theta at the dither frequency becomes as large as the dither and the drift drops
    # to a sixth: averaging needs the loop slow against the dither.)
    slope, a, k, omega = 2.0, 0.05, -2.0, 2 * np.pi * 0.2
    esc = PerturbationESC(0.0, a=a, omega=omega, k=k, omega_h=omega / 10, omega_l=omega / 10, dt=0.02)
    period_steps = int(round(2 * np.pi / omega / 0.02))
    for _ in range(period_steps * 10):  # LPF transient (time constant 8 s)
        esc.tell(slope * esc.ask()[0])
    start, n = esc.theta[0], period_steps * 20
    for _ in range(n):
        esc.tell(slope * esc.ask()[0])
    drift = (esc.theta[0] - start) / (n * 0.02)
    assert drift == pytest.approx(k * a**2 / 2 * slope, rel=0.2)
    assert drift == pytest.approx(esc.averaged_rate[0] * slope, rel=0.05)


def test_converges_under_objective_noise_of_paper000_table2_size():
    # 3.75 % coefficient of variation per objective sample (paper 000 Table II, see
    # test_esc_discrete), one sample per 1-s gait cycle. Measured: mean of the last 200 s within
    # 0.025 (knee) and 0.007 (ankle) of the optimum, sd 0.04 and 0.10.
    target = optimum()
    for seed in (0, 1):
        times, thetas, _ = run(table1_esc((2.3, 7.0)), 600.0, noise_cv=0.0375, seed=seed)
        late = thetas[times >= 400.0]
        assert np.all(np.abs(late.mean(axis=0) - target) < TOL), late.mean(axis=0)
        assert np.all(late.std(axis=0) < TOL)


def test_bounds_hold_at_every_iteration_and_theta_does_not_wind_up():
    # Quadratic with its minimum outside the knee range for 200 s, then inside.
    esc = PerturbationESC(5.0, a=0.2, omega=2 * np.pi * 0.2, k=-5.0, omega_h=2 * np.pi * 0.1,
                          omega_l=2 * np.pi * 0.05, dt=DT, bounds=PAPER001_KP_KNEE_RANGE)
    lo, hi = PAPER001_KP_KNEE_RANGE
    thetas, applied = [], []
    for i in range(4000):
        x_opt = 9.0 if i * DT < 200.0 else 5.0
        p = esc.ask()
        esc.tell((p[0] - x_opt) ** 2)
        thetas.append(esc.theta[0])
        applied.append(p[0])
    thetas, applied = np.array(thetas), np.array(applied)
    assert np.all(applied >= lo) and np.all(applied <= hi)
    assert np.all(thetas >= lo) and np.all(thetas <= hi)
    assert thetas[1900:2000].mean() > hi - 0.05
    back = np.nonzero(np.abs(thetas[2000:] - 5.0) > 0.1)[0]
    assert back.size and back[-1] * DT <= 60.0, back[-1] * DT  # measured: 22.5 s


def test_two_parameters_with_distinct_frequencies_converge_on_a_coupled_map():
    # One shared objective J = (x - x*)^T Q (x - x*), coupled; dithers at 0.2 Hz and 0.32 Hz.
    Q = np.array([[1.0, 0.5], [0.5, 2.0]])
    x_opt = np.array([4.0, 10.0])
    esc = PerturbationESC([3.0, 12.0], a=[0.2, 0.3], omega=2 * np.pi * np.array([0.2, 0.32]), k=-1.0,
                          omega_h=2 * np.pi * 0.05, omega_l=2 * np.pi * 0.03, dt=DT)
    thetas = []
    for _ in range(3000):
        d = esc.ask() - x_opt
        esc.tell(float(d @ Q @ d))
        thetas.append(esc.theta)
    thetas = np.array(thetas)
    times = np.arange(len(thetas)) * DT
    t_settle = settle_time(times, thetas, x_opt, np.array([0.1, 0.1]))
    assert t_settle is not None and t_settle <= 150.0, t_settle  # measured: 67.8 s


def test_scalar_objective_is_shared_by_every_loop():
    a = table1_esc((3.0, 9.0))
    b = table1_esc((3.0, 9.0))
    for i in range(200):
        J = float(np.sin(0.01 * i))
        a.ask(), b.ask()
        a.tell(J)
        b.tell([J, J])
    np.testing.assert_array_equal(a.theta, b.theta)


def test_filter_corners_hold_for_any_dt():
    # Exact (ZOH) discretisation: halving dt leaves the trajectory at common times almost unchanged.
    traces = []
    for dt in (0.1, 0.05):
        esc = PerturbationESC(3.0, a=0.2, omega=2 * np.pi * 0.2, k=-5.0, omega_h=2 * np.pi * 0.1,
                              omega_l=2 * np.pi * 0.05, dt=dt)
        out = []
        for i in range(int(round(200 / dt))):
            p = esc.ask()
            esc.tell(float((p[0] - 4.0) ** 2))
            if abs((i + 1) * dt % 10.0) < 1e-9 or abs((i + 1) * dt % 10.0 - 10.0) < 1e-9:
                out.append(esc.theta[0])
        traces.append(np.array(out))
    np.testing.assert_allclose(traces[0], traces[1], atol=0.05)


def test_tracks_an_optimum_moving_at_a_constant_rate():
    # Optimum drifting 0.005 Kp/s; averaged rate k*a^2/2*J'' = 0.2 /s gives a lag of ~0.025.
    # Measured: mean lag 0.030, largest error 0.032 after the first 50 s.
    esc = PerturbationESC(3.0, a=0.2, omega=2 * np.pi * 0.2, k=-5.0, omega_h=2 * np.pi * 0.1,
                          omega_l=2 * np.pi * 0.05, dt=DT)
    err = []
    for n in range(3000):
        x_opt = 3.0 + 0.005 * n * DT
        p = esc.ask()
        esc.tell(float((p[0] - x_opt) ** 2))
        err.append(esc.theta[0] - x_opt)
    err = np.array(err[500:])
    assert -0.06 < err.mean() < 0.0
    assert np.abs(err).max() < 0.08

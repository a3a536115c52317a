"""DiscreteESC (paper 000 eqs. (6)-(7)) on analytic maps scaled to the ankle exoskeleton.

The lever arm is in cm (travel 17-25 cm, 8500 positions = 0.001 cm; paper 000 §II-B), the
optimum 23 cm at slow walking and 22 cm at fast walking (paper 000 §V-A, Fig. 6). Iteration
counts measured with the seeds below are given in each test; the asserted limits leave margin.
"""

from __future__ import annotations

import numpy as np
import pytest

from esc_testbed.esc import DiscreteESC
from esc_testbed.esc.discrete import PAPER000_A, PAPER000_GAMMA, PAPER000_H, PAPER000_OMEGA

LEVER_BOUNDS_CM = (17.0, 25.0)  # paper 000 §II-B
LEVER_QUANTUM_CM = 8.5 / 8500  # 85 mm travel over 8500 positions (paper 000 §II-B)
L_OPT_SLOW_CM = 23.0  # paper 000 §V-A (Fig. 6a)
L_OPT_FAST_CM = 22.0  # paper 000 §V-A (Fig. 6b)
# EMG area per ESC iteration (3 gait cycles); its scale is not given in paper 000. With the paper's
# gains (a = 2, gamma = -10) the loop is stable for curvatures up to ~0.005 per cm^2 (measured
# with this implementation: 0.01 diverges), so the device map uses 0.004 per cm^2.
J_OPT = 30.0
CURVATURE_PAPER_GAINS = 0.004


def settled_at(trace: np.ndarray, target: float | np.ndarray, tol: float) -> int | None:
    """First index after which every sample stays within ``tol`` of ``target`` (None: never)."""
    err = np.abs(np.asarray(trace) - target)
    bad = np.nonzero(err.reshape(len(err), -1).max(axis=1) > tol)[0]
    if bad.size == 0:
        return 0
    return None if bad[-1] + 1 >= len(err) else int(bad[-1] + 1)


def run(esc: DiscreteESC, optimum, n: int, curvature: float, sigma: float = 0.0, seed: int = 0):
    """Drive ``esc`` on ``J = J_OPT + curvature*|p - optimum(k)|^2 + noise``; return theta, positions."""
    rng = np.random.default_rng(seed)
    thetas, positions = [], []
    for k in range(n):
        p = esc.ask()
        J = J_OPT + curvature * float(np.sum((p - optimum(k)) ** 2)) + sigma * rng.standard_normal()
        esc.tell(J)
        thetas.append(esc.theta)
        positions.append(p)
    return np.array(thetas), np.array(positions)


def paper_esc(theta0: float, **kw) -> DiscreteESC:
    return DiscreteESC(
        theta0, PAPER000_A, PAPER000_GAMMA, PAPER000_OMEGA, PAPER000_H,
        bounds=LEVER_BOUNDS_CM, quantum=LEVER_QUANTUM_CM, **kw,
    )


def test_paper000_parameters_converge_from_two_starts_and_track_a_speed_change():
    # Measured: settled within 0.3 cm of 23 cm after 383 (from 19 cm) and 411 (from 25 cm)
    # iterations; after the optimum jumps to 22 cm, within 0.3 cm after 214 more iterations.
    def optimum(k):
        return L_OPT_SLOW_CM if k < 1200 else L_OPT_FAST_CM

    finals = []
    for theta0 in (19.0, 25.0):
        theta, _ = run(paper_esc(theta0), optimum, 2400, CURVATURE_PAPER_GAINS)
        first = settled_at(theta[:1200, 0], L_OPT_SLOW_CM, 0.3)
        assert first is not None and first <= 500, first
        second = settled_at(theta[1200:, 0], L_OPT_FAST_CM, 0.3)
        assert second is not None and second <= 300, second
        finals.append(theta[1100:1200, 0].mean())
    assert abs(finals[0] - finals[1]) < 0.05  # same optimum from both sides (convex map)
    assert abs(np.mean(finals) - L_OPT_SLOW_CM) < 0.1


def test_conventional_structure_converges_with_the_same_gain_magnitude():
    # Choi et al. (2002) form: integrator inside the ESC. Measured: settled within 0.3 cm after
    # 960 iterations from 19 cm (slower: its averaged gain is about half the stepper form's).
    esc = paper_esc(19.0, structure="conventional")
    assert esc.averaged_gain[0] < 0
    assert abs(esc.averaged_gain[0]) < abs(paper_esc(19.0).averaged_gain[0])
    theta, _ = run(esc, lambda k: L_OPT_SLOW_CM, 1400, CURVATURE_PAPER_GAINS)
    first = settled_at(theta[:, 0], L_OPT_SLOW_CM, 0.3)
    assert first is not None and first <= 1200, first


def test_stepper_is_told_changes_equal_to_gradient_step_plus_dither():
    # Paper 000 Fig. 4: the commanded change is dtheta(k-1) + d1(k), d1(k) = -a*omega*sin(omega*k).
    esc = DiscreteESC(20.0, a=1.0, gamma=-2.0, omega=0.55, h=0.5)
    prev_dtheta = 0.0
    rng = np.random.default_rng(3)
    for k in range(40):
        esc.ask()
        change = esc.state["change"][0]
        if k > 0:
            expected = prev_dtheta - 1.0 * 0.55 * np.sin(0.55 * k)
            assert change == pytest.approx(expected, abs=1e-12)
        esc.tell(rng.normal())
        prev_dtheta = esc.state["delta_theta"][0]


def test_averaged_drift_matches_averaged_gain_within_20_percent():
    # Small dither, small gain, linear map J = s*theta: the mean change of theta per iteration
    # over whole dither periods is G*J' with G = averaged_gain (discrete analogue of paper 001
    # eq. (46), k*a^2/2 -> G).
    slope = 0.5
    for structure, phase in [("stepper", 0.0), ("conventional", 0.0), ("stepper", "hpf"),
                             ("conventional", "hpf"), ("stepper", 0.6)]:
        esc = DiscreteESC(0.0, a=0.1, gamma=-0.5, omega=2 * np.pi / 16, h=0.5, structure=structure,
                          demodulation_phase=phase)
        for _ in range(16 * 4):  # filter transient
            esc.tell(slope * esc.ask()[0])
        start = esc.theta[0]
        n = 16 * 20
        for _ in range(n):
            esc.tell(slope * esc.ask()[0])
        drift = (esc.theta[0] - start) / n
        predicted = esc.averaged_gain[0] * slope
        assert drift == pytest.approx(predicted, rel=0.2), (structure, phase, drift, predicted)


def test_converges_under_emg_noise_of_paper000_table2_size():
    # Noise: Table II per-cycle variance 0.42 at the slow optimum (23 cm) -> sd 0.65 per cycle; with
    # an EMG area of ~10 per cycle (assumed: the paper gives no axis values) that is a 6.5 %
    # coefficient of variation per cycle, 3.75 % per 3-cycle iteration. Map normalised to 1 at the
    # optimum, +20 % at 2 cm away (the paper's 26 % / 7 % EMG change for a 1 cm move, §IV-B).
    # Gains reduced from the paper's for this steeper map (stability: curvature*|gamma|*a^2 small).
    cv_iter = 0.065 / np.sqrt(3.0)
    kappa = 0.05
    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        esc = DiscreteESC(19.0, a=2.0, gamma=-0.5, omega=PAPER000_OMEGA, h=PAPER000_H,
                          bounds=LEVER_BOUNDS_CM, quantum=LEVER_QUANTUM_CM)
        thetas = []
        for _ in range(2000):
            p = esc.ask()[0]
            esc.tell(1.0 + kappa * (p - L_OPT_SLOW_CM) ** 2 + cv_iter * rng.standard_normal())
            thetas.append(esc.theta[0])
        thetas = np.array(thetas)
        # Measured (seed 0): mean of iterations 1000-2000 within 0.1 cm of 23, sd 0.15 cm.
        assert abs(thetas[1000:].mean() - L_OPT_SLOW_CM) < 0.3
        assert thetas[1000:].std() < 0.4


def test_hpf_phase_compensation_brings_a_noisy_lever_within_1_cm_in_one_regime():
    # Eq. (4) assumes the HPF passes the dither's component in phase; eq. (6) at the paper's
    # omega, h shifts it by phi = 100 deg (with the stepper's half sample), so eq. (7) demodulates
    # only cos(phi) = -0.18 of it. demodulation_phase="hpf" demodulates with cos(omega*k + phi).
    # Map and noise of the simulated exo at 1.0 m/s (models/ankle_exo/TUNING_LOG.md): curvature 63
    # per m^2 per 3-cycle iteration (0.0063 per cm^2), noise sd 0.034 per iteration, a regime of 60
    # iterations from the 17-cm end. Measured over seeds 0-99: the last 12 iterations' mean lever
    # within 1 cm of 23 cm in 86 runs with "hpf" (median error 0.5 cm), 2 with eq. (7) as printed
    # (3.2 cm).
    plain, compensated = paper_esc(17.0), paper_esc(17.0, demodulation_phase="hpf")
    phi = compensated.phase_lag[0]
    assert np.degrees(phi) == pytest.approx(100.4, abs=0.1)
    assert compensated.averaged_gain[0] == pytest.approx(plain.averaged_gain[0] / abs(np.cos(phi)))

    def last_minute_errors(**kw):
        errors = []
        for seed in range(100):
            _, pos = run(paper_esc(17.0, **kw), lambda k: L_OPT_SLOW_CM, 60, 0.00315, 0.034, seed)
            errors.append(abs(pos[-12:, 0].mean() - L_OPT_SLOW_CM))
        return np.array(errors)

    with_hpf, printed = last_minute_errors(demodulation_phase="hpf"), last_minute_errors()
    assert np.mean(with_hpf < 1.0) >= 0.7
    assert np.median(with_hpf) < 0.5 * np.median(printed)


def test_theta_margin_lets_a_dithered_lever_rest_on_the_end_stop():
    # The optimum beyond the travel: the exo's map at 1.0 m/s is about linear, falling by 0.027
    # per cm per 3-cycle iteration towards the 25-cm stop (exo-baseline sweep), noise sd 0.04 per
    # iteration (Table II), a 60-iteration regime from 21 cm. With theta held inside the travel
    # the clipped dither keeps the mean lever >= A/pi = 0.64 cm inside the stop; theta_margin = 1
    # cm (about A/2) lets it rest 0.22 cm inside. Measured over seeds 0-99: the last 12
    # iterations' mean within 1 cm of the stop in 39 runs without the margin (median 1.07 cm,
    # nearest 0.74 cm), 90 with it (median 0.63 cm).
    def last_minute_distances(margin):
        distances = []
        for seed in range(100):
            rng, esc, positions = np.random.default_rng(seed), paper_esc(21.0, demodulation_phase="hpf",
                                                                         theta_margin=margin), []
            for _ in range(60):
                p = esc.ask()
                esc.tell(10.0 - 0.027 * p[0] + 0.04 * rng.standard_normal())
                positions.append(p[0])
                assert LEVER_BOUNDS_CM[0] <= p[0] <= LEVER_BOUNDS_CM[1]
                assert LEVER_BOUNDS_CM[0] - margin <= esc.theta[0] <= LEVER_BOUNDS_CM[1] + margin
            distances.append(LEVER_BOUNDS_CM[1] - np.mean(positions[-12:]))
        return np.array(distances)

    held, margin = last_minute_distances(0.0), last_minute_distances(1.0)
    dither_cm = PAPER000_A * PAPER000_OMEGA / (2.0 * np.sin(PAPER000_OMEGA / 2.0))  # A = 2.025 cm
    assert held.min() >= dither_cm / np.pi - 0.01
    assert np.mean(margin < 1.0) >= 0.8 and np.mean(held < 1.0) <= 0.5
    assert np.median(margin) < np.median(held) - 0.3


def test_bounds_and_quantisation_hold_at_every_iteration_and_no_windup():
    # Optimum 1 cm beyond the travel for 300 iterations, then back inside at 22 cm.
    esc = paper_esc(24.0)
    theta, pos = run(esc, lambda k: 26.0 if k < 300 else L_OPT_FAST_CM, 900, CURVATURE_PAPER_GAINS)
    lo, hi = LEVER_BOUNDS_CM
    assert np.all(pos >= lo - 1e-12) and np.all(pos <= hi + 1e-12)
    steps = (pos - lo) / LEVER_QUANTUM_CM
    assert np.max(np.abs(steps - np.round(steps))) < 1e-6
    assert np.all(theta <= hi) and np.all(theta >= lo)
    assert theta[200:300, 0].mean() > 24.6  # pushed against the upper travel limit
    # Anti-windup: theta is held at the limit, so it leaves it as soon as the optimum returns.
    back = settled_at(theta[300:, 0], L_OPT_FAST_CM, 0.3)
    assert back is not None and back <= 450, back  # measured: 363


def test_two_parameters_with_distinct_frequencies_converge_on_a_coupled_map():
    # J = (x - x*)^T Q (x - x*) with off-diagonal coupling, one shared objective; dither
    # frequencies 0.55 and 1.3 rad/iteration. Each loop sees the other's dither as a disturbance
    # at the sum and difference frequencies, so the estimates keep a small ripple.
    Q = np.array([[1.0, 0.4], [0.4, 0.8]]) * 0.004
    x_opt = np.array([22.0, 20.0])
    esc = DiscreteESC([19.0, 23.0], a=2.0, gamma=-5.0, omega=[0.55, 1.3], h=0.5)
    thetas = []
    for _ in range(2000):
        d = esc.ask() - x_opt
        esc.tell(J_OPT + d @ Q @ d)
        thetas.append(esc.theta)
    thetas = np.array(thetas)
    first = settled_at(thetas, x_opt, 0.5)
    assert first is not None and first <= 1200, first  # measured: 897
    assert np.all(np.abs(thetas[1500:].mean(axis=0) - x_opt) < 0.15)


def test_maximize_flips_direction():
    esc = DiscreteESC(19.0, a=2.0, gamma=-10.0, omega=0.55, h=0.5, bounds=LEVER_BOUNDS_CM, maximize=True)
    assert esc.averaged_gain[0] > 0
    theta, _ = run(esc, lambda k: L_OPT_SLOW_CM, 800, -CURVATURE_PAPER_GAINS)
    assert abs(theta[-100:, 0].mean() - L_OPT_SLOW_CM) < 0.3


def test_tracks_an_optimum_moving_at_a_constant_rate():
    # Optimum drifting 0.002 cm per iteration (1.6 cm over 800 iterations). Measured: mean lag
    # 0.21 cm (rate / averaged convergence rate), largest error 0.43 cm after the first 500.
    theta, _ = run(paper_esc(21.0), lambda k: 21.0 + 0.002 * k, 1300, CURVATURE_PAPER_GAINS)
    err = theta[500:, 0] - (21.0 + 0.002 * np.arange(500, 1300))
    assert -0.4 < err.mean() < 0.0
    assert np.abs(err).max() < 0.7

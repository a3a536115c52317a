"""StateDitherESC (paper 002 eqs. (2)-(3)) on an analytic soleus-response map.

Plant: in each perturbed step the perturbation region (mid-late stance) lasts 0.3 s, sampled at
1 kHz (paper 002 §IV), while the ankle dorsiflexes from 0 to 0.2 rad; the soleus response S is a
concave map of the perturbation magnitude commanded at that sample, peaking at Q* (the idealised
plant under which eq. (2) is a gradient ascent; see esc/README.md). Paper 002 gives no numerical
ESC parameters, so the gains below are chosen for this map. Measured step counts are given in
each test; asserted limits leave margin.
"""

from __future__ import annotations

import numpy as np

from esc_testbed.esc import StateDitherESC

DT = 0.001  # s, 1 kHz real-time target (paper 002 §IV)
REGION_SAMPLES = 300  # 0.3 s perturbation region per step
Q_SWEEP = np.linspace(0.0, 0.2, REGION_SAMPLES, endpoint=False)  # ankle angle in the region, rad
OMEGA = 2 * np.pi / 0.2  # rad per rad of ankle angle: one dither period over the region
Q_STAR = 0.10  # rad, the magnitude with the largest soleus response (assumed)
CURVATURE = 50.0  # response drop per rad^2 (S falls by 0.5 at 0.1 rad from the optimum)
GAINS = dict(alpha_p=0.02, omega=OMEGA, k_theta=0.1, k_h=5.0, k_d=0.0005, beta=2.0)
BOUNDS = (0.0, 0.25)  # rad


def response(qd: float, q_star: float) -> float:
    return 1.0 - CURVATURE * (qd - q_star) ** 2


def run(esc: StateDitherESC, n_steps: int, q_star=lambda step: Q_STAR, noise_cv: float = 0.0, seed: int = 0):
    """Per step: observe every region sample, close the step; return the magnitudes asked."""
    rng = np.random.default_rng(seed)
    magnitudes = []
    for step in range(n_steps):
        target = q_star(step)
        qd = esc.theta[0]
        for q in Q_SWEEP:
            s = response(qd, target)
            if noise_cv:
                s *= 1.0 + noise_cv * rng.standard_normal()
            esc.observe(s, q, DT)
            qd = esc.q_d
        esc.tell(s)
        magnitudes.append(esc.ask()[0])
    return np.array(magnitudes)


def settled_at(trace: np.ndarray, target: float, tol: float) -> int | None:
    bad = np.nonzero(np.abs(trace - target) > tol)[0]
    if bad.size == 0:
        return 0
    return None if bad[-1] + 1 >= trace.size else int(bad[-1] + 1)


def test_converges_from_two_starts_to_the_same_magnitude_and_tracks_a_jump():
    # Measured: within 0.005 rad of 0.10 after 19 (from 0.02) and 23 (from 0.20) perturbed steps;
    # after the optimum jumps to 0.14 rad, within 0.005 rad after 18 more steps.
    finals = []
    for theta0 in (0.02, 0.20):
        esc = StateDitherESC(theta0, **GAINS, bounds=BOUNDS, maximize=True)
        mags = run(esc, 90, q_star=lambda step: Q_STAR if step < 50 else 0.14)
        first = settled_at(mags[:50], Q_STAR, 0.005)
        assert first is not None and first <= 30, first
        second = settled_at(mags[50:], 0.14, 0.005)
        assert second is not None and second <= 30, second
        finals.append(mags[40:50].mean())
    assert abs(finals[0] - finals[1]) < 0.002


def test_converges_under_noise_of_paper000_table2_size():
    # 3.75 % coefficient of variation on every sample (paper 000 Table II, see test_esc_discrete).
    for seed in (0, 1):
        esc = StateDitherESC(0.02, **GAINS, bounds=BOUNDS, maximize=True)
        mags = run(esc, 60, noise_cv=0.0375, seed=seed)
        assert abs(mags[40:].mean() - Q_STAR) < 0.005  # measured: within 0.0005
        assert mags[40:].std() < 0.005


def test_minimises_by_default():
    esc = StateDitherESC(0.02, **GAINS, bounds=BOUNDS)
    for _ in range(50):
        qd = esc.theta[0]
        for q in Q_SWEEP:
            esc.observe(1.0 + CURVATURE * (qd - Q_STAR) ** 2, q, DT)
            qd = esc.q_d
        esc.tell()
    assert abs(esc.ask()[0] - Q_STAR) < 0.005


def test_saturation_bounds_of_eq2_hold_at_every_sample():
    # Arbitrary, huge responses: |w| <= 2*k_h*beta, |Q_d - theta| <= alpha_p + k_d/alpha_p*|w|max,
    # |d theta| <= k_theta*|w|max*dt, and the magnitude stays inside its bounds.
    rng = np.random.default_rng(7)
    gains = dict(GAINS, k_d=0.002)
    esc = StateDitherESC(0.1, **gains, bounds=BOUNDS, maximize=True)
    for _ in range(20):
        for _ in range(REGION_SAMPLES):
            before = esc.theta[0]
            esc.observe(rng.normal(0.0, 100.0), rng.uniform(-1.0, 1.0), DT)
            st = esc.state
            assert abs(st["w"]) <= esc.w_bound + 1e-12
            assert abs(st["Q_d"] - before) <= esc.dither_bound + 1e-12
            assert abs(st["theta"] - before) <= esc.k_theta * esc.w_bound * DT + 1e-15
            assert BOUNDS[0] <= st["theta"] <= BOUNDS[1]
        esc.tell()
        assert BOUNDS[0] <= esc.ask()[0] <= BOUNDS[1]


def test_ask_is_the_median_of_q_d_over_the_last_perturbed_step():
    esc = StateDitherESC(0.05, **GAINS, maximize=True)
    assert esc.ask()[0] == 0.05  # before the first perturbed step
    samples = []
    for q in Q_SWEEP:
        esc.observe(response(esc.theta[0], Q_STAR), q, DT)
        samples.append(esc.q_d)
    esc.tell()
    assert esc.ask()[0] == np.median(samples)
    esc.tell()  # a step without samples (sigma_p never 1) keeps the magnitude
    assert esc.ask()[0] == np.median(samples)


def test_block_observe_equals_sample_by_sample():
    rng = np.random.default_rng(1)
    s, q = rng.normal(1.0, 0.3, 500), rng.uniform(0.0, 0.2, 500)
    a = StateDitherESC(0.05, **GAINS, maximize=True)
    b = StateDitherESC(0.05, **GAINS, maximize=True)
    a.observe(s, q, DT)
    for si, qi in zip(s, q):
        b.observe(float(si), float(qi), DT)
    a.tell(), b.tell()
    assert abs(a.theta[0] - b.theta[0]) < 1e-12
    assert abs(a.ask()[0] - b.ask()[0]) < 1e-12
    assert abs(a.state["nu"] - b.state["nu"]) < 1e-12

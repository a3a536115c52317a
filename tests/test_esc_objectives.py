"""Objective blocks (paper 001 §III, eqs. (15)-(16); paper 000 §II-E; paper 002 eq. (3)) on inputs with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from esc_testbed.esc import (
    AmplitudeDetector,
    EmgAreaAggregator,
    JointObjective,
    RateLimiter,
    convex_sum,
    discomfort_barrier,
    emg_area,
    saturate,
)
from esc_testbed.esc._common import StreamingSOS, first_order_sos
from esc_testbed.esc.objectives import PAPER001_RATE_FALL_DEG_S, PAPER001_RATE_RISE_DEG_S


def test_saturation_is_eq3():
    np.testing.assert_array_equal(saturate([-5.0, -1.0, 0.0, 0.5, 3.0], 2.0), [-2.0, -1.0, 0.0, 0.5, 2.0])
    assert saturate(7.0, 2.0) == 2.0
    with pytest.raises(ValueError, match="beta=0"):
        saturate(1.0, 0.0)


def test_streaming_sos_matches_sosfilt_sample_by_sample_and_in_blocks():
    sos = signal.butter(8, 0.35, fs=20.0, output="sos")
    x = np.random.default_rng(0).standard_normal(400)
    expected = signal.sosfilt(sos, x)
    f = StreamingSOS(sos)
    one = np.array([f.step(v) for v in x[:150]])
    block = f.process(x[150:])
    np.testing.assert_allclose(np.concatenate([one, block]), expected, rtol=0, atol=1e-12)


def test_first_order_filters_are_exact_zoh():
    dt, wc = 0.1, 2 * np.pi * 0.1
    low, high = first_order_sos("low", wc, dt), first_order_sos("high", wc, dt)
    assert low[0, 4] == pytest.approx(-np.exp(-wc * dt))
    f = StreamingSOS(low)
    y = [f.step(1.0) for _ in range(50)]
    np.testing.assert_allclose(y, 1.0 - np.exp(-wc * dt * np.arange(1, 51)), atol=1e-12)  # step response
    g = StreamingSOS(high)
    y = [g.step(1.0) for _ in range(50)]
    np.testing.assert_allclose(y, np.exp(-wc * dt * np.arange(50)), atol=1e-12)  # step response


def test_amplitude_detector_returns_r_squared_over_two():
    # Paper 001 §III-B: HPF 0.1 Hz, square, 8th-order LPF 0.35 Hz; gait at 0.45-0.65 Hz. The
    # output is r^2/2 times the first-order HPF's power gain at the gait frequency (0.95-0.98).
    fs, r = 50.0, 3.0
    for f_gait in (0.45, 0.65):
        det = AmplitudeDetector(fs)
        t = np.arange(int(120 * fs)) / fs
        out = det.process(0.7 + r * np.sin(2 * np.pi * f_gait * t))
        late = out[t > 80]
        hpf_gain2 = f_gait**2 / (f_gait**2 + 0.1**2)
        assert late.mean() == pytest.approx(r**2 / 2 * hpf_gain2, rel=0.02)
        assert np.ptp(late) < 0.1 * r**2 / 2  # the gait frequency is mostly removed
        assert det.amplitude() == pytest.approx(r, rel=0.05)
    # The envelope reaches the output through the 8th-order LPF: at Table I's 0.2 Hz dither it
    # lags ~175 deg (documented in esc/README.md as a caveat for closing the loop through it).
    lag = -np.degrees(np.angle(AmplitudeDetector(fs).envelope_response(0.2)))
    assert 170.0 < lag < 180.0
    det_a, det_b = AmplitudeDetector(fs), AmplitudeDetector(fs)
    x = np.random.default_rng(2).standard_normal(300)
    np.testing.assert_allclose([det_a.step(v) for v in x], det_b.process(x), atol=1e-12)
    with pytest.raises(ValueError, match="f_lpf=30"):
        AmplitudeDetector(fs, f_lpf=30.0)


def test_rate_limiter_limits_rise_and_fall_but_not_the_dither():
    dt = 0.01
    lim = RateLimiter(PAPER001_RATE_RISE_DEG_S, PAPER001_RATE_FALL_DEG_S, dt)
    y = lim.process(np.concatenate([np.zeros(10), np.full(300, 20.0), np.zeros(600)]))
    rates = np.diff(y) / dt
    assert rates.max() == pytest.approx(10.0) and rates.min() == pytest.approx(-5.0)
    assert y[10 + 200] == pytest.approx(20.0)  # 20 deg at 10 deg/s: 2 s
    # A signal whose rate stays inside the limits passes unchanged (the paper's dither argument).
    t = np.arange(2000) * dt
    x = 1.0 * np.sin(2 * np.pi * 0.2 * t)  # peak rate 1.26 deg/s
    np.testing.assert_allclose(RateLimiter(10.0, -5.0, dt).process(x), x, atol=1e-12)
    with pytest.raises(ValueError, match="fall=5"):
        RateLimiter(10.0, 5.0, dt)


def test_barrier_and_convex_sum_are_eqs_15_16():
    assert discomfort_barrier(5.0, 7.0) == pytest.approx(0.25)
    assert discomfort_barrier(5.0, 7.0, weight=0.3) == pytest.approx(0.075)
    assert discomfort_barrier(7.0, 7.0) == np.inf
    assert convex_sum(100.0, 0.25, w_err=0.3, err_scale=0.01) == pytest.approx(0.3 * 1.0 + 0.7 * 0.25)
    knee = JointObjective(kp_bar=7.0, w_err=0.5, err_scale=0.01)
    assert knee(200.0, 5.0) == pytest.approx(0.5 * 2.0 + 0.5 * 0.25)
    with pytest.raises(ValueError, match="w_err=1.5"):
        convex_sum(1.0, 1.0, w_err=1.5)
    with pytest.raises(ValueError, match="w_err=-0.1"):
        JointObjective(7.0, -0.1)


def test_emg_area_per_cycle_summed_over_three_cycles():
    # Paper 000 §II-E: rectified SOL + TA summed, rectangular integration at 0.033 s, 3 cycles.
    assert emg_area([[0.1, -0.2], [0.3, 0.4]], dt=0.5) == pytest.approx(0.5)
    agg = EmgAreaAggregator()
    results = []
    for cycle in range(6):
        for _ in range(33):  # ~1.1 s gait cycle at 30 Hz
            agg.add([0.2 * (cycle + 1), -0.1])
        results.append(agg.end_cycle())
    assert results[0] is None and results[1] is None and results[3] is None and results[4] is None
    per_cycle = [0.033 * 33 * (0.2 * (c + 1) + 0.1) for c in range(6)]
    assert results[2] == pytest.approx(sum(per_cycle[:3]))
    assert results[5] == pytest.approx(sum(per_cycle[3:]))
    with pytest.raises(ValueError, match="n_cycles=0"):
        EmgAreaAggregator(n_cycles=0)

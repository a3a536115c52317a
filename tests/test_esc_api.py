"""The DESIGN.md §4.1 contract, checked the same way for every ESC: ask/tell, theta, iteration,
state, reset, determinism, maximize, and one-line construction errors naming the parameter."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from esc_testbed import esc as esc_pkg
from esc_testbed.esc import DiscreteESC, PerturbationESC, StateDitherESC


def make_discrete(**kw):
    args = dict(theta0=[20.0, 5.0], a=1.0, gamma=-2.0, omega=[0.55, 0.9], h=0.5,
                bounds=[(17.0, 25.0), (0.0, 10.0)], quantum=0.01)
    args.update(kw)
    return DiscreteESC(**args)


def make_perturbation(**kw):
    args = dict(theta0=[3.0, 10.0], a=[0.2, 1.0], omega=2 * np.pi * 0.2, k=[-5.0, -60.0],
                omega_h=2 * np.pi * 0.1, omega_l=2 * np.pi * 0.05, dt=0.1, bounds=[(1.6, 7.0), (4.0, 17.0)])
    args.update(kw)
    return PerturbationESC(**args)


def make_state_dither(**kw):
    args = dict(theta0=0.05, alpha_p=0.02, omega=31.4, k_theta=0.1, k_h=5.0, k_d=0.0005, beta=2.0, bounds=(0.0, 0.25))
    args.update(kw)
    return StateDitherESC(**args)


FACTORIES = {"discrete": make_discrete, "perturbation": make_perturbation, "state_dither": make_state_dither}


def drive(esc, n: int, seed: int = 0) -> list[np.ndarray]:
    """A seeded random objective; for StateDitherESC one perturbed step of samples per iteration."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        p = esc.ask()
        if isinstance(esc, StateDitherESC):
            esc.observe(rng.normal(1.0, 0.2, 50), np.linspace(0.0, 0.2, 50), 0.001)
            esc.tell()
        else:
            esc.tell(float(np.sum((p - 1.0) ** 2)) + rng.normal())
        out.append(np.concatenate([p, esc.theta]))
    return out


@pytest.mark.parametrize("name", FACTORIES)
def test_ask_tell_theta_iteration_state(name):
    esc = FACTORIES[name]()
    n = esc.theta.size
    p = esc.ask()
    assert isinstance(p, np.ndarray) and p.shape == (n,) and p.dtype == float
    assert esc.iteration == 0
    drive(esc, 5)
    assert esc.iteration == 5
    assert esc.theta.shape == (n,)
    st = esc.state
    assert isinstance(st, dict) and st["iteration"] == 5
    for key in ("theta", "gradient", "dither", "objective"):
        assert key in st
    # Returned arrays are copies: mutating them leaves the ESC untouched.
    th = esc.theta
    th += 100.0
    assert not np.allclose(esc.theta, th)


@pytest.mark.parametrize("name", FACTORIES)
def test_deterministic_and_reset(name):
    a, b = FACTORIES[name](), FACTORIES[name]()
    ta, tb = drive(a, 30), drive(b, 30)
    np.testing.assert_array_equal(ta, tb)
    a.reset()
    assert a.iteration == 0
    np.testing.assert_array_equal(drive(a, 30), ta)


@pytest.mark.parametrize("name", FACTORIES)
def test_bounds_hold(name):
    esc = FACTORIES[name]()
    lo, hi = esc.bounds
    rng = np.random.default_rng(4)
    for _ in range(200):
        p = esc.ask()
        assert np.all(p >= lo) and np.all(p <= hi)
        if isinstance(esc, StateDitherESC):
            esc.observe(rng.normal(0.0, 50.0, 20), rng.uniform(-1, 1, 20), 0.01)
            esc.tell()
        else:
            esc.tell(float(np.sum(p)) * 100.0 + rng.normal() * 100.0)
        assert np.all(esc.theta >= lo) and np.all(esc.theta <= hi)


@pytest.mark.parametrize(
    "name, kwargs, message",
    [
        ("discrete", {"h": 1.2}, "h=1.2 must be in (0, 1)"),
        ("discrete", {"h": 0.0}, "h=0.0 must be in (0, 1)"),
        ("discrete", {"a": 0.0}, "a=0.0 must be > 0"),
        ("discrete", {"a": -1.0}, "a=-1.0 must be > 0"),
        ("discrete", {"gamma": 0.0}, "gamma=0.0 must be non-zero"),
        ("discrete", {"omega": 4.0}, "omega=4.0 must be in (0, pi)"),
        ("discrete", {"quantum": -0.01}, "quantum=-0.01 must be > 0"),
        ("discrete", {"theta0": [30.0, 5.0]}, "theta0="),
        ("discrete", {"bounds": (25.0, 17.0)}, "lower < upper"),
        ("discrete", {"structure": "fancy"}, "structure='fancy'"),
        ("discrete", {"demodulation_phase": "auto"}, "demodulation_phase='auto' must be a number (rad) or 'hpf'"),
        ("discrete", {"demodulation_phase": 0.1745}, "demodulation_phase=0.1745 must be at least 0.05 from quadrature"),
        ("discrete", {"a": [1.0, 2.0, 3.0]}, "a="),
        ("discrete", {"theta_margin": -0.1}, "theta_margin=-0.1 must be >= 0 and below the dither amplitude"),
        ("discrete", {"theta_margin": 1.5}, "theta_margin=1.5 must be >= 0 and below the dither amplitude"),
        ("discrete", {"theta_margin": 0.5, "bounds": None}, "theta_margin=0.5 must be 0 without bounds"),
        ("perturbation", {"dt": 0.0}, "dt=0.0 must be"),
        ("perturbation", {"a": 0.0}, "a=0.0 must be > 0"),
        ("perturbation", {"k": 0.0}, "k=0.0 must be non-zero"),
        ("perturbation", {"omega": 40.0}, "omega=40.0 must be in (0, 31.4159"),
        ("perturbation", {"omega_h": -1.0}, "omega_h=-1.0 must be > 0"),
        ("perturbation", {"omega_l": 0.0}, "omega_l=0.0 must be > 0"),
        ("perturbation", {"theta0": [10.0, 10.0]}, "theta0="),
        ("state_dither", {"alpha_p": 0.0}, "alpha_p=0.0 must be > 0"),
        ("state_dither", {"beta": -2.0}, "beta=-2.0 must be > 0"),
        ("state_dither", {"k_theta": 0.0}, "k_theta=0.0 must be > 0"),
        ("state_dither", {"k_h": 0.0}, "k_h=0.0 must be > 0"),
        ("state_dither", {"k_d": -1.0}, "k_d=-1.0 must be >= 0"),
        ("state_dither", {"omega": 0.0}, "omega=0.0 must be > 0"),
        ("state_dither", {"theta0": 0.5}, "theta0="),
    ],
)
def test_construction_errors_name_the_parameter(name, kwargs, message):
    with pytest.raises(ValueError) as info:
        FACTORIES[name](**kwargs)
    text = str(info.value)
    assert message in text and "\n" not in text


@pytest.mark.parametrize("name", FACTORIES)
def test_unknown_keyword_is_rejected(name):
    with pytest.raises(TypeError):
        FACTORIES[name](gain=1.0)


def test_positional_signatures_follow_design_4_1():
    DiscreteESC(20.0, 2.0, -10.0, 0.55, 0.5, (17.0, 25.0), 0.001)
    PerturbationESC(3.0, 0.2, 1.2566, -5.0, 0.628, 0.314, 0.1, (1.6, 7.0))
    StateDitherESC(0.05, 0.02, 31.4, 0.1, 5.0, 0.0005, 2.0, (0.0, 0.25))


@pytest.mark.parametrize("name", ["discrete", "perturbation"])
def test_maximize_flips_the_direction(name):
    # Same objective, opposite flags: the estimates move in opposite directions from the same start.
    mins, maxs = FACTORIES[name](bounds=None), FACTORIES[name](bounds=None, maximize=True)
    for esc in (mins, maxs):
        for _ in range(60):
            p = esc.ask()
            esc.tell(0.01 * float(np.sum(p)))  # J increases with every parameter
    start = FACTORIES[name]().theta
    assert np.all(mins.theta < start) and np.all(maxs.theta > start)


def test_public_api_and_no_mujoco_import():
    for name in ("DiscreteESC", "PerturbationESC", "StateDitherESC", "AmplitudeDetector", "RateLimiter",
                 "discomfort_barrier", "convex_sum", "emg_area", "EmgAreaAggregator", "saturate"):
        assert name in esc_pkg.__all__
    sources = Path(esc_pkg.__file__).parent.glob("*.py")
    for path in sources:
        assert "mujoco" not in path.read_text().lower(), path
    code = "import sys, esc_testbed.esc; print('mujoco' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"

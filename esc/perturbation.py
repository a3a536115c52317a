"""Continuous perturbation-based ESC, sampled (Kumar et al. 2020, paper 001, §II-C).

Paper: S. Kumar, A. Mohammadi, D. Quintero, S. Rezazadeh, N. Gans, R. D. Gregg, "Extremum
Seeking Control for Model-Free Auto-Tuning of Powered Prosthetic Legs", IEEE TCST 28(6), 2020
(``shared/papers/knee_ankle_prosthesis_gain_esc.md``), eqs. (12)-(14), Table I; averaging
result eq. (46). The scheme is Krstić & Wang (2000).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._common import (
    FloatArray,
    StreamingSOS,
    as_vector,
    broadcast_param,
    clip,
    first_order_sos,
    objective_vector,
    parse_bounds,
    require,
)

TWO_PI = 2.0 * np.pi
# Paper 001 Table I, per joint (knee, ankle); frequencies given as f = omega/(2*pi) in Hz.
PAPER001_KNEE = {"a": 0.2, "omega": TWO_PI * 0.2, "k": -5.0, "omega_h": TWO_PI * 0.1, "omega_l": TWO_PI * 0.05}
PAPER001_ANKLE = {"a": 1.0, "omega": TWO_PI * 0.2, "k": -60.0, "omega_h": TWO_PI * 0.1, "omega_l": TWO_PI * 0.05}
# Paper 001 §II-B: permissible proportional gains (stable leg), N·m/deg as used on the leg.
PAPER001_KP_KNEE_RANGE = (1.6, 7.0)
PAPER001_KP_ANKLE_RANGE = (4.0, 17.0)


class PerturbationESC:
    """Perturbation ESC with first-order HPF and LPF, one loop per parameter (paper 001).

    Continuous-time law (paper 001, eqs. (12)-(14)), for each parameter ``i``::

        theta_applied = theta_hat + a*sin(omega*t)          # dither, eq. (21)
        d(eta)/dt      = omega_h*(J - eta)                  # HPF state, eq. (14)
        d(xi)/dt       = -omega_l*xi + omega_l*(J - eta)*a*sin(omega*t)   # LPF, eq. (13)
        d(theta_hat)/dt = k*xi                              # integrator, eq. (12)

    Discretisation for ``dt`` seconds between tells, ``t_n = n*dt``: the objective is held
    between tells, both filters are the exact zero-order-hold equivalents of the first-order
    filters (poles ``exp(-omega_h*dt)``, ``exp(-omega_l*dt)``, via ``scipy.signal.cont2discrete``
    and ``sosfilt`` with kept state), and the integrator advances by ``k*dt*xi``. The HPF is
    primed on the first objective (``eta(0) = J(0)``) so the loop starts without a filter
    transient.

    Sign of ``k`` (paper 001 §II-C and eq. (47)): averaging gives ``d(theta)/dt = (k*a**2/2)*J'``
    (eq. (46)), so the loop converges when ``k*J'' < 0``: ``k < 0`` to minimise (Table I:
    -5 and -60), ``k > 0`` to maximise. This class uses ``|k|`` with the sign for the direction
    asked (minimise by default, ``maximize=True`` to maximise); ``averaged_rate`` returns the
    filter-corrected drift coefficient ``k*a**2/2*Re H_h(e^{j omega dt})``.

    Several parameters: ``theta0`` a vector; ``a``, ``omega``, ``k``, ``omega_h``, ``omega_l``
    scalars (shared) or one per parameter. Each parameter is its own loop with its own dither
    frequency and filters. ``tell(J)`` takes one shared objective (then the dither frequencies
    must differ for the loops to separate their gradients) or one objective per parameter (paper
    001 tunes knee and ankle on their own objectives, eq. (16), so equal frequencies are fine).

    Args:
        theta0: initial estimate, scalar or vector.
        a: dither amplitude, parameter units, > 0 (Table I: knee 0.2, ankle 1).
        omega: dither frequency, rad/s, in (0, pi/dt) (Table I: 2*pi*0.2).
        k: integrator gain, parameter units per second per (objective unit * parameter unit),
            non-zero; magnitude used, sign from the direction (Table I: knee -5, ankle -60).
        omega_h: HPF corner, rad/s, > 0 (Table I: 2*pi*0.1).
        omega_l: LPF corner, rad/s, > 0 (Table I: 2*pi*0.05).
        dt: seconds between tells, > 0.
        bounds: ``(lower, upper)`` (or one pair per parameter); the applied value is clipped to
            it and ``theta`` is held inside it (anti-windup).
        maximize: seek a maximum instead of a minimum.
    """

    def __init__(
        self,
        theta0: ArrayLike,
        a: ArrayLike,
        omega: ArrayLike,
        k: ArrayLike,
        omega_h: ArrayLike,
        omega_l: ArrayLike,
        dt: float,
        bounds: ArrayLike | None = None,
        *,
        maximize: bool = False,
    ) -> None:
        self._theta0 = as_vector("theta0", theta0)
        n = self._theta0.size
        dt_arr = as_vector("dt", dt)
        require("dt", dt, (dt_arr.size == 1) and (dt_arr[0] > 0), "a scalar > 0 (seconds between tells)")
        self.dt = float(dt_arr[0])
        self.a = broadcast_param("a", a, n)
        require("a", a, self.a > 0, "> 0 (dither amplitude, parameter units)")
        self.omega = broadcast_param("omega", omega, n)
        nyquist = np.pi / self.dt
        require("omega", omega, (self.omega > 0) & (self.omega < nyquist), f"in (0, {nyquist:.6g}) rad/s (pi/dt)")
        self.k = broadcast_param("k", k, n)
        require("k", k, self.k != 0, "non-zero (integrator gain)")
        self.omega_h = broadcast_param("omega_h", omega_h, n)
        require("omega_h", omega_h, self.omega_h > 0, "> 0 rad/s (HPF corner)")
        self.omega_l = broadcast_param("omega_l", omega_l, n)
        require("omega_l", omega_l, self.omega_l > 0, "> 0 rad/s (LPF corner)")
        self.maximize = bool(maximize)
        self.bounds = parse_bounds(bounds, n, self._theta0)
        self._k_used = -np.abs(self.k)  # descends on the sign-corrected objective (k*J'' < 0)
        self._hpf_sos = [first_order_sos("high", w, self.dt) for w in self.omega_h]
        self._lpf_sos = [first_order_sos("low", w, self.dt) for w in self.omega_l]
        self.reset()

    # ----------------------------------------------------------------------------- contract
    def reset(self) -> None:
        """Back to the state right after construction."""
        n = self._theta0.size
        self._n = 0
        self._theta = clip(self._theta0.copy(), self.bounds)
        self._hpf = [StreamingSOS(s) for s in self._hpf_sos]
        self._lpf = [StreamingSOS(s) for s in self._lpf_sos]
        self._hp = np.zeros(n)
        self._xi = np.zeros(n)
        self._dither = np.zeros(n)
        self._applied = self._theta.copy()
        self._objective = np.full(n, np.nan)

    def ask(self) -> FloatArray:
        """Parameter value to apply for the next ``dt`` (estimate plus dither, clipped)."""
        t = self._n * self.dt
        self._dither = self.a * np.sin(self.omega * t)
        self._applied = clip(self._theta + self._dither, self.bounds)
        return self._applied.copy()

    def tell(self, J: ArrayLike) -> None:
        """Objective measured over the last ``dt``: a scalar (shared) or one per parameter."""
        j = objective_vector(J, self._theta0.size, -1.0 if self.maximize else 1.0)
        self._objective = j
        t = self._n * self.dt
        demod = self.a * np.sin(self.omega * t)
        for i in range(j.size):
            hpf = self._hpf[i]
            if not hpf.primed:
                hpf.prime(j[i])  # eta(0) = J(0)
            self._hp[i] = hpf.step(j[i])  # J - eta
            self._xi[i] = self._lpf[i].step(self._hp[i] * demod[i])
        self._theta = clip(self._theta + self._k_used * self.dt * self._xi, self.bounds)
        self._n += 1

    @property
    def theta(self) -> FloatArray:
        """Current estimate without dither (theta_hat)."""
        return self._theta.copy()

    @property
    def iteration(self) -> int:
        """Number of tells so far."""
        return self._n

    @property
    def time(self) -> float:
        """ESC time ``n*dt`` of the next ask, seconds."""
        return self._n * self.dt

    @property
    def state(self) -> dict:
        """Every internal signal, for logging."""
        scale = self.a**2 / 2.0 * np.real(self._hpf_response())
        return {
            "iteration": self._n,
            "time": self._n * self.dt,
            "theta": self._theta.copy(),
            "applied": self._applied.copy(),
            "dither": self._dither.copy(),
            "objective": self._objective.copy(),
            "hpf_output": self._hp.copy(),
            "eta": self._objective - self._hp,
            "xi": self._xi.copy(),
            "gradient": self._xi / scale * (-1.0 if self.maximize else 1.0),  # averaged dJ/dtheta
            "hpf_zi": [f.zi.copy() for f in self._hpf],
            "lpf_zi": [f.zi.copy() for f in self._lpf],
            "k_used": self._k_used.copy(),
        }

    # ----------------------------------------------------------------------------- helpers
    def _hpf_response(self) -> np.ndarray:
        z = np.exp(1j * self.omega * self.dt)
        p = np.exp(-self.omega_h * self.dt)
        return (1.0 - 1.0 / z) / (1.0 - p / z)

    @property
    def averaged_rate(self) -> FloatArray:
        """``c`` with ``d(theta)/dt ~ c*dJ/dtheta`` (eq. (46) times the HPF's in-phase gain)."""
        c = self._k_used * self.a**2 / 2.0 * np.real(self._hpf_response())
        return -c if self.maximize else c

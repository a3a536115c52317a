"""Saturated ESC with a state-dependent dither (Tulsky et al., paper 002, eqs. (2)-(3)).

Paper: E. Tulsky, N. Rubino, J. Carter, A. K. Thompson, V. H. Duenas, "Extremum Seeking Control
of a Robotic Ankle-Foot Orthosis Targeting the Soleus Muscle Activation During Walking"
(``shared/papers/cable_afo_soleus_perturbation_esc.md``), eqs. (2)-(3); it builds on Guay (2016)
(proportional-integral ESC) and Kumar et al. (2019) (time-invariant, state-dependent dither).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import cont2discrete, sosfilt

from ._common import FloatArray, as_vector, clip, parse_bounds, require
from .objectives import saturate


class StateDitherESC:
    """Perturbation magnitude from eq. (2) of paper 002, one value per perturbed step.

    Law (paper 002 eq. (2)), integrated per control sample while the perturbation region is
    active (``sigma_p = 1``), with ``S`` the processed soleus EMG and ``q`` the ankle angle::

        w            = -(k_h**2*nu + k_h*sat_beta(S))
        d(theta)/dt  = -k_theta*w*sin(omega*q)
        d(nu)/dt     = -(k_h*nu + sat_beta(S))
        Q_d          = theta + (alpha_p - k_d/alpha_p*w)*sin(omega*q)

    and ``Q~_d = median(Q_d)`` over the perturbed step is the magnitude applied in the next
    perturbed step (``q_d = Q~_d*q_b``). ``sat_beta`` is eq. (3). Note ``w = k_h*d(nu)/dt``: ``nu``
    is a first-order filter of the saturated response and ``-w/k_h`` its high-passed part (corner
    ``k_h``), which the state-dependent dither ``sin(omega*q)`` demodulates; the ``k_d`` term is
    Guay's proportional action. Because ``|sat_beta(S)| <= beta`` and ``nu(0) = 0``,
    ``|nu| <= beta/k_h``, ``|w| <= 2*k_h*beta`` (``w_bound``), ``|Q_d - theta| <= alpha_p +
    k_d/alpha_p*w_bound`` (``dither_bound``) and ``|d(theta)/dt| <= k_theta*w_bound``.

    Sampling: ``nu`` is the exact zero-order-hold discretisation of its linear ODE for the
    sample's ``dt`` (``scipy.signal.sosfilt`` with kept state), ``theta`` advances by the held
    rate times ``dt``. States are frozen outside the perturbation region (no ``observe`` calls).

    Direction: paper 002 maximises the soleus response with positive gains. Per the package
    contract this class minimises by default (it feeds ``-S``, and ``sat_beta`` is odd); pass
    ``maximize=True`` for the paper's use.

    API: ``observe(S, q, dt)`` per control sample in the perturbation region (scalars, or equal
    arrays of samples); ``tell(J=None)`` closes the perturbed step (``J``, e.g. the step's
    response, is only logged); ``ask()`` returns ``Q~_d`` for the next perturbed step (``theta0``
    before the first step).

    Args:
        theta0: initial magnitude estimate (e.g. rad of dorsiflexion), scalar.
        alpha_p: dither amplitude, magnitude units, > 0.
        omega: dither frequency in rad per unit of ``q`` (rad/rad if ``q`` is in rad), > 0.
        k_theta: integral gain, > 0.
        k_h: filter gain (rad/s corner of ``nu``), > 0.
        k_d: proportional gain, >= 0 (the paper takes it > 0; 0 drops the proportional term).
        beta: saturation limit of ``S``, > 0 (units of ``S``).
        bounds: ``(lower, upper)`` for the magnitude; ``theta`` is held inside it (anti-windup)
            and ``ask`` is clipped to it.
        maximize: seek a maximum (paper 002) instead of a minimum.
    """

    def __init__(
        self,
        theta0: ArrayLike,
        alpha_p: float,
        omega: float,
        k_theta: float,
        k_h: float,
        k_d: float,
        beta: float,
        bounds: ArrayLike | None = None,
        *,
        maximize: bool = False,
    ) -> None:
        self._theta0 = as_vector("theta0", theta0)
        require("theta0", theta0, self._theta0.size == 1, "a scalar (one perturbation magnitude)")
        for name, value, ok, allowed in (
            ("alpha_p", alpha_p, lambda v: v > 0, "> 0 (dither amplitude)"),
            ("omega", omega, lambda v: v > 0, "> 0 (rad per unit of q)"),
            ("k_theta", k_theta, lambda v: v > 0, "> 0 (integral gain)"),
            ("k_h", k_h, lambda v: v > 0, "> 0 (filter gain, 1/s)"),
            ("k_d", k_d, lambda v: v >= 0, ">= 0 (proportional gain)"),
            ("beta", beta, lambda v: v > 0, "> 0 (saturation limit)"),
        ):
            v = as_vector(name, value)
            require(name, value, v.size == 1 and ok(v[0]), allowed)
        self.alpha_p, self.omega, self.k_theta = float(alpha_p), float(omega), float(k_theta)
        self.k_h, self.k_d, self.beta = float(k_h), float(k_d), float(beta)
        self.maximize = bool(maximize)
        self.bounds = parse_bounds(bounds, 1, self._theta0)
        self.reset()

    # ----------------------------------------------------------------------------- contract
    def reset(self) -> None:
        """Back to the state right after construction."""
        self._theta = float(clip(self._theta0.copy(), self.bounds)[0])
        self._nu = 0.0
        self._w = 0.0
        self._qd = float("nan")
        self._dither = 0.0
        self._step_qd: list[float] = []
        self._magnitude = self._theta
        self._steps = 0
        self._samples = 0
        self._objective = float("nan")
        self._sos_cache: dict[float, np.ndarray] = {}

    def observe(self, S: ArrayLike, q: ArrayLike, dt: float) -> None:
        """Integrate eq. (2) over control samples inside the perturbation region.

        Args:
            S: soleus response sample(s) (rectified, low-passed EMG).
            q: ankle angle sample(s), as many as ``S`` (or one of them a scalar).
            dt: sample period, s, > 0.
        """
        if np.ndim(S) == 0 and np.ndim(q) == 0:
            self._observe_one(float(S), float(q), float(dt))
            return
        s = np.atleast_1d(np.asarray(S, dtype=float)).ravel()
        qq = np.atleast_1d(np.asarray(q, dtype=float)).ravel()
        if s.size != qq.size and 1 not in (s.size, qq.size):
            raise ValueError(f"S and q must have the same number of samples, got {s.size} and {qq.size}")
        s, qq = np.broadcast_arrays(s, qq)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt={dt!r} must be > 0 s")
        if not (np.all(np.isfinite(s)) and np.all(np.isfinite(qq))):
            raise ValueError("S and q must be finite")
        sat = np.asarray(saturate((1.0 if self.maximize else -1.0) * s, self.beta), dtype=float).ravel()
        sos = self._nu_sos(float(dt))
        p = -sos[0, 4]
        nu_after, _ = sosfilt(sos, sat, zi=np.array([[p * self._nu, 0.0]]))
        nu_before = np.concatenate([[self._nu], nu_after[:-1]])
        w = -(self.k_h**2 * nu_before + self.k_h * sat)
        dither = np.sin(self.omega * qq)
        rate = -self.k_theta * w * dither
        theta = np.empty(s.size)
        th = self._theta
        lo, hi = (self.bounds[0][0], self.bounds[1][0]) if self.bounds is not None else (-np.inf, np.inf)
        for i in range(s.size):
            theta[i] = th
            th = min(max(th + rate[i] * dt, lo), hi)
        qd = theta + (self.alpha_p - self.k_d / self.alpha_p * w) * dither
        self._theta, self._nu = float(th), float(nu_after[-1])
        self._w, self._qd, self._dither = float(w[-1]), float(qd[-1]), float(dither[-1])
        self._step_qd.extend(qd.tolist())
        self._samples += s.size

    def _observe_one(self, s: float, q: float, dt: float) -> None:
        """One sample: the same recursion as ``observe`` without array overhead."""
        if not (np.isfinite(s) and np.isfinite(q) and np.isfinite(dt) and dt > 0):
            raise ValueError(f"S={s!r}, q={q!r} and dt={dt!r} must be finite, with dt > 0 s")
        sos = self._nu_sos(dt)
        beta = self.beta
        sat = min(max(s if self.maximize else -s, -beta), beta)
        w = -(self.k_h * self.k_h * self._nu + self.k_h * sat)
        self._nu = float(sos[0, 0]) * sat - float(sos[0, 4]) * self._nu  # sosfilt's recursion, one sample
        dither = float(np.sin(self.omega * q))
        qd = self._theta + (self.alpha_p - self.k_d / self.alpha_p * w) * dither
        th = self._theta - self.k_theta * w * dither * dt
        if self.bounds is not None:
            th = min(max(th, float(self.bounds[0][0])), float(self.bounds[1][0]))
        self._theta = th
        self._w, self._qd, self._dither = w, qd, dither
        self._step_qd.append(qd)
        self._samples += 1

    def tell(self, J: ArrayLike | None = None) -> None:
        """Close the perturbed step: ``Q~_d`` becomes the median of its ``Q_d`` samples."""
        if self._step_qd:
            self._magnitude = float(np.median(self._step_qd))
        self._step_qd = []
        self._objective = float("nan") if J is None else float(np.asarray(J, dtype=float).ravel()[0])
        self._steps += 1

    def ask(self) -> FloatArray:
        """Magnitude ``Q~_d`` for the next perturbed step, shape (1,)."""
        return clip(np.array([self._magnitude]), self.bounds)

    @property
    def theta(self) -> FloatArray:
        """Current estimate ``theta`` (without dither), shape (1,)."""
        return np.array([self._theta])

    @property
    def q_d(self) -> float:
        """Latest sample of ``Q_d`` (``nan`` before the first ``observe``)."""
        return self._qd

    @property
    def iteration(self) -> int:
        """Number of completed perturbed steps."""
        return self._steps

    @property
    def state(self) -> dict:
        """Every internal signal, for logging."""
        return {
            "iteration": self._steps,
            "samples": self._samples,
            "theta": self._theta,
            "nu": self._nu,
            "w": self._w,
            "Q_d": self._qd,
            "dither": self._dither,
            "magnitude": self._magnitude,
            "gradient": -self._w * self._dither,  # demodulated signal integrated by theta
            "objective": self._objective,
            "samples_in_step": len(self._step_qd),
        }

    # ----------------------------------------------------------------------------- bounds
    @property
    def w_bound(self) -> float:
        """``|w| <= 2*k_h*beta`` implied by eq. (2) with ``sat_beta`` and ``nu(0) = 0``."""
        return 2.0 * self.k_h * self.beta

    @property
    def dither_bound(self) -> float:
        """``|Q_d - theta| <= alpha_p + k_d/alpha_p*w_bound``."""
        return self.alpha_p + self.k_d / self.alpha_p * self.w_bound

    def _nu_sos(self, dt: float) -> np.ndarray:
        sos = self._sos_cache.get(dt)
        if sos is None:
            # d(nu)/dt = -k_h*nu - u, zero-order hold: nu+ = p*nu - (1 - p)/k_h*u, p = exp(-k_h*dt).
            numd, dend, _ = cont2discrete(([-1.0], [1.0, self.k_h]), dt, method="zoh")
            b = np.trim_zeros(np.atleast_1d(np.squeeze(numd)), "f")
            sos = np.array([[b[0], 0.0, 0.0, 1.0, dend[1], 0.0]])
            self._sos_cache[dt] = sos
        return sos


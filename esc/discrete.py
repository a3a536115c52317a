"""Discrete-time ESC for a stepper-driven parameter (Kumar et al. 2020, paper 000, §II-D).

Paper: S. Kumar, M. R. Zwall, E. A. Bolívar-Nieto, R. D. Gregg, N. Gans, "Extremum Seeking
Control for Stiffness Auto-Tuning of a Quasi-Passive Ankle Exoskeleton", IEEE RA-L 5(3), 2020
(``shared/papers/ankle_exo_variable_lever_esc.md``), eqs. (3)-(7); derived from J.-Y. Choi,
M. Krstić, K. B. Ariyur, J. S. Lee, "Extremum seeking control for discrete-time systems",
IEEE TAC 47(2), 2002 (the ``structure="conventional"`` form).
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
    objective_vector,
    parse_bounds,
    require,
)

# Paper 000 §IV-B: "a = 2, γ = −10, ω = 0.55 Hz, h = 0.5 Hz". In eqs. (6)-(7) k is the ESC
# iteration index (one iteration = the EMG area of 3 gait cycles, §II-E), so ω is used as rad per
# iteration and h as the dimensionless HPF coefficient; see esc/README.md.
PAPER000_A = 2.0  # dither amplitude, units of the parameter (lever-arm length, cm)
PAPER000_GAMMA = -10.0  # adaptation gain, parameter units per objective unit per dither unit
PAPER000_OMEGA = 0.55  # dither frequency, rad per ESC iteration
PAPER000_H = 0.5  # HPF coefficient in (0, 1), dimensionless

STRUCTURES = ("stepper", "conventional")
COMPENSATE_HPF = "hpf"  # demodulation_phase that cancels the phase of eq. (6) and the stepper


class DiscreteESC:
    """Discrete ESC whose integrator is the actuator (paper 000, eqs. (6)-(7)).

    Update law, ESC iteration ``k`` (paper 000 eqs. (6)-(7)), for each parameter::

        d1(k)     = -a*omega*sin(omega*k)                 # dither on the commanded change
        xi(k)     = -h*xi(k-1) + J(k) - J(k-1)            # HPF (z - 1)/(z + h), eq. (6)
        dtheta(k) = -gamma*xi(k)*a*cos(omega*k)           # gradient step, eq. (7)
        change(k+1) = dtheta(k) + d1(k+1)                 # what the stepper is told
        position(k+1) = position(k) + change(k+1)         # the stepper integrates (Remark 2)

    The stepper integrates the dither exactly, so the applied position is
    ``theta(k) + a_eff*cos(omega*(k + 1/2))`` with ``a_eff = a*omega/(2*sin(omega/2))`` — the
    ``theta(k) + a*cos(omega*k)`` of eq. (3) up to half a sample of phase. ``theta`` (the
    estimate without dither) is the running sum of the gradient steps ``dtheta``. The first
    ``ask`` moves the stepper from ``theta0`` onto the dither orbit so that this relation holds
    from ``k = 0``.

    ``structure="conventional"`` is the Choi et al. (2002) form it was derived from: the
    integrator ``theta(k+1) = theta(k) + dtheta(k)`` sits inside the ESC and the actuator is told
    the position ``theta(k) + a*cos(omega*k)``.

    Sign of ``gamma``. The averaged update is ``mean(dtheta) = G*J'(theta)`` with
    ``G = -gamma*a*A*|H|*cos(phi)/2``, ``H = H(e^{j omega})`` the HPF of eq. (6), ``A`` the dither
    amplitude in the position, and ``phi = arg H + omega/2`` (stepper) or ``arg H``
    (conventional). For every ``omega`` in (0, pi) and ``h`` in (0, 1), ``phi > pi/2`` in the
    stepper structure and ``phi < pi/2`` in the conventional one, so minimising needs
    ``gamma < 0`` in the stepper structure (the paper's ``gamma = -10``) and ``gamma > 0`` in the
    conventional one (Choi et al. 2002). This class therefore uses ``|gamma|`` with the sign that
    descends (ascends with ``maximize=True``); ``averaged_gain`` returns ``G``.

    Demodulation phase. Eq. (7) demodulates with ``cos(omega*k)``, so only ``|cos(phi)|`` of the
    dither's component in ``xi`` reaches the gradient step: 0.18 at the paper's omega and h
    (``phi`` = 100°), while all of the objective's noise near ``omega`` does.
    ``demodulation_phase=psi`` demodulates with ``cos(omega*k + psi)`` instead, giving
    ``cos(phi - psi)`` in ``G``; ``"hpf"`` sets ``psi = phi`` (phase compensation, Ariyur & Krstić
    2003, ch. 1), which raises the averaged gain ``1/|cos(phi)|``-fold (5.5 at the paper's values)
    at the same a, gamma, omega, h and noise gain. The default 0 is eq. (7) as printed.

    Args:
        theta0: initial parameter (the actuator's starting position), scalar or vector.
        a: dither amplitude, parameter units, > 0 (paper 000: 2).
        gamma: adaptation gain, non-zero; its magnitude is used, see above (paper 000: -10).
        omega: dither frequency in rad per ESC iteration, in (0, pi) (paper 000: 0.55).
        h: HPF coefficient of eq. (6), in (0, 1) (paper 000: 0.5).
        bounds: actuator travel ``(lower, upper)`` (or one pair per parameter); positions are
            clipped to it and ``theta`` is held inside it widened by ``theta_margin``
            (anti-windup).
        quantum: actuator resolution (parameter units per step), > 0; applied positions lie on
            the grid ``lower + n*quantum`` (``theta0 + n*quantum`` without bounds). Paper 000:
            85 mm travel over 8500 positions, i.e. 0.001 cm.
        structure: ``"stepper"`` (paper 000, default) or ``"conventional"`` (Choi et al. 2002).
        maximize: seek a maximum instead of a minimum (the objective's sign is flipped).
        demodulation_phase: phase ``psi`` (rad) of the demodulation ``a*cos(omega*k + psi)``, or
            ``"hpf"`` for ``psi = phi``, see above; ``|cos(phi - psi)|`` must be >= 0.05.
        theta_margin: how far ``theta`` may pass the travel, parameter units, >= 0 and below the
            position's dither amplitude (needs ``bounds``). With 0 (default) a dithered position
            whose ``theta`` rests on a bound is clipped only on its outer half-cycle, so its mean
            stays ``A/pi`` inside the bound (0.64 cm at paper 000's a); with ``A/2`` it rests
            ``0.11*A`` inside, and the dither still reaches the actuator for a third of its cycle.
    """

    def __init__(
        self,
        theta0: ArrayLike,
        a: ArrayLike,
        gamma: ArrayLike,
        omega: ArrayLike,
        h: ArrayLike,
        bounds: ArrayLike | None = None,
        quantum: ArrayLike | None = None,
        *,
        structure: str = "stepper",
        maximize: bool = False,
        demodulation_phase: ArrayLike | str = 0.0,
        theta_margin: ArrayLike = 0.0,
    ) -> None:
        self._theta0 = as_vector("theta0", theta0)
        n = self._theta0.size
        self.a = broadcast_param("a", a, n)
        require("a", a, self.a > 0, "> 0 (dither amplitude, parameter units)")
        self.gamma = broadcast_param("gamma", gamma, n)
        require("gamma", gamma, self.gamma != 0, "non-zero (adaptation gain)")
        self.omega = broadcast_param("omega", omega, n)
        require("omega", omega, (self.omega > 0) & (self.omega < np.pi), "in (0, pi) rad per iteration")
        self.h = broadcast_param("h", h, n)
        require("h", h, (self.h > 0) & (self.h < 1), "in (0, 1) (HPF coefficient of eq. (6))")
        if structure not in STRUCTURES:
            raise ValueError(f"structure={structure!r} must be one of {STRUCTURES}")
        self.structure = structure
        self.maximize = bool(maximize)
        self.bounds = parse_bounds(bounds, n, self._theta0)
        if quantum is None:
            self.quantum = None
        else:
            self.quantum = broadcast_param("quantum", quantum, n)
            require("quantum", quantum, self.quantum > 0, "> 0 (actuator resolution, parameter units)")
            if self.bounds is not None:
                span = self.bounds[1] - self.bounds[0]
                require("quantum", quantum, self.quantum <= span, f"<= the bounds' span {span.tolist()}")
        if structure == "stepper":
            self._dither_amp = self.a * self.omega / (2.0 * np.sin(self.omega / 2.0))
            self._dither_phase = self.omega / 2.0
        else:
            self._dither_amp = self.a.copy()
            self._dither_phase = np.zeros(n)
        z = np.exp(1j * self.omega)
        self._hpf_gain = (z - 1.0) / (z + self.h)  # H(e^{j omega}) of eq. (6)
        self.phase_lag = np.angle(self._hpf_gain) + self._dither_phase  # phi, rad
        if isinstance(demodulation_phase, str):
            if demodulation_phase != COMPENSATE_HPF:
                raise ValueError(f"demodulation_phase={demodulation_phase!r} must be a number (rad) "
                                 f"or {COMPENSATE_HPF!r}")
            self.demodulation_phase = self.phase_lag.copy()
        else:
            self.demodulation_phase = broadcast_param("demodulation_phase", demodulation_phase, n)
        # cos(phi - psi): the share of the dither's component in xi that the demodulation keeps
        self._in_phase = np.cos(self.phase_lag - self.demodulation_phase)
        require("demodulation_phase", demodulation_phase, np.abs(self._in_phase) >= 0.05,
                "at least 0.05 from quadrature with the dither "
                f"(cos(phi - psi) = {self._in_phase.round(3).tolist()})")
        self.theta_margin = broadcast_param("theta_margin", theta_margin, n)
        require("theta_margin", theta_margin, (self.theta_margin >= 0) & (self.theta_margin < self._dither_amp),
                f">= 0 and below the dither amplitude in the position {self._dither_amp.round(6).tolist()}")
        if self.bounds is not None:
            self._theta_bounds = (self.bounds[0] - self.theta_margin, self.bounds[1] + self.theta_margin)
        else:
            require("theta_margin", theta_margin, self.theta_margin == 0, "0 without bounds")
            self._theta_bounds = None
        # Signed gain that descends on the (sign-corrected) objective, see the class docstring.
        self._gamma_used = np.sign(self._in_phase) * np.abs(self.gamma)
        # HPF of eq. (6): xi(k) + h*xi(k-1) = J(k) - J(k-1), i.e. b = [1, -1], a = [1, h].
        self._hpf_sos = [np.array([[1.0, -1.0, 0.0, 1.0, hi, 0.0]]) for hi in self.h]
        self.reset()

    # ----------------------------------------------------------------------------- contract
    def reset(self) -> None:
        """Back to the state right after construction."""
        n = self._theta0.size
        self._k = 0
        self._theta = clip(self._theta0.copy(), self._theta_bounds)
        self._position = self._quantise(self._theta0.copy())
        self._dtheta = np.zeros(n)
        self._xi = np.zeros(n)
        self._change = np.zeros(n)
        self._dither = np.zeros(n)
        self._demod = np.zeros(n)
        self._objective = np.full(n, np.nan)
        self._pending = False
        self._hpf = [StreamingSOS(s) for s in self._hpf_sos]

    def ask(self) -> FloatArray:
        """Position to apply at iteration ``k`` (dither included); the change is in ``state``.

        Calling ``ask`` again before ``tell`` returns the same position.
        """
        if not self._pending:
            k = self._k
            self._dither = self._dither_amp * np.cos(self.omega * k + self._dither_phase)
            target = clip(self._theta + self._dither, self.bounds)
            new_position = self._quantise(target)
            self._change = new_position - self._position
            self._position = new_position
            self._pending = True
        return self._position.copy()

    def tell(self, J: ArrayLike) -> None:
        """Objective measured at the last asked position (scalar, or one per parameter)."""
        if not self._pending:
            self.ask()
        j = objective_vector(J, self._theta0.size, -1.0 if self.maximize else 1.0)
        self._objective = j
        k = self._k
        for i, f in enumerate(self._hpf):
            if not f.primed:
                f.prime(j[i])  # J(-1) = J(0), xi(-1) = 0: no start-up transient
            self._xi[i] = f.step(j[i])
        self._demod = self.a * np.cos(self.omega * k + self.demodulation_phase)
        self._dtheta = -self._gamma_used * self._xi * self._demod
        self._theta = clip(self._theta + self._dtheta, self._theta_bounds)  # anti-windup
        self._k += 1
        self._pending = False

    @property
    def theta(self) -> FloatArray:
        """Current estimate without dither (centre of the dither orbit)."""
        return self._theta.copy()

    @property
    def iteration(self) -> int:
        """Number of completed ask/tell pairs."""
        return self._k

    @property
    def state(self) -> dict:
        """Every internal signal, for logging."""
        return {
            "iteration": self._k,
            "theta": self._theta.copy(),
            "position": self._position.copy(),
            "change": self._change.copy(),
            "delta_theta": self._dtheta.copy(),
            "gradient": self._dtheta / self.averaged_gain,  # averaged estimate of dJ/dtheta
            "xi": self._xi.copy(),
            "dither": self._dither.copy(),
            "demodulation": self._demod.copy(),
            "objective": self._objective.copy(),
            "hpf_zi": [f.zi.copy() for f in self._hpf],
            "gamma_used": self._gamma_used.copy(),
            "structure": self.structure,
        }

    # ----------------------------------------------------------------------------- helpers
    @property
    def averaged_gain(self) -> FloatArray:
        """``G`` with ``mean(delta_theta) ~ G*dJ/dtheta`` per iteration (negative: descent)."""
        G = (-self._gamma_used * self.a * self._dither_amp * np.abs(self._hpf_gain)
             * self._in_phase / 2.0)
        return -G if self.maximize else G

    def _quantise(self, x: FloatArray) -> FloatArray:
        if self.quantum is None:
            return clip(x, self.bounds)
        if self.bounds is None:
            origin = self._theta0
            return origin + np.round((x - origin) / self.quantum) * self.quantum
        lo, hi = self.bounds
        n_max = np.floor((hi - lo) / self.quantum + 1e-9)
        steps = np.clip(np.round((x - lo) / self.quantum), 0, n_max)
        return lo + steps * self.quantum

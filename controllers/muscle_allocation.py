"""Per-tick distribution of desired joint torques over the muscles of each leg.

DESIGN.md §5: one NNLS per leg every control tick, moment arms x muscle gain at the current
length and velocity, passive force subtracted, reserves priced far above muscles, excitation from
inverted first-order activation dynamics. Everything is vectorised over all muscles at once
(DESIGN.md §7: a per-muscle ``mju_muscleGain`` loop is too slow from Python).
"""
from __future__ import annotations

import mujoco
import numpy as np
from scipy.optimize._slsqplib import nnls as _nnls  # scipy.optimize.nnls minus input checks

# Weights of the allocation cost (untuned, chosen so that reserves cost >= 20x a muscle, which
# DESIGN.md §5 found keeps reserves near 3 % of the joint torque):
TORQUE_SCALE_NM = 5.0        # tracking error normalisation
ACTIVATION_WEIGHT = 0.02     # cost of a unit activation relative to one TORQUE_SCALE of error
RESERVE_SCALE_NM = 5.0       # reserve normalisation
RESERVE_WEIGHT = 2.0         # cost of one RESERVE_SCALE of reserve torque


class MuscleModel:
    """Vectorised MuJoCo muscle force curves (mju_muscleGain / mju_muscleBias / mju_muscleDynamics)."""

    def __init__(self, model: mujoco.MjModel, muscle_ids: np.ndarray):
        self.ids = np.asarray(muscle_ids)
        prm = model.actuator_gainprm[self.ids]
        lr = model.actuator_lengthrange[self.ids]
        self.range0 = prm[:, 0].copy()
        self.fmax = prm[:, 2].copy()
        self.lmin = prm[:, 4].copy()
        self.lmax = prm[:, 5].copy()
        self.vmax = prm[:, 6].copy()
        self.fpmax = prm[:, 7].copy()
        self.fvmax = prm[:, 8].copy()
        self.lr0 = lr[:, 0].copy()
        self.l0 = (lr[:, 1] - lr[:, 0]) / np.maximum(prm[:, 1] - prm[:, 0], mujoco.mjMINVAL)
        dyn = model.actuator_dynprm[self.ids]
        self.tau_act = dyn[:, 0].copy()
        self.tau_deact = dyn[:, 1].copy()
        # precomputed constants of the curves
        self._c_lo = 0.5 * (1.0 - self.lmin)
        self._c_hi = 0.5 * (self.lmax - 1.0)
        self._y = self.fvmax - 1.0
        self._inv_l0 = 1.0 / self.l0
        self._inv_vl0 = 1.0 / (self.l0 * self.vmax)
        self._neg_fmax = -self.fmax
        self._neg_fpass = -self.fmax * self.fpmax
        self._inv_b1 = 1.0 / (0.5 * (1.0 + self.lmax) - 1.0)

    def normalised(self, length: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        L = self.range0 + (length - self.lr0) / self.l0
        V = velocity / (self.l0 * self.vmax)
        return L, V

    def force_length(self, L: np.ndarray) -> np.ndarray:
        """MuJoCo's piecewise-quadratic active force-length curve (zero outside [lmin, lmax])."""
        c = np.where(L < 1.0, self._c_lo, self._c_hi)  # half-widths of each side
        u = np.abs(L - 1.0) / c
        w = np.maximum(2.0 - u, 0.0)
        return np.where(u <= 1.0, 1.0 - 0.5 * u * u, 0.5 * w * w)

    def force_velocity(self, V: np.ndarray) -> np.ndarray:
        """MuJoCo's force-velocity curve: (V+1)^2 shortening, saturating at fvmax lengthening."""
        vs = np.maximum(np.minimum(V, 0.0), -1.0) + 1.0
        vl = self._y - np.minimum(np.maximum(V, 0.0), self._y)
        return np.where(V <= 0.0, vs * vs, self.fvmax - vl * vl / self._y)

    def gain_bias(self, length: np.ndarray, velocity: np.ndarray, with_length: bool = False):
        """Force = gain * activation + bias (N, negative = pulling), as MuJoCo computes it;
        with ``with_length`` also the normalised fibre lengths."""
        L = self.range0 + (length - self.lr0) * self._inv_l0
        V = velocity * self._inv_vl0
        gain = self._neg_fmax * self.force_length(L) * self.force_velocity(V)
        x = np.maximum(L - 1.0, 0.0) * self._inv_b1
        passive = np.where(x <= 1.0, 0.5 * x * x, x - 0.5)
        if with_length:
            return gain, self._neg_fpass * passive, L
        return gain, self._neg_fpass * passive

    def excitation_for(self, act: np.ndarray, act_target: np.ndarray, dt: float) -> np.ndarray:
        """Excitation that brings activation from ``act`` to ``act_target`` in ``dt`` seconds.

        Inverts MuJoCo's first-order muscle dynamics, tau = tau_act (0.5 + 1.5 a) when rising and
        tau_deact / (0.5 + 1.5 a) when falling (Millard et al. 2013), over one interval.
        """
        a = np.minimum(np.maximum(act, 0.0), 1.0)
        rising = act_target > a
        tau = np.where(rising, self.tau_act * (0.5 + 1.5 * a), self.tau_deact / (0.5 + 1.5 * a))
        e = np.exp(-dt / tau)
        u = (act_target - a * e) / (1.0 - e)
        return np.minimum(np.maximum(u, 0.0), 1.0)


class LegAllocator:
    """NNLS allocation for the muscles of one leg plus priced reserves at its joints.

    Cost: |(A a + r - b)/TORQUE_SCALE|^2 + ACTIVATION_WEIGHT |a|^2
    + RESERVE_WEIGHT |r/RESERVE_SCALE|^2, a >= 0 (and a <= 1 by a second pass), r free. For a
    fixed a the optimal reserve is r = k (b - A a) with k = s^2 / (s^2 + w) (s = reserve/torque
    scale ratio, w = RESERVE_WEIGHT); substituting it leaves an NNLS in a alone with the tracking
    rows weighted by sqrt(w / (s^2 + w)) — the same optimum with 9 unknowns instead of 15.
    """

    def __init__(self, n_muscles: int, n_joints: int = 3):
        self.n = n_muscles
        self.j = n_joints
        s2 = (RESERVE_SCALE_NM / TORQUE_SCALE_NM) ** 2
        self._k_res = s2 / (s2 + RESERVE_WEIGHT)
        self._w_track = np.sqrt(RESERVE_WEIGHT / (s2 + RESERVE_WEIGHT)) / TORQUE_SCALE_NM
        self._a = np.zeros((n_joints + n_muscles, n_muscles))
        self._a[n_joints:, :] = np.sqrt(ACTIVATION_WEIGHT) * np.eye(n_muscles)
        self._b = np.zeros(n_joints + n_muscles)

    def solve(self, torque_per_act: np.ndarray, torque_needed: np.ndarray,
              n_free: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Activations (n,) in [0, 1] and reserve torque (3,) N m.

        ``torque_per_act`` (3, n): joint torque per unit activation; ``torque_needed`` (3,): the
        torque the activations plus reserves must add to the passive/other torques. ``n_free``:
        only the first ``n_free`` muscles take part (the others, e.g. reflex-driven ones, get 0).
        """
        j = self.j
        a, b = self._a, self._b
        if n_free is not None and n_free < self.n:
            torque_per_act = torque_per_act.copy()
            torque_per_act[:, n_free:] = 0.0
        a[:j] = torque_per_act * self._w_track
        b[:j] = torque_needed * self._w_track
        act, _, _ = _nnls(a, b, 200)
        if act.max() > 1.0:
            # saturated muscles: pin at 1, re-solve the rest
            sat = act >= 1.0
            b[:j] = (torque_needed - torque_per_act[:, sat].sum(axis=1)) * self._w_track
            a[:j, sat] = 0.0
            x, _, _ = _nnls(a, b, 200)
            act = np.where(sat, 1.0, np.minimum(x, 1.0))
        reserve = self._k_res * (torque_needed - torque_per_act @ act)
        return act, reserve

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

    def gain_bias(self, length: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Force = gain * activation + bias (N, negative = pulling), as MuJoCo computes it."""
        L = self.range0 + (length - self.lr0) * self._inv_l0
        V = velocity * self._inv_vl0
        gain = self._neg_fmax * self.force_length(L) * self.force_velocity(V)
        x = np.maximum(L - 1.0, 0.0) * self._inv_b1
        passive = np.where(x <= 1.0, 0.5 * x * x, x - 0.5)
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
    """NNLS allocation for the 9 muscles of one leg plus priced reserves at its 3 joints."""

    def __init__(self, n_muscles: int, n_joints: int = 3):
        self.n = n_muscles
        self.j = n_joints
        nvar = n_muscles + 2 * n_joints
        self._a = np.zeros((n_joints + nvar, nvar))
        self._b = np.zeros(n_joints + nvar)
        w_act = np.sqrt(ACTIVATION_WEIGHT)
        w_res = np.sqrt(RESERVE_WEIGHT)
        self._a[n_joints:n_joints + n_muscles, :n_muscles] = w_act * np.eye(n_muscles)
        self._a[n_joints + n_muscles:, n_muscles:] = w_res * np.eye(2 * n_joints)
        # reserve columns in the torque rows (one reserve unit = RESERVE_SCALE_NM)
        r = RESERVE_SCALE_NM / TORQUE_SCALE_NM
        self._a[:n_joints, n_muscles:n_muscles + n_joints] = r * np.eye(n_joints)
        self._a[:n_joints, n_muscles + n_joints:] = -r * np.eye(n_joints)

    def solve(self, torque_per_act: np.ndarray, torque_needed: np.ndarray,
              fixed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Activations (n,) in [0, 1] and reserve torque (3,) N m.

        ``torque_per_act`` (3, n): joint torque per unit activation; ``torque_needed`` (3,): the
        torque the activations plus reserves must add to the passive/other torques. ``fixed``: a
        mask of muscles that must stay inactive in this solve (e.g. reflex-driven ones).
        """
        a = self._a
        n, j = self.n, self.j
        a[:j, :n] = torque_per_act / TORQUE_SCALE_NM
        if fixed is not None:
            a[:j, :n][:, fixed] = 0.0
        b = self._b
        b[:j] = torque_needed / TORQUE_SCALE_NM
        x, _, _ = _nnls(a, b, 200)
        act = x[:n]
        if act.max() > 1.0:
            # saturated muscles: pin at 1, re-solve the rest
            sat = act >= 1.0
            b[:j] = (torque_needed - torque_per_act[:, sat].sum(axis=1)) / TORQUE_SCALE_NM
            a[:j, :n][:, sat] = 0.0
            x, _, _ = _nnls(a, b, 200)
            act = np.where(sat, 1.0, np.minimum(x[:n], 1.0))
        reserve = (x[n:n + j] - x[n + j:]) * RESERVE_SCALE_NM
        return act, reserve

"""Per-tick distribution of desired joint torques over the muscles of each leg.

DESIGN.md §5: one NNLS per leg every control tick, moment arms x muscle gain at the current
length and velocity, passive force subtracted, reserves priced far above muscles, excitation from
inverted first-order activation dynamics. The per-tick arithmetic is compiled with numba: on
arrays of 9-18 entries each NumPy or SciPy call costs more in overhead than in work (issue 2).
"""
from __future__ import annotations

import mujoco
import numpy as np
from numba import njit

# Weights of the allocation cost (untuned, chosen so that reserves cost >= 20x a muscle, which
# DESIGN.md §5 found keeps reserves near 3 % of the joint torque):
TORQUE_SCALE_NM = 5.0        # tracking error normalisation
ACTIVATION_WEIGHT = 0.02     # cost of a unit activation relative to one TORQUE_SCALE of error
RESERVE_SCALE_NM = 5.0       # reserve normalisation
RESERVE_WEIGHT = 2.0         # cost of one RESERVE_SCALE of reserve torque

# rows of MuscleModel.consts (one column per muscle)
(_RANGE0, _LR0, _INV_L0, _INV_VL0, _C_LO, _C_HI, _FVMAX, _Y, NEG_FMAX, _NEG_FPASS, _INV_B1,
 _TAU_ACT, _TAU_DEACT) = range(13)


@njit(cache=True)
def muscle_curves(c, length, velocity, gain, bias, L):
    """MuJoCo's muscle gain and bias (mju_muscleGain / mju_muscleBias: piecewise-quadratic
    force-length, (V+1)^2 force-velocity saturating at fvmax, quadratic-then-linear passive
    force) and normalised fibre length ``L``, for the muscles whose constants are ``c[:, i]``."""
    for i in range(length.shape[0]):
        li = c[_RANGE0, i] + (length[i] - c[_LR0, i]) * c[_INV_L0, i]
        v = velocity[i] * c[_INV_VL0, i]
        u = abs(li - 1.0) / (c[_C_LO, i] if li < 1.0 else c[_C_HI, i])
        if u <= 1.0:
            fl = 1.0 - 0.5 * u * u
        else:
            w = max(2.0 - u, 0.0)
            fl = 0.5 * w * w
        if v <= 0.0:
            vs = max(v, -1.0) + 1.0
            fv = vs * vs
        else:
            y = c[_Y, i]
            vl = y - min(v, y)
            fv = c[_FVMAX, i] - vl * vl / y
        gain[i] = c[NEG_FMAX, i] * fl * fv
        x = max(li - 1.0, 0.0) * c[_INV_B1, i]
        bias[i] = c[_NEG_FPASS, i] * (0.5 * x * x if x <= 1.0 else x - 0.5)
        L[i] = li


@njit(cache=True)
def excitation_for(c, act, act_target, dt, out):
    """Excitation that brings activation from ``act`` to ``act_target`` in ``dt`` seconds.

    Inverts MuJoCo's first-order muscle dynamics, tau = tau_act (0.5 + 1.5 a) when rising and
    tau_deact / (0.5 + 1.5 a) when falling (Millard et al. 2013), over one interval.
    """
    for i in range(act.shape[0]):
        a = min(max(act[i], 0.0), 1.0)
        if act_target[i] > a:
            tau = c[_TAU_ACT, i] * (0.5 + 1.5 * a)
        else:
            tau = c[_TAU_DEACT, i] / (0.5 + 1.5 * a)
        e = np.exp(-dt / tau)
        out[i] = min(max((act_target[i] - a * e) / (1.0 - e), 0.0), 1.0)


@njit(cache=True)
def _least_squares(A, b, cols, k, z):
    """z = argmin |A[:, cols[:k]] z - b| (z = 0 elsewhere) by Householder QR, columns taken in
    the order of ``cols``; a column numerically dependent on the earlier ones gets 0."""
    m, n = A.shape
    for j in range(n):
        z[j] = 0.0
    R = np.empty((m, k))
    scale = 0.0
    for c in range(k):
        s = 0.0
        for i in range(m):
            R[i, c] = A[i, cols[c]]
            s += abs(R[i, c])
        scale = max(scale, s)
    tiny = 1e-13 * scale
    y = b.copy()
    dependent = np.zeros(k, np.bool_)
    row = 0                             # next pivot row
    for c in range(k):
        below = 0.0
        for i in range(row + 1, m):
            below += R[i, c] * R[i, c]
        x0 = R[row, c] if row < m else 0.0
        norm = np.sqrt(x0 * x0 + below)
        if norm <= tiny:
            dependent[c] = True
            continue
        alpha = -norm if x0 > 0.0 else norm
        v0 = x0 - alpha
        vv = v0 * v0 + below
        R[row, c] = v0                  # the reflector v, stored in place of the column
        for cc in range(c + 1, k):
            s = 0.0
            for i in range(row, m):
                s += R[i, c] * R[i, cc]
            s *= 2.0 / vv
            for i in range(row, m):
                R[i, cc] -= s * R[i, c]
        s = 0.0
        for i in range(row, m):
            s += R[i, c] * y[i]
        s *= 2.0 / vv
        for i in range(row, m):
            y[i] -= s * R[i, c]
        R[row, c] = alpha
        row += 1
    for c in range(k - 1, -1, -1):      # back substitution over the independent columns
        if dependent[c]:
            continue
        row -= 1
        s = y[row]
        for cc in range(c + 1, k):
            if not dependent[cc]:
                s -= R[row, cc] * z[cols[cc]]
        z[cols[c]] = s / R[row, c]


@njit(cache=True)
def nnls(A, b, x, maxiter):
    """min |A x - b| subject to x >= 0 (Lawson & Hanson 1974, ch. 23 active-set algorithm),
    written into ``x``; False if ``maxiter`` inner iterations did not converge."""
    m, n = A.shape
    free = np.zeros(n, np.bool_)
    cols = np.empty(n, np.int64)        # the free columns in the order they entered
    k = 0
    z = np.zeros(n)
    w = np.empty(n)
    norm1 = 0.0
    for j in range(n):
        s = 0.0
        for i in range(m):
            s += abs(A[i, j])
        norm1 = max(norm1, s)
    tol = 10.0 * max(m, n) * 2.220446049250313e-16 * norm1
    for j in range(n):
        x[j] = 0.0
    iterations = 0
    while True:
        for j in range(n):              # w = A^T (b - A x)
            w[j] = 0.0
        for i in range(m):
            r = b[i]
            for j in range(n):
                r -= A[i, j] * x[j]
            for j in range(n):
                w[j] += A[i, j] * r
        while True:
            best, wmax = -1, tol
            for j in range(n):
                if not free[j] and w[j] > wmax:
                    best, wmax = j, w[j]
            if best < 0:
                return True
            cols[k] = best
            _least_squares(A, b, cols, k + 1, z)
            if z[best] > 0.0:
                free[best] = True
                k += 1
                break
            w[best] = 0.0               # dependent, or no descent along it (round-off)
        while True:
            iterations += 1
            if iterations > maxiter:
                return False
            alpha, drop = np.inf, -1
            for c in range(k):
                j = cols[c]
                if z[j] <= 0.0:
                    t = x[j] / (x[j] - z[j])
                    if t < alpha:
                        alpha, drop = t, j
            if drop < 0:
                break
            for j in range(n):
                x[j] += alpha * (z[j] - x[j])
            x[drop] = 0.0
            kept = 0
            for c in range(k):
                j = cols[c]
                if x[j] > 0.0:
                    cols[kept] = j
                    kept += 1
                else:
                    free[j] = False
                    x[j] = 0.0
            k = kept
            _least_squares(A, b, cols, k, z)
        for j in range(n):
            x[j] = z[j]


@njit(cache=True)
def solve_leg(A, b, torque_per_act, torque_needed, w_track, k_res, act, reserve):
    """``LegAllocator.solve`` on preallocated arrays: ``A`` (3 + n, n) with the activation
    rows set, ``b`` (3 + n,) with zeros below row 3; outputs ``act`` (n,), ``reserve`` (3,)."""
    j, n = torque_per_act.shape
    for r in range(j):
        for c in range(n):
            A[r, c] = torque_per_act[r, c] * w_track
        b[r] = torque_needed[r] * w_track
    if not nnls(A, b, act, 200):
        raise RuntimeError("NNLS did not converge")
    saturated = False
    for c in range(n):
        if act[c] > 1.0:
            saturated = True
    if saturated:
        # saturated muscles: pin at 1, re-solve the rest
        sat = act >= 1.0
        for r in range(j):
            s = 0.0
            for c in range(n):
                if sat[c]:
                    s += torque_per_act[r, c]
                    A[r, c] = 0.0
            b[r] = (torque_needed[r] - s) * w_track
        if not nnls(A, b, act, 200):
            raise RuntimeError("NNLS did not converge")
        for c in range(n):
            act[c] = 1.0 if sat[c] else min(act[c], 1.0)
    for r in range(j):
        s = 0.0
        for c in range(n):
            s += torque_per_act[r, c] * act[c]
        reserve[r] = k_res * (torque_needed[r] - s)


class MuscleModel:
    """MuJoCo muscle force curves and activation dynamics for the muscles ``muscle_ids``;
    ``consts`` holds the per-muscle constants the compiled kernels read."""

    def __init__(self, model: mujoco.MjModel, muscle_ids: np.ndarray):
        self.ids = np.asarray(muscle_ids)
        prm = model.actuator_gainprm[self.ids]
        lr = model.actuator_lengthrange[self.ids]
        self.fmax, self.vmax, self.lr0 = prm[:, 2].copy(), prm[:, 6].copy(), lr[:, 0].copy()
        self.l0 = (lr[:, 1] - lr[:, 0]) / np.maximum(prm[:, 1] - prm[:, 0], mujoco.mjMINVAL)
        lmin, lmax, vmax, fpmax, fvmax = prm[:, 4], prm[:, 5], prm[:, 6], prm[:, 7], prm[:, 8]
        dyn = model.actuator_dynprm[self.ids]
        c = np.empty((13, len(self.ids)))
        c[_RANGE0], c[_LR0], c[_INV_L0] = prm[:, 0], lr[:, 0], 1.0 / self.l0
        c[_INV_VL0] = 1.0 / (self.l0 * vmax)
        c[_C_LO], c[_C_HI] = 0.5 * (1.0 - lmin), 0.5 * (lmax - 1.0)  # force-length half-widths
        c[_FVMAX], c[_Y] = fvmax, fvmax - 1.0
        c[NEG_FMAX], c[_NEG_FPASS] = -self.fmax, -self.fmax * fpmax
        c[_INV_B1] = 1.0 / (0.5 * (1.0 + lmax) - 1.0)
        c[_TAU_ACT], c[_TAU_DEACT] = dyn[:, 0], dyn[:, 1]
        self.consts = c

    def normalised(self, length: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Normalised fibre length and velocity (optimal lengths, L0 vmax)."""
        c = self.consts
        return c[_RANGE0] + (length - c[_LR0]) * c[_INV_L0], velocity * c[_INV_VL0]

    def gain_bias(self, length: np.ndarray, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Force = gain * activation + bias (N, negative = pulling), as MuJoCo computes it."""
        n = len(self.ids)
        gain, bias, L = np.empty(n), np.empty(n), np.empty(n)
        muscle_curves(self.consts, np.asarray(length, float), np.asarray(velocity, float),
                      gain, bias, L)
        return gain, bias


class LegAllocator:
    """NNLS allocation for the muscles of one leg plus priced reserves at its joints.

    Cost: |(A a + r - b)/TORQUE_SCALE|^2 + ACTIVATION_WEIGHT |a|^2
    + RESERVE_WEIGHT |r/RESERVE_SCALE|^2, a >= 0 (and a <= 1 by a second pass), r free. For a
    fixed a the optimal reserve is r = k (b - A a) with k = s^2 / (s^2 + w) (s = reserve/torque
    scale ratio, w = RESERVE_WEIGHT); substituting it leaves an NNLS in a alone with the tracking
    rows weighted by sqrt(w / (s^2 + w)) — the same optimum with 9 unknowns instead of 15. The
    activation rows make the NNLS matrix full column rank: the optimum is unique.
    """

    def __init__(self, n_muscles: int, n_joints: int = 3):
        self.n = n_muscles
        self.j = n_joints
        s2 = (RESERVE_SCALE_NM / TORQUE_SCALE_NM) ** 2
        self.k_res = s2 / (s2 + RESERVE_WEIGHT)
        self.w_track = np.sqrt(RESERVE_WEIGHT / (s2 + RESERVE_WEIGHT)) / TORQUE_SCALE_NM
        self.a = np.zeros((n_joints + n_muscles, n_muscles))
        self.a[n_joints:, :] = np.sqrt(ACTIVATION_WEIGHT) * np.eye(n_muscles)
        self.b = np.zeros(n_joints + n_muscles)

    def solve(self, torque_per_act: np.ndarray, torque_needed: np.ndarray,
              n_free: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Activations (n,) in [0, 1] and reserve torque (3,) N m.

        ``torque_per_act`` (3, n): joint torque per unit activation; ``torque_needed`` (3,): the
        torque the activations plus reserves must add to the passive/other torques. ``n_free``:
        only the first ``n_free`` muscles take part (the others, e.g. reflex-driven ones, get 0).
        """
        torque_per_act = np.array(torque_per_act, dtype=float)
        if n_free is not None:
            torque_per_act[:, n_free:] = 0.0
        act, reserve = np.empty(self.n), np.empty(self.j)
        solve_leg(self.a, self.b, torque_per_act, np.asarray(torque_needed, float),
                  self.w_track, self.k_res, act, reserve)
        return act, reserve

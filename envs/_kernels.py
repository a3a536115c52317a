"""Compiled (numba) read-outs of the logging path: joint torques.

On arrays of 6-18 entries each NumPy or SciPy call costs more in overhead than in work; these
kernels do the same floating-point operations in the same order as the NumPy/SciPy code they
replace, so their results are bit-identical to it (tests/test_kernels.py checks).
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def joint_torques(moment, rownnz, rowadr, colind, force, group, column_joint, extra_device, out):
    """Joint torques from MuJoCo's sparse ``actuator_moment``: ``out`` rows muscle, reserve,
    device, net.

    ``out[g, j]`` (g < 3) = sum over the actuators ``i`` with ``group[i] == g`` (ascending
    ``i``; -1: none) of moment(i, dof) x ``force[i]``, where ``column_joint[dof] == j`` (-1: a
    dof not reported); the device row then gets ``extra_device`` added, and net = (muscle +
    device) + reserve. The same products and the same summation order as densifying the moment
    (``mju_sparse2dense``) and summing ``moment[ids][:, dofs] * force[ids, None]`` over axis 0.
    """
    out[:] = 0.0
    for i in range(rownnz.shape[0]):
        g = group[i]
        if g < 0:
            continue
        f = force[i]
        start = rowadr[i]
        for k in range(start, start + rownnz[i]):
            j = column_joint[colind[k]]
            if j >= 0:
                out[g, j] += moment[k] * f
    for j in range(out.shape[1]):
        out[2, j] += extra_device[j]
        out[3, j] = out[0, j] + out[2, j] + out[1, j]


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels on their argument types."""
    i32 = np.zeros(1, np.int32)
    joint_torques(np.zeros(1), i32, i32, i32, np.zeros(1), np.zeros(1, np.int64),
                  np.zeros(1, np.int64), np.zeros(1), np.zeros((4, 1)))

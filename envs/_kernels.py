"""Compiled (numba) read-outs: per tick the floor contacts and the state check, and on the
logging path the joint torques and the EMG envelope filter.

On arrays of 6-18 entries each NumPy or SciPy call costs more in overhead than in work; these
kernels do the same floating-point operations in the same order as the NumPy/SciPy code they
replace, so their results are bit-identical to it (tests/test_kernels.py checks).
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def joint_torques(moment, rownnz, rowadr, colind, force, group, column_joint, extra_device, out):
    """Joint torques from MuJoCo's sparse ``actuator_moment``: ``out`` rows muscle, device,
    reserve, net (the order of ``/walker/torques``).

    ``out[g, j]`` (g < 3) = sum over the actuators ``i`` with ``group[i] == g`` (ascending
    ``i``; -1: none) of moment(i, dof) x ``force[i]``, where ``column_joint[dof] == j`` (-1: a
    dof not reported); the device row (1) then gets ``extra_device`` added, and net = (muscle +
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
        out[1, j] += extra_device[j]
        out[3, j] = out[0, j] + out[1, j] + out[2, j]


@njit(cache=True)
def walker_state(xpos, root_body, qpos, pitch_qpos, subtree_linvel, joint_qpos, qvel, joint_dof,
                 out):
    """``out``: pelvis x and z (the root body's world position), pitch (its hinge), COM forward
    velocity (``subtree_linvel`` of the root body, after ``mj_subtreeVel``), then the joints'
    qpos and qvel at ``joint_qpos`` / ``joint_dof``."""
    out[0], out[1], out[2], out[3] = (xpos[root_body, 0], xpos[root_body, 2], qpos[pitch_qpos],
                                      subtree_linvel[root_body, 0])
    n = joint_qpos.shape[0]
    for j in range(n):
        out[4 + j] = qpos[joint_qpos[j]]
        out[4 + n + j] = qvel[joint_dof[j]]


@njit(cache=True)
def muscle_state(ctrl, act, force, muscle_ids, muscle_act, out):
    """``out`` (3, muscles): excitation (``ctrl``), activation (``act``), force (N, tension
    positive: -``actuator_force``)."""
    for m in range(muscle_ids.shape[0]):
        out[0, m] = ctrl[muscle_ids[m]]
        out[1, m] = act[muscle_act[m]]
        out[2, m] = -force[muscle_ids[m]]


#: `read_step`'s verdicts, in the order it checks them.
(STEP_OK, STEP_NOT_FINITE, STEP_MUJOCO_WARNING, STEP_PELVIS_LOW, STEP_TRUNK_PITCHED,
 STEP_NON_FOOT_CONTACT) = range(6)


@njit(cache=True)
def read_step(sensordata, name_force_adr, non_foot_adr, qpos, qvel, warning_number,
              divergence_warnings, pelvis_z, min_pelvis_z, pitch, max_abs_pitch, force_out,
              normal_out):
    """After a step: the floor force on each foot contact name, and the fault checks.

    ``force_out[n]`` = the (x, y, z) world force on the foot from the floor, summed in order
    over the geoms of contact name ``n``, whose MuJoCo ``contact`` sensors start at
    ``sensordata`` addresses ``name_force_adr[n]`` (-1 pads a short row); ``normal_out[n]`` =
    its vertical (normal) force on the foot, ``-force_out[n, 2]``. Returns the first fault
    found, in this order, or `STEP_OK`: qpos and qvel not finite (from their sum, which is
    finite exactly when every term is: MuJoCo bounds the state far below overflow); a count in
    ``warning_number`` at one of ``divergence_warnings`` (MuJoCo reset the state); ``pelvis_z``
    below ``min_pelvis_z``; ``|pitch|`` above ``max_abs_pitch``; a non-foot geom touching the
    floor (any ``sensordata[non_foot_adr]`` > 0).
    """
    for n in range(name_force_adr.shape[0]):
        fx = fy = fz = 0.0
        for adr in name_force_adr[n]:
            if adr < 0:
                break
            fx += sensordata[adr]
            fy += sensordata[adr + 1]
            fz += sensordata[adr + 2]
        force_out[n, 0], force_out[n, 1], force_out[n, 2] = fx, fy, fz
        normal_out[n] = -fz
    total = 0.0
    for v in qpos:
        total += v
    for v in qvel:
        total += v
    if not np.isfinite(total):
        return STEP_NOT_FINITE
    for w in divergence_warnings:
        if warning_number[w] > 0:
            return STEP_MUJOCO_WARNING
    if pelvis_z < min_pelvis_z:
        return STEP_PELVIS_LOW
    if abs(pitch) > max_abs_pitch:
        return STEP_TRUNK_PITCHED
    for adr in non_foot_adr:
        if sensordata[adr] > 0.0:
            return STEP_NON_FOOT_CONTACT
    return STEP_OK


def biquad_coefficients(b, a) -> np.ndarray:
    """(b0, b1, b2, a1, a2) divided by a[0], as `scipy.signal.lfilter` normalises them."""
    if len(b) != 3 or len(a) != 3:
        raise ValueError(f"one biquad: 3 + 3 coefficients, got {len(b)} + {len(a)}")
    a0 = a[0]
    return np.array([b[0] / a0, b[1] / a0, b[2] / a0, a[1] / a0, a[2] / a0])


@njit(cache=True)
def emg_envelope(activation, calls, noise, start, noise_ratio, coef, zi, scale, out):
    """Raw EMG, full-wave rectified and filtered by one biquad, per sample and channel.

    ``activation`` is (samples, channels), the samples of consecutive `EmgModel.update` calls
    of ``calls[i]`` samples each (their sum is ``samples``). The noise of a call of ``n``
    samples is laid out as one ``standard_normal((2, n, channels))`` draw (the signal noise,
    then the sensor noise, C order), the calls' draws one after the other from
    ``noise[start]``. ``zi`` (2, channels), the filter state, is updated in place. ``out[0]`` =
    raw = activation x noise + noise_ratio x sensor noise; ``out[1]`` = filtered |raw| /
    ``scale``. The filter is ``scipy.signal.lfilter``'s direct form II transposed in its
    operation order (``coef``: :func:`biquad_coefficients`): y = z0 + b0 x; z0 = z1 + x b1 -
    y a1; z1 = x b2 - y a2.
    """
    b0, b1, b2, a1, a2 = coef[0], coef[1], coef[2], coef[3], coef[4]
    channels = activation.shape[1]
    for c in range(channels):
        z0 = zi[0, c]
        z1 = zi[1, c]
        row, signal_start = 0, start
        for n in calls:
            sensor = signal_start + n * channels
            for s in range(n):
                k = s * channels + c
                r = activation[row + s, c] * noise[signal_start + k] + noise_ratio * noise[sensor + k]
                out[0, row + s, c] = r
                x = abs(r)
                y = z0 + b0 * x
                z0 = z1 + x * b1 - y * a1
                z1 = x * b2 - y * a2
                out[1, row + s, c] = y / scale
            row += n
            signal_start += 2 * n * channels
        zi[0, c] = z0
        zi[1, c] = z1


def warm_up() -> None:
    """Compile (or load from numba's cache) the kernels on their argument types."""
    i32 = np.zeros(1, np.int32)
    read_step(np.zeros(3), np.zeros((1, 1), np.int64), np.zeros(1, np.int64), np.zeros(1),
              np.zeros(1), i32, np.zeros(1, np.int64), 1.0, 0.0, 0.0, 1.0, np.zeros((1, 3)),
              np.zeros(1))
    joint_torques(np.zeros(1), i32, i32, i32, np.zeros(1), np.zeros(1, np.int64),
                  np.zeros(1, np.int64), np.zeros(1), np.zeros((4, 1)))
    walker_state(np.zeros((1, 3)), 0, np.zeros(1), 0, np.zeros((1, 3)), np.zeros(1, np.int64),
                 np.zeros(1), np.zeros(1, np.int64), np.zeros(6))
    muscle_state(np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1, np.int64),
                 np.zeros(1, np.int64), np.zeros((3, 1)))
    emg_envelope(np.zeros((1, 1)), np.ones(1, np.int64), np.zeros(2), 0, 0.0, np.ones(5),
                 np.zeros((2, 1)), 1.0,
                 np.zeros((2, 1, 1)))

"""The logging path's compiled read-outs equal the NumPy/SciPy code they replace, bit for bit."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy import signal

from esc_testbed.envs.emg import EmgModel
from esc_testbed.envs.environment import build_simulation
from esc_testbed.scenarios.config import load_scenario


def _dense_joint_torques(simulation) -> dict[str, np.ndarray]:
    """The reference: densify the whole moment matrix, then pick the walker's joint columns."""
    model, data = simulation.model, simulation.data
    moment = np.zeros((model.nu, model.nv))
    mujoco.mju_sparse2dense(moment, data.actuator_moment, data.moment_rownnz,
                            data.moment_rowadr, data.moment_colind)
    per_actuator = moment[:, simulation.joint_dof] * data.actuator_force[:, None]
    muscle = per_actuator[simulation.muscle_ids].sum(axis=0)
    reserve = per_actuator[simulation.reserve_ids].sum(axis=0)
    device = per_actuator[simulation.device_ids].sum(axis=0) + simulation.device_joint_torque
    return {"muscle": muscle, "device": device, "reserve": reserve, "net": muscle + device + reserve}


@pytest.mark.parametrize("scenario_name", ["walk-smoke", "exo-fsf"])
def test_sparse_joint_torques_equal_the_dense_ones(scenario_name):
    scenario, _ = load_scenario(scenario_name, [])
    simulation = build_simulation(scenario)
    device_loaded = False  # the cable is slack for part of the cycle: loaded at some checked tick
    for tick in range(300):
        simulation.tick()
        if tick % 7 == 0:
            got, want = simulation.joint_torques(), _dense_joint_torques(simulation)
            assert got.keys() == want.keys()
            for key in want:
                np.testing.assert_array_equal(got[key], want[key], err_msg=key)
            device_loaded |= bool(np.any(want["device"] != 0))
    assert np.any(want["muscle"] != 0) and np.any(want["reserve"] != 0)
    if scenario_name != "walk-smoke":
        assert len(simulation.device_ids) > 0 and device_loaded


def _scipy_emg(n, rate_hz, seed, blocks, noise_ratio=0.05, cutoff_hz=6.0):
    """The reference: the former EmgModel.update, one lfilter call and one draw per block."""
    rng = np.random.default_rng(seed)
    b, a = signal.butter(2, cutoff_hz, fs=rate_hz)
    mvc = np.sqrt(2.0 / np.pi) * np.sqrt(1.0 + noise_ratio**2)
    floor = np.sqrt(2.0 / np.pi) * noise_ratio
    zi = signal.lfilter_zi(b, a)[:, None] * floor * np.ones(n)[None, :]
    out, raws = [], []
    for block in blocks:
        noise = rng.standard_normal((2, *block.shape))
        raw = block * noise[0] + noise_ratio * noise[1]
        rectified, zi = signal.lfilter(b, a, np.abs(raw), axis=0, zi=zi)
        out.append(rectified / mvc)
        raws.append(raw)
    return out, raws


def test_emg_envelope_equals_scipy_lfilter_for_any_block_sizes():
    rng = np.random.default_rng(1)
    n = 18
    sizes = [1, 2, 2, 3, 1, 7, 2, 50, 2, 1, 400, 2, 2, 5000, 1]
    blocks = [rng.uniform(0, 1, (k, n)) for k in sizes]
    want, want_raw = _scipy_emg(n, 250.0, 11, blocks)
    model = EmgModel(n, 250.0, np.random.default_rng(11))
    for block, w, w_raw in zip(blocks, want, want_raw):
        got = model.update(block)
        np.testing.assert_array_equal(got, w)
        np.testing.assert_array_equal(model.raw, w_raw)
        np.testing.assert_array_equal(model.envelope, w[-1])

"""The logging path's compiled read-outs equal the NumPy/SciPy code they replace, bit for bit."""
from __future__ import annotations

import mujoco
import numpy as np
import pytest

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
    for tick in range(300):
        simulation.tick()
        if tick % 7 == 0:
            got, want = simulation.joint_torques(), _dense_joint_torques(simulation)
            assert got.keys() == want.keys()
            for key in want:
                np.testing.assert_array_equal(got[key], want[key], err_msg=key)
    assert np.any(want["muscle"] != 0) and np.any(want["reserve"] != 0)
    if scenario_name != "walk-smoke":
        assert len(simulation.device_ids) > 0 and np.any(want["device"] != 0)

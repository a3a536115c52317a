"""The compiled read-outs equal the NumPy/SciPy code they replace, bit for bit, and the contact
read-out equals MuJoCo's own contact forces."""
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
    # the same calls handed over in one block (`calls`), as the runner's deferred calls are
    at_once = EmgModel(n, 250.0, np.random.default_rng(11))
    got = at_once.update(np.concatenate(blocks[:9]), calls=sizes[:9])
    np.testing.assert_array_equal(got, np.concatenate(want[:9]))
    np.testing.assert_array_equal(at_once.raw, np.concatenate(want_raw[:9]))
    for block, w in zip(blocks[9:], want[9:]):
        np.testing.assert_array_equal(at_once.update(block), w)
    with pytest.raises(ValueError, match="do not add up"):
        at_once.update(blocks[0], calls=[2])


def test_foot_contact_forces_equal_the_sum_over_mujoco_contacts():
    """Each contact name's floor force (heel_r, toe_r, ...) is the sum of `mj_contactForce` over
    the floor contacts of its geoms, rotated to the world: vertical as `contact_normal_n`,
    horizontal as `contact_tangential_n`. The foot's other geom (its capsule) carries no load
    that the GRF would miss, and nothing else touches the floor."""
    from esc_testbed.models import CONTACT_PREFIXES
    scenario, _ = load_scenario("walk-smoke", [])
    simulation = build_simulation(scenario)
    model, data = simulation.model, simulation.data
    floor = model.geom("floor").id
    foot_bodies = {model.body("foot_r").id, model.body("foot_l").id}
    wrench = np.zeros(6)
    loaded = 0
    for tick in range(400):
        simulation.tick()
        if tick % 5:
            continue
        world = np.zeros((len(CONTACT_PREFIXES), 3))
        for index in range(data.ncon):
            contact = data.contact[index]
            if floor not in (contact.geom1, contact.geom2):
                continue
            other = contact.geom2 if contact.geom1 == floor else contact.geom1
            mujoco.mj_contactForce(model, data, index, wrench)
            force = contact.frame.reshape(3, 3).T @ wrench[:3]  # on geom2, from geom1
            force = force if contact.geom2 == other else -force
            name = model.geom(other).name
            rows = [k for k, prefix in enumerate(CONTACT_PREFIXES) if name.startswith(prefix)]
            if rows:
                world[rows[0]] += force
            else:
                assert model.geom_bodyid[other] in foot_bodies, f"{name} touches the floor"
                assert wrench[0] == 0.0, f"{name} takes {wrench[0]:.1f} N the GRF does not count"
        np.testing.assert_allclose(simulation.contact_normal_n, world[:, 2], rtol=1e-9, atol=1e-6)
        np.testing.assert_allclose(simulation.contact_tangential_n,
                                   np.hypot(world[:, 0], world[:, 1]), rtol=1e-9, atol=1e-6)
        assert not simulation.non_foot_floor_contact
        loaded += int(np.count_nonzero(world[:, 2] > 50.0))
    assert loaded > 100  # the feet were loaded at many of the checked ticks


@pytest.mark.parametrize("fault, exception, message", [
    ("nan_state", "SimulationDiverged", "non-finite state"),
    ("mujoco_warning", "SimulationDiverged", "MuJoCo mjWARN_BADQACC"),
    ("pelvis_low", "WalkerFell", "pelvis at 0.30 m, below 60% of standing height"),
    ("trunk_pitched", "WalkerFell", "trunk pitched 69°, past ±60°"),
    ("non_foot_contact", "WalkerFell", "a non-foot geom touched the floor"),
])
def test_each_fault_of_a_step_stops_the_simulation_with_what_it_found(fault, exception, message):
    """The compiled post-step check (`_kernels.read_step`) finds each fault on its own, on a
    state that is otherwise a healthy walking one, and the tick raises it with its value."""
    from esc_testbed.envs import simulation as simulation_module
    scenario, _ = load_scenario("walk-smoke", [])
    simulation = build_simulation(scenario)
    for _ in range(100):
        simulation.tick()
    assert simulation._read_step() == simulation_module._kernels.STEP_OK
    data = simulation.data
    if fault == "nan_state":
        data.qvel[3] = np.nan
    elif fault == "mujoco_warning":
        data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number = 1
    elif fault == "pelvis_low":
        data.xpos[simulation.root_body, 2] = 0.30
    elif fault == "trunk_pitched":
        data.qpos[simulation._pitch_qpos] = 1.2
    else:
        data.sensordata[simulation._non_foot_adr[0]] = 1.0
    simulation._read_step()
    with pytest.raises(getattr(simulation_module, exception), match=message):
        simulation._raise_fault(simulation._step_verdict)
    assert simulation.non_foot_floor_contact == (fault == "non_foot_contact")

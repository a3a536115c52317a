"""The dm_env interface: specs hold, steps are seeded, the EMG observation follows the muscles."""
import numpy as np
import pytest

from esc_testbed.envs.environment import WalkerEnvironment
from esc_testbed.scenarios.config import load_scenario

STEPS = 500  # 2 s of walking at the 4-ms control period


def _rollout(seed: int):
    scenario, _ = load_scenario("walk-smoke")
    env = WalkerEnvironment(scenario, seed=seed)
    first = env.reset()
    steps = [env.step(np.zeros(env.action_spec().shape)) for _ in range(STEPS)]
    return env, first, steps


@pytest.fixture(scope="module")
def rollout():
    return _rollout(seed=3)


def test_observations_match_their_specs(rollout):
    env, first, steps = rollout
    assert first.first()
    spec = env.observation_spec()
    for step in (first, steps[-1]):
        assert set(step.observation) == set(spec)
        for name, value in step.observation.items():
            spec[name].validate(value)
    assert all(step.mid() for step in steps)  # the walker did not fall in these 2 s
    assert all(np.isfinite(v).all() for v in steps[-1].observation.values())


def test_reward_is_negative_muscle_effort(rollout):
    _, _, steps = rollout
    rewards = np.array([step.reward for step in steps])
    assert np.all(rewards < 0)


def test_emg_observation_follows_activation(rollout):
    _, _, steps = rollout
    emg = np.array([s.observation["emg_envelope"] for s in steps[100:]])
    activation = np.array([s.observation["muscle_activation"] for s in steps[100:]])
    per_muscle = [np.corrcoef(emg[:, i], activation[:, i])[0, 1] for i in range(emg.shape[1])
                  if activation[:, i].std() > 0.02]
    assert per_muscle and np.median(per_muscle) > 0.5


def test_same_seed_same_trajectory(rollout):
    _, _, steps = rollout
    _, _, again = _rollout(seed=3)
    np.testing.assert_array_equal(steps[-1].observation["joint_angles"],
                                  again[-1].observation["joint_angles"])
    np.testing.assert_array_equal(steps[-1].observation["emg_envelope"],
                                  again[-1].observation["emg_envelope"])


def test_wrong_action_shape_is_refused(rollout):
    env, _, _ = rollout
    with pytest.raises(ValueError, match="action shape"):
        env.step(np.zeros(3))


def test_the_ankle_exo_lever_follows_the_action_at_the_stepper_rate():
    """With the exo the action is the lever length (m): the stepper moves the slider toward it
    at its maximum rate (paper 000 §II-B) and stops there; an action outside the lever's travel
    is refused with the allowed range."""
    scenario, _ = load_scenario("exo-sfs", ["speed.0.until=5", "speed.1.until=6", "speed.2.until=7"])
    env = WalkerEnvironment(scenario, seed=0)
    spec = env.action_spec()
    assert spec.shape == (1,) and spec.name == "lever_command_m"
    assert (spec.minimum[0], spec.maximum[0]) == (0.17, 0.25)
    first = env.reset()
    start_m = first.observation["lever_length_m"][0]
    assert start_m == pytest.approx(0.21)
    rate_m_s = env.simulation.device.stepper.spec.max_speed_m_per_s
    target_m = start_m + 0.005
    steps = [env.step(np.array([target_m])) for _ in range(250)]  # 1 s; the move takes 0.5 s
    assert all(step.mid() for step in steps)
    lever = np.array([s.observation["lever_length_m"][0] for s in steps])
    moving = np.array([s.observation["slider_moving"][0] for s in steps])
    dt = env.simulation.control_dt_s
    assert lever[49] - start_m == pytest.approx(50 * dt * rate_m_s, abs=2e-5)  # at full rate
    assert lever.max() == pytest.approx(target_m, abs=1e-5)
    arrived = int(np.argmax(moving == 0))
    assert 0.45 <= arrived * dt <= 0.55 and np.all(moving[arrived:] == 0)
    observation_spec = env.observation_spec()
    for name, value in steps[-1].observation.items():
        observation_spec[name].validate(value)
    with pytest.raises(ValueError, match=r"lever_command_m = \[0.3\]: allowed \[0.17\]–\[0.25\]"):
        env.step(np.array([0.3]))


def test_a_lever_sweep_scenario_is_refused_with_what_to_use_instead():
    """exo-baseline sets the lever itself and has no [[speed]] profile: a clear error, not an
    IndexError from deep inside the speed profile."""
    scenario, _ = load_scenario("exo-baseline")
    with pytest.raises(ValueError, match=r"'exo-baseline' is a lever sweep .*exo-sfs, exo-fsf"):
        WalkerEnvironment(scenario)

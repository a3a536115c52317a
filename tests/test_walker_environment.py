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

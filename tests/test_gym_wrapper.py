"""The gymnasium view of PackingEnv: what an action may be, and the observation of weighted items."""

import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from binpack.envs import ENV_ID, PackingEnv


def _first_step(action):
    env = gym.make(ENV_ID)
    observation, _ = env.reset(seed=0)
    return env.step(action)


@pytest.mark.parametrize("action", [3, np.int64(3), np.int32(3), np.uint8(3), np.array(3), np.array(3, np.int16)])
def test_integer_actions_are_played_as_they_are(action):
    observation, reward, _, _, info = _first_step(action)
    expected = _first_step(3)
    assert info == expected[4] and reward == expected[1]
    assert all(np.array_equal(observation[key], expected[0][key]) for key in observation)


def test_a_sampled_action_is_accepted():
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    env.action_space.seed(0)
    action = env.action_space.sample()
    assert isinstance(action, np.integer)
    assert env.step(action)[4]["num_items"] == 1


@pytest.mark.parametrize("action", [1.9, 1.0, True, np.True_, "3", np.array([2]), np.array([[2]]), np.array(1.5),
                                    np.array(True), None])
def test_other_actions_are_refused_by_name(action):
    with pytest.raises(TypeError, match="action must be an int, a numpy integer or a 0-d integer array, got "
                                        + re.escape(repr(action))):
        _first_step(action)


@pytest.mark.parametrize("action", [-1, 600, np.int64(600), np.uint64(2**63)])
def test_actions_outside_the_space_are_refused(action):
    with pytest.raises(ValueError, match=r"is outside Discrete\(600\)"):
        _first_step(action)


@pytest.mark.parametrize("kwargs", [{"weights": "random", "load_order": True}, {"weights": "volume", "lookahead": 3},
                                    {}])
def test_item_weight_is_observed_when_the_items_have_weights(kwargs):
    env = gym.make(ENV_ID, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker's warnings too (e.g. an infinite bound)
        check_env(env.unwrapped)
    observation, _ = env.reset(seed=0)
    torchrl_env = PackingEnv(batch_size=1, **kwargs)
    torchrl_env.set_seed(0)
    td = torchrl_env.reset()
    assert ("item_weight" in env.observation_space.spaces) == ("item_weight" in td.keys()) == bool(kwargs)
    assert set(observation) == set(env.observation_space.spaces)
    if kwargs:
        assert observation["item_weight"].shape == (kwargs.get("lookahead", 1),)
        np.testing.assert_array_equal(observation["item_weight"], td["item_weight"][0].numpy())
        assert (observation["item_weight"][:1] > 0).all()
    while True:
        observation, _, terminated, _, _ = env.step(int(observation["action_mask"].argmax()))
        assert env.observation_space.contains(observation)
        if terminated:
            break

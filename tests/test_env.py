"""The batched PackingEnv under TorchRL: specs, resets, collectors, errors, gymnasium."""

import itertools
import json
import re
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs, step_mdp

from binpack.envs import ENV_ID, PackingEnv


@pytest.mark.parametrize(
    "action_mode, support, orientations",
    list(itertools.product(["grid", "candidates"], ["none", "full", "zhao", "com"], [1, 2, 6])),
)
def test_specs_hold_for_every_option(action_mode, support, orientations):
    env = PackingEnv(
        batch_size=3,
        items="cut2",
        orientations=orientations,
        support=support,
        action_mode=action_mode,
        num_candidates=12,
        seed=1,
    )
    check_env_specs(env, seed=0)


@pytest.mark.parametrize("options", [{"lookahead": 3}, {"weights": "random", "load_order": True}, {"container": (6, 4, 8)}])
def test_specs_hold_with_lookahead_weights_and_odd_containers(options):
    env = PackingEnv(batch_size=2, items="rs", item_options={"sides": (1, 2, 3)}, **options)
    check_env_specs(env, seed=0)


def test_reset_shapes_and_keys():
    env = PackingEnv(batch_size=5, container=(10, 8, 6), orientations=2, support="zhao", lookahead=2,
                     item_options={"sides": (2, 3, 4)})
    td = env.reset()
    assert td["height_map"].shape == (5, 10, 8) and (td["height_map"] == 0).all()
    assert td["state"].shape == (5, 7, 10, 8)
    assert td["action_mask"].shape == (5, 2 * 10 * 8)
    assert td["items"].shape == (5, 2, 3) and torch.equal(td["items"][:, 0], td["item"])
    assert torch.allclose(td["state"][:, 1, 0, 0], td["item"][:, 0] / 10)
    assert not td["done"].any()
    assert (td["placement"] == -1).all()


def test_sequence_index_gives_the_same_episode_whatever_the_batch():
    sequences = [[[2, 2, 2]] * (i + 1) for i in range(9)]
    small = PackingEnv(batch_size=2, items=sequences, orientations=1, support="none")
    large = PackingEnv(batch_size=7, items=sequences, orientations=1, support="none")
    for env in (small, large):
        td = env.reset()
        for slot, index in enumerate(td["sequence_index"].tolist()):
            assert env.current_sequence(slot) == sequences[index % 9]
    first = []
    for batch in (1, 3):
        env = PackingEnv(batch_size=batch, items="rs", seed=4)
        env.reset()
        first.append(env.current_sequence(0))
    assert first[0] == first[1]


def test_infeasible_action_ends_the_episode_and_leaves_the_state():
    env = PackingEnv(items=[[[5, 5, 5], [5, 5, 5]]], container=(5, 5, 10), orientations=1, support="full")
    td = env.reset()
    td["action"] = torch.tensor([1])  # x=0, y=1: the 5x5 footprint sticks out
    out = env.step(td)["next"]
    assert out["done"].item() and out["reward"].item() == 0.0
    assert (out["placement"] == -1).all() and (out["height_map"] == 0).all()
    assert out["action_mask"].all(), "an ended episode must not emit an all-False mask"
    out["action"] = torch.tensor([0])
    again = env.step(out)["next"]
    assert again["done"].item() and again["reward"].item() == 0.0 and again["num_items"].item() == 0


def test_episode_ends_when_the_item_fits_nowhere_or_the_sequence_runs_out():
    env = PackingEnv(items=[[[4, 4, 3], [4, 4, 3], [1, 1, 1]], [[1, 1, 1]]], container=(4, 4, 4), orientations=1,
                     support="full", batch_size=2)
    td = env.reset()
    td["action"] = torch.tensor([0, 0])
    td = step_mdp(env.step(td))
    assert td["done"].tolist() == [[True], [True]]  # 4x4x3 cannot go on top; sequence 1 ran out
    assert td["num_items"].tolist() == [1, 1]
    assert td["utilization"].tolist() == pytest.approx([48 / 64, 1 / 64])


def test_partial_reset_only_touches_the_flagged_envs():
    env = PackingEnv(batch_size=3, items="rs", seed=0)
    td = env.reset()
    td = step_mdp(env.step(env.rand_action(td)))
    before = td["height_map"].clone()
    td["_reset"] = torch.tensor([[False], [True], [False]])
    td = env.reset(td)
    assert torch.equal(td["height_map"][[0, 2]], before[[0, 2]])
    assert (td["height_map"][1] == 0).all()
    assert td["sequence_index"].tolist() == [0, 3, 2]


def test_copied_states_play_on_exactly_as_their_source():
    def env_of(n):
        return PackingEnv(batch_size=n, items="cut2", orientations=2, support="zhao", action_mode="candidates",
                          num_candidates=8, seed=3)

    source, copies = env_of(3), env_of(6)
    td = step_mdp(source.step(source.rand_action(source.reset())))
    rows = torch.tensor([0, 0, 1, 1, 2, 2])
    copied = copies.set_state(source.get_state()[rows])
    for key in ("height_map", "candidates", "action_mask", "utilization", "done"):
        assert torch.equal(copied[key], td[key][rows])
    torch.manual_seed(0)
    for _ in range(12):
        td = source.rand_action(td)
        copied["action"] = td["action"][rows]
        td, copied = source.step(td), copies.step(copied)
        for key in ("reward", "height_map", "action_mask", "done", "placement"):
            assert torch.equal(copied["next", key], td["next", key][rows])
        td, copied = step_mdp(td), step_mdp(copied)
    assert copies.placed_boxes(4) == source.placed_boxes(2)


def test_set_state_rejects_a_state_of_another_batch_or_env():
    env = PackingEnv(batch_size=2, items="rs", action_mode="candidates", num_candidates=8)
    env.reset()
    with pytest.raises(ValueError, match="batch size"):
        env.set_state(env.get_state()[:1])
    other = PackingEnv(batch_size=2, items="rs", action_mode="candidates", num_candidates=16)
    other.reset()
    with pytest.raises(ValueError, match="other settings"):
        env.set_state(other.get_state())
    with pytest.raises(ValueError, match="keys"):
        env.set_state(PackingEnv(batch_size=2, items="rs").get_state())


def test_rand_action_never_picks_a_masked_action():
    env = PackingEnv(batch_size=64, items="rs", orientations=6, support="zhao", seed=0)
    td = env.reset()
    for _ in range(30):
        td = env.rand_action(td)
        assert td["action_mask"].gather(1, td["action"].view(-1, 1)).all()
        td = step_mdp(env.step(td))
        if td["done"].any():
            td["_reset"] = td["done"].clone()
            td = env.reset(td)


def test_collector_with_auto_reset_collects_feasible_transitions():
    env = PackingEnv(batch_size=8, items="cut1", orientations=2, support="zhao", seed=0)
    collector = Collector(env, policy=env.rand_action, frames_per_batch=8 * 20, total_frames=8 * 60)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 3
    data = torch.cat([b.reshape(-1) for b in batches])
    assert (data["next", "reward"] > 0).all(), "a feasible action always earns its volume"
    ended = data["next", "done"].squeeze(-1)
    assert ended.any()
    assert (data["next", "utilization"][ended] > 0).all()


def test_placed_boxes_match_the_placements():
    env = PackingEnv(batch_size=2, items="cut2", orientations=6, support="com", seed=0)
    td = env.reset()
    history = [[], []]
    for _ in range(5):
        td = env.step(env.rand_action(td))
        for slot in range(2):
            if td["next", "placement"][slot, 0] >= 0:
                history[slot].append(td["next", "placement"][slot].tolist())
        td = step_mdp(td)
    assert [env.placed_boxes(i) for i in range(2)] == history


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"container": (10, 0, 10)}, "positive ints"),
        ({"container": (10, 10)}, "three positive ints"),
        ({"orientations": 3}, "orientations"),
        ({"support": "glue"}, "unknown support"),
        ({"action_mode": "pixels"}, "unknown action_mode"),
        ({"lookahead": 0}, "lookahead"),
        ({"num_candidates": 0}, "num_candidates"),
        ({"items": [[[11, 2, 2]]], "orientations": 1}, "does not fit"),
        ({"items": [[[2, 2, 2]]], "container": (4, 4, 1)}, "does not fit"),
        ({"items": [[[2, -1, 2]]]}, "positive integers"),
        ({"items": []}, "no sequences"),
        ({"load_order": True}, "needs item weights"),
        ({"support_params": {"zhao": 1}}, "unknown support_params"),
        ({"support_params": {"com_min_fraction": 2.0}}, "com_min_fraction"),
        ({"weights": "heavy"}, "unknown weights"),
        ({"item_options": {"sides": (2, 11)}}, "does not fit"),
    ],
)
def test_bad_options_fail_with_a_clear_message(kwargs, message):
    with pytest.raises(ValueError, match=message):
        PackingEnv(**kwargs)


def test_an_item_too_large_in_a_sequence_file_is_named_by_file_sequence_and_item(tmp_path):
    path = tmp_path / "large.json"
    path.write_text(json.dumps({"sequences": [[[2, 2, 2]], [[2, 2, 2], [3, 3, 3], [11, 2, 2]]]}))
    with pytest.raises(ValueError, match=re.escape(f"{path}: sequence 1 item 2: item [11, 2, 2] does not fit the "
                                                   "container (10, 10, 10) in any of its 6 allowed orientation(s)")):
        PackingEnv(items=str(path), orientations=6)


def test_a_container_of_numpy_or_tensor_ints_is_taken_as_ints():
    for container in (tuple(np.array([6, 6, 4])), torch.tensor([6, 6, 4])):
        env = PackingEnv(items=[[[2, 2, 2]]], container=container)
        assert env.container == (6, 6, 4) and all(type(side) is int for side in env.container)
    with pytest.raises(ValueError, match="three positive ints"):
        PackingEnv(container=np.array([6.0, 6.0, 4.0]))


def test_item_fitting_only_when_rotated_is_accepted():
    env = PackingEnv(items=[[[2, 2, 6]]], container=(6, 6, 4), orientations=6, support="full")
    assert env.reset()["action_mask"].any()


@pytest.mark.parametrize("kwargs", [{}, {"items": "cut2", "orientations": 2, "support": "zhao",
                                         "action_mode": "candidates", "num_candidates": 8, "lookahead": 2}])
def test_gymnasium_registration_passes_the_checker(kwargs):
    env = gym.make(ENV_ID, **kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env.unwrapped)
    observation, info = env.reset(seed=0)
    assert observation["action_mask"].dtype.name == "int8"
    total = 0.0
    for _ in range(200):
        action = int(observation["action_mask"].argmax())
        observation, reward, terminated, truncated, info = env.step(action)
        total += reward
        if terminated:
            break
    assert terminated and total == pytest.approx(info["utilization"], abs=1e-6)


def test_the_feasibility_kernels_default_side_range_is_the_whole_container():
    """A 15 x 2 x 1 box in a 20^3 container: footprints longer than 10 were clamped by a fixed
    default, so the box rested below a column it covers and fitted past the wall."""
    from binpack.envs.geometry import FeasibilityKernel, oriented_sizes

    height_map = torch.zeros(1, 20, 20, dtype=torch.long)
    height_map[0, 12, 0] = 5
    sizes = oriented_sizes(torch.tensor([[15, 2, 1]]), 1)
    mask, z = FeasibilityKernel((20, 20, 20), 1, "none")(height_map, sizes)
    assert int(z[0, 0, 0, 0]) == 5 and not mask[0, 0, 6:, :].any() and mask[0, 0, 5, 0]


def test_envs_built_from_one_source_object_are_seeded_apart_and_set_seed_none_returns_to_the_first_seed():
    from torchrl.envs import SerialEnv

    from binpack.envs.items import RandomItems

    source = RandomItems(seed=3)
    batched = SerialEnv(2, lambda: PackingEnv(batch_size=3, items=source))
    try:
        batched.set_seed(11)
        first = batched.reset()["item"]
        assert not torch.equal(first[0], first[1])  # one shared source followed the last worker's seed
    finally:
        batched.close()
    assert source.seed == 3  # the envs reseeded copies
    env = PackingEnv(batch_size=3, items=source, seed=0)
    start = env.reset()["item"].clone()
    env.set_seed(5)
    assert not torch.equal(env.reset()["item"], start)
    env.set_seed(None)
    assert torch.equal(env.reset()["item"], start)
    assert torch.equal(PackingEnv(batch_size=3, items=RandomItems(seed=3)).reset()["item"], start)


def test_a_state_of_another_support_rule_continues_under_this_envs_rule():
    from binpack.envs.geometry import oriented_sizes

    zhao = PackingEnv(batch_size=2, items="rs", support="zhao", orientations=2, seed=4)
    td = zhao.reset()
    for _ in range(6):
        td = zhao.step(zhao.rand_action(td))["next"]
    com = PackingEnv(batch_size=2, items="rs", support="com", orientations=2, seed=4)
    obs = com.set_state(zhao.get_state())
    rule, _ = com.kernel(obs["height_map"], oriented_sizes(obs["item"], 2))
    live = ~obs["done"].squeeze(1)
    assert live.any() and torch.equal(obs["action_mask"][live], rule.view(2, -1)[live])
    same = PackingEnv(batch_size=2, items="rs", support="zhao", orientations=2, seed=4)
    assert torch.equal(same.set_state(zhao.get_state())["action_mask"], td["action_mask"])

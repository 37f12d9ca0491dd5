"""Decision-time search (binpack.modules.search.CriticLookahead)."""

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from binpack.envs import PackingEnv
from binpack.modules import CategoricalLogits, TwinQCritic, ValueNetwork, make_actor
from binpack.modules.search import CriticLookahead, critic_state_values

SHAPE = dict(container=(10, 10, 10), orientations=6, action_mode="candidates", num_candidates=16,
             channels=(8,), embedding=16, side_range=(2, 5))


def setup(batch=24, critic_class=TwinQCritic):
    torch.manual_seed(0)
    env = PackingEnv(batch_size=batch, items="rs", action_mode="candidates", num_candidates=16, seed=2)
    actor, critic = make_actor(CategoricalLogits(**SHAPE)), critic_class(**SHAPE)
    for parameter in critic.parameters():  # a critic with opinions: decisions differ from the actor's
        torch.nn.init.normal_(parameter, std=0.3)
    td = env.reset()
    for _ in range(4):
        td = env.step(env.rand_action(td))["next"]
    return env, actor, critic, td


def test_critic_state_values_are_v_or_the_best_valid_twin_minimum():
    env, _, critic, td = setup(batch=4)
    valid = td["action_mask"].clone()
    valid[0, 1:] = False  # one valid candidate: its own twin minimum
    valid[3] = False  # none: the episode ends there
    with torch.no_grad():
        values = critic_state_values(critic, td, valid)
        q = critic(td.clone())["action_value"]  # (n, 2, K)
    assert values[0] == q[0, :, 0].min()
    for row in (1, 2):
        assert values[row] == max(min(q[row, 0, a], q[row, 1, a]) for a in range(q.shape[-1]) if valid[row, a])
    assert values[3] == 0
    value_network = ValueNetwork(**SHAPE)
    with torch.no_grad():
        v = critic_state_values(value_network, td, valid)
        expected = value_network(td.clone())["state_value"].view(-1)
    assert torch.equal(v[:3], expected[:3]) and v[3] == 0


def test_search_acts_feasibly_and_top_1_is_the_actor():
    env, actor, critic, td = setup()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        chosen = CriticLookahead.from_env(env, actor, critic, top_k=4)(td.clone())["action"]
        alone = CriticLookahead.from_env(env, actor, critic, top_k=1)(td.clone())["action"]
        greedy = actor(td.clone())["action"]
    assert td["action_mask"].gather(1, chosen.unsqueeze(1)).all()

    def boxes(action):  # identical candidates (a cube's orientations) tie: compare what is placed
        return td["candidates"].gather(1, action.view(-1, 1, 1).expand(-1, 1, 6))

    assert torch.equal(boxes(alone), boxes(greedy))
    assert not torch.equal(boxes(chosen), boxes(greedy))  # the lookahead changes decisions


def test_search_acts_on_an_empty_batch():
    env, actor, critic, td = setup()
    search = CriticLookahead.from_env(env, actor, critic, top_k=4)
    with torch.no_grad():
        assert search(td[:0].clone())["action"].shape == (0,)
        assert search(td.unsqueeze(1)[:, :0].clone())["action"].shape == (len(td), 0)


def test_search_is_deterministic_and_independent_of_the_batch():
    env, actor, critic, td = setup()
    search = CriticLookahead.from_env(env, actor, critic, top_k=3, samples=4)
    with torch.no_grad():
        together = search(td.clone())["action"]
        one_by_one = torch.cat([search(td[i:i + 1].clone())["action"] for i in range(td.shape[0])])
    assert torch.equal(together, one_by_one)


@pytest.mark.parametrize("critic_class,actor_weight", [(TwinQCritic, 0.0), (ValueNetwork, 0.0), (ValueNetwork, 0.05)])
def test_search_backs_up_reward_and_the_critic_over_probe_items(critic_class, actor_weight):
    """The chosen candidate maximises reward + gamma * mean over probes of the critic's value
    of the afterstate with the probe item (max twin-min Q, or V), plus actor_weight * the
    actor's log-probability, recomputed here one candidate at a time from the env's own kernels."""
    from binpack.envs.candidates import rank_candidates
    from binpack.envs.geometry import oriented_sizes, place_boxes

    env, actor, critic, td = setup(batch=6, critic_class=critic_class)
    search = CriticLookahead.from_env(env, actor, critic, reward_scale=10.0, gamma=0.5, top_k=16, samples=3,
                                      actor_weight=actor_weight)
    with torch.no_grad():
        chosen = search(td.clone())["action"]
        log_p = torch.log_softmax(search.logits.compute(td.clone())["logits"], 1)
        for n in range(td.shape[0]):
            best_value, chosen_value = -float("inf"), None
            for k in range(16):
                if not td["action_mask"][n, k] or td["candidates"][n, k, 3] == 0:
                    continue
                x, y, z, lx, ly, lz = td["candidates"][n, k].tolist()
                after = place_boxes(td["height_map"][n:n + 1], *(torch.tensor([v]) for v in (x, y, lx, ly, z + lz)))
                values = []
                for probe in search.probes:
                    sizes = oriented_sizes(probe.view(1, 3), 6)
                    mask, zz = search.kernel(after, sizes)
                    features, valid, _ = rank_candidates(mask, zz, sizes, after, 16)
                    if not valid.any():
                        values.append(0.0)
                        continue
                    state = {"height_map": after, "items": probe.view(1, 1, 3), "candidates": features,
                             "action_mask": valid}
                    from tensordict import TensorDict

                    state = TensorDict(state, batch_size=[1])
                    if critic_class is ValueNetwork:
                        values.append(float(critic(state)["state_value"]))
                    else:
                        values.append(float(critic.q_values(state).min(1).values[0][valid[0]].max()))
                value = (10.0 * lx * ly * lz / 1000 + 0.5 * sum(values) / len(values)
                         + actor_weight * float(log_p[n, k]))
                best_value = max(best_value, value)
                if k == int(chosen[n]):
                    chosen_value = value
            assert abs(chosen_value - best_value) < 1e-4, n  # ties between identical candidates may go either way


def test_a_state_value_critic_sees_all_its_candidates_whatever_next_candidates():
    """V was trained on states of K candidates: the search builds the probe states with K even
    when next_candidates (which bounds the Q critic's max) is smaller."""
    env, actor, critic, td = setup(batch=8, critic_class=ValueNetwork)
    with torch.no_grad():
        narrow = CriticLookahead.from_env(env, actor, critic, top_k=3, next_candidates=4)(td.clone())["action"]
        full = CriticLookahead.from_env(env, actor, critic, top_k=3)(td.clone())["action"]
    assert torch.equal(narrow, full) and td["action_mask"].gather(1, narrow.unsqueeze(1)).all()


def test_a_large_actor_weight_reduces_the_search_to_the_actor():
    env, actor, critic, td = setup(critic_class=ValueNetwork)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        trusting = CriticLookahead.from_env(env, actor, critic, top_k=4, actor_weight=1e6)(td.clone())["action"]
        backup_only = CriticLookahead.from_env(env, actor, critic, top_k=4)(td.clone())["action"]
        greedy = actor(td.clone())["action"]

    def boxes(action):
        return td["candidates"].gather(1, action.view(-1, 1, 1).expand(-1, 1, 6))

    assert torch.equal(boxes(trusting), boxes(greedy))
    assert not torch.equal(boxes(backup_only), boxes(greedy))
    with pytest.raises(ValueError, match="actor_weight"):
        CriticLookahead.from_env(env, actor, critic, actor_weight=-1.0)
    for option in ({"top_k": 0}, {"samples": 0}, {"samples": -1}, {"next_candidates": 0}, {"top_k": 2.5}):
        (name, value), = option.items()
        with pytest.raises(ValueError, match=f"{name} must be an int"):
            CriticLookahead.from_env(env, actor, critic, **option)


def test_the_search_leaves_no_inference_tensors_behind():
    """The search runs in inference mode; its action, its public next_state_values and its
    kernel (whose reused buffers it created in inference mode) serve ordinary code afterwards."""
    env, actor, critic, td = setup(batch=1, critic_class=ValueNetwork)
    search = CriticLookahead.from_env(env, actor, critic, top_k=1, samples=2)
    action = search(td.clone())["action"]
    assert not action.is_inference()
    action += 0  # in place, outside inference mode
    values = search.next_state_values(td["height_map"])
    assert values.shape == (1, 2) and not values.is_inference()
    # the same number of maps as the search's own kernel call (1 state x top 1): its buffers again
    sizes = torch.tensor([[[2, 2, 2]] * 12])
    mask, z = search.kernel(td["height_map"], sizes)
    assert mask.shape == (1, 12, 10, 10)


class ProbeMean(torch.nn.Module):
    """An afterstate value that is exactly the search's own probe mean."""

    def __init__(self, search):
        super().__init__()
        self.search = search

    def forward(self, height_maps):
        return self.search.next_state_values(height_maps).mean(1)


@pytest.mark.parametrize("critic_class,actor_weight", [(TwinQCritic, 0.0), (ValueNetwork, 0.1)])
def test_an_afterstate_value_equal_to_the_probe_mean_makes_the_same_decisions(critic_class, actor_weight):
    env, actor, critic, td = setup(critic_class=critic_class)
    options = dict(top_k=5, samples=3, actor_weight=actor_weight, reward_scale=10.0)
    probes = CriticLookahead.from_env(env, actor, critic, **options)
    exact = CriticLookahead.from_env(env, actor, critic, **options, afterstate=ProbeMean(probes))
    wrong = CriticLookahead.from_env(env, actor, critic, **options,
                                     afterstate=lambda maps: -ProbeMean(probes)(maps))
    with torch.no_grad():
        expected = probes(td.clone())["action"]
        assert torch.equal(exact(td.clone())["action"], expected)
        assert not torch.equal(wrong(td.clone())["action"], expected)


def test_a_fitted_afterstate_value_travels_in_its_checkpoint_and_its_absence_is_named(tmp_path):
    from binpack.checkpoint import (CheckpointError, export, load_checkpoint, policy_from_checkpoint, save_checkpoint,
                                    with_afterstate)
    from binpack.io import save_torch
    from binpack.modules.afterstate import AfterstateEnsemble, AfterstateValue

    env, actor, critic, td = setup(critic_class=ValueNetwork)
    agent = {"name": "categorical", **{k: v for k, v in SHAPE.items() if k in ("channels", "embedding")},
             "side_range": list(SHAPE["side_range"]), "critic": "value"}
    plain = tmp_path / "agent.pt"
    save_checkpoint(plain, env_config={"container": [10, 10, 10], "orientations": 6, "action_mode": "candidates",
                                       "num_candidates": 16, "lookahead": 1}, agent=agent, config={},
                    actor=actor, critic=critic)
    torch.manual_seed(3)
    value = AfterstateValue((10, 10, 10), channels=(8,), embedding=16, hidden=8)
    fitted = tmp_path / "fitted.pt"
    with_afterstate(plain, fitted, value, {"states": 0})
    shipped = tmp_path / "shipped.pt"
    export(fitted, shipped)
    options = {"top_k": 4, "samples": 2, "actor_weight": 0.1}
    by_hand = CriticLookahead.from_env(env, actor, critic, **options, afterstate=value)
    with torch.no_grad():
        expected = by_hand(td.clone())["action"]
        for path in (fitted, shipped):
            loaded = policy_from_checkpoint(path, env, search={**options, "afterstate": True})
            assert torch.equal(loaded(td.clone())["action"], expected)
    with pytest.raises(CheckpointError, match="no afterstate value network"):
        policy_from_checkpoint(plain, env, search={**options, "afterstate": True})

    other = AfterstateValue((10, 10, 10), channels=(8,), embedding=16, hidden=8)
    joined = tmp_path / "ensemble.pt"
    with_afterstate(plain, joined, AfterstateEnsemble([value, other]), {"members": [{}, {}]})
    export(joined, shipped)
    by_hand = CriticLookahead.from_env(env, actor, critic, **options,
                                       afterstate=lambda maps: (value(maps) + other(maps)) / 2)
    with torch.no_grad():
        expected = by_hand(td.clone())["action"]
        for member in (value, other):
            alone = CriticLookahead.from_env(env, actor, critic, **options, afterstate=member)
            assert not torch.equal(alone(td.clone())["action"], expected)
        for path in (joined, shipped):
            loaded = policy_from_checkpoint(path, env, search={**options, "afterstate": True})
            assert torch.equal(loaded(td.clone())["action"], expected)
    broken = load_checkpoint(joined)
    broken["afterstate"]["members"][1]["weights"].pop("value.0.weight")
    save_torch(tmp_path / "broken.pt", broken)
    with pytest.raises(CheckpointError, match="afterstate value network does not load"):
        policy_from_checkpoint(tmp_path / "broken.pt", env, search={**options, "afterstate": True})
    poisoned = load_checkpoint(joined)
    poisoned["afterstate"]["members"][1]["weights"]["value.0.weight"][0, 0] = float("nan")
    save_torch(tmp_path / "poisoned.pt", poisoned)
    with pytest.raises(CheckpointError, match="afterstate value network's weight 'value.0.weight' is not finite"):
        policy_from_checkpoint(tmp_path / "poisoned.pt", env, search={**options, "afterstate": True})

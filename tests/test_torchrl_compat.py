"""PackingEnv with TorchRL's own machinery: the masked action spec, transforms, batched envs,
and the TorchRL behaviours the env relies on or works around (pinned here)."""

import torch
from torchrl.envs import EnvBase, ParallelEnv, SerialEnv, TransformedEnv
from torchrl.envs.transforms import ActionMask, Compose, RewardSum, StepCounter
from torchrl.envs.utils import check_env_specs
from torchrl.modules import RandomPolicy

from binpack.envs import PackingEnv


def make_env():
    return PackingEnv(batch_size=4, items="rs", orientations=6, support="com", seed=3)


def feasible_throughout(rollout) -> bool:
    """Every action a live env took was feasible: infeasible ones give reward 0 (and end the
    episode), feasible ones a positive volume."""
    return bool((rollout["next", "reward"] > 0).all())


def test_the_action_spec_follows_the_mask():
    env = make_env()
    check_env_specs(env)
    td = env.reset()
    assert torch.equal(env.action_spec.mask, td["action_mask"])
    td = env.step(env.rand_action(td))["next"]
    assert torch.equal(env.action_spec.mask, td["action_mask"])
    assert type(env).rand_action is EnvBase.rand_action  # TorchRL's own, not an override


def test_rollouts_without_a_policy_act_feasibly():
    assert feasible_throughout(make_env().rollout(40, break_when_any_done=False))


def test_the_action_mask_transform_accepts_the_env():
    env = TransformedEnv(make_env(), ActionMask())
    assert feasible_throughout(env.rollout(40, break_when_any_done=False))


def test_parallel_env_with_the_action_mask_transform_acts_feasibly():
    env = TransformedEnv(ParallelEnv(2, make_env), ActionMask())
    try:
        rollout = env.rollout(30, break_when_any_done=False)
    finally:
        env.close()
    assert rollout.shape == (2, 4, 30) and feasible_throughout(rollout)


def test_serial_env_rollouts_until_the_first_end_act_feasibly():
    env = TransformedEnv(SerialEnv(2, make_env), ActionMask())
    rollout = env.rollout(30)  # stops at the first done: no partial reset involved
    assert feasible_throughout(rollout)


def test_workers_built_alike_play_alike_until_set_seed_seeds_them_apart():
    env = SerialEnv(2, make_env)
    first = env.reset()["items"]
    assert torch.equal(first[0], first[1])  # the same seed: the same sequences
    env.set_seed(11)
    seeded = env.reset()["items"]
    assert not torch.equal(seeded[0], seeded[1])
    env.set_seed(11)
    assert torch.equal(env.reset()["items"], seeded)


def test_pinned_random_policy_clones_the_spec_when_built():
    """TorchRL 0.14.1: RandomPolicy (and Collector(policy=None), which builds one) copies the
    action spec, so no env-side mechanism can show it later masks. If this starts failing,
    TorchRL shares the spec now and the README's note on RandomPolicy can go."""
    env = make_env()
    policy = RandomPolicy(env.action_spec)
    td = env.step(env.rand_action(env.reset()))["next"]
    assert torch.equal(env.action_spec.mask, td["action_mask"])
    assert policy.action_spec is not env.action_spec
    assert not torch.equal(policy.action_spec.mask, td["action_mask"])


def test_pinned_transformed_env_samples_from_its_own_copy_of_the_spec():
    """TorchRL 0.14.1: a TransformedEnv keeps its own copy of the action spec, which the env's
    ``update_mask`` never reaches, so its rand_action (and rollout without a policy) draws from a
    stale mask unless the transforms include ActionMask, which refreshes that copy from each
    step's mask (the README says so). If the first assertion starts failing, TorchRL shares the
    spec now and that README note can go."""
    counted = TransformedEnv(make_env(), StepCounter())
    td = counted.step(counted.rand_action(counted.reset()))["next"]
    assert not torch.equal(counted.action_spec.mask, td["action_mask"])
    masked = TransformedEnv(make_env(), Compose(StepCounter(), RewardSum(), ActionMask()))
    assert feasible_throughout(masked.rollout(40, break_when_any_done=False))


def test_pinned_reset_merge_matches_torchrl_s_generic_one():
    """PackingEnv overrides ``_reset_proc_data`` (TorchRL's generic merge masks every key with
    the reset flags, which at large batches costs more than a step): its ``_reset`` returns the
    current observation of every env, so a plain update must give what the generic merge gives."""
    env = make_env()
    td = env.reset()
    for _ in range(3):
        td = env.step(env.rand_action(td))["next"]
    flags = torch.tensor([[True], [False], [True], [False]])
    request = td.clone().set("_reset", flags)
    reset = env._reset(request.clone())
    ours = env._reset_proc_data(request.clone(), reset.clone())
    generic = EnvBase._reset_proc_data(env, request.clone(), reset.clone())
    for key in reset.keys(include_nested=True, leaves_only=True):  # the observation and done flags
        assert torch.equal(ours[key], generic[key]), key


def test_the_sac_loss_takes_torchrl_s_set_keys_and_names_its_in_keys():
    """A batch whose reward and action live under other names gives the same losses after
    set_keys; in_keys are what a collected batch holds; a value estimator is refused by reason."""
    import pytest

    from binpack.modules import CategoricalLogits, TwinQCritic, make_actor
    from binpack.objectives import PackingSACLoss

    env = PackingEnv(batch_size=3, items="rs", orientations=1, action_mode="candidates", num_candidates=8, seed=1)
    shape = dict(container=(10, 10, 10), orientations=1, action_mode="candidates", num_candidates=8,
                 channels=(4,), embedding=8)
    torch.manual_seed(0)
    loss = PackingSACLoss(make_actor(CategoricalLogits(**shape, hidden=8)), TwinQCritic(**shape, hidden=8))
    batch = env.rollout(4, break_when_any_done=False).reshape(-1)
    assert all(key in batch.keys(include_nested=True) for key in loss.in_keys)
    torch.manual_seed(1)
    expected = loss(batch)
    renamed = batch.clone()
    renamed["next", "packed"] = renamed["next"].pop("reward")
    renamed["chosen"] = renamed.pop("action")
    loss.set_keys(reward="packed", action="chosen")
    assert ("next", "packed") in loss.in_keys and "chosen" in loss.in_keys
    torch.manual_seed(1)
    losses = loss(renamed)
    for key in ("loss_qvalue", "loss_actor", "loss_alpha"):
        assert torch.equal(losses[key], expected[key]), key
    with pytest.raises(NotImplementedError, match="computes its own soft target"):
        loss.make_value_estimator()

"""The agent's modules: TorchRL probabilistic actors, critics, batch shapes, the loss."""

import math
import re

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from binpack.envs import PackingEnv
from binpack.envs.geometry import oriented_sizes
from binpack.factory import agent_dims, build_agent
from binpack.heuristics.base import Placements
from binpack.heuristics.grid import contact_area
from binpack.modules import (
    CategoricalLogits,
    DiffusionLogits,
    MaskPredictor,
    NoiseSchedule,
    QValueNetwork,
    TwinQCritic,
    ValueNetwork,
    candidate_placement_features,
    logits_module_of,
    make_actor,
    state_planes,
)
from binpack.objectives import PackingPPOLoss, PackingSACLoss

SMALL = {"channels": (8, 8), "embedding": 32}
GRID = {"container": (10, 10, 10), "orientations": 6}


def observation(n, actions, feasible=None, candidates=False, seed=0, batch=None):
    """Random states: height maps, items, masks (at least one feasible action per row)."""
    generator = torch.Generator().manual_seed(seed)
    if feasible is None:
        mask = torch.rand(n, actions, generator=generator) < 0.2
        mask[torch.arange(n), torch.randint(actions, (n,), generator=generator)] = True
    else:
        mask = torch.zeros(n, actions, dtype=torch.bool)
        mask[:, feasible] = True
    td = {
        "height_map": torch.randint(0, 6, (n, 10, 10), generator=generator),
        "items": torch.randint(2, 6, (n, 1, 3), generator=generator),
        "action_mask": mask,
    }
    if candidates:
        position = torch.randint(0, 6, (n, actions, 3), generator=generator)
        sizes = torch.randint(2, 5, (n, actions, 3), generator=generator)
        td["candidates"] = torch.cat([position, sizes], -1)
    td = TensorDict(td, batch_size=[n])
    return td if batch is None else td.reshape(*batch)


def logits_modules(action_mode="grid"):
    kwargs = dict(**GRID, action_mode=action_mode, num_candidates=24, hidden=32, **SMALL)
    planes = {"planes": ("mask",)} if action_mode == "grid" else {}
    return [
        DiffusionLogits(**kwargs, **planes, steps=20, sampler="ddim", sample_steps=4, train_steps=3),
        DiffusionLogits(**kwargs, steps=10, sampler="ddpm"),
        CategoricalLogits(**kwargs, **planes),
    ]


@pytest.mark.parametrize("action_mode", ["grid", "candidates"])
@pytest.mark.parametrize("batch", [(6,), (2, 3), (0,), (0, 3), (2, 0)])
def test_actors_and_critics_take_any_batch_shape(action_mode, batch):
    """Empty batches too (a filtered batch with no row left): they used to crash the reshapes."""
    actions = 600 if action_mode == "grid" else 24
    td = observation(math.prod(batch), actions, candidates=action_mode == "candidates", batch=batch)
    for logits in logits_modules(action_mode):
        out = make_actor(logits)(td.clone())
        assert out["action"].shape == batch and out["logits"].shape == (*batch, actions)
        assert out["action_log_prob"].shape == batch and (out["action_log_prob"] <= 0).all()
    shape = dict(**GRID, action_mode=action_mode, num_candidates=24, **SMALL)
    assert TwinQCritic(**shape)(td.clone())["action_value"].shape == (*batch, 2, actions)
    assert QValueNetwork(**shape)(td.clone())["action_value"].shape == (*batch, actions)
    assert ValueNetwork(**shape)(td.clone())["state_value"].shape == (*batch, 1)


def test_a_network_built_for_another_env_names_the_mismatch():
    actor = make_actor(CategoricalLogits(container=(10, 10, 10), orientations=2, **SMALL))
    with pytest.raises(ValueError, match=r"2 orientation\(s\).*A = 200.*600 actions"):
        actor(observation(2, 600))
    critic = TwinQCritic(container=(8, 8, 8), orientations=6, **SMALL)
    with pytest.raises(ValueError, match=r"8x8 grid.*height_map is \(10, 10\)"):
        critic(observation(2, 384))


@pytest.mark.parametrize("action_mode", ["grid", "candidates"])
def test_actor_never_picks_a_masked_action(action_mode):
    actions = 600 if action_mode == "grid" else 24
    td = observation(500, actions, candidates=action_mode == "candidates", seed=1)
    for logits in logits_modules(action_mode):
        actor = make_actor(logits)
        for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
            with torch.no_grad(), set_exploration_type(mode):
                chosen = actor(td.clone())["action"]
            assert td["action_mask"].gather(1, chosen.view(-1, 1)).all(), f"{type(logits).__name__} {mode}"


def test_actors_are_what_torchrl_losses_expect():
    """TorchRL's own DiscreteSACLoss, ClipPPOLoss (with GAE) and DQNLoss take binpack's modules."""
    from torchrl.modules import QValueActor
    from torchrl.objectives import ClipPPOLoss, DiscreteSACLoss, DQNLoss
    from torchrl.objectives.value import GAE

    env = PackingEnv(batch_size=4, items="cut1", orientations=2, support="zhao")
    shape = dict(container=(10, 10, 10), orientations=2, **SMALL)
    actor = make_actor(CategoricalLogits(**shape))
    with torch.no_grad():
        rollout = env.rollout(5, actor, break_when_any_done=False)
    assert rollout["next", "reward"].gt(0).all()  # acted feasibly throughout
    dist = actor.get_dist(rollout)
    assert torch.allclose(dist.log_prob(rollout["action"]), rollout["action_log_prob"], atol=1e-5)

    sac = DiscreteSACLoss(actor, QValueNetwork(**shape), num_actions=200, action_space="categorical")
    assert all(torch.isfinite(v).all() for v in sac(rollout.reshape(-1)).values())

    value = ValueNetwork(**shape)
    batch = GAE(gamma=0.99, lmbda=0.95, value_network=value)(rollout)  # vmapped by TorchRL
    ppo = ClipPPOLoss(actor, value)
    terms = ppo(batch.reshape(-1))
    assert torch.isfinite(terms["loss_objective"]) and torch.isfinite(terms["loss_critic"])

    qvalue = QValueActor(QValueNetwork(**shape), in_keys=["height_map", "items", "action_mask"],
                         spec=env.action_spec_unbatched, action_mask_key="action_mask")
    chosen = qvalue(env.reset())["action"]
    assert chosen.shape == (4,)
    assert torch.isfinite(DQNLoss(qvalue, action_space="categorical")(rollout.reshape(-1))["loss"])


def test_gae_vmaps_over_candidate_networks():
    """TorchRL's GAE vmaps the value network: no data-dependent sizes (.item()) inside."""
    from torchrl.objectives.value import GAE

    env = PackingEnv(batch_size=4, items="cut2", orientations=2, action_mode="candidates", num_candidates=16)
    shape = dict(container=(10, 10, 10), orientations=2, action_mode="candidates", num_candidates=16, **SMALL)
    with torch.no_grad():
        rollout = env.rollout(12, make_actor(CategoricalLogits(**shape)), break_when_any_done=False)
        batch = GAE(gamma=0.99, lmbda=0.95, value_network=ValueNetwork(**shape))(rollout)
    assert torch.isfinite(batch["advantage"]).all()


def test_deterministic_chain_is_reproducible_and_random_chain_varies():
    actor = make_actor(DiffusionLogits(**GRID, steps=10, sampler="ddpm", hidden=32, **SMALL))
    td = observation(64, 600, feasible=list(range(600)))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(actor(td.clone())["logits"], actor(td.clone())["logits"])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        assert not torch.equal(actor(td.clone())["logits"], actor(td.clone())["logits"])


def test_a_noise_free_acting_chain_samples_its_actions_from_the_deterministic_logits():
    logits = DiffusionLogits(**GRID, steps=10, sampler="ddpm", hidden=32, acting_noise=0.0, record_noise=True, **SMALL)
    torch.nn.init.normal_(logits.denoiser.body[-1].weight)
    actor = make_actor(logits)
    td = observation(64, 600, feasible=list(range(600)))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = actor(td.clone())
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        sampled = [actor(td.clone()) for _ in range(2)]
    assert all(torch.equal(s["logits"], greedy["logits"]) and not s["chain_noise"].any() for s in sampled)
    assert not torch.equal(sampled[0]["action"], sampled[1]["action"])
    with pytest.raises(ValueError, match="acting_noise"):
        DiffusionLogits(**GRID, steps=10, acting_noise=-0.5, **SMALL)
    for option in ({"sample_steps": 0}, {"sample_steps": -3}, {"train_steps": 0}):
        (name, value), = option.items()
        with pytest.raises(ValueError, match=f"{name} must be an int >= 1, got {value}"):
            DiffusionLogits(**GRID, steps=10, **option, **SMALL)


@pytest.mark.parametrize("sampler", ["ddpm", "ddim"])
def test_recorded_chain_noise_makes_the_log_probability_exact(sampler):
    logits = DiffusionLogits(**GRID, steps=10, sampler=sampler, sample_steps=4, eta=1.0, hidden=32,
                             record_noise=True, **SMALL)
    torch.nn.init.normal_(logits.denoiser.body[-1].weight)  # a trained-looking chain, sensitive to its noise
    actor = make_actor(logits)
    td = observation(16, 600)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        acted = actor(td.clone())
    assert acted["chain_noise"].shape == (16, logits.noise_draws(sampler, 4), 600)
    replayed = actor.get_dist(acted.exclude("logits"))  # logits recomputed from state and noise
    assert torch.allclose(replayed.log_prob(acted["action"]), acted["action_log_prob"], atol=1e-5)
    fresh = actor.get_dist(acted.exclude("logits", "chain_noise"))
    assert not torch.allclose(fresh.log_prob(acted["action"]), acted["action_log_prob"], atol=1e-3)


def test_guidance_and_best_of_favour_high_value_actions():
    """Guidance shifts x_t; an untrained x0-predicting denoiser ignores x_t, an
    epsilon-predicting one carries the shift into x_0 (x_0 = (x_t - sqrt(1 - a) eps) / sqrt(a))."""
    torch.manual_seed(0)
    shape = dict(container=(10, 10, 10), orientations=1, **SMALL)
    logits = DiffusionLogits(**shape, steps=20, sampler="ddpm", hidden=32, prediction="epsilon")
    critic = TwinQCritic(**shape)
    td = observation(256, 100, feasible=list(range(100)))
    with torch.no_grad():
        q = critic(td.clone())["action_value"].min(-2).values
        logits.attach_critic(critic)
        actor = make_actor(logits)

        def mean_q(**settings):
            for key, value in settings.items():
                setattr(logits, key, value)
            with set_exploration_type(ExplorationType.RANDOM):
                chosen = actor(td.clone())["action"]
            return q.gather(1, chosen.view(-1, 1)).mean()

        plain = mean_q(guidance_scale=0.0, best_of=1)
        guided = mean_q(guidance_scale=20.0, best_of=1)
        best = mean_q(guidance_scale=0.0, best_of=8)
    assert guided > plain and best > plain


@pytest.mark.parametrize("kind", ["linear", "cosine"])
def test_noise_schedules_decay_and_ddim_subsequences(kind):
    schedule = NoiseSchedule(100, kind)
    cumulative = schedule.alphas_cumprod
    assert (cumulative[1:] < cumulative[:-1]).all() and cumulative[0] > 0.9 and cumulative[-1] < 0.05
    assert schedule.ddim_timesteps(5) == [99, 74, 50, 25, 0]
    assert schedule.ddim_timesteps(1) == [99] and schedule.ddim_timesteps(2) == [99, 0]
    with pytest.raises(ValueError, match="noise schedule"):
        NoiseSchedule(10, "quadratic")


def transitions(n, actions, feasible=None, candidates=False, batch=None):
    now = observation(n, actions, feasible, candidates, seed=2)
    later = observation(n, actions, feasible, candidates, seed=3)
    action = torch.multinomial(now["action_mask"].float().clamp(min=1e-6), 1).squeeze(1)
    td = TensorDict(
        {**now, "action": action,
         "next": {**later, "reward": torch.rand(n, 1), "terminated": torch.rand(n, 1) < 0.3}},
        batch_size=[n],
    )
    return td if batch is None else td.reshape(*batch)


@pytest.mark.parametrize("feasible", [None, [7], [0, 599], []])
@pytest.mark.parametrize("agent", ["diffusion", "categorical"])
def test_losses_are_finite_with_any_mask(agent, feasible):
    dims = {**GRID, "action_mode": "grid", "num_candidates": 24, "lookahead": 1}
    actor, critic = build_agent({"name": agent, **SMALL, "hidden": 16, "critic_hidden": 16, "planes": ["mask"],
                                 "mask_predictor": True, "diffusion": {"steps": 10, "train_steps": 2}}, dims)
    loss = PackingSACLoss(actor, critic, denoise_weight=1.0)
    losses = loss(transitions(16, 600, feasible, batch=(4, 4)))
    for key, value in losses.items():
        assert torch.isfinite(value).all(), key
    total = sum(v for k, v in losses.items() if k.startswith("loss_"))
    total.backward()
    for name, parameter in loss.named_parameters():
        if parameter.grad is not None:
            assert torch.isfinite(parameter.grad).all(), name


def test_n_step_targets_discount_by_the_steps_taken():
    dims = {**GRID, "action_mode": "grid", "num_candidates": 24, "lookahead": 1}
    actor, critic = build_agent({"name": "categorical", **SMALL}, dims)
    loss = PackingSACLoss(actor, critic, gamma=0.5)
    batch = transitions(8, 600)
    batch["next", "terminated"] = torch.zeros(8, 1, dtype=torch.bool)
    one = loss(batch.clone())["target_value"]
    batch["steps_to_next_obs"] = torch.full((8, 1), 3)
    three = loss(batch)["target_value"]
    reward = batch["next", "reward"].mean()
    assert torch.allclose((one - reward) / 0.5, (three - reward) / 0.125, atol=1e-5)


def test_actor_gradients_reach_the_denoiser_through_the_chain():
    logits = DiffusionLogits(**GRID, steps=20, train_steps=4, hidden=32, **SMALL)
    loss = PackingSACLoss(make_actor(logits), TwinQCritic(**GRID, **SMALL))
    loss(transitions(8, 600))["loss_actor"].backward()
    for module in (logits.denoiser.x_in, logits.denoiser.body[-1], logits.encoder.conv[0]):
        assert module.weight.grad is not None and module.weight.grad.abs().sum() > 0


def test_mask_predictor_learns_the_mask():
    torch.manual_seed(0)
    predictor = MaskPredictor(embedding=8, actions=20)
    features = torch.randn(256, 8)
    truth = features[:, :1].repeat(1, 20) > 0
    optimizer = torch.optim.Adam(predictor.parameters(), lr=1e-2)
    for _ in range(200):
        optimizer.zero_grad()
        torch.nn.functional.binary_cross_entropy_with_logits(predictor(features), truth.float()).backward()
        optimizer.step()
    assert ((predictor(features) > 0) == truth).float().mean() > 0.95


def test_predicted_mask_mode_never_empties_the_distribution():
    predictor = MaskPredictor(embedding=32, actions=600)
    actor = make_actor(CategoricalLogits(**GRID, **SMALL, mask_mode="predicted", mask_predictor=predictor))
    with torch.no_grad():
        torch.nn.init.constant_(predictor.net[-1].bias, -50.0)  # predicts "nothing fits"
        with set_exploration_type(ExplorationType.RANDOM):
            out = actor(observation(4, 600))
    assert out["predicted_mask"].sum(-1).eq(1).all()
    assert torch.isfinite(out["action_log_prob"]).all()


def test_state_planes_rebuild_the_env_state():
    env = PackingEnv(batch_size=8, items="rs", lookahead=2, seed=1)
    td = env.reset()
    for _ in range(5):
        td = env.step(env.rand_action(td))["next"]
    assert torch.allclose(state_planes(td["height_map"], td["items"], env.container), td["state"])


def test_candidate_features_match_the_grid_contact_and_waste():
    """Per-candidate features against best fit's grid computation at the same placements."""
    env = PackingEnv(batch_size=32, items="rs", action_mode="candidates", num_candidates=32, seed=4)
    td = env.reset()
    for _ in range(6):
        td = env.step(env.rand_action(td))["next"]
    features = candidate_placement_features(td["height_map"], td["candidates"], env.container)
    sizes = oriented_sizes(td["item"], 6)
    from binpack.envs.geometry import FeasibilityKernel

    _, z = FeasibilityKernel((10, 10, 10), 6, "none", side_range=(2, 5))(td["height_map"], sizes)
    grid = Placements(td["height_map"], sizes, z.long(), z <= 10, (10, 10, 10))
    faces = grid.lx * grid.ly + 2 * grid.lz * (grid.lx + grid.ly)
    contact = (contact_area(grid).float() / faces).view(32, -1)
    for n in range(32):
        for k in range(32):
            if td["candidates"][n, k, 3] == 0:  # padding (an ended episode's mask is all True)
                assert features[n, k].abs().sum() == 0
                continue
            x, y, zc, lx, ly, lz = td["candidates"][n, k].tolist()
            o = sizes[n].tolist().index([lx, ly, lz])
            assert features[n, k, 3] == pytest.approx(float(contact[n, o * 100 + x * 10 + y]), abs=1e-6)
            area = contact_area(grid)[n, o, x, y]
            assert features[n, k, 4] == pytest.approx(float(area) / (2 * (lx * ly + ly * lz + lx * lz)), abs=1e-6)
            footprint = td["height_map"][n, x:x + lx, y:y + ly]
            assert zc == int(footprint.max())
            assert features[n, k, 2] == pytest.approx(float((footprint == zc).float().mean()), abs=1e-6)
            assert features[n, k, 5] == pytest.approx(float((zc - footprint).sum()) / (lx * ly * 10), abs=1e-6)


@pytest.mark.parametrize("joint", [True, False])
def test_candidate_features_take_any_memory_layout(joint, monkeypatch):
    """Candidates and height maps laid out K-major or transposed in memory (a vmap over dim 1,
    a caller's permute) give the same features as contiguous ones, on both lookup paths."""
    from binpack.modules import features as module

    monkeypatch.setattr(module, "_CELL_TABLES", {})
    if not joint:
        monkeypatch.setattr(module, "JOINT_TABLE_LIMIT", 0)
    env = PackingEnv(batch_size=6, items="cut2", action_mode="candidates", num_candidates=16, support="zhao", seed=2)
    td = env.reset()
    for _ in range(4):
        td = env.step(env.rand_action(td))["next"]
    hmap, boxes = td["height_map"], td["candidates"]
    strided_boxes = boxes.transpose(0, 1).contiguous().transpose(0, 1)
    strided_map = hmap.transpose(1, 2).contiguous().transpose(1, 2)
    expected = candidate_placement_features(hmap, boxes, env.container, 5)
    assert torch.equal(candidate_placement_features(strided_map, strided_boxes, env.container, 5), expected)


def test_candidate_inputs_read_the_corner_cells_of_each_box():
    """Hand-checked: each candidate's inputs are the feature map at its front-left and
    back-right footprint cells, its box over the container, then its placement features;
    padding (all zeros) reads cell (0, 0)."""
    from binpack.modules.encoder import Observation, candidate_inputs

    fmap = torch.arange(2 * 3 * 4 * 5, dtype=torch.float32).view(2, 3, 4, 5)  # (N, C, L, W)
    boxes = torch.tensor([[[1, 2, 0, 3, 2, 1], [0, 0, 0, 0, 0, 0]], [[3, 4, 2, 1, 1, 2], [0, 1, 1, 4, 4, 3]]])
    features = torch.rand(2, 2, 7)
    inputs = candidate_inputs(fmap, Observation(None, boxes, features), (4, 5, 6))
    cells = {(0, 0): ((1, 2), (3, 3)), (0, 1): ((0, 0), (0, 0)), (1, 0): ((3, 4), (3, 4)), (1, 1): ((0, 1), (3, 4))}
    for (n, k), (near, far) in cells.items():
        scale = torch.tensor([4, 5, 6, 4, 5, 6], dtype=torch.float32)
        expected = torch.cat([fmap[n, :, near[0], near[1]], fmap[n, :, far[0], far[1]], boxes[n, k] / scale, features[n, k]])
        assert torch.equal(inputs[n, k], expected), (n, k)


def slow_candidate_features(height_map, box, H):
    """CANDIDATE_FEATURES of one box (x, y, z, lx, ly, lz) on one height map, cell by cell
    from the definitions (walls at height H); zeros for padding (lx == 0)."""
    x, y, z, lx, ly, lz = box
    if lx == 0:
        return [0.0] * 7
    L, W = len(height_map), len(height_map[0])

    def column(i, j):
        return height_map[i][j] if 0 <= i < L and 0 <= j < W else H

    footprint = [height_map[i][j] for i in range(x, x + lx) for j in range(y, y + ly)]
    bottom = sum(h == z for h in footprint)
    # each edge's neighbouring column and the one beyond it, outward from the box
    edges = [((x - 1, j), (x - 2, j)) for j in range(y, y + ly)] + \
            [((x + lx, j), (x + lx + 1, j)) for j in range(y, y + ly)] + \
            [((i, y - 1), (i, y - 2)) for i in range(x, x + lx)] + \
            [((i, y + ly), (i, y + ly + 1)) for i in range(x, x + lx)]
    sides = sum(min(max(column(*near) - z, 0), lz) for near, _ in edges)
    wells = sum(max(min(column(*far), z + lz) - column(*near), 0) for near, far in edges)
    area, faces = lx * ly, lx * ly + 2 * lz * (lx + ly)
    return [z / H, (z + lz) / H, bottom / area, (bottom + sides) / faces,
            (bottom + sides) / (2 * (lx * ly + ly * lz + lx * lz)), (area * z - sum(footprint)) / (area * H),
            wells / (2 * (lx + ly) * H)]


def test_candidate_features_golden_wells_and_sides():
    """Worked by hand: a 2 x 1 x 1 box at (1, 0) on the floor of a 4 x 3 x 4 bin, beside a
    column of height 3 at (0, 0) and a column of 2 at (1, 1), the rest empty."""
    hmap = torch.zeros(1, 4, 3, dtype=torch.long)
    hmap[0, 0, 0], hmap[0, 1, 1] = 3, 2
    box = torch.tensor([[[1, 0, 0, 2, 1, 1]]])
    features = candidate_placement_features(hmap, box, (4, 3, 4), max_side=3)[0, 0].tolist()
    # sides (contact up to lz = 1 per neighbouring column): -x (0, 0) = 3: 1; +x (3, 0) = 0: 0;
    # -y the wall, twice: 2; +y (1, 1) = 2: 1 and (2, 1) = 0: 0. So 4, plus the 2 bottom cells,
    # over faces 2 + 2 * 1 * (2 + 1) = 8. wells (min(beyond, top 1) - neighbour): only +x,
    # (3, 0) = 0 with the wall beyond it: 1, over 2 * (2 + 1) * 4
    assert features == pytest.approx([0.0, 0.25, 1.0, 6 / 8, 6 / (2 * (2 + 1 + 2)), 0.0, 1 / 24])
    assert features == pytest.approx(slow_candidate_features(hmap[0].tolist(), box[0, 0].tolist(), 4))


@pytest.mark.parametrize("seed", range(3))
def test_candidate_features_match_a_cell_by_cell_reference(seed):
    """Every feature of env candidates and of random in-bounds boxes resting on the map, against
    :func:`slow_candidate_features`."""
    env = PackingEnv(batch_size=8, items="rs", action_mode="candidates", num_candidates=32, seed=seed)
    td = env.reset()
    for _ in range(4 + 3 * seed):
        td = env.step(env.rand_action(td))["next"]
    generator = torch.Generator().manual_seed(seed)
    lx, ly = (torch.randint(1, 6, (8, 16), generator=generator) for _ in range(2))
    lz = torch.randint(1, 5, (8, 16), generator=generator)
    x = (torch.rand(8, 16, generator=generator) * (11 - lx)).long()
    y = (torch.rand(8, 16, generator=generator) * (11 - ly)).long()
    hmap = td["height_map"]
    z = torch.stack([torch.stack([hmap[n, x[n, k]:x[n, k] + lx[n, k], y[n, k]:y[n, k] + ly[n, k]].max()
                                  for k in range(16)]) for n in range(8)])
    boxes = torch.cat([td["candidates"], torch.stack([x, y, z, lx, ly, lz], -1)], 1)
    features = candidate_placement_features(hmap, boxes, env.container, max_side=5)
    for n in range(8):
        for k in range(boxes.shape[1]):
            expected = slow_candidate_features(hmap[n].tolist(), boxes[n, k].tolist(), 10)
            assert features[n, k].tolist() == pytest.approx(expected, abs=1e-6), (n, k)


@pytest.mark.parametrize("container,joint", [((6, 9, 7), True), ((9, 6, 40000), True), ((6, 9, 7), False)])
def test_candidate_features_on_any_grid_and_height(container, joint, monkeypatch):
    """Non-square maps, a container too tall for the int16 path, and the per-axis cell tables of
    large footprints: random maps and random in-bounds boxes resting on them, against
    :func:`slow_candidate_features`."""
    from binpack.modules import features as module

    monkeypatch.setattr(module, "_CELL_TABLES", {})
    if not joint:
        monkeypatch.setattr(module, "JOINT_TABLE_LIMIT", 0)
    L, W, H = container
    generator = torch.Generator().manual_seed(L)
    hmap = torch.randint(0, H // 2, (4, L, W), generator=generator)
    lx, ly = (torch.randint(1, 5, (4, 24), generator=generator) for _ in range(2))
    lz = torch.randint(1, H // 2, (4, 24), generator=generator)
    x = (torch.rand(4, 24, generator=generator) * (L + 1 - lx)).long()
    y = (torch.rand(4, 24, generator=generator) * (W + 1 - ly)).long()
    z = torch.stack([torch.stack([hmap[n, x[n, k]:x[n, k] + lx[n, k], y[n, k]:y[n, k] + ly[n, k]].max()
                                  for k in range(24)]) for n in range(4)])
    boxes = torch.stack([x, y, z, lx, ly, lz], -1)
    boxes[:, -1] = 0  # padding
    features = candidate_placement_features(hmap, boxes, container, max_side=4)
    for n in range(4):
        for k in range(24):
            expected = slow_candidate_features(hmap[n].tolist(), boxes[n, k].tolist(), H)
            assert features[n, k].tolist() == pytest.approx(expected, abs=1e-6), (n, k)


def test_collected_candidate_features_are_the_networks_own_and_survive_the_replay():
    """The collection env's CandidateFeatures transform writes, on reset (episodes end in this
    CUT-1 rollout) and after every step, exactly what the networks compute from the height map;
    the replay keeps them as float16, and the SAC loss on them is the loss that computes them."""
    from omegaconf import OmegaConf
    from torchrl.envs.utils import check_env_specs

    from binpack.factory import make_collection_env, stored_transitions

    cfg = OmegaConf.create({"env": {"items": "cut1", "container": [10, 10, 10], "orientations": 2,
                                    "support": "zhao", "action_mode": "candidates", "num_candidates": 16}})
    env = make_collection_env(cfg, batch_size=4, seed=3)
    check_env_specs(env)
    td = env.rollout(40, break_when_any_done=False)
    assert td["next", "done"].sum() >= 2
    for states in (td, td["next"]):
        expected = candidate_placement_features(states["height_map"].reshape(-1, 10, 10),
                                                states["candidates"].reshape(-1, 16, 6), (10, 10, 10))
        assert torch.equal(states["candidate_features"].reshape(expected.shape), expected)
    stored = stored_transitions(td, env.base_env.container)
    assert stored["candidate_features"].dtype == stored["next", "candidate_features"].dtype == torch.float16
    agent = {"name": "diffusion", **SMALL, "hidden": 16, "diffusion": {"steps": 5, "train_steps": 5}}
    actor, critic = build_agent(agent, agent_dims(env.base_env))
    loss = PackingSACLoss(actor, critic)
    torch.manual_seed(0)
    cached = loss(stored)
    torch.manual_seed(0)
    recomputed = loss(stored.exclude("candidate_features", ("next", "candidate_features")))
    for key in ("loss_qvalue", "loss_actor", "entropy"):
        assert float(cached[key].detach()) == pytest.approx(float(recomputed[key].detach()), rel=1e-3, abs=1e-4), key


@pytest.mark.parametrize("env_options, container, message", [
    ({"action_mode": "candidates"}, (8, 8, 8), "built for the container [8, 8, 8], but the env's is [10, 10, 10]"),
    ({"action_mode": "candidates"}, (10, 10, 8), "built for the container [10, 10, 8], but the env's is [10, 10, 10]"),
    ({"action_mode": "grid"}, (10, 10, 10), "reads the placement candidates of an env with action_mode='candidates'"),
])
def test_the_candidate_features_transform_refuses_an_env_it_was_not_built_for(env_options, container, message):
    from torchrl.envs import SerialEnv, TransformedEnv

    from binpack.modules import CandidateFeatures

    with pytest.raises(ValueError, match=re.escape(message)):
        env = TransformedEnv(PackingEnv(**env_options), CandidateFeatures(container))
        env.reset()
    if env_options["action_mode"] == "candidates" and container[2] == 10:  # a batched env: its maps' L x W
        with pytest.raises(ValueError, match=re.escape("built for the container [8, 8, 8], but the env's is [10, 10]")):
            TransformedEnv(SerialEnv(2, lambda: PackingEnv(**env_options)), CandidateFeatures(container)).reset()


def test_prior_makes_a_fresh_actor_act_like_best_fit():
    from binpack.heuristics import make_heuristic

    env = PackingEnv(batch_size=64, items="rs", action_mode="candidates", num_candidates=64, seed=5)
    td = env.reset()
    for _ in range(4):
        td = env.step(env.rand_action(td))["next"]
    logits = CategoricalLogits(container=(10, 10, 10), orientations=6, action_mode="candidates", **SMALL,
                               prior_scale=1e4)
    with torch.no_grad():
        logits.score.body[-1].weight.zero_()
        logits.score.body[-1].bias.zero_()
        chosen = make_actor(logits)(td.clone())["action"]
    best = make_heuristic("best_fit", env)(td.clone())["action"]
    features = candidate_placement_features(td["height_map"], td["candidates"], env.container)[..., 4]
    assert torch.equal(features.gather(1, chosen.view(-1, 1)), features.gather(1, best.view(-1, 1)))


def test_teacher_term_pulls_the_policy_towards_labelled_actions_only():
    torch.manual_seed(0)
    shape = dict(container=(10, 10, 10), orientations=6, action_mode="candidates", num_candidates=24, **SMALL)
    actor, critic = make_actor(CategoricalLogits(**shape)), TwinQCritic(**shape)
    loss = PackingSACLoss(actor, critic, teacher_weight=1.0)
    batch = transitions(8, 24, candidates=True)
    teacher = torch.multinomial(batch["action_mask"].float(), 1).squeeze(1)
    batch["teacher_action"] = torch.where(torch.arange(8) < 4, teacher, -1)  # half the states unlabelled
    terms = loss(batch.clone())
    with torch.no_grad():
        log_p = torch.log_softmax(actor(batch.clone())["logits"], -1)
    expected = -log_p[torch.arange(4), teacher[:4]].mean()
    assert torch.allclose(terms["loss_teacher"], expected, atol=1e-5)
    likeliest = log_p.masked_fill(~batch["action_mask"], -torch.inf).argmax(-1)
    assert torch.isclose(terms["teacher_agreement"], (likeliest[:4] == teacher[:4]).float().mean())
    optimizer = torch.optim.SGD(actor.parameters(), lr=0.5)
    for _ in range(20):
        optimizer.zero_grad()
        loss(batch.clone())["loss_teacher"].backward()
        optimizer.step()
    after = torch.log_softmax(actor(batch.clone())["logits"], -1)[torch.arange(4), teacher[:4]]
    assert after.mean() > log_p[torch.arange(4), teacher[:4]].mean() + 0.1


def ppo_batch(actor, n, actions, seed=0):
    """States acted on by ``actor`` (recording its log-probabilities, and the chain's noise for a
    diffusion actor), with random advantages and value targets: a ClipPPOLoss minibatch."""
    torch.manual_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = actor(observation(n, actions, candidates=True, seed=seed))
    batch["advantage"], batch["value_target"] = torch.randn(n, 1), torch.randn(n, 1)
    return batch


@pytest.mark.parametrize("agent", ["categorical", "diffusion"])
def test_ppo_teacher_term_is_the_cross_entropy_of_the_labelled_states_and_pulls_only_them(agent):
    from torchrl.objectives import ClipPPOLoss

    torch.manual_seed(0)
    shape = dict(container=(10, 10, 10), orientations=6, action_mode="candidates", num_candidates=24, **SMALL)
    if agent == "categorical":
        logits = CategoricalLogits(**shape)
    else:
        logits = DiffusionLogits(**shape, steps=10, sampler="ddim", sample_steps=3, train_steps=3, hidden=32,
                                 record_noise=True)
    actor, critic = make_actor(logits), ValueNetwork(**shape)
    batch = ppo_batch(actor, 8, 24)
    teacher = torch.multinomial(batch["action_mask"].float(), 1).squeeze(1)
    batch["teacher_action"] = torch.where(torch.arange(8) < 4, teacher, -1)  # half the states unlabelled

    loss = PackingPPOLoss(actor, critic, teacher_weight=2.0)
    terms = loss(batch.clone())
    with torch.no_grad():  # the same distribution the ratio is built from (the stored chain noise)
        label_log_p = actor.get_dist(batch.exclude("logits")).log_prob(teacher)
    assert torch.allclose(terms["loss_teacher"], -2.0 * label_log_p[:4].mean(), atol=1e-5)
    with torch.no_grad():
        likeliest = actor.get_dist(batch.exclude("logits")).logits.argmax(-1)
    assert torch.isclose(terms["teacher_agreement"], (likeliest[:4] == teacher[:4]).float().mean())
    plain_terms = ClipPPOLoss(actor, critic)(batch.clone())
    for key in plain_terms.keys():  # the rest is ClipPPOLoss's, and weight 0 adds nothing
        assert torch.allclose(terms[key], plain_terms[key])
    assert set(PackingPPOLoss(actor, critic)(batch.clone()).keys()) == set(plain_terms.keys())

    optimizer = torch.optim.Adam(actor.parameters(), lr=3e-3)
    for _ in range(20):
        optimizer.zero_grad()
        loss(batch.clone())["loss_teacher"].backward()
        optimizer.step()
    with torch.no_grad():
        after = actor.get_dist(batch.exclude("logits")).log_prob(teacher)
    assert after[:4].mean() > label_log_p[:4].mean() + 0.1
    with pytest.raises(ValueError, match="teacher_confidence"):
        PackingPPOLoss(actor, critic, teacher_confidence=1.5)


def test_centred_chain_cannot_be_shifted_into_the_clip():
    # a common shift of the denoiser's output saturates the plain chain's clip (every logit at
    # its bound), but leaves the centred chain's logits as they were
    td = observation(6, 24, candidates=True)
    shape = dict(**GRID, action_mode="candidates", num_candidates=24, hidden=32, **SMALL, steps=20,
                 sampler="ddim", sample_steps=4, train_steps=3)
    for centre in (False, True):
        torch.manual_seed(0)
        logits = DiffusionLogits(**shape, centre=centre)

        def outputs():  # the noise-free acting chain and the training chain (its x_T drawn from a fixed seed)
            with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                acting = logits.compute(td.clone())["logits"]
                torch.manual_seed(1)
                return acting, logits.compute(td.clone(), train=True)["logits"]

        before = outputs()
        with torch.no_grad():
            logits.denoiser.body[-1].bias.add_(50.0)
        after = outputs()
        feasible = td["action_mask"]
        for old, new in zip(before, after):
            if centre:
                assert torch.allclose(old[feasible], new[feasible], atol=1e-4)
            else:
                assert torch.allclose(new[feasible], torch.full_like(new[feasible], logits.logit_scale * logits.clip))
                assert not torch.allclose(old[feasible], new[feasible], atol=1e-2)


def test_teacher_confidence_stops_the_pull_once_the_label_is_likely_enough():
    torch.manual_seed(0)
    shape = dict(container=(10, 10, 10), orientations=6, action_mode="candidates", num_candidates=24, **SMALL)
    actor, critic = make_actor(CategoricalLogits(**shape)), TwinQCritic(**shape)
    batch = transitions(8, 24, candidates=True)
    with torch.no_grad():
        log_p = torch.log_softmax(actor(batch.clone())["logits"], -1)
    likeliest = log_p.argmax(-1)
    confidence = float(log_p.max(-1).values.exp().median())  # half the states' labels are above it
    batch["teacher_action"] = likeliest
    terms = PackingSACLoss(actor, critic, teacher_weight=1.0, teacher_confidence=confidence)(batch.clone())
    shortfall = (math.log(confidence) - log_p.max(-1).values).clamp(min=0)
    assert 0 < int((shortfall > 0).sum()) < 8
    assert torch.allclose(terms["loss_teacher"], shortfall.mean(), atol=1e-5)
    with pytest.raises(ValueError, match="teacher_confidence"):
        PackingSACLoss(actor, critic, teacher_confidence=0.0)


def test_a_logits_network_of_ones_own_acts_and_trains_through_make_actor_and_the_sac_loss():
    """The README's recipe: a LogitsModule subclass with raw_logits alone (no embedding: None)."""
    from binpack.modules import LogitsModule

    class CandidateLinear(LogitsModule):
        def __init__(self, **shape):
            super().__init__(**shape)
            self.score = torch.nn.Linear(6, 1)

        def raw_logits(self, td, observation, train):
            return self.score(observation.candidates.float()).squeeze(-1), None

    env = PackingEnv(batch_size=4, items="rs", orientations=2, action_mode="candidates", num_candidates=16, seed=2)
    shape = dict(container=env.container, orientations=2, action_mode="candidates", num_candidates=16)
    logits = CandidateLinear(**shape)
    actor = make_actor(logits)
    rollout = env.rollout(5, actor)
    assert (rollout["next", "reward"] > 0).all()  # masked: feasible throughout
    loss = PackingSACLoss(actor, TwinQCritic(**shape, channels=(4,), embedding=8, hidden=8))
    losses = loss(rollout.reshape(-1))
    losses["loss_actor"].backward()
    assert all(torch.isfinite(v).all() for v in losses.values())
    assert logits.score.weight.grad.abs().sum() > 0


def test_an_agent_of_ones_own_is_built_by_import_path_with_its_own_options():
    from helpers import CandidateMLP

    env = PackingEnv(batch_size=3, items="rs", orientations=2, action_mode="candidates", num_candidates=16, seed=1)
    agent = {"name": "helpers:CandidateMLP", "channels": [4], "embedding": 8, "critic_hidden": 8,
             "mask_predictor": False, "options": {"width": 5}}
    actor, critic = build_agent(agent, agent_dims(env))
    logits = logits_module_of(actor)
    assert type(logits) is CandidateMLP and logits.score[0].out_features == 5
    assert isinstance(critic, TwinQCritic)
    assert actor(env.reset())["action"].shape == (3,)
    _, value = build_agent({**agent, "critic": "value"}, agent_dims(env))
    assert isinstance(value, ValueNetwork)
    for name, options, message in [
        ("helpers:CandidateMLP", {"depth": 2}, r"agent 'helpers:CandidateMLP' \(agent.options \{'depth': 2\}\): "
                                               r".*unexpected keyword argument 'depth'"),
        ("helpers:LowestFirst", {}, "agent 'helpers:LowestFirst': helpers.LowestFirst is not a subclass of "
                                    "binpack's LogitsModule"),
        ("no_such_package.nets:Net", {}, "agent 'no_such_package.nets:Net': cannot import 'no_such_package.nets'"),
        ("mlp", {}, r"unknown agent 'mlp'; expected one of \('diffusion', 'categorical'\) or 'module:Class'"),
        ("helpers:CandidateMLP", 3, "agent.options must be a mapping of keyword arguments, got 3"),
        ("helpers:NoParameters", {}, "agent 'helpers:NoParameters' has no trainable parameters"),
        ("categorical", {"width": 4}, r"agent.options \{'width': 4\} are for an agent of one's own"),
    ]:
        with pytest.raises(ValueError, match=message):
            build_agent({**agent, "name": name, "options": options}, agent_dims(env))


def test_an_agent_that_does_not_fit_its_env_is_refused_by_name_when_it_first_acts():
    from helpers import CandidateMLP

    from binpack.factory import check_agent_acts

    class FiveLogits(CandidateMLP):
        def raw_logits(self, td, observation, train):
            return super().raw_logits(td, observation, train)[0][:, :5], None

    class OneColumn(CandidateMLP):  # (N, 1) would broadcast over every action, silently
        def raw_logits(self, td, observation, train):
            return super().raw_logits(td, observation, train)[0][:, :1], None

    class NaNLogits(CandidateMLP):  # sampled, they fail inside the collector
        def raw_logits(self, td, observation, train):
            return super().raw_logits(td, observation, train)[0] * torch.nan, None

    candidates = PackingEnv(batch_size=2, items="rs", orientations=2, action_mode="candidates", num_candidates=16)
    grid = PackingEnv(batch_size=2, items="rs", orientations=2)
    shape = dict(container=(10, 10, 10), orientations=2, action_mode="candidates", num_candidates=16)
    check_agent_acts(make_actor(CandidateMLP(**shape)), candidates)
    for logits, env, message in [
        (FiveLogits(**shape), candidates, r"agent FiveLogits fails on the env's first observation \(ValueError: "
                                          r"FiveLogits.raw_logits returned logits of shape \(2, 5\); the env's "
                                          r"actions need \(2, 16\)"),
        (OneColumn(**shape), candidates, r"OneColumn.raw_logits returned logits of shape \(2, 1\)"),
        (NaNLogits(**shape), candidates, r"agent NaNLogits returns logits that are NaN or infinite at feasible "
                                         r"actions of the env's first observation"),
        (CandidateMLP(**shape, mask_predictor=MaskPredictor(8, 16)), candidates,
         r"CandidateMLP.raw_logits returned no embedding \(None\), which its mask predictor reads"),
        (CandidateMLP(**{**shape, "action_mode": "grid"}), grid,
         r"agent CandidateMLP fails on the env's first observation \(AttributeError: 'NoneType'"),
    ]:
        with pytest.raises(ValueError, match=message):
            check_agent_acts(make_actor(logits), env)


def test_the_sac_temperature_stays_within_its_bounds_and_comes_back_from_one():
    """Projected descent: a step past a bound is clamped to it, and a gap of the other sign moves it
    back (a clamp inside the loss passed no gradient from a bound, so the temperature stuck there)."""
    import math

    from tensordict import TensorDict

    from binpack.modules import CategoricalLogits, TwinQCritic, make_actor
    from binpack.objectives import PackingSACLoss

    torch.manual_seed(0)
    shape = dict(container=(4, 4, 4), orientations=1, channels=(8,), embedding=16)
    loss = PackingSACLoss(make_actor(CategoricalLogits(**shape)), TwinQCritic(**shape), min_alpha=1e-4, max_alpha=10.0)
    states = {"height_map": torch.zeros(8, 4, 4, dtype=torch.long), "items": torch.ones(8, 1, 3, dtype=torch.long),
              "action_mask": torch.ones(8, 16, dtype=torch.bool)}
    batch = TensorDict({**states, "action": torch.zeros(8, dtype=torch.long),
                        "next": {**states, "reward": torch.ones(8, 1), "terminated": torch.zeros(8, 1, dtype=torch.bool)}},
                       batch_size=[8])
    low = math.log(1e-4)
    with torch.no_grad():
        loss.log_alpha.fill_(low + 0.02)
    optimizer = torch.optim.Adam([loss.log_alpha], lr=0.01)

    def steps(count: int) -> None:
        for _ in range(count):
            optimizer.zero_grad()
            loss(batch)["loss_alpha"].backward()
            optimizer.step()

    loss.target_entropy_ratio = 0.3  # a near-uniform policy is above its target entropy: the temperature falls
    steps(6)
    loss(batch)
    assert float(loss.log_alpha) == pytest.approx(low) and float(loss.alpha) == pytest.approx(1e-4)
    loss.target_entropy_ratio = 5.0  # now far below its target: it must rise again
    steps(20)
    assert float(loss.log_alpha) > low + 0.05


@pytest.mark.parametrize("network", ["TwinQCritic", "ValueNetwork", "CategoricalLogits"])
def test_every_network_refuses_an_unknown_action_mode_by_name(network):
    import binpack.modules as modules

    with pytest.raises(ValueError, match=r"unknown action_mode 'gird'; expected one of \('grid', 'candidates'\)"):
        getattr(modules, network)(container=(4, 4, 4), orientations=1, action_mode="gird", channels=(8,), embedding=16)

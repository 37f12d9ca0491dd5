"""Heuristic baselines: choices on hand-built states, EMSs against brute force, feasibility."""

import itertools

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from binpack.envs import PackingEnv
from binpack.envs.geometry import FeasibilityKernel, oriented_sizes
from binpack.heuristics import HEURISTICS, empty_maximal_spaces, heuristic_options, make_heuristic
from binpack.heuristics.ems import MACS


def state(height_map, item, orientations=1, support="none", container=None):
    """A one-env tensordict as the env would emit it, for a hand-built height map."""
    hmap = torch.tensor([height_map])
    L, W = hmap.shape[1:]
    container = container or (L, W, 10)
    sizes = oriented_sizes(torch.tensor([item]), orientations)
    mask, _ = FeasibilityKernel(container, orientations, support, side_range=(1, max(container)))(hmap, sizes)
    td = TensorDict(
        {"height_map": hmap, "item": torch.tensor([item]), "action_mask": mask.reshape(1, -1)}, batch_size=[1]
    )
    return td, container


def choose(name, height_map, item, orientations=1, support="none", item_types=None, **kwargs):
    td, container = state(height_map, item, orientations, support)
    policy = HEURISTICS[name](container, orientations, item_types=item_types, **kwargs)
    action = int(policy(td)["action"])
    L, W, _ = container
    return action // (L * W), (action % (L * W)) // W, action % W


def test_dbl_takes_the_lowest_then_leftmost_then_backmost_cell():
    hmap = [[2, 2, 2, 2], [2, 1, 1, 2], [2, 1, 1, 2], [0, 0, 2, 2]]
    # 1x2 item: rests at z=0 only at (3, 0) (cells (3,0),(3,1) are 0)
    assert choose("dbl", hmap, (1, 2, 1)) == (0, 3, 0)
    # 2x2 item: z=1 at (1, 1) is the lowest it can rest
    assert choose("dbl", hmap, (2, 2, 1)) == (0, 1, 1)


def test_hm_fills_the_hole_that_keeps_the_height_map_lowest():
    hmap = [[3, 3, 3, 0], [3, 1, 1, 0], [3, 1, 1, 0], [3, 3, 3, 0]]
    # the 2x2x2 item in the pit at (1,1) raises the map by 4 * 2 = 8; on the floor strip it
    # cannot fit (1 wide); anywhere else costs more
    assert choose("hm", hmap, (2, 2, 2)) == (0, 1, 1)


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_hm_choice_minimises_the_height_map_sum_by_brute_force(data):
    L, W, H = 5, 4, 8
    hmap = [[data.draw(st.integers(0, 4)) for _ in range(W)] for _ in range(L)]
    item = tuple(data.draw(st.integers(1, 3)) for _ in range(3))
    o, x, y = choose("hm", hmap, item, orientations=2)
    options = {}
    for orient, (lx, ly, lz) in enumerate([(item[0], item[1], item[2]), (item[1], item[0], item[2])]):
        for px in range(L - lx + 1):
            for py in range(W - ly + 1):
                cells = [hmap[i][j] for i in range(px, px + lx) for j in range(py, py + ly)]
                if max(cells) + lz <= H:
                    options[(orient, px, py)] = len(cells) * (max(cells) + lz) - sum(cells)
    best = min(options.values())
    assert options[(o, x, y)] == best
    assert x + y == min(px + py for (_, px, py), v in options.items() if v == best)


def test_first_fit_takes_the_first_feasible_action():
    hmap = [[0, 0, 0], [0, 0, 0], [0, 0, 0]]
    assert choose("first_fit", hmap, (2, 2, 1), support="full") == (0, 0, 0)
    assert choose("first_fit", [[5, 0, 0], [0, 0, 0], [0, 0, 0]], (2, 2, 1), support="full") == (0, 0, 1)


def test_best_fit_picks_the_snug_pocket():
    # a 2x2 pocket of depth 2 at (2, 2) walled on all sides: the 2x2x2 box touches 4 + 8 faces
    hmap = [[2, 2, 2, 2, 2], [2, 2, 2, 2, 2], [2, 2, 0, 0, 2], [2, 2, 0, 0, 2], [2, 2, 2, 2, 2]]
    assert choose("best_fit", hmap, (2, 2, 2)) == (0, 2, 2)


def test_random_feasible_is_seeded_and_feasible():
    env = PackingEnv(batch_size=16, items="rs", orientations=6, support="zhao", seed=0)
    td = env.reset()
    first = make_heuristic("random", env, seed=3)(td.clone())["action"]
    again = make_heuristic("random", env, seed=3)(td.clone())["action"]
    assert torch.equal(first, again)
    assert td["action_mask"].gather(1, first.view(-1, 1)).all()


def test_online_bph_uses_the_deepest_bottom_left_space_that_takes_the_item():
    # spaces: the pit at x=0 (level 0, 1 wide) cannot take a 2-wide item; the next EMS in
    # DBL order that takes it starts at level 0 at x=1
    hmap = [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [3, 3, 3, 3]]
    assert choose("online_bph", hmap, (2, 4, 1)) == (0, 0, 0)
    hmap = [[0, 3, 3, 3], [3, 3, 3, 3], [1, 1, 1, 1], [1, 1, 1, 1]]
    # the level-0 space at (0, 0) is 1x1: too small for 2x2; the level-1 space at x=2 takes it
    assert choose("online_bph", hmap, (2, 2, 1)) == (0, 2, 0)


def test_boundary_rule_prefers_the_roomiest_space():
    hmap = [[0, 0, 6, 0, 0, 0], [0, 0, 6, 0, 0, 0], [6, 6, 6, 0, 0, 0],
            [0, 0, 6, 0, 0, 0], [0, 0, 6, 0, 0, 0], [0, 0, 6, 0, 0, 0]]
    types = torch.tensor([[2, 2, 2], [3, 3, 3]])
    _, x, y = choose("boundary_rule", hmap, (2, 2, 2), item_types=types)
    assert y >= 3, "the 6x3 space on the right holds more volume and more types than the 2x2 pockets"


def test_lsah_keeps_the_packed_bounding_box_small():
    hmap = [[2, 2, 0, 0], [2, 2, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]
    # on top of the 2x2x2 block the bounding box stays 2x2x3; elsewhere it grows in x or y
    assert choose("lsah", hmap, (2, 2, 1)) == (0, 0, 0)


def test_macs_level_sum_matches_brute_force():
    torch.manual_seed(0)
    for _ in range(20):
        hmap = torch.randint(0, 4, (1, 5, 5))
        spaces = empty_maximal_spaces(hmap, height=5)
        fx0, fy0, lx, ly, lz = 1, 2, 2, 3, 1
        z = int(hmap[0, fx0 : fx0 + lx, fy0 : fy0 + ly].max())
        value = MACS._level_sum(
            spaces, *(torch.tensor([[v]]) for v in (fx0, fy0, fx0 + lx, fy0 + ly, z + lz))
        )
        after = hmap[0].clone()
        after[fx0 : fx0 + lx, fy0 : fy0 + ly] = z + lz
        expected = sum(_largest_rectangle(after <= level) for level in range(5))
        assert int(value) == expected


def _largest_rectangle(free: torch.Tensor) -> int:
    L, W = free.shape
    best = 0
    for x0, x1 in itertools.combinations(range(L + 1), 2):
        for y0, y1 in itertools.combinations(range(W + 1), 2):
            if free[x0:x1, y0:y1].all():
                best = max(best, (x1 - x0) * (y1 - y0))
    return best


def _brute_force_spaces(hmap, height):
    L, W = len(hmap), len(hmap[0])
    found = set()
    for x0, x1 in itertools.combinations(range(L + 1), 2):
        for y0, y1 in itertools.combinations(range(W + 1), 2):
            z0 = max(hmap[x][y] for x in range(x0, x1) for y in range(y0, y1))
            if z0 >= height:
                continue

            def free(xa, xb, ya, yb):
                return all(hmap[x][y] <= z0 for x in range(xa, xb) for y in range(ya, yb))

            grows = (
                (x0 > 0 and free(x0 - 1, x0, y0, y1))
                or (x1 < L and free(x1, x1 + 1, y0, y1))
                or (y0 > 0 and free(x0, x1, y0 - 1, y0))
                or (y1 < W and free(x0, x1, y1, y1 + 1))
            )
            if not grows:
                found.add((x0, y0, z0, x1, y1, height))
    return found


@settings(max_examples=60, deadline=None)
@given(
    size=st.tuples(st.integers(1, 6), st.integers(1, 6)),
    data=st.data(),
)
def test_empty_maximal_spaces_match_brute_force(size, data):
    L, W = size
    height = data.draw(st.integers(1, 6))
    hmap = [[data.draw(st.integers(0, height)) for _ in range(W)] for _ in range(L)]
    spaces = empty_maximal_spaces(torch.tensor([hmap]), height)
    assert set(spaces.boxes()[0]) == _brute_force_spaces(hmap, height)


@pytest.mark.parametrize("name", sorted(HEURISTICS))
@pytest.mark.parametrize(
    "setting",
    [
        {"orientations": 1, "support": "zhao", "action_mode": "grid"},
        {"orientations": 6, "support": "com", "action_mode": "grid"},
        {"orientations": 2, "support": "full", "action_mode": "candidates", "num_candidates": 16},
    ],
)
def test_every_heuristic_plays_only_feasible_actions(name, setting):
    env = PackingEnv(batch_size=6, items="cut2", seed=1, **setting)
    policy = make_heuristic(name, env)
    td = env.reset()
    while not td["done"].all():
        td = policy(td)
        live = ~td["done"].squeeze(1)
        assert td["action_mask"].gather(1, td["action"].view(-1, 1)).squeeze(1)[live].all()
        td = env.step(td)["next"]
        assert (td["placement"][live, 0] >= 0).all(), f"{name} chose an infeasible action"
    assert (td["utilization"] > 0).all()


@pytest.mark.parametrize("batch", [(0,), (0, 3), (2, 0)])
def test_every_heuristic_acts_on_an_empty_batch(batch):
    env = PackingEnv(batch_size=2, items="cut2", orientations=2, support="zhao")
    td = env.reset()
    empty = {(0,): td[:0], (0, 3): td[:0].unsqueeze(1).expand(0, 3), (2, 0): td.unsqueeze(1)[:, :0]}[batch]
    for name in HEURISTICS:
        assert make_heuristic(name, env)(empty.clone())["action"].shape == batch, name


def test_candidates_mode_follows_the_grid_choice_when_it_is_a_candidate():
    grid_env = PackingEnv(batch_size=8, items="cut1", orientations=2, support="zhao", seed=0)
    cand_env = PackingEnv(batch_size=8, items="cut1", orientations=2, support="zhao", seed=0,
                          action_mode="candidates", num_candidates=200)
    grid_td, cand_td = grid_env.reset(), cand_env.reset()
    grid_action = make_heuristic("dbl", grid_env)(grid_td)["action"]
    cand_action = make_heuristic("dbl", cand_env)(cand_td)["action"]
    chosen = cand_td["candidates"].gather(1, cand_action.view(-1, 1, 1).expand(-1, 1, 6)).squeeze(1)
    grid_x = (grid_action % 100) // 10
    grid_y = grid_action % 10
    assert torch.equal(chosen[:, 0], grid_x) and torch.equal(chosen[:, 1], grid_y)


@pytest.mark.parametrize("name", sorted(set(HEURISTICS) - {"random"}))
def test_candidates_mode_holding_every_placement_plays_as_grid_mode(name):
    # K = orientations x L x W: every feasible placement is a candidate, the rest padding; a padding
    # candidate once hid a feasible placement at the origin from the rules that read the mask (EMS)
    utilization = {}
    for mode in ("grid", "candidates"):
        env = PackingEnv(batch_size=16, container=(7, 5, 9), items="cut1", orientations=2, seed=3,
                         action_mode=mode, num_candidates=2 * 7 * 5)
        rollout = env.rollout(60, make_heuristic(name, env), break_when_any_done=False, break_when_all_done=True)
        utilization[mode] = rollout["next", "utilization"][:, -1]
    assert torch.equal(utilization["grid"], utilization["candidates"])


@pytest.mark.parametrize("mode", ["grid", "candidates"])
def test_a_rule_whose_score_is_nan_or_misshapen_is_refused_by_name(mode):
    from binpack.heuristics.base import Heuristic

    class ContactRatio(Heuristic):  # 0 / 0 on the floor
        def score(self, placements):
            z = placements.z.double()
            return z / z

    class OneRow(Heuristic):
        def score(self, placements):
            return placements.z[:, 0]

    env = PackingEnv(batch_size=2, action_mode=mode)
    td = env.reset()
    with pytest.raises(ValueError, match="ContactRatio.score is NaN at a feasible placement"):
        ContactRatio.from_env(env)(td.clone())
    with pytest.raises(ValueError, match=r"OneRow.score returned \(2, 10, 10\); it must score every placement"):
        OneRow.from_env(env)(td.clone())


def test_unknown_heuristic_fails_clearly():
    env = PackingEnv()
    with pytest.raises(ValueError, match="unknown heuristic 'best'"):
        make_heuristic("best", env)


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_contact_area_matches_the_reference_at_every_placement(data):
    """The cumulative-sum contact kernel against the per-cell reference, every in-bounds
    placement of random height maps (walls, neighbours, boxes taller and lower than the box)."""
    from binpack.envs.geometry import FeasibilityKernel, oriented_sizes
    from binpack.heuristics.base import Placements
    from binpack.heuristics.grid import contact_area
    from reference import contact_area_reference

    L, W, H = data.draw(st.integers(2, 7)), data.draw(st.integers(2, 7)), data.draw(st.integers(2, 8))
    hmap = [[data.draw(st.integers(0, H)) for _ in range(W)] for _ in range(L)]
    item = [data.draw(st.integers(1, max(1, min(L, W, H)))) for _ in range(3)]
    sizes = oriented_sizes(torch.tensor([item]), 6)
    height_map = torch.tensor([hmap])
    _, z = FeasibilityKernel((L, W, H), 6, "none", side_range=(1, max(L, W, H)))(height_map, sizes)
    contact = contact_area(Placements(height_map, sizes, z.long(), z <= H, (L, W, H)))
    for o, (lx, ly, lz) in enumerate(sizes[0].tolist()):
        for x in range(L - lx + 1):
            for y in range(W - ly + 1):
                assert contact[0, o, x, y] == contact_area_reference(hmap, (L, W, H), x, y, lx, ly, lz)


def test_a_rule_of_ones_own_is_named_by_import_path_wherever_a_heuristics_name_goes():
    from binpack.compare import check_comparison
    from binpack.evaluate import evaluate

    placed_z = []
    for spec in ("helpers:LowestFirst", "dbl"):  # DBL takes the lowest placement too (other ties)
        env = PackingEnv(batch_size=3, items="rs", orientations=2, seed=1)
        rollout = env.rollout(6, make_heuristic(spec, env))
        assert (rollout["next", "reward"] > 0).all()  # feasible throughout
        placed_z.append(rollout["next", "placement"][..., 2])
    assert torch.equal(*placed_z)
    assert heuristic_options("helpers:LowestFirst") == ("seed",)
    summary, _ = evaluate("helpers:LowestFirst", {"orientations": 2}, "data/test/rs.npz", num_sequences=3,
                          latency_decisions=0, progress=False)
    assert summary["policy"] == "helpers:LowestFirst" and 0 < summary["utilization_mean"] < 1
    check_comparison(["helpers:LowestFirst", "dbl"], ["rs"], {})
    for spec, message in (("helpers:ROOT", "helpers.ROOT is not a subclass of binpack's Heuristic"),
                          ("no_such_module:Rule", "cannot import 'no_such_module'"),
                          ("nope", "expected one of")):
        with pytest.raises(ValueError, match=message):
            make_heuristic(spec, env)


def test_a_heuristic_is_built_for_a_packing_env_and_runs_on_a_batched_envs_states():
    from torchrl.envs import SerialEnv

    batched = SerialEnv(2, lambda: PackingEnv(batch_size=3, orientations=2))
    with pytest.raises(TypeError, match="BestFit is built for a binpack PackingEnv, got SerialEnv"):
        make_heuristic("best_fit", batched)
    td = batched.reset()
    action = make_heuristic("best_fit", PackingEnv(batch_size=3, orientations=2))(td)["action"]
    assert action.shape == (2, 3) and bool(td["action_mask"].gather(-1, action.unsqueeze(-1)).all())

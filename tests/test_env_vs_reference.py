"""Property tests: the vectorised ``binpack.envs.PackingEnv`` against the pure-Python
reference (tests/reference.py), step by step, plus physical invariants computed from the
env's own placements.

Hypothesis profiles (select with the environment variable ``BINPACK_REF_PROFILE``):
``binpack-ref-fast`` (default, a few examples per combination, well under 2 minutes),
``binpack-ref-thorough`` (many more examples, for occasional deep runs).
"""

import dataclasses
import os
import sys

import pytest
import torch
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis import given

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import reference as ref  # noqa: E402

try:
    import binpack.envs as _envs
except ModuleNotFoundError as exc:  # only "the env is not written yet" is a skip
    if not (exc.name or "").startswith("binpack"):
        raise
    _envs = None
PackingEnv = getattr(_envs, "PackingEnv", None)

pytestmark = pytest.mark.skipif(PackingEnv is None, reason="binpack.envs.PackingEnv not available yet")

if PackingEnv is not None:
    from torchrl.envs.utils import step_mdp

_COMMON = dict(deadline=None, derandomize=False, print_blob=True,
               suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                      HealthCheck.filter_too_much])
settings.register_profile("binpack-ref-fast", max_examples=8, **_COMMON)
settings.register_profile("binpack-ref-thorough", max_examples=150, **_COMMON)
PROFILE = settings.get_profile(os.environ.get("BINPACK_REF_PROFILE", "binpack-ref-fast"))


def profile(scale=1.0):
    """The active profile, with its example count scaled for this test."""
    return settings(PROFILE, max_examples=max(1, round(PROFILE.max_examples * scale)))


SUPPORTS = ("none", "full", "zhao", "com")
ORIENTATIONS = (1, 2, 6)
MODES = ("grid", "candidates")
CONTAINERS = [(4, 4, 4), (4, 5, 6), (6, 4, 5), (5, 5, 5), (10, 10, 10), (3, 7, 4), (2, 3, 2),
              (1, 4, 3), (7, 2, 5), (1, 1, 1)]
# two-digit fractions, including the exact ones (0.3, 0.57, 0.7 ...) where float shortcuts
# such as ``s > p * area`` or float32-vs-float64 comparisons go wrong
FRACTIONS = st.one_of(st.sampled_from([0.0, 0.25, 0.3, 0.5, 0.57, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95]),
                      st.integers(0, 99).map(lambda k: k / 100))


@dataclasses.dataclass
class Scenario:
    container: tuple
    sequences: list  # list of sequences of [l, w, h] or [l, w, h, weight]
    batch: int
    n_orient: int
    support: str
    params: dict | None
    mode: str
    K: int
    load_order: bool

    def sequence_of(self, slot):
        return self.sequences[slot % len(self.sequences)]


@st.composite
def scenarios(draw, support, n_orient, mode, random_params=False, load_order=False):
    container = draw(st.one_of(st.sampled_from(CONTAINERS),
                               st.tuples(st.integers(1, 7), st.integers(1, 7), st.integers(1, 7))))
    # now and then items up to the largest container side, so some orientations fit nowhere
    oversize = draw(st.integers(0, 9)) == 0

    # item scale for this scenario: mostly small items (tall stacks, long episodes),
    # sometimes up to half or all of the container side
    scale = draw(st.sampled_from(["small", "small", "half", "full"]))

    def side(n):
        hi = max(container) if oversize else n
        small = min(hi, 2 if n <= 5 else 3)
        cap = {"small": small, "half": max(small, (n + 1) // 2), "full": hi}[scale]
        return st.one_of(st.integers(1, small), st.integers(1, min(cap, hi)))

    with_weights = load_order or draw(st.booleans())  # weights must be ignored without load order
    n_seq = draw(st.integers(1, 3))
    length = draw(st.integers(1, 20))
    sequences = []
    for _ in range(n_seq):
        seq = []
        for _ in range(length):
            item = [draw(side(container[0])), draw(side(container[1])), draw(side(container[2]))]
            if not any(all(o[d] <= container[d] for d in range(3)) for o in ref.orientations(item, n_orient)):
                # the env rejects (at construction) items that fit the empty container in no
                # allowed orientation; clamp those to the container
                item = [min(item[d], container[d]) for d in range(3)]
            if with_weights:
                item.append(draw(st.integers(1, 4)))
            seq.append(item)
        sequences.append(seq)
    batch = n_seq + draw(st.integers(0, 1))  # one extra slot exercises the cycling
    if random_params:
        params = {"zhao_thresholds": (draw(FRACTIONS), draw(FRACTIONS), draw(FRACTIONS)),
                  "com_min_fraction": draw(FRACTIONS)}
    else:
        params = draw(st.sampled_from([None, dict(ref.DEFAULT_SUPPORT_PARAMS)]))
    K = draw(st.integers(1, 12)) if mode == "candidates" else 4
    return Scenario(container, sequences, batch, n_orient, support, params, mode, K, load_order)


# --------------------------------------------------------------------------- harness
def make_env(sc):
    kwargs = dict(batch_size=sc.batch, container=sc.container, items=sc.sequences,
                  orientations=sc.n_orient, support=sc.support, action_mode=sc.mode,
                  num_candidates=sc.K, lookahead=1, load_order=sc.load_order, seed=0)
    if sc.params is not None:
        kwargs["support_params"] = sc.params
    return PackingEnv(**kwargs)


def make_refs(sc):
    return [ref.ReferencePackingEnv(sc.container, sc.sequence_of(i), sc.n_orient, sc.support,
                                    sc.params, sc.mode, sc.K, sc.load_order)
            for i in range(sc.batch)]


def check_observation(td, refs, sc, where):
    N = sc.batch
    L, W, _ = sc.container
    A = sc.K if sc.mode == "candidates" else sc.n_orient * L * W
    hmap, mask, item = td["height_map"], td["action_mask"], td["item"]
    assert tuple(hmap.shape) == (N, L, W) and hmap.dtype == torch.int64, (where, hmap.shape, hmap.dtype)
    assert tuple(mask.shape) == (N, A) and mask.dtype == torch.bool, (where, mask.shape, mask.dtype)
    assert tuple(item.shape) == (N, 3), (where, item.shape)
    assert tuple(td["sequence_index"].shape) == (N,) and td["sequence_index"].dtype == torch.int64
    assert bool(mask.any(dim=-1).all()), f"{where}: an all-False mask row: {mask}"
    for i, r in enumerate(refs):
        ctx = f"{where}, slot {i}"
        assert hmap[i].tolist() == r.hmap, f"{ctx}: height map\n env {hmap[i].tolist()}\n ref {r.hmap}"
        if not r.done:
            assert item[i].tolist() == list(r.current_item), f"{ctx}: item {item[i].tolist()} != {r.current_item}"
        env_mask, ref_mask = mask[i].tolist(), r.mask()
        if env_mask != ref_mask:
            diff = [a for a in range(A) if env_mask[a] != ref_mask[a]]
            decoded = [ref.decode_action(a, sc.container) for a in diff[:8]] if sc.mode == "grid" else diff[:8]
            raise AssertionError(f"{ctx}: action mask differs at {diff[:8]} {decoded} "
                                 f"(env {[env_mask[a] for a in diff[:8]]}); ref done={r.done} "
                                 f"({r.end_reason}), item {r.current_item}, hmap {r.hmap}")
        if sc.mode == "candidates":
            feats = td["candidates"]
            assert tuple(feats.shape) == (N, sc.K, 6) and feats.dtype == torch.int64, (where, feats.shape)
            # after "exhausted" / "infeasible_action" the features are not pinned by the spec
            if not r.done or r.end_reason == "no_fit":
                expect = [list(f) for f in r.candidate_features()]
                assert feats[i].tolist() == expect, \
                    f"{ctx}: candidates\n env {feats[i].tolist()}\n ref {expect}\n hmap {r.hmap} item {r.current_item}"


def check_transition(nxt, i, r, reward, done, placement, ctx):
    assert abs(nxt["reward"][i, 0].item() - reward) <= 1e-6, f"{ctx}: reward {nxt['reward'][i, 0].item()} != {reward}"
    assert bool(nxt["done"][i, 0]) == done, f"{ctx}: done {bool(nxt['done'][i, 0])} != {done} ({r.end_reason})"
    assert bool(nxt["terminated"][i, 0]) == done, f"{ctx}: terminated {bool(nxt['terminated'][i, 0])} != {done}"
    assert nxt["placement"][i].tolist() == list(placement), f"{ctx}: placement {nxt['placement'][i].tolist()} != {placement}"
    assert abs(nxt["utilization"][i].item() - r.utilization) <= 1e-5 * max(1.0, r.utilization), \
        f"{ctx}: utilization {nxt['utilization'][i].item()} != {r.utilization}"
    assert nxt["num_items"][i].item() == r.num_items, f"{ctx}: num_items {nxt['num_items'][i].item()} != {r.num_items}"


def check_shapes_of_step(nxt, N):
    assert tuple(nxt["reward"].shape) == (N, 1) and nxt["reward"].dtype == torch.float32
    assert tuple(nxt["done"].shape) == (N, 1) and nxt["done"].dtype == torch.bool
    assert tuple(nxt["terminated"].shape) == (N, 1)
    assert tuple(nxt["placement"].shape) == (N, 6) and nxt["placement"].dtype == torch.int64
    assert tuple(nxt["utilization"].shape) == (N,) and nxt["utilization"].dtype == torch.float32
    assert tuple(nxt["num_items"].shape) == (N,) and nxt["num_items"].dtype == torch.int64


def run_comparison(sc, choose_action, after_step=None):
    """Step env and references side by side; ``choose_action(slot, ref, t) -> int``.

    Runs until every slot is done, then one more step (which must be a no-op).
    Returns the references (for scripted tests to inspect).
    """
    env = make_env(sc)
    refs = make_refs(sc)
    td = env.reset()
    check_observation(td, refs, sc, "reset")
    placed = [[] for _ in refs]  # the env's own placements, for the invariants
    weights = [[] for _ in refs]
    history = [[] for _ in refs]
    extra = 0
    for t in range(max(len(s) for s in sc.sequences) + 3):
        actions = [choose_action(i, r, t) for i, r in enumerate(refs)]
        for i, a in enumerate(actions):
            history[i].append(a)
        td["action"] = torch.tensor(actions, dtype=torch.int64)
        td = env.step(td)
        nxt = td["next"]
        check_shapes_of_step(nxt, sc.batch)
        for i, r in enumerate(refs):
            was_done = r.done
            weight = r.current_weight
            reward, done, placement = r.step(actions[i])
            ctx = f"step {t}, slot {i}, actions so far {history[i]}"
            if was_done:
                assert placement == ref.NO_PLACEMENT
            check_transition(nxt, i, r, reward, done, placement, ctx)
            if placement != ref.NO_PLACEMENT:
                placed[i].append(tuple(nxt["placement"][i].tolist()))
                weights[i].append(weight)
        check_observation(nxt, refs, sc, f"after step {t} (actions {history})")
        for i, r in enumerate(refs):
            ref.check_invariants(sc.container, placed[i], nxt["height_map"][i].tolist(),
                                 nxt["utilization"][i].item(), sc.support, atol=1e-5)
            if sc.load_order:
                ref.check_load_order(placed[i], weights[i])
        if after_step is not None:
            after_step(t, refs, nxt)
        td = step_mdp(td)
        if all(r.done for r in refs):
            extra += 1
            if extra == 2:  # one no-op step on an all-done batch has been checked
                break
    assert all(r.done for r in refs)
    return refs


def random_policy(data, p_infeasible=1 / 16):
    """Random feasible actions; now and then a random infeasible one; anything once done."""
    def choose(i, r, t):
        A = r.num_actions
        if r.done:
            return data.draw(st.integers(0, A - 1), label=f"slot {i} no-op action")
        mask = r.mask()
        feasible = [a for a in range(A) if mask[a]]
        infeasible = [a for a in range(A) if not mask[a]]
        if infeasible and data.draw(st.integers(0, round(1 / p_infeasible) - 1), label="try infeasible") == 0:
            return data.draw(st.sampled_from(infeasible), label=f"slot {i} infeasible action")
        return data.draw(st.sampled_from(feasible), label=f"slot {i} action")
    return choose


# --------------------------------------------------------------------------- property tests
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("n_orient", ORIENTATIONS)
@pytest.mark.parametrize("support", SUPPORTS)
@profile()
@given(data=st.data())
def test_env_matches_reference(support, n_orient, mode, data):
    sc = data.draw(scenarios(support, n_orient, mode), label="scenario")
    run_comparison(sc, random_policy(data))


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("support", ("zhao", "com"))
@profile(2)
@given(data=st.data())
def test_env_matches_reference_random_support_params(support, mode, data):
    n_orient = data.draw(st.sampled_from(ORIENTATIONS), label="orientations")
    sc = data.draw(scenarios(support, n_orient, mode, random_params=True), label="scenario")
    run_comparison(sc, random_policy(data))


@pytest.mark.parametrize("mode", MODES)
@profile(3)
@given(data=st.data())
def test_env_matches_reference_load_order(mode, data):
    support = data.draw(st.sampled_from(SUPPORTS), label="support")
    n_orient = data.draw(st.sampled_from(ORIENTATIONS), label="orientations")
    random_params = data.draw(st.booleans(), label="random params")
    sc = data.draw(scenarios(support, n_orient, mode, random_params=random_params, load_order=True),
                   label="scenario")
    run_comparison(sc, random_policy(data))


@pytest.mark.parametrize("support", SUPPORTS)
def test_kernel_matches_reference_above_the_small_batch_path(support):
    """The kernel's large-batch path (per-plane copies, above ``SMALL_BATCH`` envs) against the
    reference, as the env tests check its small-batch path: random height maps with plateaus
    (so corners and partial support occur) and random items, both orientations."""
    from binpack.envs.geometry import SMALL_BATCH, FeasibilityKernel, oriented_sizes

    generator = torch.Generator().manual_seed(3)
    n, container = SMALL_BATCH + 6, (10, 10, 10)
    coarse = torch.randint(0, 4, (n, 5, 5), generator=generator)
    hmaps = coarse.repeat_interleave(2, 1).repeat_interleave(2, 2) + torch.randint(0, 2, (n, 10, 10), generator=generator)
    items = torch.randint(1, 6, (n, 3), generator=generator)
    kernel = FeasibilityKernel(container, 2, support, side_range=(1, 5))
    mask, z = kernel(hmaps, oriented_sizes(items, 2))
    for e in range(n):
        expected, zs = ref.grid_mask(hmaps[e].tolist(), container, items[e].tolist(), 2, support)
        assert mask[e].flatten().tolist() == expected, e
        inside = [i for i, v in enumerate(zs) if v >= 0]
        assert z[e].flatten()[inside].tolist() == [zs[i] for i in inside], e


# --------------------------------------------------------------------------- scripted edges
def _all_cells(L, W):
    return [(i, j) for i in range(L) for j in range(W)]


def _minus(cells, low):
    return [c for c in cells if c not in set(low)]


_INNER_4x5 = [c for c in _all_cells(4, 5) if c not in {(0, 0), (3, 0), (0, 4), (3, 4)}]

# (name, container, support, params, raised unit cells, final item, feasible at (0, 0)?)
SCRIPTED = [
    ("full_overhang", (4, 4, 4), "full", None, [(0, 0)], (2, 2, 1), False),
    ("full_flat", (4, 4, 4), "full", None, [(0, 0), (0, 1), (1, 0), (1, 1)], (2, 2, 1), True),
    ("none_overhang", (4, 4, 4), "none", None, [(0, 0)], (2, 2, 1), True),
    ("zhao_any_0.95_rejects", (10, 10, 3), "zhao", None,
     _minus(_all_cells(10, 10), [(0, 0), (9, 9), (5, 5), (5, 6), (5, 7)]), (10, 10, 1), False),
    ("zhao_any_0.96_accepts", (10, 10, 3), "zhao", None,
     _minus(_all_cells(10, 10), [(0, 0), (9, 9), (5, 5), (5, 6)]), (10, 10, 1), True),
    ("zhao_three_0.85_rejects", (4, 5, 3), "zhao", None,
     _minus(_all_cells(4, 5), [(0, 0), (1, 1), (2, 2)]), (4, 5, 1), False),
    ("zhao_three_0.90_accepts", (4, 5, 3), "zhao", None,
     _minus(_all_cells(4, 5), [(0, 0), (1, 1)]), (4, 5, 1), True),
    ("zhao_two_corners_0.90_rejects", (4, 5, 3), "zhao", None,
     _minus(_all_cells(4, 5), [(0, 0), (3, 4)]), (4, 5, 1), False),
    ("zhao_four_0.50_rejects", (4, 5, 3), "zhao", None, _minus(_all_cells(4, 5), _INNER_4x5[:10]), (4, 5, 1), False),
    ("zhao_four_0.55_accepts", (4, 5, 3), "zhao", None, _minus(_all_cells(4, 5), _INNER_4x5[:9]), (4, 5, 1), True),
    ("zhao_one_wide_corner_multiplicity", (1, 5, 3), "zhao", None, [(0, 0), (0, 1), (0, 3), (0, 4)], (1, 5, 1), True),
    ("zhao_one_wide_one_end", (1, 5, 3), "zhao", None, [(0, 1), (0, 2), (0, 3), (0, 4)], (1, 5, 1), False),
    # exact-fraction probes: r == p must not pass r > p, and must pass r >= f
    ("zhao_p_0.57_r_0.57_rejects", (10, 10, 3), "zhao", {"zhao_thresholds": (0.57, 0.99, 0.99)},
     _all_cells(10, 10)[:57], (10, 10, 1), False),
    ("zhao_p_0.57_r_0.58_accepts", (10, 10, 3), "zhao", {"zhao_thresholds": (0.57, 0.99, 0.99)},
     _all_cells(10, 10)[:58], (10, 10, 1), True),
    ("zhao_p_0.3_r_0.3_rejects", (2, 5, 3), "zhao", {"zhao_thresholds": (0.3, 0.99, 0.99)},
     [(0, 1), (0, 2), (1, 3)], (2, 5, 1), False),
    ("com_f_0.3_r_0.3_accepts", (2, 5, 3), "com", {"com_min_fraction": 0.3},
     [(0, 2), (1, 2), (0, 0)], (2, 5, 1), True),
    ("com_f_0.7_r_0.7_accepts", (2, 5, 3), "com", {"com_min_fraction": 0.7},
     [(0, 2), (1, 2), (0, 0), (0, 1), (1, 0), (1, 1), (0, 3)], (2, 5, 1), True),
    ("com_f_0.7_r_0.6_rejects", (2, 5, 3), "com", {"com_min_fraction": 0.7},
     [(0, 2), (1, 2), (0, 0), (0, 1), (1, 0), (1, 1)], (2, 5, 1), False),
    ("com_f_0.28_r_0.28_accepts", (5, 5, 3), "com", {"com_min_fraction": 0.28},  # 0.28 * 25 > 7.0
     [(2, 2), (0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (1, 0)], (5, 5, 1), True),
    ("com_f_0.28_r_0.24_rejects", (5, 5, 3), "com", {"com_min_fraction": 0.28},
     [(2, 2), (0, 0), (0, 1), (0, 2), (0, 3), (0, 4)], (5, 5, 1), False),
    ("com_odd_centre", (5, 5, 5), "com", None, [(1, 1)], (3, 3, 1), True),
    ("com_odd_off_centre", (5, 5, 5), "com", None, [(0, 0)], (3, 3, 1), False),
    ("com_even_centre", (5, 5, 5), "com", None, [(1, 1), (1, 2), (2, 1), (2, 2)], (4, 4, 1), True),
    ("com_even_three_of_four", (5, 5, 5), "com", None, [(1, 1), (1, 2), (2, 1), (0, 0), (3, 3)], (4, 4, 1), False),
    ("com_mixed_parity", (5, 5, 5), "com", None, [(0, 1), (1, 1)], (2, 3, 1), True),
    ("com_mixed_parity_missing", (5, 5, 5), "com", None, [(0, 1), (0, 0)], (2, 3, 1), False),
    ("com_f_0.25_even", (5, 5, 5), "com", {"com_min_fraction": 0.25}, [(1, 1), (1, 2), (2, 1), (2, 2)], (4, 4, 1), True),
    ("com_f_0.26_even", (5, 5, 5), "com", {"com_min_fraction": 0.26}, [(1, 1), (1, 2), (2, 1), (2, 2)], (4, 4, 1), False),
]


def _scripted_scenario(container, support, params, raised, final, mode, load_order=False,
                       cube_weight=2, final_weight=2):
    L, W, _ = container
    seq = [[1, 1, 1, cube_weight] for _ in raised] + [list(final) + [final_weight]]
    K = L * W  # every candidate is listed, so any placement can be picked by position
    return Scenario(container, [seq], 1, 1, support, params, mode, K, load_order)


def _scripted_policy(container, targets):
    """Place item t at targets[t] = (x, y) (by grid index, or by the candidate at (x, y))."""
    def choose(i, r, t):
        if r.done or t >= len(targets):
            return 0
        x, y = targets[t]
        a = ref.encode_action(0, x, y, container)
        if r.action_mode == "grid":
            return a
        grid_actions = r.live_candidates()[2]
        assert a in grid_actions, (targets[t], grid_actions)
        return grid_actions.index(a)
    return choose


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name,container,support,params,raised,final,expected", SCRIPTED,
                         ids=[case[0] for case in SCRIPTED])
def test_env_scripted_support_edges(name, container, support, params, raised, final, expected, mode):
    sc = _scripted_scenario(container, support, params, raised, final, mode)
    seen = {}

    def after_step(t, refs, nxt):
        if t == len(raised) - 1:  # the final item is now current: pin the hand-derived answer
            r = refs[0]
            seen["live"] = r.live_grid_mask()[ref.encode_action(0, 0, 0, container)]
            seen["done"] = r.done

    targets = list(raised) + ([(0, 0)] if expected else [])
    run_comparison(sc, _scripted_policy(container, targets), after_step)
    assert seen["live"] is expected, f"{name}: reference says {seen['live']}, hand-derived {expected}"


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("final_weight,expected", [(3, False), (2, True), (1, True)])
def test_env_scripted_load_order(final_weight, expected, mode):
    container = (2, 2, 3)
    raised = [(0, 0), (0, 1), (1, 0), (1, 1)]
    sc = _scripted_scenario(container, "none", None, raised, (2, 2, 1), mode, load_order=True,
                            cube_weight=2, final_weight=final_weight)
    targets = list(raised) + ([(0, 0)] if expected else [])
    refs = run_comparison(sc, _scripted_policy(container, targets))
    assert refs[0].num_items == 4 + expected
    assert refs[0].end_reason == ("exhausted" if expected else "no_fit")


@pytest.mark.parametrize("mode", MODES)
def test_env_candidate_ranking_hand_built(mode):
    # raise (0, 0) by one, then a unit cube: the corners at z=0 -- (0,1), (0,2), (1,0), (2,0),
    # (2,2): next to the cube or in a wall corner -- then (0,0) at z=1
    container = (3, 3, 3)
    sc = Scenario(container, [[[1, 1, 1], [1, 1, 1], [1, 1, 1]]], 1, 1, "none", None, mode, 6, False)
    seen = {}

    def after_step(t, refs, nxt):
        if t == 0 and mode == "candidates":
            seen["feats"] = nxt["candidates"][0].tolist()

    run_comparison(sc, _scripted_policy(container, [(0, 0), (0, 0), (0, 1)]), after_step)
    if mode == "candidates":
        assert seen["feats"] == [[0, 1, 0, 1, 1, 1], [0, 2, 0, 1, 1, 1], [1, 0, 0, 1, 1, 1],
                                 [2, 0, 0, 1, 1, 1], [2, 2, 0, 1, 1, 1], [0, 0, 1, 1, 1, 1]]


def test_env_infeasible_action_and_done_noop():
    container = (4, 4, 4)
    sc = Scenario(container, [[[2, 2, 2], [2, 2, 2], [2, 2, 2]]], 2, 1, "full", None, "grid", 4, False)
    bad = ref.encode_action(0, 3, 0, container)  # footprint leaves the container
    plan = {0: [0, bad, 5, 5, 5], 1: [0, ref.encode_action(0, 1, 1, container), 0, 0, 0]}
    refs = run_comparison(sc, lambda i, r, t: plan[i][t])
    assert [r.end_reason for r in refs] == ["infeasible_action", "infeasible_action"]
    assert [r.num_items for r in refs] == [1, 1]

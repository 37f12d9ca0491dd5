"""Hand-worked golden cases for the pure-Python reference (tests/reference.py).

Every expected value below is derived by hand from env_spec.md; these tests exercise
the reference alone, so they pin the spec before the vectorised env is compared to it.
Height maps are written as ``hmap[x][y]``: one inner list per x, indexed by y.
"""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import reference as ref  # noqa: E402
from reference import (  # noqa: E402
    NO_PLACEMENT,
    ReferencePackingEnv,
    candidates,
    check_invariants,
    decode_action,
    encode_action,
    grid_mask,
    is_feasible,
    orientations,
    resting_height,
)


def flat(L, W, value=0):
    return [[value] * W for _ in range(L)]


# --------------------------------------------------------------------------- orientations / indices
def test_orientation_order():
    assert orientations((1, 2, 3), 1) == [(1, 2, 3)]
    assert orientations((1, 2, 3), 2) == [(1, 2, 3), (2, 1, 3)]
    assert orientations((1, 2, 3), 6) == [(1, 2, 3), (2, 1, 3), (1, 3, 2), (3, 1, 2), (2, 3, 1), (3, 2, 1)]
    # a 4th column (weight) is not a side
    assert orientations((1, 2, 3, 9), 2) == [(1, 2, 3), (2, 1, 3)]


def test_duplicate_orientations_are_kept():
    assert orientations((2, 2, 3), 2) == [(2, 2, 3), (2, 2, 3)]
    assert orientations((1, 1, 1), 6) == [(1, 1, 1)] * 6
    # ... and give identical, separate grid actions
    mask, zs = grid_mask(flat(3, 3), (3, 3, 3), (2, 2, 3), 2, "none")
    assert len(mask) == 2 * 9
    assert mask[:9] == mask[9:]
    assert mask[:9] == [True, True, False, True, True, False, False, False, False]


def test_action_index_roundtrip():
    container = (4, 5, 6)  # a = o*20 + x*5 + y
    assert encode_action(0, 0, 0, container) == 0
    assert encode_action(0, 0, 4, container) == 4
    assert encode_action(0, 1, 0, container) == 5
    assert encode_action(1, 3, 4, container) == 20 + 15 + 4
    for a in range(6 * 20):
        assert encode_action(*decode_action(a, container), container) == a
    assert decode_action(39, container) == (1, 3, 4)


# --------------------------------------------------------------------------- bounds and height
def test_resting_height_is_footprint_max():
    h = [[0, 1, 0, 0],
         [2, 0, 0, 0],
         [0, 0, 3, 0],
         [0, 0, 0, 0]]
    assert resting_height(h, 0, 0, 2, 2) == 2
    assert resting_height(h, 1, 1, 2, 2) == 3
    assert resting_height(h, 0, 2, 2, 2) == 0
    assert resting_height(h, 3, 3, 1, 1) == 0


def test_bounds_and_height_limit():
    c = (4, 4, 4)
    h = flat(4, 4)
    assert is_feasible(h, c, (2, 2, 4), 2, 2, "none") == (True, 0)
    assert is_feasible(h, c, (2, 2, 4), 3, 0, "none") == (False, -1)  # x + lx = 5 > L
    assert is_feasible(h, c, (2, 2, 4), 0, 3, "none") == (False, -1)  # y + ly = 5 > W
    assert is_feasible(h, c, (2, 2, 5), 0, 0, "none")[0] is False  # taller than H
    h[0][0] = 1
    assert is_feasible(h, c, (1, 1, 3), 0, 0, "none") == (True, 1)  # 1 + 3 == H: fits exactly
    assert is_feasible(h, c, (1, 1, 4), 0, 0, "none") == (False, 1)  # 1 + 4 > H


def test_every_rule_accepts_on_the_floor():
    h = flat(5, 5)
    for support in ("none", "full", "zhao", "com"):
        for oriented in [(1, 1, 1), (1, 5, 2), (4, 5, 1), (5, 5, 5), (2, 3, 4)]:
            assert is_feasible(h, (5, 5, 5), oriented, 0, 0, support) == (True, 0)


# --------------------------------------------------------------------------- none / full
def test_none_accepts_overhang_full_rejects():
    c = (4, 4, 4)
    h = flat(4, 4)
    h[0][0] = 1  # one raised cell under a 2x2 footprint: s = 1 of 4
    assert is_feasible(h, c, (2, 2, 1), 0, 0, "none") == (True, 1)
    assert is_feasible(h, c, (2, 2, 1), 0, 0, "full") == (False, 1)
    # a 1x1 item on the raised cell is fully supported
    assert is_feasible(h, c, (1, 1, 1), 0, 0, "full") == (True, 1)
    # a flat raised 2x2 platform supports fully
    h[0][1] = h[1][0] = h[1][1] = 1
    assert is_feasible(h, c, (2, 2, 1), 0, 0, "full") == (True, 1)
    # one cell of the 2x3 footprint below z: full rejects
    assert is_feasible(h, c, (2, 3, 1), 0, 0, "full") == (False, 1)
    assert is_feasible(h, c, (2, 3, 1), 0, 0, "none") == (True, 1)


# --------------------------------------------------------------------------- zhao
def _zhao(h, container, oriented, low_cells, support_params=None):
    """Footprint at (0, 0) raised to 1 except for `low_cells` (left at 0)."""
    h = [row[:] for row in h]
    lx, ly, _ = oriented
    for i in range(lx):
        for j in range(ly):
            h[i][j] = 0 if (i, j) in low_cells else 1
    return is_feasible(h, container, oriented, 0, 0, "zhao", support_params)[0]


def test_zhao_p_any_edge():
    # 10x10 footprint (area 100); two corners low, so c = 2 and only r > 0.95 can accept.
    c, item = (10, 10, 3), (10, 10, 1)
    h = flat(10, 10)
    corners2 = {(0, 0), (9, 9)}
    assert _zhao(h, c, item, corners2) is True  # s = 98, r = 0.98
    assert _zhao(h, c, item, corners2 | {(5, 5), (5, 6)}) is True  # s = 96, r = 0.96
    assert _zhao(h, c, item, corners2 | {(5, 5), (5, 6), (5, 7)}) is False  # s = 95, r = 0.95 (not >)
    # with four corners up, r = 0.95 is accepted through the c == 4 rule
    assert _zhao(h, c, item, {(5, 5), (5, 6), (5, 7), (4, 4), (4, 5)}) is True


def test_zhao_p_three_edge():
    # 4x5 footprint (area 20); corners (0,0), (3,0), (0,4), (3,4).
    c, item = (4, 5, 3), (4, 5, 1)
    h = flat(4, 5)
    assert _zhao(h, c, item, {(0, 0), (1, 1)}) is True  # c = 3, s = 18, r = 0.90 > 0.85
    assert _zhao(h, c, item, {(0, 0), (1, 1), (2, 2)}) is False  # c = 3, s = 17, r = 0.85 (not >)
    assert _zhao(h, c, item, {(0, 0), (3, 4)}) is False  # c = 2, s = 18: neither rule
    assert _zhao(h, c, item, {(0, 0)}) is True  # c = 3, s = 19, r = 0.95


def test_zhao_p_four_edge():
    c, item = (4, 5, 3), (4, 5, 1)
    h = flat(4, 5)
    inner = [(i, j) for i in range(4) for j in range(5) if (i, j) not in {(0, 0), (3, 0), (0, 4), (3, 4)}]
    assert len(inner) == 16
    assert _zhao(h, c, item, set(inner[:9])) is True  # c = 4, s = 11, r = 0.55 > 0.5
    assert _zhao(h, c, item, set(inner[:10])) is False  # c = 4, s = 10, r = 0.50 (not >)
    assert _zhao(h, c, item, set(inner[:8]) | {(0, 0)}) is False  # c = 3, s = 11, r = 0.55


def test_zhao_corner_multiplicity_on_one_wide_footprint():
    # 1x5 footprint: corners are (0,0), (0,0), (0,4), (0,4) -> both ends up gives c = 4.
    c, item = (1, 5, 3), (1, 5, 1)
    h = flat(1, 5)
    assert _zhao(h, c, item, {(0, 2)}) is True  # c = 4, s = 4, r = 0.8 > 0.5
    assert _zhao(h, c, item, {(0, 1), (0, 2), (0, 3)}) is False  # c = 4, s = 2, r = 0.4
    assert _zhao(h, c, item, {(0, 0)}) is False  # c = 2 (one end counted twice), r = 0.8
    # 1x4, ends up, middle low: c = 4, r = 0.5 (not > 0.5)
    assert _zhao(flat(1, 4), (1, 4, 3), (1, 4, 1), {(0, 1), (0, 2)}) is False
    # 1x1 footprint is its own four corners
    assert _zhao(flat(1, 1), (1, 1, 3), (1, 1, 1), set()) is True


def test_zhao_custom_thresholds():
    c, item = (4, 5, 3), (4, 5, 1)
    h = flat(4, 5)
    params = {"zhao_thresholds": (0.5, 0.5, 0.5)}
    # c = 2, s = 11 of 20, r = 0.55 > p_any = 0.5
    low = {(0, 0), (3, 4), (1, 1), (1, 2), (1, 3), (2, 1), (2, 2), (2, 3), (1, 0)}
    assert _zhao(h, c, item, low, params) is True
    assert _zhao(h, c, item, low) is False  # defaults
    assert _zhao(h, c, item, low | {(2, 0)}, params) is False  # r = 0.5


# --------------------------------------------------------------------------- com
def _raised(L, W, cells, z=1):
    h = flat(L, W)
    for i, j in cells:
        h[i][j] = z
    return h


def test_com_odd_sides_single_centre_cell():
    c = (5, 5, 5)
    # 3x3 footprint at (0, 0): centre cell (1, 1)
    assert is_feasible(_raised(5, 5, [(1, 1)]), c, (3, 3, 1), 0, 0, "com") == (True, 1)
    assert is_feasible(_raised(5, 5, [(0, 0)]), c, (3, 3, 1), 0, 0, "com") == (False, 1)
    # 3x3 footprint at (1, 2): centre cell (2, 3)
    assert is_feasible(_raised(5, 5, [(2, 3)]), c, (3, 3, 1), 1, 2, "com") == (True, 1)
    assert is_feasible(_raised(5, 5, [(2, 2)]), c, (3, 3, 1), 1, 2, "com") == (False, 1)
    # 1x1: the cell itself
    assert is_feasible(_raised(5, 5, [(4, 4)]), c, (1, 1, 1), 4, 4, "com") == (True, 1)


def test_com_even_sides_four_centre_cells():
    c = (5, 5, 5)
    centre = [(1, 1), (1, 2), (2, 1), (2, 2)]  # 4x4 footprint at (0, 0)
    assert is_feasible(_raised(5, 5, centre), c, (4, 4, 1), 0, 0, "com") == (True, 1)
    for missing in centre:
        cells = [cell for cell in centre if cell != missing] + [(0, 0), (3, 3), (0, 3), (3, 0)]
        assert is_feasible(_raised(5, 5, cells), c, (4, 4, 1), 0, 0, "com") == (False, 1)
    # same 4x4 at (1, 1): centre cells (2..3, 2..3)
    shifted = [(2, 2), (2, 3), (3, 2), (3, 3)]
    assert is_feasible(_raised(5, 5, shifted), c, (4, 4, 1), 1, 1, "com") == (True, 1)
    assert is_feasible(_raised(5, 5, centre), c, (4, 4, 1), 1, 1, "com") == (False, 1)


def test_com_mixed_parity_two_centre_cells():
    c = (5, 5, 5)
    # 2x3 footprint at (0, 0): x in [0, 1], y in [1, 1]
    assert is_feasible(_raised(5, 5, [(0, 1), (1, 1)]), c, (2, 3, 1), 0, 0, "com") == (True, 1)
    assert is_feasible(_raised(5, 5, [(0, 1), (0, 0)]), c, (2, 3, 1), 0, 0, "com") == (False, 1)
    # 3x2 footprint at (2, 3): x in [3, 3], y in [3, 4]
    assert is_feasible(_raised(5, 5, [(3, 3), (3, 4)]), c, (3, 2, 1), 2, 3, "com") == (True, 1)
    assert is_feasible(_raised(5, 5, [(3, 3), (2, 4)]), c, (3, 2, 1), 2, 3, "com") == (False, 1)
    # 1x2 footprint: both cells are centre cells
    assert is_feasible(_raised(5, 5, [(0, 0), (0, 1)]), c, (1, 2, 1), 0, 0, "com") == (True, 1)
    assert is_feasible(_raised(5, 5, [(0, 0)]), c, (1, 2, 1), 0, 0, "com") == (False, 1)


def test_com_min_fraction_edge():
    c = (5, 5, 5)
    centre = [(1, 1), (1, 2), (2, 1), (2, 2)]  # s = 4 of 16, r = 0.25
    h = _raised(5, 5, centre)
    assert is_feasible(h, c, (4, 4, 1), 0, 0, "com", {"com_min_fraction": 0.25}) == (True, 1)  # r >= f
    assert is_feasible(h, c, (4, 4, 1), 0, 0, "com", {"com_min_fraction": 0.26}) == (False, 1)
    assert is_feasible(h, c, (4, 4, 1), 0, 0, "com", {"com_min_fraction": 0.0}) == (True, 1)
    h = _raised(5, 5, centre + [(0, 0)])  # r = 5/16 = 0.3125
    assert is_feasible(h, c, (4, 4, 1), 0, 0, "com", {"com_min_fraction": 0.3125}) == (True, 1)
    assert is_feasible(h, c, (4, 4, 1), 0, 0, "com", {"com_min_fraction": 0.32}) == (False, 1)


# --------------------------------------------------------------------------- load order
def test_load_order_feasibility():
    c = (4, 4, 4)
    h = _raised(4, 4, [(0, 0), (0, 1), (1, 0), (1, 1)])
    w = [[ref.INF] * 4 for _ in range(4)]
    for i, j in [(0, 0), (0, 1), (1, 0), (1, 1)]:
        w[i][j] = 2
    kw = dict(wmap=w, load_order=True)
    assert is_feasible(h, c, (2, 2, 1), 0, 0, "none", weight=3, **kw) == (False, 1)  # heavier on lighter
    assert is_feasible(h, c, (2, 2, 1), 0, 0, "none", weight=2, **kw) == (True, 1)  # equal is fine
    assert is_feasible(h, c, (2, 2, 1), 0, 0, "none", weight=1, **kw) == (True, 1)
    assert is_feasible(h, c, (2, 2, 1), 0, 0, "none", weight=3) == (True, 1)  # disabled
    # on the floor anything goes
    assert is_feasible(h, c, (2, 2, 1), 2, 2, "none", weight=100, **kw) == (True, 0)
    # cells below z (here the floor cells at y=2) do not carry the item and are not checked
    assert is_feasible(h, c, (2, 3, 1), 0, 0, "none", weight=2, **kw) == (True, 1)
    # two supporting boxes: every supporting cell must be heavy enough
    w[1][0] = w[1][1] = 5
    assert is_feasible(h, c, (2, 2, 1), 0, 0, "none", weight=3, **kw) == (False, 1)
    assert is_feasible(h, c, (1, 2, 1), 1, 0, "none", weight=3, **kw) == (True, 1)


def test_load_order_episode_ends_when_only_lighter_support_is_left():
    c = (2, 2, 4)
    seq = [(2, 2, 1, 3), (1, 1, 1, 5), (1, 1, 1, 1)]
    env = ReferencePackingEnv(c, seq, 1, "none", load_order=True)
    # weight 3 covers the floor; the weight-5 item then fits nowhere -> done at once
    assert env.step(0) == (4 / 16, True, (0, 0, 0, 2, 2, 1))
    assert env.live_grid_mask() == [False] * 4
    assert env.mask() == [True] * 4
    # same sequence without load order: the weight-5 item goes on top
    env = ReferencePackingEnv(c, seq, 1, "none", load_order=False)
    assert env.step(0) == (4 / 16, False, (0, 0, 0, 2, 2, 1))


def test_load_order_episode_stacks_lighter_and_tracks_topmost_weight():
    c = (2, 2, 4)
    seq = [(2, 2, 1, 3), (1, 1, 1, 2), (2, 2, 1, 2), (2, 2, 1, 3)]
    env = ReferencePackingEnv(c, seq, 1, "none", load_order=True)
    env.step(0)
    assert env.mask() == [True, True, True, True]  # weight 2 on weight 3, anywhere
    assert env.step(3) == (1 / 16, False, (1, 1, 1, 1, 1, 1))
    # (2, 2, 1) weight 2: only at (0, 0), resting at z=2 on cell (1, 1) (weight 2 >= 2)
    assert env.mask() == [True, False, False, False]
    # afterwards the top is all weight 2, so the weight-3 item fits nowhere
    assert env.step(0) == (4 / 16, True, (0, 0, 2, 2, 2, 1))
    assert env.num_items == 3
    assert env.hmap == [[3, 3], [3, 3]]
    assert env.wmap == [[2, 2], [2, 2]]
    # weights may also be given separately (they override a 4th column)
    env = ReferencePackingEnv(c, [s[:3] for s in seq], 1, "none", load_order=True, weights=[3, 2, 2, 1])
    env.step(0)
    env.step(3)
    assert env.step(0) == (4 / 16, False, (0, 0, 2, 2, 2, 1))


# --------------------------------------------------------------------------- candidates
def test_candidate_ranking_corners_first():
    # container 3x3x3, one raised cell at (0, 0)
    h = [[1, 0, 0],
         [0, 0, 0],
         [0, 0, 0]]
    feats, mask, actions = candidates(h, (3, 3, 3), (1, 1, 1), 1, "none", 5)
    # corners at z=0: (0,1) [-x wall, -y h[0][0]=1 > 0], (0,2) [-x wall, +y wall],
    # (1,0) [-x h[0][0] > 0, -y wall], (2,0) [+x wall, -y wall], (2,2) [+x wall, +y wall];
    # then (0,0) z=1 [walls]; non-corners (1,1), (1,2), (2,1) (no wall or taller cell in x)
    assert feats == [(0, 1, 0, 1, 1, 1), (0, 2, 0, 1, 1, 1), (1, 0, 0, 1, 1, 1),
                     (2, 0, 0, 1, 1, 1), (2, 2, 0, 1, 1, 1)]
    assert mask == [True] * 5
    assert actions == [1, 2, 3, 6, 8]
    feats, mask, actions = candidates(h, (3, 3, 3), (1, 1, 1), 1, "none", 12)
    assert [f[:2] for f in feats[:9]] == [(0, 1), (0, 2), (1, 0), (2, 0), (2, 2), (0, 0), (1, 1), (1, 2), (2, 1)]
    assert feats[9:] == [(0,) * 6] * 3 and mask == [True] * 9 + [False] * 3 and actions[9:] == [-1] * 3


def test_candidate_ranking_orientation_tiebreak_and_rotation():
    h = [[1, 0, 0],
         [0, 0, 0],
         [0, 0, 0]]
    # duplicate orientations of (1, 1, 2): same features, o breaks the tie
    feats, mask, actions = candidates(h, (3, 3, 3), (1, 1, 2), 2, "none", 4)
    assert feats == [(0, 1, 0, 1, 1, 2)] * 2 + [(0, 2, 0, 1, 1, 2)] * 2
    assert actions == [1, 10, 2, 11]
    # item (2, 1, 1), two orientations: (2,1,1) o=0 and (1,2,1) o=1
    feats, mask, actions = candidates(h, (3, 3, 3), (2, 1, 1), 2, "none", 6)
    # o=0 (2x1): corners at z=0: (0,1) [-x wall, -y max(h[0][0], h[1][0]) = 1], (0,2) [-x wall,
    #   +y wall], (1,0) [+x wall, -y wall], (1,2) [+x wall, +y wall]; (1,1) is not (its y
    #   neighbours are all 0); (0,0) rests at z=1
    # o=1 (1x2): corners at z=0: (0,1) [-x wall, -y h[0][0] = 1], (1,0) [-x max(h[0][0..1]) = 1,
    #   -y wall], (2,0) [+x wall, -y wall], (2,1) [+x wall, +y wall]; (1,1) is not; (0,0) z=1
    # ranked by (z, x, y, o)
    assert feats == [(0, 1, 0, 2, 1, 1), (0, 1, 0, 1, 2, 1), (0, 2, 0, 2, 1, 1), (1, 0, 0, 2, 1, 1),
                     (1, 0, 0, 1, 2, 1), (1, 2, 0, 2, 1, 1)]
    assert actions == [1, 9 + 1, 2, 3, 9 + 3, 5]


def test_candidate_corner_needs_strictly_taller_neighbour():
    # a 2-high wall at x=0; a box resting at z=2 next to it is not a corner (max == z)
    h = [[2, 2, 2],
         [2, 2, 0],
         [0, 0, 0]]
    feats, _, _ = candidates(h, (3, 3, 3), (1, 1, 1), 1, "none", 9)
    order = [f[:3] for f in feats]
    # corners at z=0: (1,2) [-x h[0][2]=2 > 0, -y h[1][1]=2 > 0], (2,0) [-x h[1][0]=2 > 0, -y wall],
    # (2,2) [+x wall, +y wall]; (2,1) is not (y neighbours h[2][0] = h[2][2] = 0);
    # at z=2: (0,0) [walls], (0,2) [-x wall, +y wall]; not: (0,1) (y neighbours are 2, not > 2),
    # (1,0) and (1,1) (x neighbours 2 and 0, neither > 2)
    assert order[:5] == [(1, 2, 0), (2, 0, 0), (2, 2, 0), (0, 0, 2), (0, 2, 2)]
    assert order[5:] == [(2, 1, 0), (0, 1, 2), (1, 0, 2), (1, 1, 2)]


def test_candidates_padding_when_few_feasible():
    feats, mask, actions = candidates(flat(2, 2), (2, 2, 2), (2, 2, 1), 1, "none", 3)
    assert feats == [(0, 0, 0, 2, 2, 1), (0,) * 6, (0,) * 6]
    assert mask == [True, False, False]
    assert actions == [0, -1, -1]


def test_candidates_respect_support_rule():
    h = [[1, 0, 0],
         [0, 0, 0],
         [0, 0, 0]]
    # 2x2 item with full support: only footprints with equal heights; (0,0) mixes 1 and 0
    feats, mask, _ = candidates(h, (3, 3, 3), (2, 2, 1), 1, "full", 4)
    # feasible: (0,1) z=0 [corner: x wall, y-side max(h[0..1][0]) = 1 > 0], (1,0) z=0 [corner], (1,1) z=0
    assert feats == [(0, 1, 0, 2, 2, 1), (1, 0, 0, 2, 2, 1), (1, 1, 0, 2, 2, 1), (0,) * 6]
    assert mask == [True, True, True, False]


# --------------------------------------------------------------------------- episodes
def test_grid_episode_walkthrough():
    c = (4, 4, 4)
    env = ReferencePackingEnv(c, [(2, 2, 2), (4, 4, 1), (1, 1, 1)], 1, "none")
    assert env.current_item == (2, 2, 2) and env.num_items == 0 and env.utilization == 0.0
    r, done, p = env.step(encode_action(0, 1, 1, c))
    assert (r, done, p) == (8 / 64, False, (1, 1, 0, 2, 2, 2))
    assert env.hmap == [[0, 0, 0, 0], [0, 2, 2, 0], [0, 2, 2, 0], [0, 0, 0, 0]]
    # (4, 4, 1) only at (0, 0), resting on the 2x2 block (z = 2)
    assert env.mask() == [True] + [False] * 15
    r, done, p = env.step(0)
    assert (r, done, p) == (16 / 64, False, (0, 0, 2, 4, 4, 1))
    assert env.hmap == [[3] * 4 for _ in range(4)]
    r, done, p = env.step(encode_action(0, 3, 3, c))
    assert (r, done, p) == (1 / 64, True, (3, 3, 3, 1, 1, 1))  # sequence exhausted
    assert env.num_items == 3 and env.utilization == 25 / 64
    assert env.mask() == [True] * 16
    check_invariants(c, env.placed, env.hmap, env.utilization, "none")


def test_episode_ends_when_item_fits_nowhere():
    c = (2, 2, 2)
    env = ReferencePackingEnv(c, [(2, 2, 2), (1, 1, 1)], 1, "none")
    assert env.step(0) == (1.0, True, (0, 0, 0, 2, 2, 2))
    assert env.done and env.num_items == 1 and env.cursor == 1
    assert env.mask() == [True] * 4


def test_episode_ends_when_support_rule_forbids_everything():
    c = (3, 1, 3)  # a 3x1 strip
    for support, ends in [("full", True), ("zhao", True), ("com", False), ("none", False)]:
        env = ReferencePackingEnv(c, [(1, 1, 1), (3, 1, 1), (1, 1, 1)], 1, support)
        r, done, p = env.step(encode_action(0, 1, 0, c))  # middle cell
        assert p == (1, 0, 0, 1, 1, 1) and r == 1 / 9
        # (3,1,1) only at x=0: z=1, s=1/3; full/zhao reject, com's centre cell (1,0) is at z
        assert done is ends, support
        if not ends:
            assert env.mask() == [True, False, False]


def test_episode_done_at_reset_when_first_item_never_fits():
    env = ReferencePackingEnv((2, 2, 2), [(3, 1, 1)], 1, "none")
    assert env.done and env.mask() == [True] * 4
    env = ReferencePackingEnv((2, 2, 2), [(3, 1, 1)], 6, "none")  # no rotation helps
    assert env.done
    env = ReferencePackingEnv((2, 2, 3), [(3, 1, 1)], 6, "none")  # (1, 1, 3) stands up
    assert not env.done and sum(env.mask()) == 4 * 2


def test_infeasible_action_leaves_state_unchanged():
    c = (4, 4, 4)
    env = ReferencePackingEnv(c, [(2, 2, 2), (2, 2, 2), (2, 2, 2)], 1, "full")
    env.step(encode_action(0, 0, 0, c))
    before = ([row[:] for row in env.hmap], list(env.placed), env.utilization, env.num_items, env.cursor)
    # x = 3: footprint leaves the container
    assert env.step(encode_action(0, 3, 0, c)) == (0.0, True, NO_PLACEMENT)
    after = ([row[:] for row in env.hmap], list(env.placed), env.utilization, env.num_items, env.cursor)
    assert before == after and env.done
    # a finished episode is a no-op
    assert env.step(encode_action(0, 2, 2, c)) == (0.0, True, NO_PLACEMENT)
    assert ([row[:] for row in env.hmap], list(env.placed), env.utilization, env.num_items, env.cursor) == after
    # unsupported (full) placement is infeasible too
    env.reset()
    env.step(encode_action(0, 0, 0, c))
    assert env.step(encode_action(0, 1, 1, c)) == (0.0, True, NO_PLACEMENT)
    assert env.num_items == 1 and env.placed == [(0, 0, 0, 2, 2, 2)]


def test_candidates_episode():
    c = (3, 3, 3)
    env = ReferencePackingEnv(c, [(1, 1, 1), (1, 1, 1), (3, 3, 2)], 1, "none", action_mode="candidates", K=6)
    # empty container: the four wall corners, then the non-corners (0,1), (1,0) by x, y
    assert env.candidate_features() == [(0, 0, 0, 1, 1, 1), (0, 2, 0, 1, 1, 1), (2, 0, 0, 1, 1, 1),
                                        (2, 2, 0, 1, 1, 1), (0, 1, 0, 1, 1, 1), (1, 0, 0, 1, 1, 1)]
    assert env.mask() == [True] * 6
    assert env.step(0) == (1 / 27, False, (0, 0, 0, 1, 1, 1))
    # now (0,1) and (1,0) are corners too (next to the cube), all at z=0, then (0,0) at z=1
    assert env.candidate_features() == [(0, 1, 0, 1, 1, 1), (0, 2, 0, 1, 1, 1), (1, 0, 0, 1, 1, 1),
                                        (2, 0, 0, 1, 1, 1), (2, 2, 0, 1, 1, 1), (0, 0, 1, 1, 1, 1)]
    # after it, (3,3,2) could only go at (0,0), resting at z=2: 2 + 2 > 3, so the episode ends
    assert env.step(5) == (1 / 27, True, (0, 0, 1, 1, 1, 1))
    assert env.done
    assert env.mask() == [True] * 6
    assert env.candidate_features() == [(0,) * 6] * 6


def test_candidates_padding_action_is_infeasible():
    c = (2, 2, 2)
    env = ReferencePackingEnv(c, [(2, 2, 1), (2, 2, 1)], 1, "none", action_mode="candidates", K=3)
    assert env.mask() == [True, False, False]
    assert env.step(1) == (0.0, True, NO_PLACEMENT)
    assert env.num_items == 0 and env.hmap == [[0, 0], [0, 0]]


def test_invariant_checker_catches_errors():
    c = (3, 3, 3)
    check_invariants(c, [(0, 0, 0, 2, 2, 1), (0, 0, 1, 1, 1, 1)], [[2, 1, 0], [1, 1, 0], [0, 0, 0]], 5 / 27)
    with pytest.raises(AssertionError):  # overlap
        check_invariants(c, [(0, 0, 0, 2, 2, 1), (1, 1, 0, 1, 1, 1)], [[1, 1, 0], [1, 1, 0], [0, 0, 0]])
    with pytest.raises(AssertionError):  # floating box
        check_invariants(c, [(0, 0, 1, 1, 1, 1)], [[2, 0, 0], [0, 0, 0], [0, 0, 0]])
    with pytest.raises(AssertionError):  # wrong height map
        check_invariants(c, [(0, 0, 0, 1, 1, 1)], [[2, 0, 0], [0, 0, 0], [0, 0, 0]])
    with pytest.raises(AssertionError):  # outside
        check_invariants(c, [(2, 0, 0, 2, 1, 1)], [[0, 0, 0], [0, 0, 0], [1, 0, 0]])
    with pytest.raises(AssertionError):  # wrong utilization
        check_invariants(c, [(0, 0, 0, 1, 1, 1)], [[1, 0, 0], [0, 0, 0], [0, 0, 0]], 2 / 27)
    with pytest.raises(AssertionError):  # partially supported under "full"
        check_invariants(c, [(0, 0, 0, 1, 1, 1), (0, 0, 1, 2, 1, 1)], [[2, 0, 0], [2, 0, 0], [0, 0, 0]],
                         support="full")

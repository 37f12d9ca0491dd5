"""Slow, pure-Python reference of the binpack environment semantics.

This module is the independent truth the vectorised ``binpack.envs.PackingEnv`` is
tested against.  It is written from the contract in ``env_spec.md`` only (section
names below refer to it) and deliberately uses nothing but lists, ints and loops.

Conventions: ``container = (L, W, H)``; ``hmap[x][y]`` is the height map as a list of
``L`` lists of ``W`` ints; ``wmap[x][y]`` is the weight of the box whose top is at cell
``(x, y)`` (``INF`` on the floor); an oriented item is ``(lx, ly, lz)``.
"""

from __future__ import annotations

INF = float("inf")
NO_PLACEMENT = (-1, -1, -1, -1, -1, -1)
DEFAULT_SUPPORT_PARAMS = {"zhao_thresholds": (0.95, 0.85, 0.50), "com_min_fraction": 0.0}


def _params(support_params):
    """Spec defaults, overridden by whatever ``support_params`` provides."""
    params = dict(DEFAULT_SUPPORT_PARAMS)
    if support_params:
        params.update(support_params)
    return params


# --------------------------------------------------------------------------- orientations
def orientations(item, n):
    """Spec "Orientations of an item": the oriented sizes, in the spec's order.

    Only the first three entries of ``item`` are sides (a 4th one is the weight).
    Duplicates are kept (equal sides give identical, separate orientations).
    """
    l, w, h = item[0], item[1], item[2]
    if n == 1:
        return [(l, w, h)]
    if n == 2:
        return [(l, w, h), (w, l, h)]
    if n == 6:
        return [(l, w, h), (w, l, h), (l, h, w), (h, l, w), (w, h, l), (h, w, l)]
    raise ValueError(f"orientations must be 1, 2 or 6, got {n}")


# --------------------------------------------------------------------------- action index
def encode_action(o, x, y, container):
    """Spec "Grid action index": a = o * L * W + x * W + y."""
    L, W, _ = container
    return o * L * W + x * W + y


def decode_action(a, container):
    """Inverse of :func:`encode_action`: returns (o, x, y)."""
    L, W, _ = container
    return a // (L * W), (a % (L * W)) // W, a % W


def num_grid_actions(container, n_orient):
    L, W, _ = container
    return n_orient * L * W


# --------------------------------------------------------------------------- feasibility
def footprint_cells(x, y, lx, ly):
    """The cells [x, x+lx) x [y, y+ly)."""
    return [(i, j) for i in range(x, x + lx) for j in range(y, y + ly)]


def resting_height(hmap, x, y, lx, ly):
    """Spec "Feasibility" step 2: z = max of h over the footprint."""
    return max(hmap[i][j] for i, j in footprint_cells(x, y, lx, ly))


def contact_area_reference(hmap, container, x, y, lx, ly, lz):
    """Unit faces of a box (lx, ly, lz) placed at (x, y), resting at the max height under it,
    touching the floor, walls or columns below and beside it: footprint cells at the resting
    height, plus for each cell beside the box the overlap of [z, z + lz) with that column
    [0, h) (walls are columns of height H)."""
    L, W, H = container
    z = resting_height(hmap, x, y, lx, ly)
    bottom = sum(1 for i, j in footprint_cells(x, y, lx, ly) if hmap[i][j] == z)

    def column(i, j):
        return H if not (0 <= i < L and 0 <= j < W) else hmap[i][j]

    beside = [(x - 1, j) for j in range(y, y + ly)] + [(x + lx, j) for j in range(y, y + ly)]
    beside += [(i, y - 1) for i in range(x, x + lx)] + [(i, y + ly) for i in range(x, x + lx)]
    sides = sum(max(0, min(column(i, j), z + lz) - z) for i, j in beside)
    return bottom + sides


def support_ok(hmap, x, y, lx, ly, z, support, support_params=None):
    """Spec "Feasibility" step 4: the support rule for a footprint resting at z."""
    params = _params(support_params)
    cells = footprint_cells(x, y, lx, ly)
    area = lx * ly
    s = sum(1 for i, j in cells if hmap[i][j] == z)
    r = s / area
    if support == "none":
        return True
    if support == "full":
        return s == area
    if support == "zhao":
        p_any, p_three, p_four = params["zhao_thresholds"]
        corners = [(x, y), (x + lx - 1, y), (x, y + ly - 1), (x + lx - 1, y + ly - 1)]
        c = sum(1 for i, j in corners if hmap[i][j] == z)  # with multiplicity
        return r > p_any or (c >= 3 and r > p_three) or (c == 4 and r > p_four)
    if support == "com":
        f = params["com_min_fraction"]
        xs = range(x + (lx - 1) // 2, x + lx // 2 + 1)
        ys = range(y + (ly - 1) // 2, y + ly // 2 + 1)
        centre_ok = all(hmap[i][j] == z for i in xs for j in ys)
        return centre_ok and r >= f
    raise ValueError(f"unknown support rule {support!r}")


def load_order_ok(hmap, x, y, lx, ly, z, wmap, weight):
    """Spec "Feasibility" step 5: every supporting cell carries a box at least as heavy."""
    if z == 0:
        return True  # floor cells (wmap = +inf)
    return all(wmap[i][j] >= weight for i, j in footprint_cells(x, y, lx, ly) if hmap[i][j] == z)


def is_feasible(hmap, container, oriented, x, y, support, support_params=None,
                wmap=None, weight=None, load_order=False):
    """Spec "Feasibility of (o, x, y)", steps 1-5, for an already oriented item.

    Returns ``(feasible, z)``; ``z`` is the resting height, or -1 when the footprint
    leaves the container (step 1 fails, so z is undefined).
    """
    L, W, H = container
    lx, ly, lz = oriented
    if x < 0 or y < 0 or x + lx > L or y + ly > W:  # step 1
        return False, -1
    z = resting_height(hmap, x, y, lx, ly)  # step 2
    if z + lz > H:  # step 3
        return False, z
    if not support_ok(hmap, x, y, lx, ly, z, support, support_params):  # step 4
        return False, z
    if load_order:  # step 5
        if wmap is None or weight is None:
            raise ValueError("load_order needs wmap and the item weight")
        if not load_order_ok(hmap, x, y, lx, ly, z, wmap, weight):
            return False, z
    return True, z


def grid_mask(hmap, container, item, n_orient, support, support_params=None,
              wmap=None, weight=None, load_order=False):
    """Feasibility of every grid action, in the spec's action order (a = o*L*W + x*W + y).

    Returns ``(mask, zs)``: two lists of length O*L*W, the feasibility and resting z
    (-1 where the footprint leaves the container) of each action.
    """
    L, W, _ = container
    mask, zs = [], []
    for oriented in orientations(item, n_orient):
        for x in range(L):
            for y in range(W):
                ok, z = is_feasible(hmap, container, oriented, x, y, support, support_params,
                                    wmap=wmap, weight=weight, load_order=load_order)
                mask.append(ok)
                zs.append(z)
    return mask, zs


# --------------------------------------------------------------------------- candidates
def is_corner(hmap, x, y, lx, ly, z):
    """Spec "Candidates mode": the placement touches a wall or a taller cell on one of its x
    sides (-x or +x) and on one of its y sides (-y or +y)."""
    L, W = len(hmap), len(hmap[0])
    x_ok = (
        x == 0
        or max(hmap[x - 1][j] for j in range(y, y + ly)) > z
        or x + lx == L
        or max(hmap[x + lx][j] for j in range(y, y + ly)) > z
    )
    y_ok = (
        y == 0
        or max(hmap[i][y - 1] for i in range(x, x + lx)) > z
        or y + ly == W
        or max(hmap[i][y + ly] for i in range(x, x + lx)) > z
    )
    return x_ok and y_ok


def candidates(hmap, container, item, n_orient, support, K, support_params=None,
               wmap=None, weight=None, load_order=False):
    """Spec "Candidates mode": the first K feasible grid actions by (not corner, z, x, y, o).

    Returns ``(features, mask, actions)``: K feature tuples (x, y, z, lx, ly, lz), K bools
    and K grid action indices; padding rows are ``(0,)*6``, False and -1.
    """
    L, W, _ = container
    ranked = []
    for o, oriented in enumerate(orientations(item, n_orient)):
        lx, ly, lz = oriented
        for x in range(L):
            for y in range(W):
                ok, z = is_feasible(hmap, container, oriented, x, y, support, support_params,
                                    wmap=wmap, weight=weight, load_order=load_order)
                if ok:
                    key = (not is_corner(hmap, x, y, lx, ly, z), z, x, y, o)
                    ranked.append((key, (x, y, z, lx, ly, lz), encode_action(o, x, y, container)))
    ranked.sort(key=lambda entry: entry[0])
    ranked = ranked[:K]
    features = [feat for _, feat, _ in ranked] + [(0, 0, 0, 0, 0, 0)] * (K - len(ranked))
    mask = [True] * len(ranked) + [False] * (K - len(ranked))
    actions = [a for _, _, a in ranked] + [-1] * (K - len(ranked))
    return features, mask, actions


# --------------------------------------------------------------------------- episode
class ReferencePackingEnv:
    """A single-env episode of the spec ("Step", "Candidates mode", "Never an all-False mask").

    ``sequence`` is a list of items ``(l, w, h)`` or ``(l, w, h, weight)``; ``weights``
    (optional) overrides the 4th column.  reward_scale is 1.0.
    """

    def __init__(self, container, sequence, n_orient=1, support="none", support_params=None,
                 action_mode="grid", K=None, load_order=False, weights=None):
        self.container = tuple(container)
        self.sequence = [tuple(item[:3]) for item in sequence]
        if weights is None:
            weights = [item[3] if len(item) > 3 else None for item in sequence]
        self.weights = list(weights)
        if load_order and any(wt is None for wt in self.weights):
            raise ValueError("load_order needs a weight for every item")
        self.n_orient = n_orient
        self.support = support
        self.support_params = _params(support_params)
        if action_mode not in ("grid", "candidates"):
            raise ValueError(action_mode)
        if action_mode == "candidates" and not K:
            raise ValueError("candidates mode needs K")
        self.action_mode = action_mode
        self.K = K
        self.load_order = load_order
        self.reset()

    # -- state ---------------------------------------------------------------------------
    def reset(self):
        L, W, _ = self.container
        self.hmap = [[0] * W for _ in range(L)]
        self.wmap = [[INF] * W for _ in range(L)]
        self.cursor = 0
        self.placed = []  # list of (x, y, z, lx, ly, lz)
        self.placed_volume = 0
        self.num_items = 0
        self._memo = {}
        self.end_reason = None  # "no_fit", "exhausted" or "infeasible_action" once done
        self.done = False
        self._update_done()
        return self

    def _update_done(self):
        """Spec "Step": the episode ends when the sequence runs out or nothing fits."""
        if self.current_item is None:
            self.done, self.end_reason = True, "exhausted"
        elif not any(self.live_grid_mask()):
            self.done, self.end_reason = True, "no_fit"

    @property
    def ended_by_infeasible_action(self):
        return self.end_reason == "infeasible_action"

    @property
    def volume(self):
        L, W, H = self.container
        return L * W * H

    @property
    def utilization(self):
        return self.placed_volume / self.volume

    @property
    def current_item(self):
        """The current item (unrotated), or None once the sequence has run out."""
        return self.sequence[self.cursor] if self.cursor < len(self.sequence) else None

    @property
    def current_weight(self):
        return self.weights[self.cursor] if self.cursor < len(self.sequence) else None

    @property
    def num_actions(self):
        return self.K if self.action_mode == "candidates" else num_grid_actions(self.container, self.n_orient)

    # -- masks ---------------------------------------------------------------------------
    def _kw(self):
        return dict(support_params=self.support_params, wmap=self.wmap,
                    weight=self.current_weight, load_order=self.load_order)

    def live_grid_mask(self):
        """Grid mask of the current item, ignoring `done` (all False without an item)."""
        if "grid" not in self._memo:  # (memo cleared whenever the state changes)
            if self.current_item is None:
                self._memo["grid"] = [False] * num_grid_actions(self.container, self.n_orient)
            else:
                self._memo["grid"] = grid_mask(self.hmap, self.container, self.current_item,
                                               self.n_orient, self.support, **self._kw())[0]
        return list(self._memo["grid"])

    def live_candidates(self):
        """Candidates of the current item, ignoring `done` (all padding without an item)."""
        if "cand" not in self._memo:
            if self.current_item is None:
                K = self.K
                self._memo["cand"] = [(0,) * 6] * K, [False] * K, [-1] * K
            else:
                self._memo["cand"] = candidates(self.hmap, self.container, self.current_item,
                                                self.n_orient, self.support, self.K, **self._kw())
        return tuple(list(part) for part in self._memo["cand"])

    def mask(self):
        """The emitted action mask: all True once the episode is over."""
        if self.done:
            return [True] * self.num_actions
        if self.action_mode == "candidates":
            return self.live_candidates()[1]
        return self.live_grid_mask()

    def candidate_features(self):
        """Candidate features as emitted (candidates mode): all padding with no current item."""
        return self.live_candidates()[0]

    # -- step ----------------------------------------------------------------------------
    def _to_grid_action(self, action):
        if self.action_mode == "grid":
            return action if 0 <= action < self.num_actions else -1
        if not 0 <= action < self.K:
            return -1
        return self.live_candidates()[2][action]

    def step(self, action):
        """Spec "Step". Returns ``(reward, done, placement)``.

        Stepping a finished episode is a no-op: ``(0.0, True, NO_PLACEMENT)``.
        An infeasible action terminates the episode and leaves the state unchanged.
        """
        if self.done:
            return 0.0, True, NO_PLACEMENT
        a = self._to_grid_action(action)
        feasible = False
        if a >= 0:
            o, x, y = decode_action(a, self.container)
            oriented = orientations(self.current_item, self.n_orient)[o]
            feasible, z = is_feasible(self.hmap, self.container, oriented, x, y, self.support,
                                      **self._kw())
        if not feasible:
            self.done, self.end_reason = True, "infeasible_action"
            return 0.0, True, NO_PLACEMENT
        lx, ly, lz = oriented
        for i, j in footprint_cells(x, y, lx, ly):
            self.hmap[i][j] = z + lz
            self.wmap[i][j] = self.current_weight
        placement = (x, y, z, lx, ly, lz)
        self.placed.append(placement)
        self.placed_volume += lx * ly * lz
        self.num_items += 1
        self.cursor += 1
        self._memo = {}
        self._update_done()
        return lx * ly * lz / self.volume, self.done, placement


# --------------------------------------------------------------------------- invariants
def check_invariants(container, placed, hmap, utilization=None, support="none", atol=1e-6):
    """Assert the physical invariants of a list of placements (x, y, z, lx, ly, lz).

    No overlaps, everything inside the container, ``hmap`` equals the tops of the boxes,
    ``utilization`` (if given) equals placed volume / container volume and every box with
    z > 0 rests on the top of some box at exactly z (true for every rule, "none"
    included, since a box rests at the max height of its footprint); with "full",
    every footprint cell is supported at exactly z.
    """
    L, W, H = container
    for (x, y, z, lx, ly, lz) in placed:
        assert lx > 0 and ly > 0 and lz > 0, (x, y, z, lx, ly, lz)
        assert 0 <= x and x + lx <= L and 0 <= y and y + ly <= W and 0 <= z and z + lz <= H, \
            f"box {(x, y, z, lx, ly, lz)} leaves container {container}"
    for a in range(len(placed)):
        for b in range(a + 1, len(placed)):
            p, q = placed[a], placed[b]
            overlap = all(p[d] < q[d] + q[d + 3] and q[d] < p[d] + p[d + 3] for d in range(3))
            assert not overlap, f"boxes {p} and {q} overlap"
    tops = [[0] * W for _ in range(L)]
    for (x, y, z, lx, ly, lz) in placed:
        for i, j in footprint_cells(x, y, lx, ly):
            tops[i][j] = max(tops[i][j], z + lz)
    assert [list(row) for row in hmap] == tops, f"height map {hmap} != box tops {tops}"
    if utilization is not None:
        vol = sum(lx * ly * lz for (_, _, _, lx, ly, lz) in placed)
        assert abs(utilization - vol / (L * W * H)) <= atol, (utilization, vol / (L * W * H))
    for idx, (x, y, z, lx, ly, lz) in enumerate(placed):
        if z == 0:
            continue
        cells = set(footprint_cells(x, y, lx, ly))
        resting = any(
            q[2] + q[5] == z and cells & set(footprint_cells(q[0], q[1], q[3], q[4]))
            for q in placed[:idx]
        )
        assert resting, f"box {placed[idx]} floats at z={z}"
    if support == "full":
        # every footprint cell is supported at exactly z
        for idx, (x, y, z, lx, ly, lz) in enumerate(placed):
            if z == 0:
                continue
            for cell in footprint_cells(x, y, lx, ly):
                assert any(q[2] + q[5] == z and cell in set(footprint_cells(q[0], q[1], q[3], q[4]))
                           for q in placed[:idx]), f"box {placed[idx]}: cell {cell} unsupported"


def check_load_order(placed, weights):
    """Assert spec step 5 on a finished list of placements: no box rests on a lighter one.

    ``weights[k]`` is the weight of ``placed[k]``.  A box q whose top is at p's z and that
    overlaps p's footprint supports p directly (anything in between would have raised p).
    """
    for a, p in enumerate(placed):
        for b in range(a):
            q = placed[b]
            touching = (q[2] + q[5] == p[2]
                        and q[0] < p[0] + p[3] and p[0] < q[0] + q[3]
                        and q[1] < p[1] + p[4] and p[1] < q[1] + q[4])
            assert not touching or weights[b] >= weights[a], \
                f"box {p} (weight {weights[a]}) rests on lighter box {q} (weight {weights[b]})"

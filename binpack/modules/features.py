"""Placement features for the networks: per-candidate features and per-orientation planes.

:func:`candidate_placement_features` describes each placement candidate (x, y, z, lx, ly,
lz) of the env's ``candidates`` key by ``CANDIDATE_FEATURES``:

* ``height``: resting height z / H; ``top``: (z + lz) / H;
* ``support``: the fraction of the footprint resting on something at z;
* ``contact``: the fraction of the box's bottom and side faces touching the floor, walls or
  boxes; ``contact_area``: the same faces counted (best fit's score,
  :func:`binpack.heuristics.grid.contact_area`, at this placement) over the box's whole
  surface (the same for every orientation, so its argmax is best fit's choice);
* ``waste``: the volume left empty under the box, area * z - (sum of heights under it), over
  area * H;
* ``wells``: the depth of the one-cell-wide wells the box leaves beside it (a neighbouring
  column lower than both the box top and the column beyond it, or the wall: space no item of
  side >= 2 can fill from beside), summed along the four edges, over 2 (lx + ly) H.

Padding candidates (sizes 0) get zeros. The cost is one gather over each candidate's
footprint and edges, not a pass over the whole grid, so replayed states are cheap to describe.
:class:`CandidateFeatures` is the same as a TorchRL transform: appended to a training env, it
writes ``candidate_features`` into every observation, so the features of a state are computed
once when it is collected, not again by the policy and at each replay of it.

:class:`PlacementPlanes` gives grid-mode encoders, for every orientation o and cell (x, y),
planes describing the placement (o, x, y) of the current item: ``mask`` (the env's
``action_mask``), ``height``, ``contact`` and ``waste`` as above, zero where infeasible.

Example:
    >>> import torch
    >>> hmap = torch.zeros(1, 4, 4, dtype=torch.long)
    >>> corner = torch.tensor([[[0, 0, 0, 2, 2, 2]]])  # a 2x2x2 box in the corner of a 4^3 bin
    >>> [round(v, 3) for v in candidate_placement_features(hmap, corner, (4, 4, 4))[0, 0].tolist()]
    [0.0, 0.5, 1.0, 0.6, 0.5, 0.0, 0.0]
    >>> from binpack.envs import PackingEnv
    >>> from torchrl.envs import TransformedEnv
    >>> env = TransformedEnv(PackingEnv(batch_size=2, action_mode="candidates"),
    ...                      CandidateFeatures((10, 10, 10), max_side=5))
    >>> env.reset()["candidate_features"].shape
    torch.Size([2, 64, 7])
    >>> planes = PlacementPlanes((4, 4, 4), orientations=1, names=("mask", "height", "contact"))
    >>> planes(hmap, torch.tensor([[2, 2, 2]]), torch.ones(1, 16, dtype=torch.bool)).shape
    torch.Size([1, 3, 4, 4])
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn
from torch.nn import functional as F
from torchrl.envs.transforms import Transform

from binpack.envs.geometry import FeasibilityKernel, oriented_sizes
from binpack.heuristics.base import Placements
from binpack.heuristics.grid import contact_area, footprint_sum

CANDIDATE_FEATURES = ("height", "top", "support", "contact", "contact_area", "waste", "wells")
PLANES = ("mask", "height", "contact", "waste")


_CELL_TABLES: dict[tuple[int, int, str], tuple[torch.Tensor, ...]] = {}
_FEATURE_MAPS: dict[tuple[int, str], tuple[torch.Tensor, torch.Tensor]] = {}
JOINT_TABLE_LIMIT = 1 << 22  # entries: footprints up to 25 x 25 look their cells up in one table


def _cell_tables(side: int, row: int, device: torch.device) -> tuple[torch.Tensor, ...]:
    """Which cells :func:`candidate_placement_features` reads around a box, in a height map padded
    by 2 (row length ``row``): the footprint (side * side, row-major), then the neighbouring
    columns along the four edges (-x, +x, -y, +y; side each), then the columns one further out
    (the same order). Cell e of a box (x, y, lx, ly) is at ``x * row + y + shift_x[lx, e] +
    shift_y[ly, e]`` (the padding's offset included) and counts when ``count_x[lx, e] &
    count_y[ly, e]`` (tables over lx, ly in [0, side]). Where small enough, also the two joined
    over every (lx, ly) at once, indexed by lx * (side + 1) + ly: one lookup instead of two, and
    the cells that do not count read the box's own corner cell, so no index leaves the map."""
    key = (side, row, str(device))
    if key not in _CELL_TABLES:
        d = range(side)
        cells = [(a * row, b, a, b) for a in d for b in d]  # (row part, column part, i, j)
        for out in (1, 2):  # neighbouring columns, then one further out; None: past the far side
            cells += [(-out * row, b, -1, b) for b in d]
            cells += [(None, b, -1, b) for b in d]
            cells += [(a * row, -out, a, -1) for a in d]
            cells += [(a * row, None, a, -1) for a in d]
        sizes = torch.arange(side + 1).view(-1, 1)
        out = torch.tensor([1 if e < side * side + 4 * side else 2 for e in range(len(cells))])
        row_part, col_part, i, j = (torch.tensor([0 if v is None else v for v in column]) for column in zip(*cells))
        far_x = torch.tensor([r is None for r, _, _, _ in cells])
        far_y = torch.tensor([c is None for _, c, _, _ in cells])
        shift_x = torch.where(far_x, (sizes - 1 + out) * row, row_part) + 2 * row
        shift_y = torch.where(far_y, sizes - 1 + out, col_part) + 2
        tables = (shift_x, shift_y, i < sizes, j < sizes)
        if (side + 1) ** 2 * len(cells) <= JOINT_TABLE_LIMIT:
            count = (tables[2][:, None] & tables[3][None]).flatten(0, 1)
            shift = torch.where(count, (shift_x[:, None] + shift_y[None]).flatten(0, 1), 2 * row + 2)
            tables += (shift, count)
        with torch.inference_mode(False):  # a cache built in inference mode must serve outside it too
            _CELL_TABLES[key] = tuple(table.to(device).clone() for table in tables)
    return _CELL_TABLES[key]


def _feature_map(H: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """The weights and bias of the one linear map from a candidate's integer terms (z, lz,
    a = lx ly, s = lx + ly, lz s, a z, bottom, sides, under, wells) to the numerators, then the
    denominators, of ``CANDIDATE_FEATURES``. In float64, out of reach of autocast and TF32, so
    the features are the same under ``precision=bfloat16``: exact for these integers, and while
    they stay below 2^24 (L W H and 2 (L + W) H below 2^24, e.g. 10 x 10 x 10) the quotients
    rounded to float32 are those of float32 division (53 >= 2 x 24 + 2 bits); above that,
    float32 arithmetic would have rounded the terms first, float64 does not."""
    key = (H, str(device))
    if key not in _FEATURE_MAPS:
        terms = ("z", "lz", "a", "s", "lz_s", "a_z", "bottom", "sides", "under", "wells")
        rows = {  # feature: (numerator, denominator), each {term: coefficient}; "one": the bias
            "height": ({"z": 1}, {"one": H}),
            "top": ({"z": 1, "lz": 1}, {"one": H}),
            "support": ({"bottom": 1}, {"a": 1}),
            "contact": ({"bottom": 1, "sides": 1}, {"a": 1, "lz_s": 2}),  # the bottom and four sides
            "contact_area": ({"bottom": 1, "sides": 1}, {"a": 2, "lz_s": 2}),  # the whole surface
            "waste": ({"a_z": 1, "under": -1}, {"a": H}),
            "wells": ({"wells": 1}, {"s": 2 * H}),
        }
        outputs = [rows[name][0] for name in CANDIDATE_FEATURES] + [rows[name][1] for name in CANDIDATE_FEATURES]
        weight = [[float(output.get(term, 0)) for term in terms] for output in outputs]
        bias = [float(output.get("one", 0)) for output in outputs]
        with torch.inference_mode(False):  # a cache built in inference mode must serve outside it too
            _FEATURE_MAPS[key] = (torch.tensor(weight, dtype=torch.float64, device=device),
                                  torch.tensor(bias, dtype=torch.float64, device=device))
    return _FEATURE_MAPS[key]


def candidate_placement_features(height_map: torch.Tensor, candidates: torch.Tensor, container: Sequence[int],
                                 max_side: int | None = None):
    """(N, K, len(CANDIDATE_FEATURES)) float features of ``candidates`` (N, K, 6) on
    ``height_map`` (N, L, W); ``max_side`` bounds the candidates' lx and ly (default: the
    larger of L and W; a tighter bound is faster).

    Boxes must lie in the map with lx, ly <= ``max_side`` (the env's candidates do). Every cell a
    candidate's features read (its footprint, and two columns out along each edge, walls at
    height H) comes from one gather (:func:`_cell_tables`), and every feature's numerator and
    denominator from one linear map of integer terms (:func:`_feature_map`): the features cost
    a few dozen ops whatever the batch, which is what a batch-1 decision (and the search's probe
    states) pays for."""
    n, L, W = height_map.shape
    H = int(container[2])
    k = candidates.shape[1]
    side = int(max_side or max(L, W))  # a fixed bound, not the data's: no .item() (vmap, compile)
    row = W + 4
    tables = _cell_tables(side, row, height_map.device)
    # heights fit int16 in any container of sane height (z + lz <= 2H < 2^15): half the cost of
    # int64 per cell
    small = torch.int16 if H < 2 ** 14 else torch.int64
    padded = F.pad(height_map.to(small), (2, 2, 2, 2), value=H)  # no in-place write: GAE vmaps over this
    boxes = candidates.long()
    x, y, z, lx, ly, lz = boxes.unbind(-1)
    position = (x * row + y).unsqueeze(-1)
    a, b = lx.clamp(0, side), ly.clamp(0, side)
    if len(tables) == 6:
        code = (a * (side + 1) + b).reshape(-1)
        shift, used = tables[4].index_select(0, code), tables[5].index_select(0, code)
        index = (shift.view(n, k, -1) + position).reshape(n, -1)
    else:  # cells that do not count may lie anywhere: read inside the map, then masked
        shift, used = tables[0][a] + tables[1][b], tables[2][a] & tables[3][b]
        index = (shift + position).clamp(0, padded[0].numel() - 1).reshape(n, -1)
    values = padded.view(n, -1).gather(1, index).view(n, k, -1)
    used = used.reshape(n, k, -1)
    footprint = side * side
    cells, inside = values[..., :footprint], used[..., :footprint]
    neighbour, beyond = values[..., footprint:].view(n, k, 2, -1).unbind(2)
    along = used[..., footprint:footprint + 4 * side]
    heights = boxes.to(small)
    z_, lz_ = heights[..., 2:3], heights[..., 5:6]
    bottom = ((cells == z_) & inside).sum(-1)
    under = (cells * inside).sum(-1)
    sides = ((neighbour - z_).clamp(min=0).minimum(lz_) * along).sum(-1)
    wells = ((beyond.minimum(z_ + lz_) - neighbour).clamp(min=0) * along).sum(-1)
    area, span = lx * ly, lx + ly
    terms = torch.stack([z, lz, area, span, lz * span, area * z, bottom, sides, under, wells], -1)
    weight, bias = _feature_map(H, height_map.device)
    numerator, denominator = F.linear(terms.double(), weight, bias).chunk(2, -1)
    # padding candidates (sizes 0) get zeros; every real one's denominators are at least 1
    return torch.where((lx > 0).unsqueeze(-1), (numerator / denominator.clamp(min=1)).float(), 0.0)


class CandidateFeatures(Transform):
    """TorchRL transform: ``candidate_features`` (..., K, len(CANDIDATE_FEATURES)) float32 of
    the observation's ``height_map`` and ``candidates``, on reset and after every step (any batch
    shape). The networks read the key when it is present and compute the same values otherwise.
    A partial reset recomputes only the states that changed since the step before it."""

    def __init__(self, container: Sequence[int], max_side: int | None = None) -> None:
        super().__init__(in_keys=["height_map", "candidates"], out_keys=["candidate_features"])
        self.container_size = tuple(int(v) for v in container)
        self.max_side = max_side
        self._last: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    def _features(self, height_map: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        flat = candidate_placement_features(height_map.reshape(-1, *height_map.shape[-2:]),
                                            candidates.reshape(-1, *candidates.shape[-2:]),
                                            self.container_size, self.max_side)
        return flat.view(*candidates.shape[:-1], flat.shape[-1])

    def _call(self, next_tensordict):
        _require_candidates(next_tensordict)
        height_map, candidates = next_tensordict["height_map"], next_tensordict["candidates"]
        features = self._features(height_map, candidates)
        self._last = (height_map.clone(), candidates.clone(), features)
        return next_tensordict.set("candidate_features", features)

    def _reset(self, tensordict, tensordict_reset):
        _require_candidates(tensordict_reset)
        height_map, candidates = tensordict_reset["height_map"], tensordict_reset["candidates"]
        if self._last is None or self._last[0].shape != height_map.shape:
            return self._call(tensordict_reset)
        last_map, last_candidates, features = self._last
        batch = candidates.dim() - 2
        changed = (last_map != height_map).flatten(batch).any(-1) | (last_candidates != candidates).flatten(batch).any(-1)
        features = features.clone()
        if changed.any():
            features[changed] = self._features(height_map[changed], candidates[changed])
        self._last = (height_map.clone(), candidates.clone(), features)
        return tensordict_reset.set("candidate_features", features)

    def transform_observation_spec(self, observation_spec):
        from torchrl.data import Bounded

        _require_candidates(observation_spec)
        base = getattr(self.parent, "base_env", None) if self.parent is not None else None
        container = getattr(base, "container", None)  # a PackingEnv's (L, W, H); a batched env's is a list
        if not (isinstance(container, tuple) and all(isinstance(v, int) for v in container)):
            container = tuple(observation_spec["height_map"].shape[-2:])
        if container != self.container_size[: len(container)]:
            raise ValueError(f"CandidateFeatures was built for the container {list(self.container_size)}, "
                             f"but the env's is {list(container)}")
        candidates = observation_spec["candidates"]
        observation_spec["candidate_features"] = Bounded(
            0.0, 1.0, (*candidates.shape[:-1], len(CANDIDATE_FEATURES)), dtype=torch.float32,
            device=candidates.device)
        return observation_spec


def _require_candidates(observation) -> None:
    if "candidates" not in observation.keys():
        raise ValueError("CandidateFeatures reads the placement candidates of an env with action_mode='candidates'; "
                         "this env's observation has none")


class PlacementPlanes(nn.Module):
    """Feature planes (N, len(names) * O, L, W) of the current item's grid placements."""

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        names: Sequence[str] = ("mask",),
        side_range: tuple[int, int] | None = None,
    ) -> None:
        super().__init__()
        unknown = set(names) - set(PLANES)
        if unknown:
            raise ValueError(f"unknown placement planes {sorted(unknown)}; expected some of {PLANES}")
        self.container = tuple(int(v) for v in container)
        self.orientations = orientations
        self.names = tuple(names)
        self.channels = len(self.names) * orientations
        side_range = side_range or (1, max(self.container))
        self._kernel = FeasibilityKernel(self.container, orientations, "none", side_range=tuple(side_range))

    def forward(self, height_map: torch.Tensor, item: torch.Tensor, action_mask: torch.Tensor) -> torch.Tensor:
        L, W, H = self.container
        n = height_map.shape[0]
        feasible = action_mask.view(n, self.orientations, L, W)
        planes = []
        placements = None
        if set(self.names) - {"mask"}:
            sizes = oriented_sizes(item.long(), self.orientations)
            z = self._kernel(height_map, sizes)[1].long()
            placements = Placements(height_map, sizes, z, z <= H, self.container)
        for name in self.names:
            if name == "mask":
                planes.append(feasible.float())
                continue
            if name == "height":
                value = placements.z.float() / H
            elif name == "contact":
                faces = placements.lx * placements.ly + 2 * placements.lz * (placements.lx + placements.ly)
                value = contact_area(placements).float() / faces.clamp(min=1)
            else:
                area = placements.lx * placements.ly
                waste = area * placements.z - footprint_sum(placements.height_map, placements)
                value = waste.float() / (area * H).clamp(min=1)
            planes.append(value * feasible)
        return torch.cat(planes, 1)

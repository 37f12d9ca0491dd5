"""Orientations, the vectorised feasibility kernel and the height-map update.

The contract (the slow reference in ``tests/reference.py`` follows the same text):

* Orientations of an item (l, w, h), in order: 1 -> (l, w, h); 2 -> also (w, l, h);
  6 -> (l, w, h), (w, l, h), (l, h, w), (h, l, w), (w, h, l), (h, w, l). Orientation o gives
  the oriented sizes (lx, ly, lz). Equal sides give duplicate, identical actions.
* A placement (o, x, y) puts the box's front-left-bottom corner at cell (x, y). It needs
  x + lx <= L and y + ly <= W; it rests at z = max of the height map over its footprint and
  needs z + lz <= H; and the support rule, with s the number of footprint cells at height z
  and r = s / (lx * ly):

  - ``none``: nothing more;
  - ``full``: r == 1;
  - ``zhao`` (Zhao et al. 2021): with c the number of the footprint's 4 corner cells at z,
    r > p_any, or c >= 3 and r > p_three, or c == 4 and r > p_four
    (``zhao_thresholds=(p_any, p_three, p_four)``, default (0.95, 0.85, 0.50));
  - ``com`` (the paper's centre-of-mass rule): every cell whose closed square contains the
    centre of the base (x-index in [x + (lx-1)//2, x + lx//2], likewise y) is at z, and
    r >= ``com_min_fraction`` (default 0).

  With item weights and ``load_order`` on, every footprint cell at z must carry a box at
  least as heavy as the item (the floor carries anything).

How it is fast: all sliding-window statistics (max, count of cells at the max, min) are
computed once per footprint size shared by the whole batch, separably along x then y with an
associative (max, count) combine, and the plane for each (env, orientation) is then picked
with one row gather. Nothing loops over environments or cells; the Python loops run over
window sizes (at most the largest item side).

Example:
    >>> import torch
    >>> kernel = FeasibilityKernel((4, 4, 4), orientations=1, support="full", side_range=(1, 4))
    >>> hmap = torch.zeros(1, 4, 4, dtype=torch.int64)
    >>> hmap[0, :2, :2] = 1
    >>> mask, z = kernel(hmap, oriented_sizes(torch.tensor([[2, 2, 1]]), 1))
    >>> mask[0, 0].int().tolist()
    [[1, 0, 1, 0], [0, 0, 0, 0], [1, 0, 1, 0], [0, 0, 0, 0]]
    >>> int(z[0, 0, 0, 0]), int(z[0, 0, 2, 2])
    (1, 0)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch

ORIENTATIONS: dict[int, tuple[tuple[int, int, int], ...]] = {
    1: ((0, 1, 2),),
    2: ((0, 1, 2), (1, 0, 2)),
    6: ((0, 1, 2), (1, 0, 2), (0, 2, 1), (2, 0, 1), (1, 2, 0), (2, 1, 0)),
}
SUPPORT_RULES = ("none", "full", "zhao", "com")


def oriented_sizes(items: torch.Tensor, orientations: int) -> torch.Tensor:
    """(..., 3) item sizes -> (..., O, 3) oriented sizes (lx, ly, lz) in the documented order."""
    if orientations not in ORIENTATIONS:
        raise ValueError(f"orientations must be one of {sorted(ORIENTATIONS)}, got {orientations!r}")
    permutation = torch.tensor(ORIENTATIONS[orientations], device=items.device)
    return items[..., permutation]


@dataclass(frozen=True)
class SupportParams:
    """Thresholds of the support rules (see the module docstring)."""

    zhao_thresholds: tuple[float, float, float] = (0.95, 0.85, 0.50)
    com_min_fraction: float = 0.0

    @classmethod
    def build(cls, params: "SupportParams | dict | None") -> "SupportParams":
        if params is None:
            return cls()
        if isinstance(params, cls):
            return params
        unknown = set(params) - {"zhao_thresholds", "com_min_fraction"}
        if unknown:
            raise ValueError(f"unknown support_params {sorted(unknown)}; expected zhao_thresholds, com_min_fraction")
        built = cls(
            zhao_thresholds=tuple(float(v) for v in params.get("zhao_thresholds", cls.zhao_thresholds)),
            com_min_fraction=float(params.get("com_min_fraction", cls.com_min_fraction)),
        )
        if len(built.zhao_thresholds) != 3 or not all(0 <= p <= 1 for p in built.zhao_thresholds):
            raise ValueError(f"zhao_thresholds must be three fractions in [0, 1], got {built.zhao_thresholds}")
        if not 0 <= built.com_min_fraction <= 1:
            raise ValueError(f"com_min_fraction must lie in [0, 1], got {built.com_min_fraction}")
        return built


def _smallest_dtype(limit: int) -> torch.dtype:
    for dtype in (torch.int8, torch.int16, torch.int32):
        if limit <= torch.iinfo(dtype).max:
            return dtype
    return torch.int64


def _count_table(max_area: int, accept) -> torch.Tensor:
    """table[area] = the smallest count s with accept(s, area) (area + 1 when none)."""
    table = [0]
    for area in range(1, max_area + 1):
        table.append(next((s for s in range(area + 1) if accept(s, area)), area + 1))
    return torch.tensor(table)


class FeasibilityKernel:
    """Feasible placements and resting heights for a batch of height maps and items.

    ``kernel(height_map, sizes, weight=None, weight_map=None) -> (mask, z)`` with
    ``height_map`` (N, L, W), ``sizes`` (N, O, 3) oriented sizes, ``mask`` (N, O, L, W) bool
    and ``z`` (N, O, L, W) the resting height of each placement. ``side_range`` bounds every
    item side the kernel will see.
    """

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        support: str,
        support_params: SupportParams | dict | None = None,
        side_range: tuple[int, int] = (1, 10),
        load_order: bool = False,
    ) -> None:
        if support not in SUPPORT_RULES:
            raise ValueError(f"unknown support rule {support!r}; expected one of {SUPPORT_RULES}")
        if orientations not in ORIENTATIONS:
            raise ValueError(f"orientations must be one of {sorted(ORIENTATIONS)}, got {orientations!r}")
        self.L, self.W, self.H = (int(v) for v in container)
        self.orientations = orientations
        self.support = support
        self.params = SupportParams.build(support_params)
        self.load_order = load_order
        smin, smax = (int(v) for v in side_range)
        self.a_sizes = range(min(smin, self.L), min(smax, self.L) + 1)
        self.b_sizes = range(min(smin, self.W), min(smax, self.W) + 1)
        self.height_dtype = _smallest_dtype(self.H + 1)
        max_area = self.a_sizes[-1] * self.b_sizes[-1]
        self.count_dtype = _smallest_dtype(max_area)
        self.need_counts = support == "zhao" or (support == "com" and self.params.com_min_fraction > 0)
        p_any, p_three, p_four = self.params.zhao_thresholds
        self.need_any = _count_table(max_area, lambda s, a: s / a > p_any)
        self.need_three = _count_table(max_area, lambda s, a: s / a > p_three)
        self.need_four = _count_table(max_area, lambda s, a: s / a > p_four)
        self.need_com = _count_table(max_area, lambda s, a: s / a >= self.params.com_min_fraction)
        self.need_full = torch.arange(max_area + 1)

    def __call__(
        self,
        height_map: torch.Tensor,
        sizes: torch.Tensor,
        weight: torch.Tensor | None = None,
        weight_map: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns ``mask`` (N, O, L, W) bool and the resting heights ``z`` (N, O, L, W)."""
        mask, z = self.padded(height_map, sizes, weight, weight_map)
        n, num_orient = sizes.shape[:2]
        Wp = z.shape[-1] // self.L
        crop = lambda t: t.view(n, num_orient, self.L, Wp)[..., : self.W].contiguous()  # noqa: E731
        return crop(mask), crop(z)

    def row_width(self) -> int:
        """Width Wp of the padded rows used by :meth:`padded` (W plus the largest side - 1)."""
        return self.W + self.b_sizes[-1] - 1

    def padded(
        self,
        height_map: torch.Tensor,
        sizes: torch.Tensor,
        weight: torch.Tensor | None = None,
        weight_map: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Like ``__call__`` but in the padded layout (N, O, L * Wp), cell (x, y) at x * Wp + y;
        columns y >= W are junk. Avoids two crops when only a few entries are read."""
        # Every env's height map is one flat row of an (L + amax) x Wp grid padded with the wall
        # height H + 1, so a shift by (dx, dy) is the contiguous slice at dx * Wp + dy and all
        # elementwise work runs on contiguous memory.
        n, num_orient = sizes.shape[:2]
        device = height_map.device
        L, W, H = self.L, self.W, self.H
        amax = self.a_sizes[-1]
        Wp = self.row_width()
        P = L * Wp
        grid = torch.full((n, L + amax, Wp), H + 1, dtype=self.height_dtype, device=device)
        grid[:, :L, :W] = height_map
        flat = grid.view(n, -1)
        lx, ly, lz = sizes.unbind(-1)
        ia = lx.clamp(self.a_sizes[0], amax) - self.a_sizes[0]
        ib = ly.clamp(self.b_sizes[0], self.b_sizes[-1]) - self.b_sizes[0]
        footprint = ia * len(self.b_sizes) + ib
        env_rows = torch.arange(n, device=device).unsqueeze(1)

        def select(stack: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
            """Plane index[n, o] of stack (n, planes, P), for every (n, o): (n, O, P)."""
            planes = stack.shape[1]
            rows = (env_rows * planes + index).reshape(-1)
            return stack.reshape(n * planes, P).index_select(0, rows).view(n, num_orient, P)

        def per_orientation(values: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
            """(n, O) values as a contiguous (n, O, P) tensor (faster than broadcasting ops)."""
            return values.to(dtype).view(n, num_orient, 1).expand(n, num_orient, P).contiguous()

        window_max, window_count = self._window_stats(flat, Wp, P)
        z = select(window_max, footprint)
        fits = (lx <= L) & (ly <= W) & (lz <= H)
        mask = z <= per_orientation(torch.where(fits, H - lz, -1), z.dtype)
        if self.support != "none":
            area = (lx * ly).clamp(max=len(self.need_any) - 1)

            def need(table: torch.Tensor) -> torch.Tensor:
                return per_orientation(table.to(device)[area], self.count_dtype)

        if self.support == "full":
            mask &= select(window_count, footprint) == need(self.need_full)
        elif self.support == "zhao":
            count = select(window_count, footprint)
            a_shift = [(a - 1) * Wp for a in self.a_sizes]
            b_shift = [b - 1 for b in self.b_sizes]
            xy_shift = [sa + sb for sa in a_shift for sb in b_shift]
            corners = flat[:, :P].unsqueeze(1).eq(z).view(torch.int8).to(self.count_dtype)
            for shifts, index in ((a_shift, ia), (b_shift, ib), (xy_shift, footprint)):
                corners += select(self._shifted(flat, shifts, P), index).eq(z).view(torch.int8).to(self.count_dtype)
            three = torch.full_like(corners, 3)
            mask &= (
                (count >= need(self.need_any))
                | ((corners >= three) & (count >= need(self.need_three)))
                | ((corners > three) & (count >= need(self.need_four)))
            )
        elif self.support == "com":
            centre = self._shifted(self._centre_pools(flat, Wp), self._centre_shifts(Wp), P, sources=True)
            mask &= select(centre, footprint) == z
            if self.need_counts:
                mask &= select(window_count, footprint) >= need(self.need_com)
        if self.load_order:
            if weight is None or weight_map is None:
                raise ValueError("load_order needs the item weight and the weight map")
            lightest = select(self._support_min_weight(flat, weight_map, Wp, P), footprint)
            mask &= lightest >= per_orientation(weight.view(n, 1).expand(n, num_orient), lightest.dtype)
        return mask, z

    @staticmethod
    def _shifted(flat, shifts, P: int, sources: bool = False) -> torch.Tensor:
        """Stack the slices ``flat[:, s : s + P]`` (or ``flat[k][:, s : s + P]``) into (n, S, P)."""
        first = flat[shifts[0][0]] if sources else flat
        out = torch.empty(first.shape[0], len(shifts), P, dtype=first.dtype, device=first.device)
        for i, shift in enumerate(shifts):
            source, start = (flat[shift[0]], shift[1]) if sources else (flat, shift)
            out[:, i].copy_(source[:, start : start + P])
        return out

    def _window_stats(self, flat: torch.Tensor, Wp: int, P: int):
        """Per footprint (a, b): window max and (when a rule needs it) the count of cells at
        the max, as (n, A*B, P); separable, with the associative (max, count) combine. Each
        step writes straight into its slot of the output stack."""
        n, device = flat.shape[0], flat.device
        a_sizes, b_sizes = self.a_sizes, self.b_sizes
        with_count = self.need_counts or self.support == "full"
        span = P + b_sizes[-1] - 1
        count_dtype = self.count_dtype
        rows_top = torch.empty(n, len(a_sizes), span, dtype=flat.dtype, device=device)
        window_max = torch.empty(n, len(a_sizes), len(b_sizes), P, dtype=flat.dtype, device=device)
        if with_count:
            rows_count = torch.empty(n, len(a_sizes), span, dtype=count_dtype, device=device)
            window_count = torch.empty(n, len(a_sizes), len(b_sizes), P, dtype=count_dtype, device=device)

        def at_max(values, raised):
            return values.eq(raised).view(torch.int8).to(count_dtype)

        def run(top, count, sizes, shift, new_count, out_top, out_count):
            """Cumulative windows 1..max(sizes) along one axis; window k starts at shift(k)."""
            for k in range(1, sizes[-1] + 1):
                slot = k - sizes[0]
                if k > 1:
                    new = shift(top_source, k)
                    raised = torch.maximum(top, new, out=out_top(slot) if slot >= 0 else None)
                    if with_count:
                        grown = count * at_max(top, raised)
                        extra = new_count(k) * at_max(new, raised)
                        count = torch.add(grown, extra, out=out_count(slot) if slot >= 0 else None)
                    top = raised
                elif slot == 0:
                    out_top(0).copy_(top)
                    if with_count:
                        out_count(0).copy_(count)

        top_source = flat
        ones = torch.ones(n, span, dtype=count_dtype, device=device) if with_count else None
        run(
            flat[:, :span],
            ones,
            a_sizes,
            lambda source, k: source[:, (k - 1) * Wp : (k - 1) * Wp + span],
            lambda k: ones,
            lambda i: rows_top[:, i],
            (lambda i: rows_count[:, i]) if with_count else None,
        )
        top_source = rows_top
        run(
            rows_top[..., :P],
            rows_count[..., :P] if with_count else None,
            b_sizes,
            lambda source, k: source[..., k - 1 : k - 1 + P],
            (lambda k: rows_count[..., k - 1 : k - 1 + P]) if with_count else None,
            lambda j: window_max[:, :, j],
            (lambda j: window_count[:, :, j]) if with_count else None,
        )
        planes = len(a_sizes) * len(b_sizes)
        return window_max.view(n, planes, P), (window_count.view(n, planes, P) if with_count else None)

    def _centre_pools(self, flat: torch.Tensor, Wp: int) -> dict:
        """Min over 1x1, 2x1, 1x2 and 2x2 blocks, each as a flat row per env."""
        length = flat.shape[1]
        pair_x = torch.minimum(flat[:, : length - Wp], flat[:, Wp:])
        return {
            (1, 1): flat,
            (2, 1): pair_x,
            (1, 2): torch.minimum(flat[:, :-1], flat[:, 1:]),
            (2, 2): torch.minimum(pair_x[:, :-1], pair_x[:, 1:]),
        }

    def _centre_shifts(self, Wp: int) -> list:
        """For each footprint (a, b): (pool, start) of the block under the centre of the base."""
        return [
            ((2 - a % 2, 2 - b % 2), ((a - 1) // 2) * Wp + (b - 1) // 2) for a in self.a_sizes for b in self.b_sizes
        ]

    def _support_min_weight(self, flat: torch.Tensor, weight_map: torch.Tensor, Wp: int, P: int) -> torch.Tensor:
        """Per footprint: the lightest top box among the cells at the window max (floor: inf)."""
        n = flat.shape[0]
        L, W = self.L, self.W
        bmax = self.b_sizes[-1]
        inf = torch.tensor(float("inf"), device=flat.device)
        grid = torch.full((n, flat.shape[1] // Wp, Wp), float("inf"), device=flat.device)
        heights = flat.view(n, -1, Wp)[:, :L, :W]
        grid[:, :L, :W] = torch.where(heights == 0, inf, weight_map.float())
        weights = grid.view(n, -1)
        span = P + bmax - 1

        def combine(top, light, new_top, new_light):
            raised = torch.maximum(top, new_top)
            light = torch.minimum(
                torch.where(top == raised, light, inf), torch.where(new_top == raised, new_light, inf)
            )
            return raised, light

        row_top, row_light = [], []
        top, light = flat[:, :span], weights[:, :span]
        for a in range(1, self.a_sizes[-1] + 1):
            if a > 1:
                shift = (a - 1) * Wp
                top, light = combine(top, light, flat[:, shift : shift + span], weights[:, shift : shift + span])
            if a in self.a_sizes:
                row_top.append(top)
                row_light.append(light)
        rows_top, rows_light = torch.stack(row_top, 1), torch.stack(row_light, 1)
        result = []
        top, light = rows_top[..., :P], rows_light[..., :P]
        for b in range(1, bmax + 1):
            if b > 1:
                top, light = combine(
                    top, light, rows_top[..., b - 1 : b - 1 + P], rows_light[..., b - 1 : b - 1 + P]
                )
            if b in self.b_sizes:
                result.append(light)
        return torch.stack(result, 2).view(n, -1, P)


def place_boxes(
    height_map: torch.Tensor,
    x: torch.Tensor,
    y: torch.Tensor,
    lx: torch.Tensor,
    ly: torch.Tensor,
    top: torch.Tensor,
) -> torch.Tensor:
    """Raise each env's footprint [x, x+lx) x [y, y+ly) to ``top`` (n,); returns the new map.

    ``top`` must be at least every height under the footprint (it is z + lz with z the max).
    """
    n, L, W = height_map.shape
    xs = torch.arange(L, device=height_map.device).view(1, L, 1)
    ys = torch.arange(W, device=height_map.device).view(1, 1, W)
    inside = (
        (xs >= x.view(n, 1, 1)) & (xs < (x + lx).view(n, 1, 1)) & (ys >= y.view(n, 1, 1)) & (ys < (y + ly).view(n, 1, 1))
    )
    return torch.maximum(height_map, inside * top.view(n, 1, 1).to(height_map.dtype))

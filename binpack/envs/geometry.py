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
    [[1, 0, 1, 0], [0, 0, 1, 0], [1, 1, 1, 0], [0, 0, 0, 0]]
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
SMALL_BATCH = 64  # envs: up to this many, the kernel prefers fewer ops to cheaper ones per cell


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
    item side the kernel will see (default: 1 to the container's longest side).
    """

    def __init__(
        self,
        container: Sequence[int],
        orientations: int,
        support: str,
        support_params: SupportParams | dict | None = None,
        side_range: tuple[int, int] | None = None,
        load_order: bool = False,
        chunk_size: int = 512,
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
        smin, smax = (int(v) for v in (side_range or (1, max(self.L, self.W, self.H))))
        self.a_sizes = range(min(smin, self.L), min(smax, self.L) + 1)
        self.b_sizes = range(min(smin, self.W), min(smax, self.W) + 1)
        self.height_dtype = _smallest_dtype(self.H + 1)
        max_area = self.a_sizes[-1] * self.b_sizes[-1]
        self.count_dtype = _smallest_dtype(max_area + 2)
        self.need_counts = support == "zhao" or (support == "com" and self.params.com_min_fraction > 0)
        p_any, p_three, p_four = self.params.zhao_thresholds
        self.need_any = _count_table(max_area, lambda s, a: s / a > p_any)
        self.need_three = _count_table(max_area, lambda s, a: s / a > p_three)
        self.need_four = _count_table(max_area, lambda s, a: s / a > p_four)
        self.need_com = _count_table(max_area, lambda s, a: s / a >= self.params.com_min_fraction)
        self.need_full = torch.arange(max_area + 1)
        self.chunk_size = chunk_size
        self._workspaces: dict[tuple, _Workspace] = {}
        self._tables: dict[tuple, torch.Tensor] = {}

    def __call__(
        self,
        height_map: torch.Tensor,
        sizes: torch.Tensor,
        weight: torch.Tensor | None = None,
        weight_map: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Returns ``mask`` (N, O, L, W) bool and the resting heights ``z`` (N, O, L, W)."""
        mask, z = self.compute(height_map, sizes, weight, weight_map)
        shape = (*sizes.shape[:2], self.L, self.W)
        return mask.view(shape).clone(), z.view(shape).clone()

    def compute(
        self,
        height_map: torch.Tensor,
        sizes: torch.Tensor,
        weight: torch.Tensor | None = None,
        weight_map: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Like ``__call__``, shaped (N, O, L * W), but the results live in the kernel's
        workspace and are overwritten by its next call: copy what must be kept.

        Large batches run in chunks of ``chunk_size`` envs: the working set of a chunk stays
        in cache, which is several times faster than streaming the whole batch per op. The
        per-orientation bookkeeping is done once for the whole batch."""
        n, num_orient = sizes.shape[:2]
        if self.load_order and (weight is None or weight_map is None):
            raise ValueError("load_order needs the item weight and the weight map")
        plan = self._plan(sizes)
        if n <= self.chunk_size:
            return self._compute_chunk(height_map, plan, weight, weight_map)
        P = self.L * self.W
        ws = self._workspace(n, height_map.device)
        mask = ws("mask_all", (n, num_orient, P), torch.bool)
        z = ws("z_all", (n, num_orient, P), self.height_dtype)
        for start in range(0, n, self.chunk_size):
            part = slice(start, start + self.chunk_size)
            chunk_mask, chunk_z = self._compute_chunk(
                height_map[part],
                {key: value[part] for key, value in plan.items()},
                None if weight is None else weight[part],
                None if weight_map is None else weight_map[part],
            )
            mask[part] = chunk_mask
            z[part] = chunk_z
        return mask, z

    def empty(self, sizes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``compute`` for empty containers: every placement inside the container with
        lz <= H is feasible (the floor supports everything) and rests at z = 0."""
        n, num_orient = sizes.shape[:2]
        plan = self._plan(sizes)
        mask = self._inside_table(sizes.device)[plan["ab"].view(-1)].view(n, num_orient, -1)
        mask = mask & (plan["ceiling"] > 0).unsqueeze(-1)
        return mask, torch.zeros(mask.shape, dtype=self.height_dtype, device=sizes.device)

    def _plan(self, sizes: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per (env, orientation) indices: footprint planes and the rows of constant values
        (ceiling, count thresholds) each rule compares against. Each (N, O) long."""
        L, W, H = self.L, self.W, self.H
        lx, ly, lz = sizes.unbind(-1)
        na = len(self.a_sizes)
        ia = lx.clamp(self.a_sizes[0], self.a_sizes[-1]) - self.a_sizes[0]
        ib = ly.clamp(self.b_sizes[0], self.b_sizes[-1]) - self.b_sizes[0]
        fits = (lx <= L) & (ly <= W) & (lz <= H)
        plan = {"a": ia, "b": ib, "ab": ib * na + ia, "ceiling": torch.where(fits, H - lz, -1) + 1}
        area = (lx * ly).clamp(max=len(self.need_any) - 1)
        tables = {"full": self.need_full, "zhao": (self.need_any, self.need_three, self.need_four)}
        if self.support == "full":
            plan["need_full"] = self.need_full.to(sizes.device)[area] + 1
        elif self.support == "zhao":
            for name, table in zip(("need_any", "need_three", "need_four"), tables["zhao"]):
                plan[name] = table.to(sizes.device)[area] + 1
            plan["three"] = torch.full_like(lx, 3 + 1)
        elif self.support == "com" and self.need_counts:
            plan["need_com"] = self.need_com.to(sizes.device)[area] + 1
        return plan

    def _compute_chunk(self, height_map, plan, weight=None, weight_map=None):
        # Every env's height map is one flat row (cell (x, y) at x * W + y) followed by amax
        # rows of the wall height H + 1, so the cell shifted by (dx, dy) is the contiguous
        # slice at dx * W + dy. A window that runs past y = W reads the next row: those
        # placements are out of bounds and masked by a static table. Stacks are plane-major,
        # (planes, n, P), and every op writes into a reused buffer: large fresh allocations
        # cost more than the arithmetic here.
        n, num_orient = plan["a"].shape
        device = height_map.device
        ws = self._workspace(n, device)
        L, W, H = self.L, self.W, self.H
        amax = self.a_sizes[-1]
        P = L * W
        flat = ws("grid", (n, (L + amax) * W + self.b_sizes[-1]), self.height_dtype)
        flat.fill_(H + 1)
        flat[:, :P] = height_map.reshape(n, P)
        env_index = torch.arange(n, device=device).unsqueeze(1)

        def select(name: str, stack: torch.Tensor, plane: str) -> torch.Tensor:
            """Per (env, orientation), its plane of ``stack`` (planes, n, P): (n, O, P)."""
            out = ws(name, (n, num_orient, P), stack.dtype)
            rows = (plan[plane] * n + env_index).view(-1)
            torch.index_select(stack.view(-1, P), 0, rows, out=out.view(-1, P))
            return out

        def constant(name: str, dtype: torch.dtype) -> torch.Tensor:
            """The plan's (n, O) values spread over (n, O, P): rows of a table of constant rows
            (much faster than a broadcasting op or an expanded copy)."""
            out = ws(name, (n, num_orient, P), dtype)
            table = self._constant_rows(dtype, P, device)
            torch.index_select(table, 0, plan[name].view(-1), out=out.view(-1, P))
            return out

        def at_least(values: torch.Tensor, name: str) -> torch.Tensor:
            return torch.ge(values, constant(name, values.dtype), out=ws(name + "_ok", values.shape, torch.bool))

        window_max, window_count = self._window_stats(ws, flat, n, P)
        z = select("z", window_max, "ab")
        mask = ws("mask", (n, num_orient, P), torch.bool)
        torch.le(z, constant("ceiling", z.dtype), out=mask)
        scratch = ws("scratch", (n, num_orient, P), torch.bool)
        inside = torch.index_select(self._inside_table(device), 0, plan["ab"].view(-1), out=scratch.view(-1, P))
        mask &= inside.view(n, num_orient, P)
        if self.support == "full":
            mask &= at_least(select("count", window_count, "ab"), "need_full")
        elif self.support == "zhao":
            count = select("count", window_count, "ab")
            corners = self._corner_count(ws, flat, z, select, n, P)
            three = constant("three", corners.dtype)
            accepted = at_least(count, "need_any")
            accepted |= at_least(count, "need_three").logical_and_(torch.ge(corners, three, out=scratch))
            accepted |= at_least(count, "need_four").logical_and_(torch.gt(corners, three, out=scratch))
            mask &= accepted
        elif self.support == "com":
            centre = select("centre", self._centre_min(ws, flat, n, P), "ab")
            mask &= torch.eq(centre, z, out=scratch)
            if self.need_counts:
                mask &= at_least(select("count", window_count, "ab"), "need_com")
        if self.load_order:
            lightest = select("lightest", self._support_min_weight(flat, weight_map, n, P), "ab")
            heavy = weight.view(n, 1, 1).expand(n, num_orient, P)
            mask &= torch.ge(lightest, heavy, out=scratch)
        return mask, z

    def _inside_table(self, device: torch.device) -> torch.Tensor:
        """(B*A, L*W) bool, plane b-major then a: footprint (a, b) at (x, y) is inside."""
        key = ("inside", str(device))
        if key not in self._tables:
            x = torch.arange(self.L, device=device).view(1, 1, -1, 1)
            y = torch.arange(self.W, device=device).view(1, 1, 1, -1)
            a = torch.tensor(list(self.a_sizes), device=device).view(1, -1, 1, 1)
            b = torch.tensor(list(self.b_sizes), device=device).view(-1, 1, 1, 1)
            self._tables[key] = ((x + a <= self.L) & (y + b <= self.W)).reshape(-1, self.L * self.W)
        return self._tables[key]

    def _constant_rows(self, dtype: torch.dtype, P: int, device: torch.device) -> torch.Tensor:
        """Row v + 1 is the value v repeated P times, for v in [-1, max(H, largest area) + 1]
        (the plan stores v + 1)."""
        key = (dtype, P, str(device))
        if key not in self._tables:
            values = torch.arange(-1, max(self.H, len(self.need_any)) + 2, device=device).to(dtype)
            self._tables[key] = values.view(-1, 1).expand(-1, P).contiguous()
        return self._tables[key]

    def _workspace(self, n: int, device: torch.device) -> "_Workspace":
        key = (n, str(device))
        if key not in self._workspaces:
            if len(self._workspaces) >= 4:  # small batches (partial resets) make way first
                self._workspaces.pop(min(self._workspaces))
            self._workspaces[key] = _Workspace(device)
        return self._workspaces[key]

    def _window_stats(self, ws: "_Workspace", flat: torch.Tensor, n: int, P: int):
        """Per footprint (a, b), plane b-major then a: the window max and (when a rule needs
        it) the count of cells at the max, as (B*A, n, P); separable, x then y, with the
        associative combine (m1, c1) + (m2, c2) = (max, c1 [m1 = max] + c2 [m2 = max])."""
        a_sizes, b_sizes = self.a_sizes, self.b_sizes
        with_count = self.support in ("full", "zhao") or self.need_counts
        span = P + b_sizes[-1] - 1
        height, counts = self.height_dtype, self.count_dtype
        rows_top = ws("rows_top", (len(a_sizes), n, span), height)
        window_max = ws("window_max", (len(b_sizes), len(a_sizes), n, P), height)
        rows_count = ws("rows_count", (len(a_sizes), n, span), counts) if with_count else None
        window_count = ws("window_count", (len(b_sizes), len(a_sizes), n, P), counts) if with_count else None

        def grow(name, top, count, new, new_count, out_top, out_count):
            """One step of the running window: add the row/column ``new`` (with its counts)."""
            torch.maximum(top, new, out=out_top)
            if not with_count:
                return
            kept = ws(name + "_kept", top.shape, torch.bool)
            added = ws(name + "_added", top.shape, torch.bool)
            torch.eq(top, out_top, out=kept)
            torch.eq(new, out_top, out=added)
            grown = ws(name + "_grown", top.shape, counts)
            torch.mul(count, kept.view(torch.int8), out=grown)
            if new_count is None:
                torch.add(grown, added.view(torch.int8), out=out_count)
            else:
                torch.mul(new_count, added.view(torch.int8), out=out_count)
                out_count += grown

        ones = ws("ones", (n, span), counts)
        ones.fill_(1)
        top, count = flat[:, :span], ones
        for a in range(1, a_sizes[-1] + 1):
            slot = a - a_sizes[0]
            out_top = rows_top[slot] if slot >= 0 else ws(f"x_top{a % 2}", (n, span), height)
            out_count = None
            if with_count:
                out_count = rows_count[slot] if slot >= 0 else ws(f"x_count{a % 2}", (n, span), counts)
            if a == 1:
                out_top.copy_(top)
                if with_count:
                    out_count.fill_(1)
            else:
                grow("x", top, count, flat[:, (a - 1) * self.W : (a - 1) * self.W + span], None, out_top, out_count)
            top, count = out_top, out_count
        top = rows_top[..., :P]
        count = rows_count[..., :P] if with_count else None
        for b in range(1, b_sizes[-1] + 1):
            slot = b - b_sizes[0]
            shape = (len(a_sizes), n, P)
            out_top = window_max[slot] if slot >= 0 else ws(f"y_top{b % 2}", shape, height)
            out_count = None
            if with_count:
                out_count = window_count[slot] if slot >= 0 else ws(f"y_count{b % 2}", shape, counts)
            if b == 1:
                out_top.copy_(top)
                if with_count:
                    out_count.copy_(count)
            else:
                new_count = rows_count[..., b - 1 : b - 1 + P] if with_count else None
                grow("y", top, count, rows_top[..., b - 1 : b - 1 + P], new_count, out_top, out_count)
            top, count = out_top, out_count
        return window_max, window_count

    def _corner_count(self, ws, flat, z, select, n, P) -> torch.Tensor:
        """How many of the footprint's 4 corner cells are at the resting height, (n, O, P): the
        far corners' cells are ``flat`` shifted by the footprint's lx - 1 rows, ly - 1 columns,
        or both, copied for every footprint size, then picked per (env, orientation)."""
        na, nb = len(self.a_sizes), len(self.b_sizes)
        key = ("corner_shifts", str(flat.device))
        if key not in self._tables:
            a_shifts = [(a - 1) * self.W for a in self.a_sizes]
            b_shifts = [b - 1 for b in self.b_sizes]
            shifts = a_shifts + b_shifts + [sa + sb for sb in b_shifts for sa in a_shifts]
            self._tables[key] = (shifts, torch.tensor(shifts, device=flat.device))
        shifts, shift_index = self._tables[key]
        stack = ws("corner_windows", (len(shifts), n, P), flat.dtype)
        if n <= SMALL_BATCH:  # one op (per-op cost dominates a small batch)
            torch.index_select(flat.unfold(1, P, 1).transpose(0, 1), 0, shift_index, out=stack)
        else:  # plane by plane: each a copy of contiguous rows, faster per cell
            for plane, shift in enumerate(shifts):
                stack[plane].copy_(flat[:, shift : shift + P])
        corners = ws("corners", z.shape, self.count_dtype)
        at_z = ws("at_z", z.shape, torch.bool)
        torch.eq(flat[:, :P].unsqueeze(1), z, out=at_z)
        corners.copy_(at_z.view(torch.int8))
        for name, planes in (("a", stack[:na]), ("b", stack[na : na + nb]), ("ab", stack[na + nb :])):
            torch.eq(select("corner_" + name, planes, name), z, out=at_z)
            corners += at_z.view(torch.int8)
        return corners

    def _centre_min(self, ws, flat: torch.Tensor, n: int, P: int) -> torch.Tensor:
        """Per footprint (plane b-major then a): the min height over the cells whose square
        contains the centre of the base (1x1, 2x1, 1x2 or 2x2 blocks), (B*A, n, P)."""
        W = self.W
        length = flat.shape[1]
        pair_x = torch.minimum(flat[:, : length - W], flat[:, W:])
        pooled = {
            (1, 1): flat,
            (2, 1): pair_x,
            (1, 2): torch.minimum(flat[:, :-1], flat[:, 1:]),
            (2, 2): torch.minimum(pair_x[:, :-1], pair_x[:, 1:]),
        }
        stack = ws("centre_stack", (len(self.b_sizes) * len(self.a_sizes), n, P), flat.dtype)
        plane = 0
        for b in self.b_sizes:
            for a in self.a_sizes:
                start = ((a - 1) // 2) * W + (b - 1) // 2
                stack[plane].copy_(pooled[(2 - a % 2, 2 - b % 2)][:, start : start + P])
                plane += 1
        return stack

    def _support_min_weight(self, flat: torch.Tensor, weight_map: torch.Tensor, n: int, P: int):
        """Per footprint (plane b-major then a): the lightest top box among the cells at the
        window max (floor cells weigh +inf), (B*A, n, P). Used by the load-order rule only."""
        W = self.W
        inf = torch.tensor(float("inf"), device=flat.device)
        weights = torch.full(flat.shape, float("inf"), device=flat.device)
        weights[:, :P] = torch.where(flat[:, :P] == 0, inf, weight_map.reshape(n, P).float())
        span = P + self.b_sizes[-1] - 1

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
                shift = (a - 1) * W
                top, light = combine(top, light, flat[:, shift : shift + span], weights[:, shift : shift + span])
            if a in self.a_sizes:
                row_top.append(top)
                row_light.append(light)
        rows_top, rows_light = torch.stack(row_top), torch.stack(row_light)
        result = []
        top, light = rows_top[..., :P], rows_light[..., :P]
        for b in range(1, self.b_sizes[-1] + 1):
            if b > 1:
                top, light = combine(
                    top, light, rows_top[..., b - 1 : b - 1 + P], rows_light[..., b - 1 : b - 1 + P]
                )
            if b in self.b_sizes:
                result.append(light)
        return torch.stack(result)


class _Workspace:
    """Named buffers reused across calls of the same batch size."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.buffers: dict[str, torch.Tensor] = {}

    def __call__(self, name: str, shape: tuple, dtype: torch.dtype) -> torch.Tensor:
        buffer = self.buffers.get(name)
        if buffer is None or buffer.shape != shape or buffer.dtype != dtype:
            # a normal tensor even when first needed in inference mode: it is written in place
            # by later calls, in or out of inference mode
            with torch.inference_mode(False):
                buffer = torch.empty(shape, dtype=dtype, device=self.device)
            self.buffers[name] = buffer
        return buffer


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
    return torch.maximum(height_map, footprint_mask(height_map.shape, x, y, lx, ly) * top.view(-1, 1, 1))


def footprint_mask(shape: torch.Size, x, y, lx, ly) -> torch.Tensor:
    """(n, L, W) bool: the cells [x, x+lx) x [y, y+ly) of each env."""
    n, L, W = shape
    rows = torch.arange(L, device=x.device)
    cols = torch.arange(W, device=x.device)
    in_x = (rows >= x.view(n, 1)) & (rows < (x + lx).view(n, 1))
    in_y = (cols >= y.view(n, 1)) & (cols < (y + ly).view(n, 1))
    return in_x.unsqueeze(2) & in_y.unsqueeze(1)

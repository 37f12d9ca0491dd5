"""Packing renders: static 3D figures (PNG), step strips and an interactive HTML viewer.

A *packing* is a container size ``(L, W, H)`` and a list of placed boxes
``(x, y, z, lx, ly, lz)`` in placing order (integer grid units; ``(x, y, z)`` is the
front-left-bottom corner, ``lx/ly/lz`` the extents along x/y/z).

Public API
----------
- :func:`draw_packing` -- draw onto a (new or given) matplotlib 3D Axes.
- :func:`render_png` -- write one PNG (``.pdf``/``.svg`` suffixes also work).
- :func:`draw_steps` / :func:`render_steps` -- a strip of panels after selected steps.
- :func:`render_html` -- a self-contained interactive HTML viewer (vanilla JS, no network).
- :func:`render` -- dispatch on the output suffix (``.png`` / ``.html``).
- :func:`render_env` -- render slot ``index`` of a live environment exposing
  ``env.placed_boxes(index)`` and ``env.container``.
- :func:`load_placements` / :func:`load_container` / :func:`validate_placements` -- read and
  check ``placements.jsonl`` and ``summary.json`` (from :mod:`binpack.placements`, the one
  reader of those files, shared with :mod:`binpack.physics`).
- :func:`box_color` -- the deterministic per-box palette shared by PNG and HTML.

CLI::

    python -m binpack.render placements.jsonl --index 0 --out packing.png \
        [--container L W H] [--steps steps.png] [--html packing.html]

A bad file or option ends in a one-line error and exit status 2, as in :mod:`binpack.physics`.

Only the matplotlib object-oriented API is used (``Figure`` + ``FigureCanvasAgg``),
so importing this module never changes the global pyplot backend and needs no screen.

Hidden surfaces: static figures use an orthographic view; boxes are painted back to
front in a topological order of "must be painted before" (projections overlap and one
box is on the camera side of a separating plane). Dense packings often contain cyclic
occlusions (pin-wheels); those are broken by cutting a box of the cycle in half on the
integer grid, so the drawing is exact, and the cut is invisible (only the faces and
edges on the original box surface are drawn). The HTML viewer does the same under its
perspective camera, every frame.
"""

from __future__ import annotations

import argparse
import colorsys
import heapq
import html as _html
import json
import math
import string
import sys
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from binpack.io import check_output_file, write_atomic
from binpack.placements import (
    Box,
    PlacementsFileError,
    DEFAULT_CONTAINER,
    as_container,
    load_container,
    load_placements,
    packing_container,
    validate_placements,
)

# matplotlib is imported lazily (inside the drawing functions), so that the loaders
# and the CLI's error paths stay cheap to import.

__all__ = [
    "DEFAULT_CONTAINER",
    "PlacementsFileError",
    "box_color",
    "validate_placements",
    "draw_packing",
    "render_png",
    "draw_steps",
    "default_steps",
    "render_steps",
    "render_html",
    "render",
    "render_env",
    "load_placements",
    "load_container",
    "main",
]

STATIC_FORMATS = (".png", ".pdf", ".svg")
HTML_FORMATS = (".html", ".htm")

# --------------------------------------------------------------------------- colours

# tab10 first, then the light tab20 companions, then golden-ratio hues.
_BASE_PALETTE = [
    "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
    "#aec7e8", "#ffbb78", "#98df8a", "#ff9896", "#c5b0d5",
    "#c49c94", "#f7b6d2", "#c7c7c7", "#dbdb8d", "#9edae5",
]
_GOLDEN = 0.618033988749895

# Face shading factors (a fixed "light" so the drawing reads as 3D).
_SHADE = {"top": 1.0, "bottom": 0.55, "x": 0.80, "y": 0.66}


def box_color(i: int) -> str:
    """Deterministic colour (hex) of box number ``i`` (0-based placing order)."""
    if i < 0:
        raise ValueError(f"box index must be >= 0, got {i}")
    if i < len(_BASE_PALETTE):
        return _BASE_PALETTE[i]
    from matplotlib.colors import to_hex

    k = i - len(_BASE_PALETTE)
    h = (0.11 + k * _GOLDEN) % 1.0
    s = (0.45, 0.65, 0.55)[k % 3]
    v = (0.92, 0.78, 0.85)[(k // 3) % 3]
    return to_hex(colorsys.hsv_to_rgb(h, s, v))


def _resolve_colors(colors: Any, n: int) -> list[tuple[float, float, float]]:
    from matplotlib.colors import to_rgb

    if colors is None:
        return [to_rgb(box_color(i)) for i in range(n)]
    if isinstance(colors, str) or (
        isinstance(colors, (tuple, list)) and len(colors) in (3, 4)
        and all(isinstance(c, (int, float)) for c in colors)
    ):
        return [to_rgb(colors)] * n  # one colour for every box
    colors = list(colors)
    if len(colors) < n:
        raise ValueError(f"got {len(colors)} colours for {n} boxes")
    return [to_rgb(c) for c in colors[:n]]


def _shade(rgb: Sequence[float], f: float) -> tuple[float, float, float]:
    return tuple(min(1.0, max(0.0, c * f)) for c in rgb)  # type: ignore[return-value]


def _fade(rgb: Sequence[float], amount: float = 0.6) -> tuple[float, float, float]:
    return tuple(c + (1.0 - c) * amount for c in rgb)  # type: ignore[return-value]


# --------------------------------------------------------------------------- geometry

# Faces of a unit box: (axis, side, kind); side 0 = low face, 1 = high face.
_FACES = [(2, 0, "bottom"), (2, 1, "top"), (0, 0, "x"), (0, 1, "x"), (1, 0, "y"), (1, 1, "y")]


def _box_faces(b: Box) -> list[list[tuple[float, float, float]]]:
    x, y, z, lx, ly, lz = b
    lo = (x, y, z)
    hi = (x + lx, y + ly, z + lz)
    faces = []
    for axis, side, _ in _FACES:
        a, c = [k for k in range(3) if k != axis]
        quad = []
        for ua, uc in ((0, 0), (1, 0), (1, 1), (0, 1)):
            p = [0.0, 0.0, 0.0]
            p[axis] = hi[axis] if side else lo[axis]
            p[a] = hi[a] if ua else lo[a]
            p[c] = hi[c] if uc else lo[c]
            quad.append(tuple(p))
        faces.append(quad)
    return faces


def _view_dir(elev: float, azim: float) -> np.ndarray:
    """Unit vector from the scene towards the (orthographic) camera, as in mplot3d."""
    e, a = np.deg2rad(elev), np.deg2rad(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _screen_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    up = np.array([0.0, 0.0, 1.0])
    u = np.cross(up, d)
    if np.linalg.norm(u) < 1e-9:  # looking straight down / up
        u = np.array([1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    return u, v


def _precedence(
    lo: np.ndarray, hi: np.ndarray, d: np.ndarray, rows: np.ndarray | None = None
) -> np.ndarray:
    """``before[a, b]``: piece ``a`` must be painted before piece ``b`` (orthographic
    view towards ``-d``). True when their projections overlap with positive area and
    ``b`` lies on the camera side of an axis-aligned plane separating them. With
    ``rows``, returns ``(before[rows, :], before[:, rows].T)`` only."""
    ra = np.arange(len(lo)) if rows is None else np.asarray(rows)
    la, ha = lo[ra], hi[ra]
    u, v = _screen_basis(d)
    axes2 = np.stack([u, v], axis=1)  # (3, 2): screen image of the unit x/y/z vectors
    # The projection of a box is a zonotope spanned by the same 3 vectors for every
    # box, so its edge normals (the SAT axes) are the normals of those vectors.
    overlap = np.ones((len(ra), len(lo)), dtype=bool)
    for k in range(3):
        a = axes2[k]
        if np.hypot(*a) < 1e-9:
            continue
        nrm = np.array([-a[1], a[0]]) / np.hypot(*a)
        w = np.abs(axes2 @ nrm) / 2.0
        pa, pb = ((la + ha) / 2.0) @ axes2 @ nrm, ((lo + hi) / 2.0) @ axes2 @ nrm
        rad_a, rad_b = (ha - la) @ w, (hi - lo) @ w
        overlap &= np.abs(pa[:, None] - pb[None, :]) < rad_a[:, None] + rad_b[None, :] - 1e-7
    overlap[np.arange(len(ra)), ra] = False
    below = ha[:, None, :] <= lo[None, :, :] + 1e-9  # a under b along axis k
    above = hi[None, :, :] <= la[:, None, :] + 1e-9  # b under a along axis k
    cam = np.where(np.abs(d) < 1e-9, 0, np.sign(d))
    a_first = ((below & (cam > 0)) | (above & (cam < 0))).any(axis=2)
    b_first = ((above & (cam > 0)) | (below & (cam < 0))).any(axis=2)
    separated = (below | above).any(axis=2)
    da, db = ((la + ha) / 2.0) @ d, ((lo + hi) / 2.0) @ d
    by_depth = (da[:, None] < db[None, :]) | (
        (da[:, None] == db[None, :]) & (ra[:, None] < np.arange(len(lo))[None, :])
    )
    # Intersecting pieces (invalid packing) or numerical ties: fall back on depth.
    ambiguous = ~separated | (a_first & b_first)
    fwd = overlap & np.where(ambiguous, by_depth, a_first)
    if rows is None:
        return fwd
    return fwd, overlap & np.where(ambiguous, ~by_depth, b_first)  # bwd[r, b] = before[b, r]


def _paint_order(boxes: Sequence[Box], d: np.ndarray, max_pieces: int = 4000):
    """Back-to-front painter's order for an orthographic view towards ``-d``.

    Returns ``[(box_index, piece)]`` where ``piece`` is ``(lo, hi)`` of a part of the
    box. Boxes are topologically sorted by the "must be painted before" relation;
    when the relation has a cycle (common in dense packings: pin-wheel arrangements
    occlude each other cyclically) the longest box in the cycle is cut in half on the
    integer grid and the sort restarts. Unit cubes on a grid never form cycles, so
    this terminates; ``max_pieces`` only guards against pathological input.
    """
    if not boxes:
        return []
    arr = np.asarray(boxes, dtype=float)
    lo, hi = arr[:, :3].copy(), arr[:, :3] + arr[:, 3:]
    owner = list(range(len(boxes)))
    order: list[int] = []  # pieces already placed; a cut never invalidates them
    before = _precedence(lo, hi, d)
    while True:
        depth = ((lo + hi) / 2.0) @ d
        n = len(lo)
        done = np.zeros(n, dtype=bool)
        done[order] = True
        indeg = before[~done].sum(axis=0)
        heap = [(depth[i], i) for i in range(n) if not done[i] and indeg[i] == 0]
        heapq.heapify(heap)
        while heap:
            _, i = heapq.heappop(heap)
            done[i] = True
            order.append(i)
            for j in np.nonzero(before[i])[0]:
                indeg[j] -= 1
                if indeg[j] == 0 and not done[j]:
                    heapq.heappush(heap, (depth[j], int(j)))
        if len(order) == n:
            return [(owner[i], (lo[i], hi[i])) for i in order]
        # Stalled: find a cycle among the remaining pieces by walking predecessors.
        rest = ~done
        x = int(np.nonzero(rest)[0][0])
        path: dict[int, int] = {}
        while x not in path:
            path[x] = len(path)
            x = int(np.nonzero(before[:, x] & rest)[0][0])
        cycle = [y for y, pos in path.items() if pos >= path[x]]
        ext = hi[cycle] - lo[cycle]
        pick = int(np.argmax(ext.max(axis=1)))
        s, axis = cycle[pick], int(np.argmax(ext[pick]))
        if ext[pick, axis] < 2 - 1e-9 or n >= max_pieces:
            # Cannot split further (overlapping input): accept an imperfect order.
            far = sorted(np.nonzero(rest)[0], key=lambda j: depth[j])
            return [(owner[i], (lo[i], hi[i])) for i in order + [int(j) for j in far]]
        cut = lo[s, axis] + np.floor(ext[pick, axis] / 2.0)
        new_lo, new_hi = lo[s].copy(), hi[s].copy()
        new_lo[axis] = cut
        hi[s, axis] = cut
        lo = np.vstack([lo, new_lo])
        hi = np.vstack([hi, new_hi])
        owner.append(owner[s])
        grown = np.zeros((n + 1, n + 1), dtype=bool)
        grown[:n, :n] = before
        changed = np.array([s, n])
        fwd, bwd = _precedence(lo, hi, d, changed)
        grown[changed, :] = fwd
        grown[:, changed] = bwd.T
        before = grown


def _piece_geometry(box: Box, lo: np.ndarray, hi: np.ndarray, d: np.ndarray):
    """Visible faces and visible edge segments of ``piece`` (lo, hi) of ``box``:
    only faces/edges lying on the original box surface, facing the camera."""
    blo = np.asarray(box[:3], dtype=float)
    bhi = blo + np.asarray(box[3:], dtype=float)

    def on_surface(axis: int, side: int) -> bool:
        return (hi[axis] == bhi[axis]) if side else (lo[axis] == blo[axis])

    def front(axis: int, side: int) -> bool:
        return d[axis] * (1.0 if side else -1.0) > 1e-9

    faces, kinds = [], []
    for axis, side, kind in _FACES:
        if on_surface(axis, side) and front(axis, side):
            a, c = [k for k in range(3) if k != axis]
            quad = []
            for ua, uc in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = [0.0, 0.0, 0.0]
                p[axis] = hi[axis] if side else lo[axis]
                p[a] = hi[a] if ua else lo[a]
                p[c] = hi[c] if uc else lo[c]
                quad.append(tuple(p))
            faces.append(quad)
            kinds.append(kind)
    segments = []
    for axis in range(3):
        a, c = [k for k in range(3) if k != axis]
        for sa in (0, 1):
            for sc in (0, 1):
                if not (on_surface(a, sa) and on_surface(c, sc)):
                    continue
                if not (front(a, sa) or front(c, sc)):
                    continue
                p0 = [0.0, 0.0, 0.0]
                p0[a] = hi[a] if sa else lo[a]
                p0[c] = hi[c] if sc else lo[c]
                p0[axis] = lo[axis]
                p1 = list(p0)
                p1[axis] = hi[axis]
                segments.append([tuple(p0), tuple(p1)])
    return faces, kinds, segments


def _container_walls() -> list[tuple[int, int]]:
    return [(axis, side) for axis in range(3) for side in (0, 1)]


def _container_edges(c: Sequence[int]):
    """12 container edges as (p0, p1, (wall_a, wall_b)) with walls as (axis, side)."""
    L, W, H = c
    size = (L, W, H)
    edges = []
    for axis in range(3):
        a, b = [k for k in range(3) if k != axis]
        for sa in (0, 1):
            for sb in (0, 1):
                p0 = [0.0, 0.0, 0.0]
                p0[a] = size[a] * sa
                p0[b] = size[b] * sb
                p1 = list(p0)
                p1[axis] = size[axis]
                edges.append((p0, p1, ((a, sa), (b, sb))))
    return edges


def _wall_front(axis: int, side: int, d: np.ndarray) -> bool:
    """True if the outside of a container wall faces the camera."""
    normal = 1.0 if side else -1.0
    return d[axis] * normal > 1e-9


def _wall_quad(c: Sequence[int], axis: int, side: int):
    return _box_faces((0, 0, 0, c[0], c[1], c[2]))[
        [(f[0], f[1]) for f in _FACES].index((axis, side))
    ]


# --------------------------------------------------------------------------- matplotlib


def _new_figure(figsize):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _new_axes(figsize=(6.0, 6.0)):
    return _new_figure(figsize).add_subplot(projection="3d")


def draw_packing(
    container: Sequence[int],
    placements: Iterable[Sequence[int]],
    ax=None,
    colors=None,
    highlight=None,
    title: str | None = None,
    *,
    elev: float = 28.0,
    azim: float = -58.0,
    show_axes: bool = False,
    fade_others: bool = True,
    edge_color: str = "#202020",
    edge_width: float = 0.7,
):
    """Draw a packing on a matplotlib 3D Axes and return the Axes.

    ``placements`` are ``(x, y, z, lx, ly, lz)`` boxes in placing order. ``colors``:
    ``None`` (the :func:`box_color` palette), one colour for all, or one per box.
    ``highlight``: a box index or indices drawn with thick edges (other boxes are
    faded when ``fade_others``). A new Figure (Agg canvas) is created when ``ax`` is
    None; a given ``ax`` must be a 3D Axes and is switched to an orthographic view with
    manual z-ordering (the painter's order is computed for ``elev``/``azim``; call
    again rather than ``ax.view_init`` to change the view). Boxes outside the
    container are drawn (the limits grow) -- use :func:`validate_placements` with the
    container to reject them.
    """
    cont = as_container(container)
    boxes = validate_placements(placements)
    n = len(boxes)
    if ax is None:
        ax = _new_axes()
    elif getattr(ax, "name", None) != "3d":
        raise TypeError("draw_packing needs a 3D Axes (projection='3d')")
    if highlight is None:
        hl: set[int] = set()
    elif isinstance(highlight, (int, np.integer)):
        hl = {int(highlight)}
    else:
        hl = {int(h) for h in highlight}
    bad = [h for h in hl if not 0 <= h < n]
    if bad:
        raise ValueError(f"highlight index {bad[0]} out of range for {n} boxes")
    rgb = _resolve_colors(colors, n)

    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    ax.computed_zorder = False
    ax.set_proj_type("ortho")
    ax.view_init(elev=elev, azim=azim)
    d = _view_dir(elev, azim)

    # Container: back walls and hidden edges behind everything, other edges on top.
    front = {w: _wall_front(*w, d) for w in _container_walls()}
    back_quads = [_wall_quad(cont, *w) for w, f in front.items() if not f]
    back_cols = ["#e6e6e6" if w == (2, 0) else "#f4f4f4" for w, f in front.items() if not f]
    if back_quads:
        walls = Poly3DCollection(back_quads, facecolors=back_cols, edgecolors="none",
                                 linewidths=0)
        walls.set_zorder(0)
        ax.add_collection3d(walls)
    pieces = _paint_order(boxes, d)
    top_z = 2 * len(pieces) + 10
    for p0, p1, (wa, wb) in _container_edges(cont):
        hidden = not front[wa] and not front[wb]
        ax.plot(*zip(p0, p1), color="#9a9a9a" if hidden else "#404040",
                lw=0.8 if hidden else 1.1, ls="-", zorder=0.5 if hidden else top_z)

    # Boxes (or parts of boxes, where cyclic occlusion forced a cut) back to front:
    # the visible faces, then the visible edges, of each piece.
    for rank, (i, (plo, phi)) in enumerate(pieces):
        base = rgb[i]
        if hl and fade_others and i not in hl:
            base = _fade(base)
        faces, kinds, segments = _piece_geometry(boxes[i], plo, phi, d)
        if faces:
            fcs = [_shade(base, _SHADE[kind]) for kind in kinds]
            # edges in the face colour hide anti-aliasing seams between pieces
            poly = Poly3DCollection(faces, facecolors=fcs, edgecolors=fcs, linewidths=0.4)
            poly.set_zorder(1 + 2 * rank)
            ax.add_collection3d(poly)
        if segments:
            is_hl = i in hl
            lines = Line3DCollection(
                segments, colors="black" if is_hl else edge_color,
                linewidths=2.2 if is_hl else edge_width,
            )
            lines.set_capstyle("round")
            lines.set_zorder(2 + 2 * rank)
            ax.add_collection3d(lines)

    lim = [max([cont[k]] + [b[k] + b[k + 3] for b in boxes]) for k in range(3)]
    ax.set_xlim(0, lim[0])
    ax.set_ylim(0, lim[1])
    ax.set_zlim(0, lim[2])
    ax.set_box_aspect(tuple(lim))
    _fit_zoom(ax, lim)
    if show_axes:
        ax.set_xlabel("x")
        ax.set_ylabel("y")
        ax.set_zlabel("z")
    else:
        ax.set_axis_off()
    if title:
        ax.set_title(title)
    return ax


def _fit_zoom(ax, lim: Sequence[float], margin: float = 0.96) -> None:
    """Zoom the 3D view so the whole container fills its Axes without being clipped."""
    from mpl_toolkits.mplot3d import proj3d

    c = np.array([[i, j, k] for i in (0, lim[0]) for j in (0, lim[1]) for k in (0, lim[2])],
                 dtype=float)
    xs, ys, _ = proj3d.proj_transform(c[:, 0], c[:, 1], c[:, 2], ax.get_proj())
    disp = ax.transData.transform(np.column_stack([xs, ys]))
    ox, oy = ax.transData.transform([[0.0, 0.0]])[0]
    bb = ax.bbox
    ratios = []
    for avail, need in (
        (bb.x1 - ox, disp[:, 0].max() - ox), (ox - bb.x0, ox - disp[:, 0].min()),
        (bb.y1 - oy, disp[:, 1].max() - oy), (oy - bb.y0, oy - disp[:, 1].min()),
    ):
        if need > 1e-9 and avail > 0:
            ratios.append(avail / need)
    if ratios:
        ax.set_box_aspect(tuple(lim), zoom=margin * min(ratios))


def _save(fig, path: str | Path, dpi: int) -> Path:
    path = Path(path)
    suffix = path.suffix.lower()
    fmt = suffix[1:] if suffix in STATIC_FORMATS else "png"  # no/odd suffix: PNG bytes
    return write_atomic(path, lambda temporary: fig.savefig(temporary, format=fmt, dpi=dpi, bbox_inches="tight",
                                                           pad_inches=0.05, facecolor="white"))


def render_png(
    container: Sequence[int],
    placements: Iterable[Sequence[int]],
    path: str | Path,
    *,
    dpi: int = 150,
    figsize: tuple[float, float] = (6.0, 6.0),
    **kw,
) -> Path:
    """Render one packing to a PNG file (a ``.pdf``/``.svg`` suffix gives that format
    instead); ``kw`` goes to :func:`draw_packing`. Returns the path."""
    ax = draw_packing(container, placements, ax=_new_axes(figsize), **kw)
    return _save(ax.figure, path, dpi)


def render_rgb(
    container: Sequence[int],
    placements: Iterable[Sequence[int]],
    *,
    dpi: int = 100,
    figsize: tuple[float, float] = (4.0, 4.0),
    **kw,
) -> np.ndarray:
    """Render one packing to an (H, W, 3) uint8 array (gymnasium's ``rgb_array``)."""
    ax = draw_packing(container, placements, ax=_new_axes(figsize), **kw)
    fig = ax.figure
    fig.set_dpi(dpi)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


def default_steps(n: int, k: int = 5) -> list[int]:
    """About ``k`` evenly spaced 1-based steps in ``1..n``, including 1 and ``n``."""
    if n <= 0:
        return [0]
    return sorted({int(round(s)) for s in np.linspace(1, n, min(k, n))})


def _panel_label(i: int) -> str:
    letters = string.ascii_lowercase
    return letters[i] if i < 26 else letters[i // 26 - 1] + letters[i % 26]


def draw_steps(
    container: Sequence[int],
    placements: Iterable[Sequence[int]],
    steps: Sequence[int] | None = None,
    cols: int | None = None,
    *,
    panel_size: float = 3.2,
    **kw,
):
    """Figure with one panel per step ``s`` (1-based): the packing after ``s`` boxes,
    box ``s - 1`` highlighted, captioned "(a) Step s". Default steps: about 5 evenly
    spaced ones including the first and the last (:func:`default_steps`); ``cols``
    panels per row (default: all in one row, at most 5). ``title`` becomes the
    figure's suptitle; other ``kw`` go to :func:`draw_packing`."""
    boxes = validate_placements(placements)
    n = len(boxes)
    steps = check_steps(steps, n)
    cols = min(len(steps), 5) if cols is None else int(cols)
    if cols <= 0:
        raise ValueError("cols must be positive")
    rows = math.ceil(len(steps) / cols)
    title = kw.pop("title", None)
    fig = _new_figure((panel_size * cols, panel_size * 1.08 * rows))
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.06, top=1.0, wspace=0.02, hspace=0.1)
    if title:
        fig.suptitle(title, y=1.02)
    colors = kw.pop("colors", None)
    rgb = _resolve_colors(colors, n)
    for j, s in enumerate(steps):
        ax = fig.add_subplot(rows, cols, j + 1, projection="3d")
        draw_packing(container, boxes[:s], ax=ax, colors=rgb[:s],
                     highlight=s - 1 if s > 0 else None, **kw)
        ax.text2D(0.5, -0.01, f"({_panel_label(j)}) Step {s}", transform=ax.transAxes,
                  ha="center", va="top", fontsize=11)
    return fig


def check_steps(steps: Sequence[int] | None, n: int) -> list[int]:
    """The 1-based steps of a strip of a packing of ``n`` boxes (default: :func:`default_steps`);
    a ``ValueError`` for an empty list or a step out of range."""
    steps = default_steps(n) if steps is None else [int(s) for s in steps]
    if not steps:
        raise ValueError("steps must not be empty")
    for s in steps:
        if not (1 <= s <= n or (n == 0 and s == 0)):
            raise ValueError(f"step {s} out of range 1..{n}")
    return steps


def render_steps(
    container: Sequence[int],
    placements: Iterable[Sequence[int]],
    path: str | Path,
    steps: Sequence[int] | None = None,
    cols: int | None = None,
    *,
    dpi: int = 150,
    **kw,
) -> Path:
    """Write a strip of panels (see :func:`draw_steps`) to a PNG file."""
    fig = draw_steps(container, placements, steps=steps, cols=cols, **kw)
    return _save(fig, path, dpi)


# --------------------------------------------------------------------------- HTML

_HTML_TEMPLATE = r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>__TITLE__</title>
<style>
  body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 0; background: #fafafa; color: #222; }
  #wrap { max-width: 980px; margin: 0 auto; padding: 12px; }
  h1 { font-size: 18px; margin: 4px 0 8px; font-weight: 600; }
  canvas { background: #fff; border: 1px solid #ddd; border-radius: 4px; width: 100%; height: 620px; display: block; cursor: grab; touch-action: none; }
  canvas.drag { cursor: grabbing; }
  #controls { display: flex; align-items: center; gap: 10px; margin-top: 8px; flex-wrap: wrap; }
  #step { flex: 1; min-width: 200px; }
  button { font-size: 13px; padding: 3px 9px; }
  #info, #hint { font-size: 13px; color: #444; font-variant-numeric: tabular-nums; }
  #hint { color: #888; margin-top: 4px; }
</style>
</head>
<body>
<div id="wrap">
<h1>__TITLE__</h1>
<canvas id="view"></canvas>
<div id="controls">
  <button id="prev" title="previous step (left arrow)">&#9664;</button>
  <input id="step" type="range" min="0" max="0" value="0" step="1">
  <button id="next" title="next step (right arrow)">&#9654;</button>
  <button id="play">play</button>
  <label><input id="hl" type="checkbox" checked> highlight newest</label>
  <button id="reset">reset view</button>
</div>
<div id="info"></div>
<div id="hint">drag: rotate &middot; wheel: zoom &middot; arrows: step</div>
</div>
<script id="packing-data" type="application/json">__DATA__</script>
<script>
(function () {
  "use strict";
  var DATA = JSON.parse(document.getElementById("packing-data").textContent);
  var C = DATA.container, BOXES = DATA.boxes, COLORS = DATA.colors, N = BOXES.length;
  var canvas = document.getElementById("view"), ctx = canvas.getContext("2d");
  var slider = document.getElementById("step"), info = document.getElementById("info");
  var hlBox = document.getElementById("hl");
  slider.max = String(N); slider.value = String(N);
  var center = [C[0] / 2, C[1] / 2, C[2] / 2];
  var R = 0.5 * Math.sqrt(C[0] * C[0] + C[1] * C[1] + C[2] * C[2]);
  var YAW0 = -58 * Math.PI / 180, PITCH0 = 28 * Math.PI / 180, DIST0 = 3.2 * R;
  var yaw = YAW0, pitch = PITCH0, dist = DIST0;
  var SHADE = {top: 1.0, bottom: 0.55, x: 0.80, y: 0.66};
  var CONT_VOL = C[0] * C[1] * C[2];

  function hexToRgb(h) { return [parseInt(h.substr(1, 2), 16), parseInt(h.substr(3, 2), 16), parseInt(h.substr(5, 2), 16)]; }
  var RGB = COLORS.map(hexToRgb);
  function rgbStr(c, f, fade) {
    var out = c.map(function (v) { v = Math.min(255, v * f); if (fade) v = v + (255 - v) * 0.5; return Math.round(v); });
    return "rgb(" + out.join(",") + ")";
  }
  function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
  function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
  function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
  function norm(a) { var l = Math.sqrt(dot(a, a)); return [a[0] / l, a[1] / l, a[2] / l]; }

  var cam, fwd, right, up, focal, W, H;
  function setupCamera() {
    var dir = [Math.cos(pitch) * Math.cos(yaw), Math.cos(pitch) * Math.sin(yaw), Math.sin(pitch)];
    cam = [center[0] + dist * dir[0], center[1] + dist * dir[1], center[2] + dist * dir[2]];
    fwd = norm(sub(center, cam));
    right = norm(cross(fwd, [0, 0, 1]));
    up = cross(right, fwd);
    focal = 0.5 * Math.min(W, H) * Math.sqrt(DIST0 * DIST0 - R * R) / R;
  }
  function project(p) {
    var v = sub(p, cam), zc = Math.max(dot(v, fwd), 1e-6);
    return [W / 2 + focal * dot(v, right) / zc, H / 2 - focal * dot(v, up) / zc];
  }
  // faces: [axis, side, kind]
  var FACES = [[2, 0, "bottom"], [2, 1, "top"], [0, 0, "x"], [0, 1, "x"], [1, 0, "y"], [1, 1, "y"]];
  function faceQuad(lo, hi, axis, side) {
    var others = [0, 1, 2].filter(function (k) { return k !== axis; }), a = others[0], c = others[1];
    return [[0, 0], [1, 0], [1, 1], [0, 1]].map(function (uv) {
      var p = [0, 0, 0];
      p[axis] = side ? hi[axis] : lo[axis];
      p[a] = uv[0] ? hi[a] : lo[a];
      p[c] = uv[1] ? hi[c] : lo[c];
      return p;
    });
  }
  function faceVisible(lo, hi, axis, side) { return side ? cam[axis] > hi[axis] : cam[axis] < lo[axis]; }
  function hull(pts) {
    pts = pts.slice().sort(function (a, b) { return a[0] - b[0] || a[1] - b[1]; });
    function cr(o, a, b) { return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]); }
    var lower = [], upper = [], i;
    for (i = 0; i < pts.length; i++) { while (lower.length >= 2 && cr(lower[lower.length - 2], lower[lower.length - 1], pts[i]) <= 0) lower.pop(); lower.push(pts[i]); }
    for (i = pts.length - 1; i >= 0; i--) { while (upper.length >= 2 && cr(upper[upper.length - 2], upper[upper.length - 1], pts[i]) <= 0) upper.pop(); upper.push(pts[i]); }
    upper.pop(); lower.pop();
    return lower.concat(upper);
  }
  function hullsOverlap(h1, h2) {
    var polys = [h1, h2];
    for (var q = 0; q < 2; q++) {
      var h = polys[q];
      for (var i = 0; i < h.length; i++) {
        var a = h[i], b = h[(i + 1) % h.length], ax = -(b[1] - a[1]), ay = b[0] - a[0];
        var l = Math.sqrt(ax * ax + ay * ay); if (l < 1e-12) continue; ax /= l; ay /= l;
        var min1 = Infinity, max1 = -Infinity, min2 = Infinity, max2 = -Infinity, j, t;
        for (j = 0; j < h1.length; j++) { t = h1[j][0] * ax + h1[j][1] * ay; if (t < min1) min1 = t; if (t > max1) max1 = t; }
        for (j = 0; j < h2.length; j++) { t = h2[j][0] * ax + h2[j][1] * ay; if (t < min2) min2 = t; if (t > max2) max2 = t; }
        if (max1 <= min2 + 1e-6 || max2 <= min1 + 1e-6) return false;
      }
    }
    return true;
  }
  // Painter's order: topological sort of "must be painted before" between box
  // pieces; cyclic occlusion is broken by cutting the longest piece of the cycle in
  // half on the integer grid (unit cubes never form cycles, so this terminates).
  function makePiece(b, lo, hi) {
    var pts = [];
    for (var c = 0; c < 8; c++) pts.push(project([c & 1 ? hi[0] : lo[0], c & 2 ? hi[1] : lo[1], c & 4 ? hi[2] : lo[2]]));
    var xs = pts.map(function (p) { return p[0]; }), ys = pts.map(function (p) { return p[1]; });
    var dv = sub([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2], cam);
    return {b: b, lo: lo, hi: hi, hull: hull(pts), x0: Math.min.apply(null, xs), x1: Math.max.apply(null, xs),
            y0: Math.min.apply(null, ys), y1: Math.max.apply(null, ys), dist: dot(dv, dv)};
  }
  function before(A, B) {  // true if A must be painted before B
    if (A.x1 <= B.x0 + 1e-6 || B.x1 <= A.x0 + 1e-6 || A.y1 <= B.y0 + 1e-6 || B.y1 <= A.y0 + 1e-6) return false;
    if (!hullsOverlap(A.hull, B.hull)) return false;
    for (var ax = 0; ax < 3; ax++) {
      if (A.hi[ax] <= B.lo[ax]) return cam[ax] > (A.hi[ax] + B.lo[ax]) / 2;
      if (B.hi[ax] <= A.lo[ax]) return cam[ax] < (B.hi[ax] + A.lo[ax]) / 2;
    }
    return A.dist > B.dist;  // intersecting boxes (invalid packing): farther first
  }
  function drawOrder(k) {
    var P = [], rel = [], i, j;
    for (i = 0; i < k; i++) {
      var bx = BOXES[i];
      P.push(makePiece(i, [bx[0], bx[1], bx[2]], [bx[0] + bx[3], bx[1] + bx[4], bx[2] + bx[5]]));
    }
    function relRow(i) { var row = []; for (var j = 0; j < P.length; j++) row.push(i !== j && before(P[i], P[j])); return row; }
    for (i = 0; i < P.length; i++) rel.push(relRow(i));
    var order = [], done = [];
    for (i = 0; i < P.length; i++) done.push(false);
    for (;;) {
      var n = P.length, indeg = [];
      for (j = 0; j < n; j++) indeg.push(0);
      for (i = 0; i < n; i++) if (!done[i]) for (j = 0; j < n; j++) if (rel[i][j]) indeg[j]++;
      for (;;) {
        var best = -1;
        for (i = 0; i < n; i++) if (!done[i] && indeg[i] === 0 && (best < 0 || P[i].dist > P[best].dist)) best = i;
        if (best < 0) break;
        done[best] = true; order.push(best);
        for (j = 0; j < n; j++) if (rel[best][j]) indeg[j]--;
      }
      if (order.length === n) break;
      // stalled: walk predecessors among the remaining pieces until one repeats
      var x = done.indexOf(false), seen = {}, walk = [];
      while (seen[x] === undefined) {
        seen[x] = walk.length; walk.push(x);
        for (i = 0; i < n; i++) if (!done[i] && rel[i][x]) break;
        x = i;
      }
      var cyc = walk.slice(seen[x]), s = -1, axis = 0, len = 0;
      for (i = 0; i < cyc.length; i++) for (var a = 0; a < 3; a++) {
        var e = P[cyc[i]].hi[a] - P[cyc[i]].lo[a];
        if (e > len) { len = e; s = cyc[i]; axis = a; }
      }
      if (len < 2 || n > 3000) {  // cannot cut further: finish by distance
        var rest = [];
        for (i = 0; i < n; i++) if (!done[i]) rest.push(i);
        rest.sort(function (p, q) { return P[q].dist - P[p].dist; });
        order = order.concat(rest);
        break;
      }
      var cut = P[s].lo[axis] + Math.floor(len / 2);
      var hiA = P[s].hi.slice(), loB = P[s].lo.slice();
      hiA[axis] = cut; loB[axis] = cut;
      var oldHi = P[s].hi;
      P[s] = makePiece(P[s].b, P[s].lo, hiA);
      P.push(makePiece(P[s].b, loB, oldHi));
      done.push(false);
      for (i = 0; i < n; i++) rel[i].push(false);
      rel.push([]);
      rel[s] = relRow(s); rel[n] = relRow(n);
      for (i = 0; i < n + 1; i++) { rel[i][s] = i !== s && before(P[i], P[s]); rel[i][n] = i !== n && before(P[i], P[n]); }
    }
    return order.map(function (i) { return P[i]; });
  }
  function poly(pts2, fill, stroke, lw) {
    ctx.beginPath(); ctx.moveTo(pts2[0][0], pts2[0][1]);
    for (var i = 1; i < pts2.length; i++) ctx.lineTo(pts2[i][0], pts2[i][1]);
    ctx.closePath();
    if (fill) { ctx.fillStyle = fill; ctx.fill(); }
    if (stroke) { ctx.strokeStyle = stroke; ctx.lineWidth = lw; ctx.stroke(); }
  }
  function line(p, q, color, lw) {
    var a = project(p), b = project(q);
    ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]);
    ctx.strokeStyle = color; ctx.lineWidth = lw; ctx.stroke();
  }
  function containerEdges() {
    var out = [];
    for (var axis = 0; axis < 3; axis++) {
      var o = [0, 1, 2].filter(function (k) { return k !== axis; });
      for (var sa = 0; sa < 2; sa++) for (var sb = 0; sb < 2; sb++) {
        var p0 = [0, 0, 0]; p0[o[0]] = C[o[0]] * sa; p0[o[1]] = C[o[1]] * sb;
        var p1 = p0.slice(); p1[axis] = C[axis];
        out.push([p0, p1, [[o[0], sa], [o[1], sb]]]);
      }
    }
    return out;
  }
  var EDGES = containerEdges(), CLO = [0, 0, 0];
  function wallFront(axis, side) { return side ? cam[axis] > C[axis] : cam[axis] < 0; }
  function draw() {
    var dpr = window.devicePixelRatio || 1, rect = canvas.getBoundingClientRect();
    W = rect.width; H = rect.height;
    canvas.width = Math.round(W * dpr); canvas.height = Math.round(H * dpr);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, W, H); ctx.lineJoin = "round"; ctx.lineCap = "round";
    setupCamera();
    var k = parseInt(slider.value, 10), i, f;
    // back walls of the container (seen from inside)
    for (f = 0; f < FACES.length; f++) {
      var ax_ = FACES[f][0], sd = FACES[f][1];
      if (!wallFront(ax_, sd)) poly(faceQuad(CLO, C, ax_, sd).map(project), (ax_ === 2 && sd === 0) ? "#e6e6e6" : "#f4f4f4", null, 0);
    }
    for (i = 0; i < EDGES.length; i++) {
      var e = EDGES[i];
      if (!wallFront(e[2][0][0], e[2][0][1]) && !wallFront(e[2][1][0], e[2][1][1])) line(e[0], e[1], "#9a9a9a", 1);
    }
    var order = drawOrder(k), hl = hlBox.checked && k > 0 ? k - 1 : -1, vol = 0;
    for (var r = 0; r < order.length; r++) {
      var pc = order[r], bi = pc.b, bx = BOXES[bi];
      var blo = [bx[0], bx[1], bx[2]], bhi = [bx[0] + bx[3], bx[1] + bx[4], bx[2] + bx[5]];
      var onSurf = function (a, sd) { return sd ? pc.hi[a] === bhi[a] : pc.lo[a] === blo[a]; };
      var vis = function (a, sd) { return faceVisible(blo, bhi, a, sd); };
      var fade = hl >= 0 && bi !== hl;
      for (f = 0; f < FACES.length; f++) {
        var F = FACES[f];
        if (!onSurf(F[0], F[1]) || !vis(F[0], F[1])) continue;
        var col = rgbStr(RGB[bi], SHADE[F[2]], fade);
        poly(faceQuad(pc.lo, pc.hi, F[0], F[1]).map(project), col, col, 0.6);
      }
      for (var ea = 0; ea < 3; ea++) {
        var oth = [0, 1, 2].filter(function (q) { return q !== ea; });
        for (var sa = 0; sa < 2; sa++) for (var sc = 0; sc < 2; sc++) {
          if (!onSurf(oth[0], sa) || !onSurf(oth[1], sc)) continue;
          if (!vis(oth[0], sa) && !vis(oth[1], sc)) continue;
          var p0 = [0, 0, 0];
          p0[oth[0]] = sa ? pc.hi[oth[0]] : pc.lo[oth[0]];
          p0[oth[1]] = sc ? pc.hi[oth[1]] : pc.lo[oth[1]];
          p0[ea] = pc.lo[ea];
          var p1 = p0.slice(); p1[ea] = pc.hi[ea];
          line(p0, p1, bi === hl ? "#000" : "#202020", bi === hl ? 2.5 : 0.8);
        }
      }
    }
    for (i = 0; i < EDGES.length; i++) {
      var e2 = EDGES[i];
      if (wallFront(e2[2][0][0], e2[2][0][1]) || wallFront(e2[2][1][0], e2[2][1][1])) line(e2[0], e2[1], "#404040", 1.4);
    }
    for (i = 0; i < k; i++) vol += BOXES[i][3] * BOXES[i][4] * BOXES[i][5];
    var txt = "Step " + k + " / " + N + " \u00b7 utilization " + (100 * vol / CONT_VOL).toFixed(1) + "%";
    if (k > 0) { var b = BOXES[k - 1]; txt += " \u00b7 box " + k + ": at (" + b.slice(0, 3).join(", ") + ") size " + b.slice(3).join("\u00d7"); }
    txt += " \u00b7 container " + C.join("\u00d7");
    info.textContent = txt;
  }
  var dragging = false, lastX = 0, lastY = 0;
  canvas.addEventListener("pointerdown", function (ev) { dragging = true; lastX = ev.clientX; lastY = ev.clientY; canvas.classList.add("drag"); canvas.setPointerCapture(ev.pointerId); });
  canvas.addEventListener("pointermove", function (ev) {
    if (!dragging) return;
    yaw -= (ev.clientX - lastX) * 0.01;
    pitch = Math.max(-1.5, Math.min(1.5, pitch + (ev.clientY - lastY) * 0.01));
    lastX = ev.clientX; lastY = ev.clientY; draw();
  });
  function endDrag() { dragging = false; canvas.classList.remove("drag"); }
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("wheel", function (ev) {
    ev.preventDefault();
    dist = Math.max(1.3 * R, Math.min(12 * R, dist * Math.exp(ev.deltaY * 0.001)));
    draw();
  }, {passive: false});
  function setStep(k) { slider.value = String(Math.max(0, Math.min(N, k))); draw(); }
  slider.addEventListener("input", draw);
  hlBox.addEventListener("change", draw);
  document.getElementById("prev").addEventListener("click", function () { setStep(parseInt(slider.value, 10) - 1); });
  document.getElementById("next").addEventListener("click", function () { setStep(parseInt(slider.value, 10) + 1); });
  document.getElementById("reset").addEventListener("click", function () { yaw = YAW0; pitch = PITCH0; dist = DIST0; draw(); });
  var timer = null, playBtn = document.getElementById("play");
  playBtn.addEventListener("click", function () {
    if (timer) { clearInterval(timer); timer = null; playBtn.textContent = "play"; return; }
    if (parseInt(slider.value, 10) >= N) setStep(0);
    playBtn.textContent = "pause";
    timer = setInterval(function () {
      var k = parseInt(slider.value, 10);
      if (k >= N) { clearInterval(timer); timer = null; playBtn.textContent = "play"; return; }
      setStep(k + 1);
    }, 400);
  });
  document.addEventListener("keydown", function (ev) {
    if (ev.key === "ArrowLeft") setStep(parseInt(slider.value, 10) - 1);
    else if (ev.key === "ArrowRight") setStep(parseInt(slider.value, 10) + 1);
  });
  window.addEventListener("resize", draw);
  // small hook for scripted checks / embedding pages
  window.binpackViewer = {
    draw: draw, drawOrder: drawOrder, project: project,
    camera: function () { return {pos: cam, fwd: fwd, right: right, up: up, focal: focal, W: W, H: H}; },
    setView: function (y, p, d) { yaw = y; pitch = p; if (d) dist = d; draw(); },
    setStep: setStep
  };
  draw();
})();
</script>
</body>
</html>
"""


def _json_for_script(obj: Any) -> str:
    """JSON safe to embed inside a <script> element."""
    s = json.dumps(obj, separators=(",", ":"))
    return s.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def render_html(
    container: Sequence[int],
    placements: Iterable[Sequence[int]],
    path: str | Path,
    title: str | None = None,
    colors=None,
) -> Path:
    """Write a self-contained interactive HTML viewer (no network access needed).

    The packing is embedded as JSON in ``<script id="packing-data"
    type="application/json">`` as ``{"container", "boxes", "colors", "title"}``.
    """
    cont = as_container(container)
    boxes = validate_placements(placements)
    rgb = _resolve_colors(colors, len(boxes))
    from matplotlib.colors import to_hex

    title = title or f"Packing: {len(boxes)} boxes in {cont[0]}x{cont[1]}x{cont[2]}"
    data = {
        "container": list(cont),
        "boxes": [list(b) for b in boxes],
        "colors": [to_hex(c) for c in rgb],
        "title": title,
    }
    page = _HTML_TEMPLATE.replace("__DATA__", _json_for_script(data)).replace(
        "__TITLE__", _html.escape(title)
    )
    return write_atomic(path, page)


# --------------------------------------------------------------------------- dispatch


def render(
    container: Sequence[int], placements: Iterable[Sequence[int]], path: str | Path, **kw
) -> Path:
    """Render to ``path``; the format follows its suffix: ``.html``/``.htm`` gives the
    interactive viewer, ``.png`` (or ``.pdf``/``.svg``) a static figure."""
    suffix = Path(path).suffix.lower()
    if suffix in STATIC_FORMATS:
        return render_png(container, placements, path, **kw)
    if suffix in HTML_FORMATS:
        allowed = {k: v for k, v in kw.items() if k in ("title", "colors")}
        return render_html(container, placements, path, **allowed)
    raise ValueError(f"unsupported output format {suffix or '(none)'!r} for {path}; "
                     f"use one of {', '.join(STATIC_FORMATS + HTML_FORMATS)}")


def render_env(env, index: int = 0, path: str | Path = "packing.png", **kw) -> Path:
    """Render the current packing of slot ``index`` of a live environment.

    Uses ``env.placed_boxes(index)`` (list of ``[x, y, z, lx, ly, lz]``) and
    ``env.container`` (``(L, W, H)``); tensors/numpy values are accepted. The format
    follows the suffix of ``path`` (``.png``/``.html``); ``kw`` goes to the renderer.
    """
    container = as_container([int(v) for v in env.container])
    boxes = [[int(v) for v in b] for b in env.placed_boxes(index)]
    return render(container, boxes, path, **kw)


# --------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m binpack.render",
        description="Render one packing from a placements.jsonl file.",
    )
    p.add_argument("jsonl", help="placements.jsonl written by an evaluation")
    p.add_argument("--index", type=int, default=0, help="record 'index' to render (default 0)")
    p.add_argument("--out", required=True, help="output file; format from suffix (.png, .html)")
    p.add_argument("--container", type=int, nargs=3, metavar=("L", "W", "H"), default=None,
                   help="container size (default: summary.json's beside the jsonl, which it must "
                   "match, else 10 10 10)")
    p.add_argument("--steps", default=None, help="also write a step-strip PNG here")
    p.add_argument("--step-list", type=int, nargs="+", default=None, metavar="S",
                   help="1-based steps for --steps (default: ~5 evenly spaced)")
    p.add_argument("--html", default=None, help="also write an interactive HTML viewer here")
    p.add_argument("--title", default=None, help="figure / page title")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.step_list is not None and args.steps is None:
            raise ValueError("--step-list chooses the panels of --steps: give --steps too")
        for opt, value, allowed in (("--out", args.out, STATIC_FORMATS + HTML_FORMATS),
                                    ("--steps", args.steps, STATIC_FORMATS),
                                    ("--html", args.html, HTML_FORMATS)):
            if value is not None and Path(value).suffix.lower() not in allowed:
                raise ValueError(f"{opt} {value}: unsupported suffix; use one of "
                                 f"{', '.join(allowed)}")
            if value is not None:
                check_output_file(value, opt)  # before anything is written
        container = packing_container(args.jsonl, args.container)
        _, boxes = load_placements(args.jsonl, args.index, container)
        if args.steps:
            check_steps(args.step_list, len(boxes))  # before anything is written
        title = args.title
        written = [render(container, boxes, args.out, title=title)]
        if args.steps:
            written.append(render_steps(container, boxes, args.steps, steps=args.step_list,
                                        title=title))
        if args.html:
            written.append(render_html(container, boxes, args.html, title=title))
    except (OSError, ValueError) as e:  # bad files and options; anything else is a bug
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        print(f"binpack.render: error: {msg}", file=sys.stderr)
        return 2
    for w in written:
        print(w)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

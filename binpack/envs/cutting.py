"""Cut a full container into boxes: the CUT-1 / CUT-2 item generators (Zhao et al., AAAI 2021).

A container is split recursively until every piece has all sides in ``[min_side, max_side]``:
any piece with a side above ``max_side`` is split along such an axis (chosen at random) at a
random position that leaves both parts at least ``min_side`` long. The pieces tile the
container exactly, so a perfect packing of the sequence exists (its volume is the container's).
A ``max_side`` at or above a container side leaves that side uncut (so with ``max_side`` at least
every side the one piece is the whole container): no piece is ever larger than the container.

Two orders are defined over the same pieces:

* ``"z"`` (CUT-1): sorted by the z of the front-left-bottom corner, bottom-up; ties in random
  order. The first items always tile the floor.
* ``"stack"`` (CUT-2): stacking-dependency order: each next piece is drawn at random among
  those whose whole footprint already rests on the floor or on emitted pieces, exactly at the
  piece's bottom z.

Example:
    >>> import numpy as np
    >>> pieces = cut_container((10, 10, 10), np.random.default_rng(0))
    >>> int((pieces[:, 3] * pieces[:, 4] * pieces[:, 5]).sum())
    1000
    >>> order = order_pieces(pieces, "stack", np.random.default_rng(0))
    >>> sorted(order.tolist()) == list(range(len(pieces)))
    True
"""

from __future__ import annotations

import numbers

import numpy as np

CUT_ORDERS = ("z", "stack")


def check_cut_params(container: tuple[int, int, int], min_side: int, max_side: int) -> None:
    """Raise ``ValueError`` when the container cannot be cut into pieces with sides in range."""
    for name, value in (("min_side", min_side), ("max_side", max_side)):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise ValueError(f"{name} must be an int, got {value!r}")
    container = tuple(container)
    if len(container) != 3 or not all(
        isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_)) and v > 0 for v in container
    ):
        raise ValueError(f"container must be three positive ints (L, W, H), got {container!r}")
    if min_side < 1 or max_side < min_side:
        raise ValueError(f"cut sides must satisfy 1 <= min_side <= max_side, got [{min_side}, {max_side}]")
    if max_side + 1 < 2 * min_side:
        raise ValueError(
            f"cut sides [{min_side}, {max_side}] cannot be reached by halving: a side of "
            f"{max_side + 1} splits into parts shorter than {min_side}; need max_side >= 2*min_side - 1"
        )
    if min(container) < min_side:
        raise ValueError(f"container {tuple(container)} has a side shorter than min_side={min_side}")


def cut_container(
    container: tuple[int, int, int], rng: np.random.Generator, min_side: int = 2, max_side: int = 5
) -> np.ndarray:
    """Cut ``container`` into pieces; returns an int64 array of rows (x, y, z, lx, ly, lz)."""
    check_cut_params(container, min_side, max_side)
    pending = [(0, 0, 0, *container)]
    pieces = []
    while pending:
        piece = pending.pop()
        sizes = piece[3:]
        too_long = [axis for axis in range(3) if sizes[axis] > max_side]
        if not too_long:
            pieces.append(piece)
            continue
        axis = too_long[int(rng.integers(len(too_long)))]
        cut = int(rng.integers(min_side, sizes[axis] - min_side + 1))
        first, second = list(piece), list(piece)
        first[3 + axis] = cut
        second[axis] += cut
        second[3 + axis] = sizes[axis] - cut
        pending.extend([tuple(second), tuple(first)])
    return np.asarray(pieces, dtype=np.int64)


def order_pieces(pieces: np.ndarray, order: str, rng: np.random.Generator) -> np.ndarray:
    """Return the emission order (a permutation of row indices) of ``pieces``."""
    if order == "z":
        shuffled = rng.permutation(len(pieces))
        return shuffled[np.argsort(pieces[shuffled, 2], kind="stable")]
    if order == "stack":
        return _stacking_order(pieces, rng)
    raise ValueError(f"unknown cut order {order!r}; expected one of {CUT_ORDERS}")


def _stacking_order(pieces: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    x, y, z, lx, ly, lz = pieces.T
    overlap_x = (x[:, None] < (x + lx)[None, :]) & (x[None, :] < (x + lx)[:, None])
    overlap_y = (y[:, None] < (y + ly)[None, :]) & (y[None, :] < (y + ly)[:, None])
    # below[i, j]: piece j lies directly under piece i (its top touches i's bottom)
    below = overlap_x & overlap_y & ((z + lz)[None, :] == z[:, None])
    waiting = below.sum(1)
    emitted = np.zeros(len(pieces), dtype=bool)
    order = []
    for _ in range(len(pieces)):
        ready = np.flatnonzero((waiting == 0) & ~emitted)
        pick = int(ready[rng.integers(len(ready))])
        emitted[pick] = True
        waiting -= below[:, pick]
        order.append(pick)
    return np.asarray(order, dtype=np.int64)


def cut_sequence(
    container: tuple[int, int, int],
    order: str,
    rng: np.random.Generator,
    min_side: int = 2,
    max_side: int = 5,
) -> np.ndarray:
    """One CUT sequence: the pieces' (x, y, z, lx, ly, lz) rows in emission order."""
    pieces = cut_container(container, rng, min_side, max_side)
    return pieces[order_pieces(pieces, order, rng)]

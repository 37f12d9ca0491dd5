"""Placements files: the one reader and validator of ``placements.jsonl``, for the render and the
physics check.

A *packing* is a container ``(L, W, H)`` and a list of placed boxes ``(x, y, z, lx, ly, lz)`` in
placing order, in integer grid units (``(x, y, z)`` the front-left-bottom corner, ``lx/ly/lz``
the oriented sizes along x/y/z). A placements file (written by :mod:`binpack.evaluate`) holds
one JSON object per line::

    {"index": 0, "items": [[l, w, h], ...], "placements": [[x, y, z, lx, ly, lz], ...],
     "utilization": 0.71, "num_items": 21}

``index`` (default: the record number; no two records may share one) and ``items`` (the
sequence played: box ``k`` is item ``k`` turned, and items after the last box were left
unplaced) are optional, and so are ``masses`` (kg per box) and ``weights`` (the env's item
weights, one per item, any unit: what ``binpack.evaluate`` writes when the items have weights);
:mod:`binpack.physics` reads both.
Blank lines are skipped; other keys are ignored. ``summary.json`` beside the file names the
container (``{"env": {"container": ...}}``; :func:`load_container`, and
:func:`packing_container` for a command line's ``--container``).

* :func:`validate_placements` -- the check of one packing (ints, positive sizes, inside the
  container; optionally item rotations and overlaps);
* :func:`read_placements` -- every record of a file, validated, item rotations and overlaps
  included;
* :func:`load_placements` -- one record by its index, validated the same way (the other
  records' indices are read too, so that a duplicate index is refused);
* :class:`PlacementsFileError` -- a malformed file, naming the file and line.

Example:
    >>> import json, tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "placements.jsonl"
    >>> _ = path.write_text(json.dumps({"index": 3, "items": [[2, 3, 4], [5, 5, 5]],
    ...                                 "placements": [[0, 0, 0, 3, 2, 4]]}) + "\\n")
    >>> load_placements(path, 3, container=(10, 10, 10))
    ([[2, 3, 4], [5, 5, 5]], [[0, 0, 0, 3, 2, 4]])
    >>> [record["index"] for record in read_placements(path, (10, 10, 10))]
    [3]
    >>> validate_placements([[8, 0, 0, 3, 1, 1]], (10, 10, 10))
    Traceback (most recent call last):
    ...
    ValueError: box 0 [8, 0, 0, 3, 1, 1] lies outside the container [10, 10, 10]
"""

from __future__ import annotations

import json
import logging
import math
import os
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

log = logging.getLogger(__name__)

Box = tuple[int, int, int, int, int, int]
DEFAULT_CONTAINER: tuple[int, int, int] = (10, 10, 10)  # the benchmark's

__all__ = [
    "Box",
    "DEFAULT_CONTAINER",
    "PlacementsFileError",
    "as_container",
    "as_int",
    "load_container",
    "load_placements",
    "packing_container",
    "read_placements",
    "validate_placements",
]


class PlacementsFileError(ValueError):
    """A placements file (or its ``summary.json``) is malformed, lacks an index, or holds a
    packing that fails :func:`validate_placements`."""


def as_int(value: Any, what: str) -> int:
    """``value`` as an int: ints and integer-valued floats (``2.0``), not bools, strings or ``2.5``."""
    if isinstance(value, (bool, np.bool_, str, bytes)):  # float() would read True, "2" and b"2"
        raise ValueError(f"{what}: expected an integer, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected an integer, got {value!r}") from None
    if not math.isfinite(number) or number != int(number):
        raise ValueError(f"{what}: expected an integer, got {value!r}")
    return int(number)


def as_container(container: Any) -> tuple[int, int, int]:
    """``(L, W, H)`` as three positive ints."""
    try:
        values = list(container)
    except TypeError:
        raise ValueError(f"container must be (L, W, H), got {container!r}") from None
    if len(values) != 3:
        raise ValueError(f"container must be (L, W, H), got {container!r}")
    sizes = tuple(as_int(v, "container") for v in values)
    if min(sizes) <= 0:
        raise ValueError(f"container sizes must be positive, got {sizes}")
    return sizes  # type: ignore[return-value]


def validate_placements(
    placements: Iterable[Sequence[Any]],
    container: Sequence[int] | None = None,
    items: Sequence[Sequence[Any]] | None = None,
    *,
    check_overlap: bool = False,
    noun: str = "box",
) -> list[Box]:
    """A packing's boxes as int 6-tuples, checked: six integers each, sizes > 0, corners >= 0 and,
    with ``container``, inside it; with ``items`` (the sequence played) box ``k`` must be item
    ``k`` turned (items after the last box are the unplaced ones); with ``check_overlap`` no two
    boxes may share volume. Raises ``ValueError`` naming the first problem and the box (called
    ``noun`` in the message: ``"box 3 ..."``)."""
    cont = as_container(container) if container is not None else None
    try:
        rows = list(placements)
    except TypeError:
        raise ValueError(f"placements must be a list of [x, y, z, lx, ly, lz], got {placements!r}") from None
    boxes: list[Box] = []
    for i, p in enumerate(rows):
        try:
            values = list(p)
        except TypeError:
            raise ValueError(f"{noun} {i}: expected [x, y, z, lx, ly, lz], got {p!r}") from None
        if len(values) != 6:
            raise ValueError(f"{noun} {i}: expected [x, y, z, lx, ly, lz], got {values!r} of shape ({len(values)},)")
        b = tuple(as_int(v, f"{noun} {i}") for v in values)
        if min(b[3:]) <= 0:
            raise ValueError(f"{noun} {i}: sizes must be positive, got {list(b)}")
        if min(b[:3]) < 0:
            raise ValueError(f"{noun} {i}: corner must be >= 0, got {list(b)}")
        if cont is not None and any(b[k] + b[k + 3] > cont[k] for k in range(3)):
            raise ValueError(f"{noun} {i} {list(b)} lies outside the container {list(cont)}")
        boxes.append(b)  # type: ignore[arg-type]
    if items is not None:
        sizes = _items(items)
        if len(sizes) < len(boxes):
            raise ValueError(f"{noun} {len(sizes)} has no item ({len(sizes)} items, {len(boxes)} placed)")
        for i, (b, item) in enumerate(zip(boxes, sizes)):
            if sorted(b[3:]) != sorted(item):
                raise ValueError(f"{noun} {i} has oriented size {list(b[3:])}, not a rotation of item {item}")
    if check_overlap and len(boxes) > 1:
        i, j = _first_overlap(boxes)
        if i is not None:
            raise ValueError(f"{noun} {i} {list(boxes[i])} and {noun} {j} {list(boxes[j])} overlap")
    return boxes


def _items(items: Any) -> list[list[int]]:
    if not isinstance(items, (list, tuple)):
        raise ValueError(f"'items' must be a list of [l, w, h], got {type(items).__name__}")
    out = []
    for j, item in enumerate(items):
        if not isinstance(item, (list, tuple)) or len(item) != 3:
            raise ValueError(f"item {j}: expected [l, w, h], got {item!r}")
        out.append([as_int(v, f"item {j}") for v in item])
    return out


def _first_overlap(boxes: Sequence[Box]) -> tuple[int, int] | tuple[None, None]:
    """The first pair ``(i, j)``, ``i < j``, of boxes that share volume (row-major)."""
    array = np.asarray(boxes, dtype=np.int64)
    lo, hi = array[:, :3], array[:, :3] + array[:, 3:]
    shared = (np.minimum(hi[:, None], hi[None]) > np.maximum(lo[:, None], lo[None])).all(-1)
    pairs = np.argwhere(np.triu(shared, k=1))
    return (int(pairs[0, 0]), int(pairs[0, 1])) if len(pairs) else (None, None)


def _positive_numbers(values: Any, count: int | None, key: str, per: str) -> list[float]:
    if (
        not isinstance(values, list) or count is None or len(values) != count
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0 or not math.isfinite(v)
               for v in values)
    ):
        raise ValueError(f"'{key}' must be a list of positive numbers, one per {per}")
    return [float(v) for v in values]


def _records(
    path: str | os.PathLike,
    container: Sequence[int] | None,
    stop_at: int | None = None,
) -> Iterator[dict[str, Any]]:
    """The records of a placements file in file order, each validated (item rotations and
    overlaps included); with ``stop_at``, of the records other than the one with that index only
    the index is read. A duplicate index is refused."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"placements file not found: {path}")
    if not path.is_file():
        raise PlacementsFileError(f"placements path is not a file: {path}")
    cont = as_container(container) if container is not None else None
    count = 0
    lines: dict[int, int] = {}  # index -> the line that has it
    with path.open("r", encoding="utf-8") as stream:
        for lineno, line in enumerate(stream, start=1):
            if not line.strip():
                continue
            where = f"{path}:{lineno}"
            try:
                record = json.loads(line)
            except json.JSONDecodeError as error:
                raise PlacementsFileError(f"{where}: malformed JSON ({error.msg} at column {error.colno})") from None
            if not isinstance(record, dict):
                raise PlacementsFileError(f"{where}: expected a JSON object, got {type(record).__name__}")
            try:
                index = as_int(record.get("index", count), "index")
            except ValueError as error:
                raise PlacementsFileError(f"{where}: {error}") from None
            if index in lines:
                raise PlacementsFileError(f"{where}: duplicate index {index} (line {lines[index]} has it too)")
            lines[index] = lineno
            count += 1
            if stop_at is not None and index != stop_at:
                yield {"index": index}
                continue
            if "placements" not in record:
                raise PlacementsFileError(f"{where}: missing key 'placements' (index {index})")
            try:
                items = _items(record["items"]) if record.get("items") is not None else None
                boxes = validate_placements(record["placements"], cont, items, check_overlap=True)
                masses = (_positive_numbers(record["masses"], len(boxes), "masses", "placement")
                          if record.get("masses") is not None else None)
                weights = (_positive_numbers(record["weights"], None if items is None else len(items), "weights",
                                             "item (and 'items' given)")
                           if record.get("weights") is not None else None)
            except (ValueError, TypeError) as error:
                raise PlacementsFileError(f"{where}: {error} (index {index})") from None
            yield {"index": index, "items": items, "placements": [list(b) for b in boxes], "masses": masses,
                   "weights": weights, "line": lineno}


def read_placements(
    path: str | os.PathLike,
    container: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """Every record of a placements file, validated (:func:`validate_placements`, inside
    ``container`` when given, with item rotations and overlaps).

    Each record is ``{"index", "items" (None when absent), "placements", "masses" and "weights"
    (None when absent), "line"}`` with int lists. Raises ``FileNotFoundError`` for a missing file and
    :class:`PlacementsFileError` naming the file, line and index of the first problem."""
    return list(_records(path, container))


def load_placements(
    path: str | os.PathLike, index: int, container: Sequence[int] | None = None
) -> tuple[list[list[int]], list[list[int]]]:
    """``(items, placements)`` of the record with ``index`` (``items`` is ``[]`` when absent),
    validated like :func:`read_placements` (inside ``container`` when given); of the other
    records only the index is read. Raises ``FileNotFoundError`` for a missing file and
    :class:`PlacementsFileError` for a malformed record, a duplicate index or a missing index."""
    records = list(_records(path, container, stop_at=index))
    for record in records:
        if record["index"] == index:
            return record["items"] or [], record["placements"]
    seen = [record["index"] for record in records]
    available = f"{len(seen)} records, indices {min(seen)}..{max(seen)}" if seen else "no records"
    raise PlacementsFileError(f"{path}: index {index} not found ({available})")


def packing_container(jsonl_path: str | os.PathLike, given: Sequence[int] | None = None) -> tuple[int, int, int]:
    """The container a placements file's boxes were placed in: ``given`` (a command line's
    ``--container``), else the one ``summary.json`` beside the file names
    (:func:`load_container`), else the benchmark's :data:`DEFAULT_CONTAINER`. A ``given``
    container other than the summary's raises :class:`PlacementsFileError`: the packings were
    made in the summary's, and in a larger one, say, physics would let their boxes slide."""
    recorded = load_container(jsonl_path)
    if given is None:
        if recorded is None:
            log.warning("%s: no summary.json beside it names its container; assuming the benchmark's %s "
                        "(give --container otherwise)", jsonl_path, " x ".join(map(str, DEFAULT_CONTAINER)))
        return recorded or DEFAULT_CONTAINER
    container = as_container(given)
    if recorded is not None and container != recorded:
        raise PlacementsFileError(f"--container {list(container)} differs from the container "
                                  f"{list(recorded)} of {Path(jsonl_path).with_name('summary.json')}")
    return container


def load_container(jsonl_path: str | os.PathLike) -> tuple[int, int, int] | None:
    """The container of ``summary.json`` beside a placements file (``{"env": {"container": ...}}``),
    or None without such a file or entry. A malformed summary raises :class:`PlacementsFileError`."""
    summary = Path(jsonl_path).with_name("summary.json")
    if not summary.is_file():
        return None
    try:
        data = json.loads(summary.read_text(encoding="utf-8"))
    except json.JSONDecodeError as error:
        raise PlacementsFileError(f"{summary}: malformed JSON ({error.msg})") from None
    env = data.get("env") if isinstance(data, dict) else None
    if not isinstance(env, dict) or env.get("container") is None:
        return None
    try:
        return as_container(env["container"])
    except ValueError as error:
        raise PlacementsFileError(f"{summary}: {error}") from None

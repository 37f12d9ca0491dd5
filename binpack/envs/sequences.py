"""Sequence files and the check of item sequences: the published format and the project's own.

Formats (chosen by suffix):

* ``.pt``: the published format of Zhao et al. (AAAI 2021): a torch-saved Python list of
  sequences, each a list of ``[l, w, h]`` integer lists.
* ``.json``: ``{"container": [L, W, H], "sequences": [[[l, w, h], ...], ...]}`` (a bare list
  of sequences is read too); a fourth column, when present, is the item weight.
* ``.npz``: ``items`` (S, max_len, 3) int, zero-padded (other padding is refused); ``lengths`` (S,); optional
  ``weights`` (S, max_len) and ``container`` (3,).

Writing is atomic (:func:`binpack.io.write_atomic`), so an interrupted write never leaves a
half-written file. :func:`validate_sequences` is the one check of a list of sequences, for
files and for explicit lists (:class:`binpack.envs.items.SequenceSet`). The test-set writer
is :mod:`binpack.envs.datasets`.

Example:
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "tiny.pt"
    >>> save_sequences(path, [[[2, 3, 4], [5, 5, 5]]])
    >>> load_sequences(path)
    [[[2, 3, 4], [5, 5, 5]]]
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from binpack.io import save_torch, write_atomic

MAX_SIDE = 2**31 - 1  # the largest item side a sequence may hold (the env further needs it to fit)
SUFFIXES = (".pt", ".json", ".npz")


class SequenceFileError(ValueError):
    """A sequence file is missing, unreadable or malformed."""


def load_sequences(path: str | Path) -> list[list[list[float]]]:
    """Read a sequence file in any supported format; returns a list of sequences of items."""
    return read_sequence_file(path)[0]


def read_sequence_file(path: str | Path) -> tuple[list[list[list[float]]], tuple[int, int, int] | None]:
    """Read a sequence file; returns its sequences and the container it names (a ``.json``
    ``container`` entry or an ``.npz`` ``container`` array), or None when it names none."""
    sequences, container, _ = read_validated(path)
    return sequences, container


def read_validated(path: str | Path) -> tuple[list, tuple[int, int, int] | None, tuple]:
    """:func:`read_sequence_file`, and the padded tensors :func:`validate_sequences` made of
    its sequences while checking them."""
    path = Path(path)
    check_bools = True
    container = None
    if path.suffix not in SUFFIXES:
        raise SequenceFileError(f"{path}: unknown sequence file suffix {path.suffix!r}; expected one of {SUFFIXES}")
    if not path.exists():
        raise SequenceFileError(f"{path}: sequence file not found")
    if not path.is_file():
        raise SequenceFileError(f"{path}: sequence path is not a file")
    try:
        if path.suffix == ".pt":
            try:
                data = torch.load(path, map_location="cpu", weights_only=True)
            except Exception as error:  # torch's own text is pages of advice on weights_only
                raise SequenceFileError(f"{path}: not a torch-saved list of sequences of [l, w, h] items, as the "
                                        f"published files are (torch.load fails: {type(error).__name__})") from None
        elif path.suffix == ".json":
            text = path.read_text()
            check_bools = "true" in text or "false" in text  # JSON's only way to write one
            data = json.loads(text)
            if isinstance(data, dict):
                if "sequences" not in data:
                    raise SequenceFileError(f"{path}: JSON object has no 'sequences' entry")
                unknown = sorted(set(data) - {"sequences", "container"})
                if unknown:  # e.g. weights beside the sequences, which would be played without them
                    raise SequenceFileError(f"{path}: unknown JSON entries {unknown}; a file holds 'sequences' "
                                            "(an item's weight is its fourth column) and optionally 'container'")
                container = data.get("container")
                data = data["sequences"]
        else:
            if not zipfile.is_zipfile(path):  # np.load would read it as a pickle and say so
                raise SequenceFileError(f"{path}: not an NPZ archive (a zip of .npy arrays, as numpy.savez writes)")
            with np.load(path) as archive:
                if "items" not in archive or "lengths" not in archive:
                    raise SequenceFileError(f"{path}: NPZ needs 'items' and 'lengths' arrays, has {sorted(archive)}")
                items, lengths = archive["items"], archive["lengths"]
                weights = archive["weights"] if "weights" in archive else None
                container = archive["container"].tolist() if "container" in archive else None
            data = _unpad(items, lengths, weights, path)  # lists of Python numbers: ints, no bools
            check_bools = False
    except SequenceFileError:
        raise
    except Exception as error:  # any parser failure is a malformed file
        raise SequenceFileError(f"{path}: cannot read sequence file ({type(error).__name__}: {error})") from None
    if path.suffix == ".pt":  # a torch-saved list may hold tensors and tuples
        data = _to_lists(data)
    if not isinstance(data, list) or len(data) == 0:
        raise SequenceFileError(f"{path}: expected a non-empty list of sequences")
    try:
        tensors = validate_sequences(data, str(path), check_bools=check_bools)
    except ValueError as error:
        raise SequenceFileError(str(error)) from None
    return data, _file_container(container, path), tensors


def _file_container(container, path: Path) -> tuple[int, int, int] | None:
    """A file's ``container`` entry as three positive ints (None when absent)."""
    if container is None:
        return None
    if (
        not isinstance(container, list)
        or len(container) != 3
        or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in container)
    ):
        raise SequenceFileError(f"{path}: 'container' must be three positive ints [L, W, H], got {container!r}")
    return tuple(container)


def _to_lists(data):
    if isinstance(data, torch.Tensor | np.ndarray):
        return data.tolist()
    if isinstance(data, (list, tuple)):
        return [_to_lists(v) for v in data]
    return data


def _unpad(items: np.ndarray, lengths: np.ndarray, weights: np.ndarray | None, path: Path):
    if items.ndim != 3 or items.shape[2] != 3 or lengths.shape != (items.shape[0],):
        raise SequenceFileError(
            f"{path}: NPZ 'items' must be (S, max_len, 3) and 'lengths' (S,), got {items.shape} and {lengths.shape}"
        )
    if lengths.dtype.kind not in "iu":
        raise SequenceFileError(f"{path}: NPZ 'lengths' must be integers, got {lengths.dtype}")
    if (lengths < 1).any() or (lengths > items.shape[1]).any():
        raise SequenceFileError(f"{path}: NPZ 'lengths' must lie in [1, {items.shape[1]}]")
    stray = (items != 0).any(-1) & (np.arange(items.shape[1]) >= lengths[:, None])
    if stray.any():
        s = int(np.nonzero(stray.any(1))[0][0])
        raise SequenceFileError(f"{path}: NPZ sequence {s} has nonzero items past its length {int(lengths[s])} "
                                "(the padding must be zeros: are its 'lengths' right?)")
    if weights is not None and (weights.shape != items.shape[:2] or weights.dtype.kind not in "iuf"):
        raise SequenceFileError(
            f"{path}: NPZ 'weights' must be numbers of shape (S, max_len) = {items.shape[:2]} like 'items', "
            f"got {weights.dtype} of shape {weights.shape}"
        )
    sequences = []
    for s, length in enumerate(lengths.tolist()):
        rows = items[s, :length].tolist()
        if weights is not None:
            rows = [row + [float(w)] for row, w in zip(rows, weights[s, :length].tolist())]
        sequences.append(rows)
    return sequences


def save_sequences(
    path: str | Path,
    sequences: Sequence[Sequence[Sequence[float]]],
    container: Sequence[int] | None = None,
) -> None:
    """Write sequences in the format given by the suffix, atomically."""
    path = Path(path)
    if path.suffix not in SUFFIXES:
        raise SequenceFileError(f"{path}: unknown sequence file suffix {path.suffix!r}; expected one of {SUFFIXES}")
    items, lengths, weights = validate_sequences(sequences, str(path))
    if path.suffix == ".pt" and (weights is not None or container is not None):
        kept = "item weights" if weights is not None else "a container"
        raise SequenceFileError(f"{path}: the .pt format (Zhao et al.'s) holds item sizes only, not {kept}; "
                                f"write .json or .npz to keep them")
    if path.suffix == ".pt":
        save_torch(path, [[list(map(int, item[:3])) for item in seq] for seq in sequences])
    elif path.suffix == ".json":
        payload = {"sequences": [[list(item) for item in seq] for seq in sequences]}
        if container is not None:
            payload = {"container": list(container), **payload}
        write_atomic(path, json.dumps(payload, separators=(",", ":")))
    else:
        side_dtype = np.int16 if int(items.max()) <= np.iinfo(np.int16).max else np.int32  # never wrap
        arrays = {"items": items.numpy().astype(side_dtype), "lengths": lengths.numpy().astype(np.int32)}
        if weights is not None:
            arrays["weights"] = weights.numpy()
        if container is not None:
            arrays["container"] = np.asarray(container, dtype=np.int32)

        def write_npz(temporary: Path) -> None:
            with open(temporary, "wb") as stream:
                np.savez_compressed(stream, **arrays)

        write_atomic(path, write_npz)


def _bool_item(sequence) -> int | None:
    """The first item of a list sequence that holds a bool (numpy reads ``[True, 3, 3]`` as
    ``[1, 3, 3]``), or None."""
    if isinstance(sequence, (list, tuple)):
        for j, item in enumerate(sequence):
            if isinstance(item, (list, tuple)) and any(isinstance(v, (bool, np.bool_)) for v in item):
                return j
    return None


def validate_sequences(sequences, name: str = "sequences", check_bools: bool = True):
    """Check a list of sequences of [l, w, h] (or [l, w, h, weight]); return padded tensors
    ``(items, lengths, weights or None)``.

    Raises ``ValueError`` naming the offending sequence and item. ``check_bools=False`` skips
    the scan for booleans among numbers, for input known to hold none (an NPZ's int arrays).
    """
    if isinstance(sequences, (str, Path)) or not hasattr(sequences, "__len__"):
        raise ValueError(f"{name}: expected a list of sequences, got {type(sequences).__name__}")
    if len(sequences) == 0:
        raise ValueError(f"{name}: no sequences")
    width = None
    rows = []
    for s, sequence in enumerate(sequences):
        try:
            raw = np.asarray(sequence)
            if raw.dtype.kind not in "iuf":  # bools, strings ("2" would convert), objects
                raise TypeError(f"items of type {raw.dtype}")
            array = raw.astype(np.float64)
        except (TypeError, ValueError, OverflowError) as error:
            raise ValueError(f"{name}: sequence {s} is not a list of numeric items ({error})") from None
        if array.ndim != 2 or array.shape[0] == 0 or array.shape[1] not in (3, 4):
            raise ValueError(
                f"{name}: sequence {s} must be a non-empty list of [l, w, h] or [l, w, h, weight] items, "
                f"got an array of shape {array.shape}"
            )
        flagged = _bool_item(sequence) if check_bools else None
        if flagged is not None:
            raise ValueError(
                f"{name}: sequence {s} item {flagged} is {list(sequence[flagged])}; sides and weights must be "
                "numbers, not booleans"
            )
        if width is None:
            width = array.shape[1]
        elif array.shape[1] != width:
            raise ValueError(f"{name}: sequence {s} has {array.shape[1]} columns, earlier ones have {width}")
        sizes = array[:, :3]
        with np.errstate(invalid="ignore"):
            bad = np.nonzero(~np.isfinite(sizes).all(1) | ~(sizes > 0).all(1) | (sizes > MAX_SIDE).any(1)
                             | (sizes != np.round(sizes)).any(1))[0]
        if len(bad):
            raise ValueError(
                f"{name}: sequence {s} item {int(bad[0])} has size {sizes[bad[0]].tolist()}; "
                f"sides must be positive integers <= {MAX_SIDE}"
            )
        if width == 4:
            weight = array[:, 3]
            bad = np.nonzero(~np.isfinite(weight) | ~(weight > 0) | (weight > np.finfo(np.float32).max))[0]
            if len(bad):
                item = int(bad[0])
                raise ValueError(
                    f"{name}: sequence {s} item {item} has weight {weight[item]}; weights must be positive "
                    "finite numbers (within float32)"
                )
        rows.append(array)
    max_length = max(len(r) for r in rows)
    items = torch.zeros(len(rows), max_length, 3, dtype=torch.int64)
    lengths = torch.tensor([len(r) for r in rows], dtype=torch.int64)
    weights = torch.zeros(len(rows), max_length) if width == 4 else None
    for s, array in enumerate(rows):
        items[s, : len(array)] = torch.as_tensor(array[:, :3], dtype=torch.int64)
        if weights is not None:
            weights[s, : len(array)] = torch.as_tensor(array[:, 3], dtype=torch.float32)
    return items, lengths, weights

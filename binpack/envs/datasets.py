"""Sequence files: the published format and the project's own, and the test-set writer.

Formats (chosen by suffix):

* ``.pt``: the published format of Zhao et al. (AAAI 2021): a torch-saved Python list of
  sequences, each a list of ``[l, w, h]`` integer lists.
* ``.json``: ``{"container": [L, W, H], "sequences": [[[l, w, h], ...], ...]}`` (a bare list
  of sequences is read too); a fourth column, when present, is the item weight.
* ``.npz``: ``items`` (S, max_len, 3) int, zero-padded; ``lengths`` (S,); optional
  ``weights`` (S, max_len) and ``container`` (3,).

Writing is atomic (a temporary file renamed into place), so an interrupted write never leaves
a half-written file.

Command line (reproducible test files, 2,000 sequences per dataset from a fixed seed)::

    python -m binpack.envs.datasets --out data/test --num 2000 --seed 2021

Example:
    >>> import tempfile, pathlib
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "tiny.pt"
    >>> save_sequences(path, [[[2, 3, 4], [5, 5, 5]]])
    >>> load_sequences(path)
    [[[2, 3, 4], [5, 5, 5]]]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

SUFFIXES = (".pt", ".json", ".npz")


class SequenceFileError(ValueError):
    """A sequence file is missing, unreadable or malformed."""


def load_sequences(path: str | Path) -> list[list[list[float]]]:
    """Read a sequence file in any supported format; returns a list of sequences of items."""
    return read_sequence_file(path)[0]


def read_sequence_file(path: str | Path) -> tuple[list[list[list[float]]], tuple[int, int, int] | None]:
    """Read a sequence file; returns its sequences and the container it names (a ``.json``
    ``container`` entry or an ``.npz`` ``container`` array), or None when it names none."""
    path = Path(path)
    container = None
    if path.suffix not in SUFFIXES:
        raise SequenceFileError(f"{path}: unknown sequence file suffix {path.suffix!r}; expected one of {SUFFIXES}")
    if not path.is_file():
        raise SequenceFileError(f"{path}: sequence file not found")
    try:
        if path.suffix == ".pt":
            data = torch.load(path, map_location="cpu", weights_only=True)
        elif path.suffix == ".json":
            data = json.loads(path.read_text())
            if isinstance(data, dict):
                if "sequences" not in data:
                    raise SequenceFileError(f"{path}: JSON object has no 'sequences' entry")
                container = data.get("container")
                data = data["sequences"]
        else:
            with np.load(path) as archive:
                if "items" not in archive or "lengths" not in archive:
                    raise SequenceFileError(f"{path}: NPZ needs 'items' and 'lengths' arrays, has {sorted(archive)}")
                items, lengths = archive["items"], archive["lengths"]
                weights = archive["weights"] if "weights" in archive else None
                container = archive["container"].tolist() if "container" in archive else None
            data = _unpad(items, lengths, weights, path)
    except SequenceFileError:
        raise
    except Exception as error:  # any parser failure is a malformed file
        raise SequenceFileError(f"{path}: cannot read sequence file ({type(error).__name__}: {error})") from None
    data = _to_lists(data)
    if not isinstance(data, list) or len(data) == 0:
        raise SequenceFileError(f"{path}: expected a non-empty list of sequences")
    from binpack.envs.items import validate_sequences

    try:
        validate_sequences(data, str(path))
    except ValueError as error:
        raise SequenceFileError(str(error)) from None
    return data, _file_container(container, path)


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
    if (lengths < 1).any() or (lengths > items.shape[1]).any():
        raise SequenceFileError(f"{path}: NPZ 'lengths' must lie in [1, {items.shape[1]}]")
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
    from binpack.envs.items import validate_sequences

    items, lengths, weights = validate_sequences(sequences, str(path))
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=path.suffix)
    os.close(handle)
    try:
        if path.suffix == ".pt":
            torch.save([[list(map(int, item[:3])) for item in seq] for seq in sequences], temporary)
        elif path.suffix == ".json":
            payload = {"sequences": [[list(item) for item in seq] for seq in sequences]}
            if container is not None:
                payload = {"container": list(container), **payload}
            Path(temporary).write_text(json.dumps(payload, separators=(",", ":")))
        else:
            side_dtype = np.int16 if int(items.max()) <= np.iinfo(np.int16).max else np.int32  # never wrap
            arrays = {"items": items.numpy().astype(side_dtype), "lengths": lengths.numpy().astype(np.int32)}
            if weights is not None:
                arrays["weights"] = weights.numpy()
            if container is not None:
                arrays["container"] = np.asarray(container, dtype=np.int32)
            with open(temporary, "wb") as stream:
                np.savez_compressed(stream, **arrays)
        os.chmod(temporary, 0o644)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.remove(temporary)


def generate_sequences(dataset: str, num: int, seed: int, container: Sequence[int] = (10, 10, 10)) -> list:
    """The first ``num`` sequences of a generated dataset (``rs``, ``cut1``, ``cut2``) as lists."""
    from binpack.envs.items import make_item_source

    source = make_item_source(dataset, container=container, seed=seed)
    batch = source.get(torch.arange(num))
    return [batch.items[s, : int(n)].tolist() for s, n in enumerate(batch.lengths)]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description="Write reproducible test sequence files.")
    parser.add_argument("--out", type=Path, default=Path("data/test"), help="output folder")
    parser.add_argument("--num", type=int, default=2000, help="sequences per dataset")
    parser.add_argument("--seed", type=int, default=2021)
    parser.add_argument("--datasets", nargs="+", default=["rs", "cut1", "cut2"])
    parser.add_argument("--container", type=int, nargs=3, default=[10, 10, 10])
    parser.add_argument("--format", choices=[s.lstrip(".") for s in SUFFIXES], default="npz")
    args = parser.parse_args(argv)
    for dataset in args.datasets:
        sequences = generate_sequences(dataset, args.num, args.seed, args.container)
        path = args.out / f"{dataset}.{args.format}"
        save_sequences(path, sequences, container=args.container)
        lengths = [len(s) for s in sequences]
        volumes = [sum(l * w * h for l, w, h in s) for s in sequences]
        print(
            f"{path}: {len(sequences)} sequences, length {min(lengths)}..{max(lengths)} "
            f"(mean {np.mean(lengths):.1f}), volume mean {np.mean(volumes):.1f}"
        )


if __name__ == "__main__":
    main()

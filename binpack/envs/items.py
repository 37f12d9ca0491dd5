"""Item sources: a deterministic map from a global sequence index to an item sequence.

Every source answers ``source.get(indices)`` with an :class:`ItemBatch` (padded sizes,
lengths, optional weights). Sequence ``i`` depends only on the source's configuration, its
seed and ``i``, never on how many environments share the batch, so a file's sequence ``i``
(or a generator's) is always the same episode.

* :class:`RandomItems` (``"rs"``): each item uniform over a set of size types
  (default every (l, w, h) with sides in {2, 3, 4, 5}: 64 types).
* :class:`CutItems` (``"cut1"``, ``"cut2"``): a full container cut into pieces
  (:mod:`binpack.envs.cutting`), CUT-1 bottom-up, CUT-2 in stacking-dependency order.
* :class:`SequenceSet`: an explicit list of sequences or a sequence file
  (:mod:`binpack.envs.sequences`); index ``i`` maps to sequence ``i % len``.

Example:
    >>> import torch
    >>> source = make_item_source("rs", container=(10, 10, 10), seed=0)
    >>> batch = source.get(torch.arange(4))
    >>> batch.items.shape, batch.lengths.tolist()
    (torch.Size([4, 100, 3]), [100, 100, 100, 100])
    >>> bool((source.get(torch.tensor([2])).items == batch.items[2]).all())
    True
"""

from __future__ import annotations

import copy
import itertools
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from binpack.checks import is_int, require_int
from binpack.envs.cutting import check_cut_params, cut_sequence
from binpack.envs.sequences import MAX_SIDE, read_validated, validate_sequences

WEIGHT_MODES = (None, "volume", "random")
_BLOCK = 1024
_CACHE_BLOCKS = 8
# the ``item_options`` of each generated source
ITEM_OPTIONS = {"rs": ("sides", "size_types", "sequence_length"), "cut1": ("min_side", "max_side"),
                "cut2": ("min_side", "max_side")}


@dataclass
class ItemBatch:
    """Sequences padded with zeros: ``items`` (n, S, 3) int64, ``lengths`` (n,), ``weights`` (n, S)."""

    items: torch.Tensor
    lengths: torch.Tensor
    weights: torch.Tensor | None = None


class ItemSource:
    """Base class: subclasses define ``max_length``, ``side_range`` and ``_sequence(i)``, a pure
    function of (the source's settings, ``seed``, i). An env works on its own :meth:`copy` of a
    source passed to it, so envs built from one source object are seeded apart."""

    max_length: int
    side_range: tuple[int, int]
    has_weights: bool = False
    num_sequences: int | None = None

    def __init__(self, seed: int = 0, weights: str | None = None) -> None:
        if weights not in WEIGHT_MODES:
            raise ValueError(f"unknown weights mode {weights!r}; expected one of {WEIGHT_MODES}")
        self.weight_mode = weights
        self.seed = require_int("seed", seed, minimum=0)
        self._cache: OrderedDict[int, tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]] = OrderedDict()

    def reseed(self, seed: int) -> None:
        self.seed = int(seed)
        self._cache.clear()

    def copy(self) -> "ItemSource":
        """The same source with a seed and cache of its own (its settings shared: sequences are
        pure functions of them)."""
        other = copy.copy(self)
        other._cache = OrderedDict()
        return other

    @property
    def weighted(self) -> bool:
        return self.has_weights or self.weight_mode is not None

    def get(self, indices: torch.Tensor) -> ItemBatch:
        indices = torch.as_tensor(indices, dtype=torch.int64).reshape(-1)
        blocks = torch.div(indices, _BLOCK, rounding_mode="floor")
        items = torch.zeros(len(indices), self.max_length, 3, dtype=torch.int64)
        lengths = torch.zeros(len(indices), dtype=torch.int64)
        weights = torch.zeros(len(indices), self.max_length) if self.weighted else None
        for block in blocks.unique().tolist():
            rows = (blocks == block).nonzero().squeeze(1)
            offsets = indices[rows] - block * _BLOCK
            block_items, block_lengths, block_weights = self._block(block)
            items[rows] = block_items[offsets]
            lengths[rows] = block_lengths[offsets]
            if weights is not None:
                weights[rows] = block_weights[offsets]
        return ItemBatch(items, lengths, weights)

    def _block(self, block: int):
        if block in self._cache:
            self._cache.move_to_end(block)
            return self._cache[block]
        items, lengths, weights = self._make_block(block)
        if weights is None and self.weight_mode is not None:
            weights = self._derived_weights(block, items)
        self._cache[block] = (items, lengths, weights)
        if len(self._cache) > _CACHE_BLOCKS:
            self._cache.popitem(last=False)
        return self._cache[block]

    def _make_block(self, block: int):
        indices = range(block * _BLOCK, (block + 1) * _BLOCK)
        items = torch.zeros(_BLOCK, self.max_length, 3, dtype=torch.int64)
        lengths = torch.zeros(_BLOCK, dtype=torch.int64)
        weights = torch.zeros(_BLOCK, self.max_length) if self.has_weights else None
        for row, index in enumerate(indices):
            sizes, seq_weights = self._sequence(index)
            items[row, : len(sizes)] = torch.as_tensor(sizes, dtype=torch.int64)
            lengths[row] = len(sizes)
            if weights is not None:
                weights[row, : len(sizes)] = torch.as_tensor(seq_weights, dtype=torch.float32)
        return items, lengths, weights

    def _derived_weights(self, block: int, items: torch.Tensor) -> torch.Tensor:
        volume = items.prod(-1).float()
        if self.weight_mode == "volume":
            return volume
        generator = torch.Generator().manual_seed(_mix(self.seed, block, 7))
        density = 0.5 + torch.rand(items.shape[:2], generator=generator)
        return volume * density

    def _sequence(self, index: int):
        raise NotImplementedError


def _mix(*values: int) -> int:
    """A 63-bit seed from several integers (stable across runs and platforms)."""
    seed = 0x9E3779B97F4A7C15
    for value in values:
        seed = (seed * 6364136223846793005 + int(value) + 1442695040888963407) % (1 << 63)
    return seed


class RandomItems(ItemSource):
    """RS: every item drawn uniformly from ``size_types`` (default sides in {2..5}, 64 types)."""

    def __init__(
        self,
        size_types: Sequence[Sequence[int]] | None = None,
        sides: Sequence[int] = (2, 3, 4, 5),
        sequence_length: int = 100,
        seed: int = 0,
        weights: str | None = None,
    ) -> None:
        super().__init__(seed, weights)
        sequence_length = require_int("sequence_length", sequence_length, minimum=1)
        if size_types is None:
            sides = _int_array("sides", sides)
            if sides.ndim != 1 or len(sides) == 0:
                raise ValueError(f"sides must be a non-empty list of ints, got {sides.tolist()!r}")
            size_types = list(itertools.product(sides.tolist(), repeat=3))
        types = _int_array("size_types", size_types)
        if types.ndim != 2 or types.shape[1] != 3 or len(types) == 0:
            raise ValueError(f"size_types must be a non-empty list of (l, w, h), got shape {tuple(types.shape)}")
        if (types <= 0).any() or (types > MAX_SIDE).any():
            bad = types[((types <= 0) | (types > MAX_SIDE)).any(1)][0].tolist()
            raise ValueError(f"item sides must be positive ints <= {MAX_SIDE}, got {bad}")
        types = torch.as_tensor(types, dtype=torch.int64)
        self.size_types = types
        self.max_length = int(sequence_length)
        self.side_range = (int(types.min()), int(types.max()))

    def _make_block(self, block: int):
        generator = torch.Generator().manual_seed(_mix(self.seed, block))
        choice = torch.randint(len(self.size_types), (_BLOCK, self.max_length), generator=generator)
        lengths = torch.full((_BLOCK,), self.max_length, dtype=torch.int64)
        return self.size_types[choice], lengths, None


class CutItems(ItemSource):
    """CUT-1 (``order="z"``) / CUT-2 (``order="stack"``): a full container cut into pieces."""

    def __init__(
        self,
        container: Sequence[int],
        order: str,
        min_side: int = 2,
        max_side: int = 5,
        seed: int = 0,
        weights: str | None = None,
    ) -> None:
        super().__init__(seed, weights)
        container = tuple(container)
        if len(container) != 3 or not all(is_int(v) and v > 0 for v in container):
            raise ValueError(f"container must be three positive ints (L, W, H), got {container!r}")
        self.container = tuple(int(v) for v in container)
        min_side, max_side = require_int("min_side", min_side), require_int("max_side", max_side)
        check_cut_params(self.container, min_side, max_side)
        self.order = order
        self.min_side, self.max_side = int(min_side), int(max_side)
        self.side_range = (self.min_side, self.max_side)
        self.max_length = int(np.prod(self.container)) // self.min_side**3

    def _sequence(self, index: int):
        rng = np.random.default_rng([self.seed, index])
        pieces = cut_sequence(self.container, self.order, rng, self.min_side, self.max_side)
        return pieces[:, 3:], None


def _int_array(name: str, value) -> np.ndarray:
    """``value`` (a list of ints, nested or not) as an int64 array; ``ValueError`` naming ``name``
    when it holds anything but ints (floats, even integer-valued ones, bools, strings)."""
    try:
        array = np.asarray(value)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be a (nested) list of ints ({error})") from None
    if array.dtype.kind not in "iu":  # object: ints beyond int64
        raise ValueError(f"{name} must hold ints only (at most {MAX_SIDE}), got {value!r}")
    if array.size and int(array.max()) > MAX_SIDE:
        raise ValueError(f"{name}: item sides must be at most {MAX_SIDE}, got {int(array.max())}")
    return array.astype(np.int64)


class SequenceSet(ItemSource):
    """A finite list of sequences (explicit or loaded from a file); index i -> sequence i % len.

    ``container``: the container the sequences were written for (a file's own), or None.
    ``tensors``: what :func:`~binpack.envs.sequences.validate_sequences` returned for
    ``sequences``, where the caller has it (a file read and checked once), else None.
    """

    def __init__(
        self,
        sequences: Sequence[Sequence[Sequence[float]]],
        name: str = "sequences",
        seed: int = 0,
        weights: str | None = None,
        container: Sequence[int] | None = None,
        tensors: tuple | None = None,
    ) -> None:
        super().__init__(seed, weights)
        self.name = name
        self.container = None if container is None else tuple(int(v) for v in container)
        items, lengths, file_weights = tensors if tensors is not None else validate_sequences(sequences, name)
        self.items, self.lengths = items, lengths
        self.file_weights = file_weights
        self.has_weights = file_weights is not None and weights is None
        self.num_sequences = len(lengths)
        self.max_length = int(lengths.max())
        nonzero = items[items > 0]
        self.side_range = (int(nonzero.min()), int(nonzero.max()))
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        self.seed = int(seed)
        self.derived_weights = None
        if self.weight_mode is not None:
            self.derived_weights = self._derived_weights(0, self.items)

    def get(self, indices: torch.Tensor) -> ItemBatch:
        rows = torch.as_tensor(indices, dtype=torch.int64).reshape(-1) % self.num_sequences
        items = self.items[rows]
        weights = None
        if self.has_weights:
            weights = self.file_weights[rows]
        elif self.derived_weights is not None:
            weights = self.derived_weights[rows]
        return ItemBatch(items, self.lengths[rows], weights)


DATASETS = ("rs", "cut1", "cut2")


_READ: dict[tuple, tuple] = {}


def _read_once(path: Path) -> tuple:
    """:func:`~binpack.envs.sequences.read_validated` of ``path``, read again only when the file
    changes: an evaluation builds several envs on one file (the batched pass, the latency pass,
    the policy's probe), and reading a 2,000-sequence file takes seconds. SequenceSet never
    changes its input."""
    stat = path.stat() if path.is_file() else None
    key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size) if stat else None
    if key is None:
        return read_validated(path)  # the reader names what is wrong with the path
    if key not in _READ:
        _READ.clear()  # one file at a time: an evaluation's, not every file a process ever read
        _READ[key] = read_validated(path)
    return _READ[key]


def make_item_source(
    items,
    container: Sequence[int] = (10, 10, 10),
    seed: int = 0,
    weights: str | None = None,
    **options,
) -> ItemSource:
    """Build a source from ``"rs"``, ``"cut1"``, ``"cut2"``, a file path or a list of sequences.

    ``options`` go to the source: ``sides``, ``size_types``, ``sequence_length`` for RS;
    ``min_side``, ``max_side`` for CUT. A source given is copied (:meth:`ItemSource.copy`), its
    seed kept.
    """
    if isinstance(items, ItemSource):
        return items.copy()
    if isinstance(items, str) and items in DATASETS:
        unknown = sorted(set(options) - set(ITEM_OPTIONS[items]))
        if unknown:
            raise ValueError(
                f"unknown item_options {unknown} for {items!r}; expected some of {list(ITEM_OPTIONS[items])}"
            )
        if items == "rs":
            return RandomItems(seed=seed, weights=weights, **options)
        order = "z" if items == "cut1" else "stack"
        return CutItems(container, order, seed=seed, weights=weights, **options)
    if isinstance(items, (str, Path)):
        if options:
            raise ValueError(f"item_options {sorted(options)} do not apply to a sequence file")
        path = Path(items)
        if not path.suffix:
            raise ValueError(f"unknown item source {str(items)!r}; expected one of {DATASETS} or a file path")
        sequences, file_container, tensors = _read_once(path)
        return SequenceSet(sequences, name=str(path), seed=seed, weights=weights, container=file_container,
                           tensors=tensors)
    if options:
        raise ValueError(f"item_options {sorted(options)} do not apply to explicit sequences")
    return SequenceSet(items, seed=seed, weights=weights)

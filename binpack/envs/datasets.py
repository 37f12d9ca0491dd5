"""The test-set writer: reproducible sequence files of the generated datasets (RS, CUT-1, CUT-2).

The files' formats (``.pt``, ``.json``, ``.npz``), their reader and writer are in
:mod:`binpack.envs.sequences`.

Command line (reproducible test files, 2,000 sequences per dataset from a fixed seed)::

    python -m binpack.envs.datasets --out data/test --num 2000 --seed 2021
    python -m binpack.envs.datasets --datasets rs --item-option "sides=[1, 2, 3]" --out data/small  # own options

Example:
    >>> sequences = generate_sequences("cut1", 2, seed=0)
    >>> len(sequences), all(len(item) == 3 for sequence in sequences for item in sequence)
    (2, True)
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
import yaml

from binpack.envs.geometry import oriented_sizes
from binpack.envs.items import DATASETS, make_item_source
from binpack.envs.sequences import SUFFIXES, save_sequences
from binpack.placements import DEFAULT_CONTAINER


def generate_sequences(dataset: str, num: int, seed: int, container: Sequence[int] = (10, 10, 10),
                       **item_options) -> list:
    """The first ``num`` sequences of a generated dataset (``rs``, ``cut1``, ``cut2``, with the
    generator's ``item_options``, e.g. ``sides`` for RS) as lists."""
    source = make_item_source(dataset, container=container, seed=seed, **item_options)
    batch = source.get(torch.arange(num))
    return [batch.items[s, : int(n)].tolist() for s, n in enumerate(batch.lengths)]


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m binpack.envs.datasets",
                                     description="Write reproducible test sequence files.")
    parser.add_argument("--out", type=Path, default=Path("data/test"), help="output folder")
    parser.add_argument("--num", type=int, default=2000, help="sequences per dataset")
    parser.add_argument("--seed", type=int, default=2021)
    parser.add_argument("--datasets", nargs="+", default=["rs", "cut1", "cut2"])
    parser.add_argument("--container", type=int, nargs=3, default=list(DEFAULT_CONTAINER))
    parser.add_argument("--format", choices=[s.lstrip(".") for s in SUFFIXES], default="npz")
    parser.add_argument("--item-option", action="append", default=[], metavar="KEY=VALUE",
                        help="an option of the item generator, as env.item_options takes it (a YAML value: "
                             "'sides=[1, 2, 3]', 'sequence_length=50', 'max_side=4'); repeatable")
    args = parser.parse_args(argv)
    # checked before any file is written (argparse's error: one line and status 2)
    if args.num < 1:
        parser.error(f"--num must be >= 1, got {args.num}")
    if args.out.exists() and not args.out.is_dir():
        parser.error(f"--out must name a folder (the files are written into it), got the file {args.out}")
    if min(args.container) < 1:
        parser.error(f"--container must be three positive ints, got {args.container}")
    unknown = [name for name in args.datasets if name not in DATASETS]
    if unknown:
        parser.error(f"unknown datasets {unknown}; expected some of {list(DATASETS)}")
    item_options = {}
    for option in args.item_option:
        key, equals, value = option.partition("=")
        if not equals or not key.strip():
            parser.error(f"--item-option takes KEY=VALUE, got {option!r}")
        item_options[key.strip()] = yaml.safe_load(value)
    for dataset in args.datasets:  # every generator takes its options before any file is written
        try:
            source = make_item_source(dataset, container=args.container, seed=args.seed, **item_options)
        except ValueError as error:
            parser.error(f"{dataset}: {error}")
        types = getattr(source, "size_types", None)  # RS; cut pieces fit by construction
        if types is not None:
            fits = (oriented_sizes(types, 6) <= torch.tensor(args.container)).all(-1).any(-1)
            if not fits.all():
                parser.error(f"{dataset}: item type {types[~fits][0].tolist()} does not fit the container "
                             f"{args.container} in any orientation")
    published = args.format == "pt"  # Zhao et al.'s format names no container: the benchmark's
    if published and tuple(args.container) != DEFAULT_CONTAINER:
        parser.error(f"--format pt holds item sizes only, for the {list(DEFAULT_CONTAINER)} benchmark container; "
                     f"write npz or json for --container {args.container}")
    for dataset in args.datasets:
        sequences = generate_sequences(dataset, args.num, args.seed, args.container, **item_options)
        path = args.out / f"{dataset}.{args.format}"
        save_sequences(path, sequences, container=None if published else args.container)
        lengths = [len(s) for s in sequences]
        volumes = [sum(l * w * h for l, w, h in s) for s in sequences]
        print(
            f"{path}: {len(sequences)} sequences, length {min(lengths)}..{max(lengths)} "
            f"(mean {np.mean(lengths):.1f}), volume mean {np.mean(volumes):.1f}"
        )


if __name__ == "__main__":
    main()

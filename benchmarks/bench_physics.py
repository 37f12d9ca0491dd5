"""Benchmark ``binpack.physics.check_packings`` on synthetic, realistic packings.

The packings come from a deterministic greedy "deepest-bottom-left" packer with a
*full-support* rule (a box may only rest on a flat area: every cell under its
footprint has the same height), over random boxes with sides in {2..5} in a 10^3
container.  Such packings are statically stable, so the simulator should call
(nearly) all of them stable; the benchmark reports packings/s and the stable
fraction.

    python benchmarks/bench_physics.py --n 2000 --workers 2 \\
        [--mode sequential|all] [--out benchmarks/results/physics.json] \\
        [--jsonl packings.jsonl]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import resource
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout

from binpack.physics import PhysicsConfig, check_packings  # noqa: E402


def greedy_packing(
    rng: np.random.Generator,
    container: tuple[int, int, int] = (10, 10, 10),
    sides: tuple[int, int] = (2, 5),
    max_fail: int = 8,
    max_items: int = 200,
    min_support: float = 1.0,
) -> tuple[list[list[int]], list[list[int]]]:
    """Pack random boxes greedily; returns (items, placements).

    For each arriving box (sides uniform in ``sides``, inclusive) every orientation
    and every (x, y) is tried; a position is feasible when the footprint is flat
    (full support) and the box fits under the lid.  The lowest z wins, then the
    smallest x, then y.  Boxes that fit nowhere are skipped; packing stops after
    ``max_fail`` consecutive misses.  ``min_support < 1`` relaxes the rule to "at
    least this fraction of the footprint at the resting height" (mixed stability,
    useful to time unstable packings).
    """
    L, W, H = container
    hm = np.zeros((L, W), dtype=np.int64)
    items: list[list[int]] = []
    placements: list[list[int]] = []
    fails = 0
    while fails < max_fail and len(items) < max_items:
        item = [int(v) for v in rng.integers(sides[0], sides[1] + 1, size=3)]
        best = None
        for lx, ly, lz in sorted(set(itertools.permutations(item))):
            if lx > L or ly > W or lz > H:
                continue
            win = sliding_window_view(hm, (lx, ly))  # (L-lx+1, W-ly+1, lx, ly)
            hi = win.max(axis=(2, 3))
            if min_support >= 1.0:
                flat = win.min(axis=(2, 3)) == hi
            else:
                flat = (win == hi[..., None, None]).mean(axis=(2, 3)) >= min_support
            ok = flat & (hi + lz <= H)
            if not ok.any():
                continue
            z = np.where(ok, hi, np.iinfo(np.int64).max)
            x, y = np.unravel_index(np.argmin(z), z.shape)  # row-major: lowest z, then x, then y
            cand = (int(z[x, y]), int(x), int(y), lx, ly, lz)
            if best is None or cand[:3] < best[:3]:
                best = cand
        if best is None:
            fails += 1
            continue
        fails = 0
        z, x, y, lx, ly, lz = best
        hm[x: x + lx, y: y + ly] = z + lz
        items.append(item)
        placements.append([x, y, z, lx, ly, lz])
    return items, placements


def make_packings(n: int, seed: int = 0, container=(10, 10, 10), min_support: float = 1.0):
    rng = np.random.default_rng(seed)
    return [greedy_packing(rng, container, min_support=min_support) for _ in range(n)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000, help="number of packings")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--mode", choices=("sequential", "all"), default="sequential")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-support", type=float, default=1.0,
                    help="support rule of the generator: 1.0 = full support (stable packings)")
    ap.add_argument("--timestep", type=float, default=PhysicsConfig.timestep)
    ap.add_argument("--out", default="benchmarks/results/physics.json")
    ap.add_argument("--jsonl", default=None, help="also write the packings as a placements .jsonl")
    args = ap.parse_args(argv)

    container = (10, 10, 10)
    t0 = time.perf_counter()
    packs = make_packings(args.n, args.seed, container, args.min_support)
    gen_time = time.perf_counter() - t0
    counts = np.array([len(p) for _, p in packs])
    fill = np.array([sum(a * b * c for *_, a, b, c in p) for _, p in packs]) / np.prod(container)
    if args.jsonl:
        Path(args.jsonl).parent.mkdir(parents=True, exist_ok=True)
        with open(args.jsonl, "w") as fh:
            for i, (items, plc) in enumerate(packs):
                fh.write(json.dumps({"index": i, "items": items, "placements": plc}) + "\n")

    cfg = PhysicsConfig(timestep=args.timestep)
    ru0 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    results, agg = check_packings(container, [p for _, p in packs], workers=args.workers,
                                  mode=args.mode, config=cfg, seed=args.seed)
    ru1 = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    # CPU seconds of this process and the (joined) pool workers: robust to other load
    cpu = sum((b.ru_utime + b.ru_stime) - (a.ru_utime + a.ru_stime) for a, b in zip(ru0, ru1))
    unstable = [i for i, r in enumerate(results) if not r.stable]
    out = {
        "benchmark": "physics.check_packings",
        "n_packings": args.n,
        "mode": args.mode,
        "workers": args.workers,
        "wall_time_s": agg["wall_time"],
        "packings_per_s": agg["packings_per_s"],
        "cpu_time_s": cpu,
        "cpu_ms_per_packing": 1e3 * cpu / max(1, args.n),
        "load_average_1min_after": os.getloadavg()[0],
        "stable_fraction": agg["stable_fraction"],
        "moved_box_fraction": agg["moved_box_fraction"],
        "mean_displacement": agg["mean_displacement"],
        "max_displacement": float(max((r.max_displacement for r in results), default=0.0)),
        "settled_fraction": agg["settled_fraction"],
        "diverged_fraction": agg["diverged_fraction"],
        "mean_sim_time_s": agg["mean_sim_time"],
        "mean_steps": float(np.mean([r.n_steps for r in results])) if results else 0.0,
        "boxes_per_packing": {"mean": float(counts.mean()), "min": int(counts.min()), "max": int(counts.max())},
        "fill_fraction_mean": float(fill.mean()),
        "unstable_indices": unstable[:50],
        "generation_time_s": gen_time,
        "container": list(container),
        "seed": args.seed,
        "min_support": args.min_support,
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
        "mujoco": __import__("mujoco").__version__,
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(f"{args.n} packings ({counts.mean():.1f} boxes avg, fill {fill.mean():.2f}), mode={args.mode}, "
          f"workers={args.workers}: {agg['wall_time']:.1f} s ({cpu:.1f} CPU s), {agg['packings_per_s']:.1f} packings/s, "
          f"stable {agg['stable_fraction']:.4f}, moved boxes {agg['moved_box_fraction']:.4f} -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

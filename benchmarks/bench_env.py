"""Environment throughput: batched PackingEnv against the single-env pure-Python reference.

Env steps per second with the feasibility mask computed (6 orientations, RS items, grid
actions) for the ``zhao`` and ``com`` rules at several batch sizes, on one CPU thread, next to
the reference loop of ``tests/reference.py`` playing the same sequences; plus the memory held
by the env state at the largest batch. Actions are uniformly random feasible ones, drawn
outside the timed region; auto-resets are inside it.

    python benchmarks/bench_env.py --out benchmarks/results/env.json
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from binpack.envs import PackingEnv  # noqa: E402
from binpack.io import write_atomic  # noqa: E402
from reference import ReferencePackingEnv  # noqa: E402


def random_feasible(mask: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    scores = torch.rand(mask.shape, generator=generator).masked_fill_(~mask, -1.0)
    return scores.argmax(-1)


def bench_batched(support: str, batch: int, min_steps: int, min_seconds: float) -> dict:
    env = PackingEnv(batch_size=batch, items="rs", orientations=6, support=support, seed=0)
    generator = torch.Generator().manual_seed(0)
    td = env.reset()
    for _ in range(3):  # warm-up
        td["action"] = random_feasible(td["action_mask"], generator)
        td = env.step(td)["next"]
    elapsed, steps = 0.0, 0
    while steps < min_steps or elapsed < min_seconds:
        td["action"] = random_feasible(td["action_mask"], generator)
        start = time.perf_counter()
        td = env.step(td)["next"]
        if td["done"].any():
            td["_reset"] = td["done"].clone()
            td = env.reset(td)
        elapsed += time.perf_counter() - start
        steps += 1
    state_bytes = sum(t.numel() * t.element_size() for t in env._state.values(include_nested=True, leaves_only=True))
    return {
        "support": support,
        "batch": batch,
        "steps": steps,
        "seconds": elapsed,
        "env_steps_per_s": batch * steps / elapsed,
        "ms_per_batched_step": 1e3 * elapsed / steps,
        "state_mb": state_bytes / 2**20,
    }


def bench_reference(support: str, sequences: list, min_seconds: float) -> dict:
    rng = random.Random(0)
    elapsed, steps = 0.0, 0
    index = 0
    while elapsed < min_seconds:
        env = ReferencePackingEnv((10, 10, 10), sequences[index % len(sequences)], n_orient=6, support=support)
        index += 1
        start = time.perf_counter()
        env.reset()
        while not env.done:
            mask = env.mask()
            env.step(rng.choice([a for a, ok in enumerate(mask) if ok]))
            steps += 1
        elapsed += time.perf_counter() - start
    return {"support": support, "steps": steps, "seconds": elapsed, "env_steps_per_s": steps / elapsed}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "env.json")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--seconds", type=float, default=3.0, help="minimum timed seconds per point")
    args = parser.parse_args()
    torch.set_num_threads(1)
    sequences_env = PackingEnv(batch_size=16, items="rs", seed=0)
    sequences_env.reset()
    sequences = [sequences_env.current_sequence(i) for i in range(16)]
    results = {"machine": platform.platform(), "processor": platform.processor(), "torch_threads": 1, "points": []}
    for support in ("zhao", "com"):
        reference = bench_reference(support, sequences, args.seconds)
        print(f"{support:5s} reference      {reference['env_steps_per_s']:>12,.0f} steps/s", flush=True)
        results.setdefault("reference", []).append(reference)
        for batch in args.batches:
            point = bench_batched(support, batch, min_steps=5, min_seconds=args.seconds)
            point["speedup_vs_reference"] = point["env_steps_per_s"] / reference["env_steps_per_s"]
            results["points"].append(point)
            print(
                f"{support:5s} N={batch:<5d} {point['env_steps_per_s']:>12,.0f} steps/s "
                f"({point['ms_per_batched_step']:.2f} ms/step, x{point['speedup_vs_reference']:.0f} reference, "
                f"state {point['state_mb']:.1f} MB)",
                flush=True,
            )
    write_atomic(args.out, json.dumps(results, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

"""Rollouts: play item sequences with a policy, batched, and summarise them.

The library part of evaluation (:mod:`binpack.evaluate` is the command line around it, and
``binpack.train`` validates through it): :func:`run_episodes` plays each sequence of an env's
item source once with the policy's deterministic action, :func:`decision_latency` times single
decisions (:func:`cpu_model` names the CPU they ran on), :func:`summarize` turns the
:class:`EpisodeRecord` list into the summary's numbers.

Example:
    >>> from binpack.envs import PackingEnv
    >>> from binpack.heuristics import make_heuristic
    >>> env = PackingEnv(batch_size=4, items="cut1", orientations=2, support="zhao")
    >>> records, wall = run_episodes(make_heuristic("dbl", env), env, num_sequences=8, progress=False)
    >>> [r.index for r in records] == list(range(8))
    True
    >>> summarize(records, wall)["num_sequences"]
    8
"""

from __future__ import annotations

import math
import platform
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from binpack.envs import PackingEnv
from binpack.checks import require_int


@dataclass
class EpisodeRecord:
    """One played sequence (a line of ``placements.jsonl``: :meth:`to_json`, read back by
    :func:`binpack.placements.read_placements`)."""

    index: int
    items: list
    placements: list
    utilization: float
    num_items: int
    weights: list | None = None  # the items' weights, where they have them

    def to_json(self) -> dict:
        record = {
            "index": self.index,
            "items": self.items,
            "placements": self.placements,
            "utilization": self.utilization,
            "num_items": self.num_items,
        }
        if self.weights is not None:
            record["weights"] = self.weights
        return record


def run_episodes(
    policy: Callable[[TensorDictBase], TensorDictBase],
    env: PackingEnv,
    num_sequences: int,
    progress: bool = True,
    first_sequence: int = 0,
) -> tuple[list[EpisodeRecord], float]:
    """Play sequences ``first_sequence .. + num_sequences`` once each with ``policy``.

    The env's slots take the sequences in order as they free up; slots with nothing left to
    play stay ended. Returns the records in sequence order and the wall time. A sequence
    file must hold them all (the env itself cycles a file, for training).
    """
    (batch,) = env.batch_size
    first_sequence = require_int("first_sequence", first_sequence, minimum=0)
    num_sequences = require_int("num_sequences", num_sequences, minimum=0)
    stop = first_sequence + num_sequences
    available = env.source.num_sequences
    if available is not None and stop > available:
        raise ValueError(f"{getattr(env.source, 'name', 'the item source')} holds {available} sequences, fewer than "
                         f"first_sequence + num_sequences = {first_sequence} + {num_sequences}")
    env.next_sequence_index = first_sequence
    records: dict[int, EpisodeRecord] = {}
    bar = _progress(num_sequences, progress)
    start = time.perf_counter()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        reset = torch.zeros(batch, 1, dtype=torch.bool, device=env.device)
        reset[: min(batch, num_sequences)] = True
        td = env.reset(_reset_td(env, reset))
        live = reset.squeeze(1).clone()
        while live.any():
            td = policy(td)
            td = env.step(td)["next"]
            finished = live & td["done"].squeeze(1)
            for slot in finished.nonzero().squeeze(1).tolist():
                index = int(td["sequence_index"][slot])
                records[index] = EpisodeRecord(
                    index=index,
                    items=env.current_sequence(slot),
                    placements=env.placed_boxes(slot),
                    utilization=float(td["utilization"][slot]),
                    num_items=int(td["num_items"][slot]),
                    weights=env.current_weights(slot),
                )
                bar.update(1)
            live &= ~finished
            if finished.any():
                left = max(0, stop - env.next_sequence_index)
                restart = finished.nonzero().squeeze(1)[:left]
                if len(restart):
                    flags = torch.zeros(batch, 1, dtype=torch.bool, device=env.device)
                    flags[restart] = True
                    td.set("_reset", flags)
                    td = env.reset(td)
                    live[restart] = True
                if bar.total:
                    bar.set_postfix(utilization=f"{statistics.fmean(r.utilization for r in records.values()):.3f}")
    bar.close()
    wall = time.perf_counter() - start
    return [records[i] for i in sorted(records)], wall


def _reset_td(env: PackingEnv, flags: torch.Tensor):
    """A partial reset of the slots in ``flags``; the others stay ended (nothing to play)."""
    idle = ~flags
    return TensorDict({"_reset": flags, "done": idle, "terminated": idle.clone()}, batch_size=env.batch_size,
                      device=env.device)


def _progress(total: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="sequences", disable=not enabled, dynamic_ncols=True)


def decision_latency(
    policy: Callable[[TensorDictBase], TensorDictBase],
    make_env: Callable[[], PackingEnv],
    decisions: int = 200,
) -> dict:
    """Latency of single decisions (batch 1, one CPU thread): p50/p99/mean in ms (None for
    ``decisions=0``, which measures nothing)."""
    decisions = require_int("latency_decisions", decisions, minimum=0)
    if decisions == 0:
        return {"decision_ms_p50": None, "decision_ms_p99": None, "decision_ms_mean": None, "decisions": 0}
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    env = make_env()
    times = []
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = env.reset()
            policy(td.clone())  # warm-up (lazy initialisation, caches)
            while len(times) < decisions:
                start = time.perf_counter()
                td = policy(td)
                times.append(time.perf_counter() - start)
                td = env.step(td)["next"]
                if td["done"].all():
                    td = env.reset()
    finally:
        torch.set_num_threads(threads)
    times_ms = sorted(1e3 * t for t in times)
    return {
        "decision_ms_p50": _quantile(times_ms, 0.50),
        "decision_ms_p99": _quantile(times_ms, 0.99),
        "decision_ms_mean": statistics.fmean(times_ms),
        "decisions": len(times_ms),
    }


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; elsewhere what :mod:`platform` knows): latencies
    are only comparable on one CPU model."""
    cpuinfo = Path("/proc/cpuinfo")
    for line in cpuinfo.read_text().splitlines() if cpuinfo.exists() else []:
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _quantile(sorted_values: list[float], q: float) -> float:
    position = q * (len(sorted_values) - 1)
    low = math.floor(position)
    high = min(low + 1, len(sorted_values) - 1)
    return sorted_values[low] + (sorted_values[high] - sorted_values[low]) * (position - low)


def summarize(records: list[EpisodeRecord], wall_s: float) -> dict:
    """Utilisation and #items statistics of played sequences, and the batched throughput."""
    utilization = [r.utilization for r in records]
    items = [r.num_items for r in records]
    return {
        "num_sequences": len(records),
        "utilization_mean": statistics.fmean(utilization),
        "utilization_std": statistics.pstdev(utilization),
        "utilization_min": min(utilization),
        "utilization_max": max(utilization),
        "items_mean": statistics.fmean(items),
        "items_std": statistics.pstdev(items),
        "items_per_s": sum(items) / wall_s if wall_s > 0 else float("nan"),
        "episodes_wall_s": wall_s,
    }


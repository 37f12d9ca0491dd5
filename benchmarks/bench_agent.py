"""Agent benchmark: decision latency of the diffusion actor and training throughput.

* Latency: single decisions at batch 1 on one CPU thread, on states of real RS episodes
  (6 orientations, ``com``, 600 grid actions), for DDPM with T = 100 (the paper) and DDIM with
  10 and 5 steps, plus the categorical actor; p50/p99 over ``--decisions`` decisions, measured
  through :func:`binpack.evaluate.decision_latency` (the harness' own code).
* Training: env frames/s and gradient updates/s of the default ``binpack.train`` config on
  all cores, for ``--frames`` frames.

    python benchmarks/bench_agent.py --out benchmarks/results/agent.json
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import torch

from binpack.envs import PackingEnv
from binpack.evaluate import decision_latency, write_atomic
from binpack.factory import agent_dims, build_agent

ROOT = Path(__file__).resolve().parents[1]


def latency(decisions: int) -> list[dict]:
    from omegaconf import OmegaConf

    def make_env():
        return PackingEnv(batch_size=1, items=str(ROOT / "data" / "test" / "rs.npz"), orientations=6, support="com")

    rows = []
    diffusion = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "agent" / "diffusion.yaml"))
    categorical = OmegaConf.to_container(OmegaConf.load(ROOT / "conf" / "agent" / "categorical.yaml"))
    variants = [
        ("diffusion DDPM T=100", diffusion, {"sampler": "ddpm"}),
        ("diffusion DDIM 10 steps", diffusion, {"sampler": "ddim", "sample_steps": 10}),
        ("diffusion DDIM 5 steps", diffusion, {"sampler": "ddim", "sample_steps": 5}),
        ("categorical", categorical, None),
    ]
    for label, agent, chain in variants:
        agent = dict(agent)
        if chain is not None:
            agent["diffusion"] = {**agent["diffusion"], **chain}
        torch.manual_seed(0)
        actor, _ = build_agent(agent, agent_dims(make_env()))
        actor.eval()
        result = decision_latency(actor, make_env, decisions)
        rows.append({"policy": label, **result})
        print(f"{label:26s} p50 {result['decision_ms_p50']:.2f} ms  p99 {result['decision_ms_p99']:.2f} ms", flush=True)
    return rows


def training(frames: int) -> dict:
    from hydra import compose, initialize_config_dir

    from binpack.train import train

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"collector.total_frames={frames}", "logger.wandb=false",
                                          f"validation.every_frames={10 * frames}", "validation.num_sequences=10"])
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        progress = train(cfg, Path(folder))
        wall = time.perf_counter() - start
    result = {
        "frames": progress["frames"],
        "updates": progress["updates"],
        "wall_s": wall,
        "frames_per_s": progress["frames"] / wall,
        "updates_per_s": progress["updates"] / wall,
        "threads": cfg.threads,
        "config": "conf/train.yaml defaults (diffusion agent, RS, paper setting)",
    }
    print(f"training: {result['frames_per_s']:.0f} frames/s, {result['updates_per_s']:.1f} updates/s", flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "agent.json")
    parser.add_argument("--decisions", type=int, default=500)
    parser.add_argument("--frames", type=int, default=6000)
    args = parser.parse_args()
    results = {"machine": platform.platform(), "latency": latency(args.decisions), "training": training(args.frames)}
    write_atomic(args.out, json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

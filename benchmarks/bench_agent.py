"""Agent benchmark: decision latency of the diffusion actor and training throughput.

* Latency: single decisions at batch 1 on one CPU thread, on states of real RS episodes
  (6 orientations, ``com``, 600 grid actions), for DDPM with T = 100 (the paper) and DDIM with
  10 and 5 steps, plus the categorical actor; p50/p99 over ``--decisions`` decisions, measured
  through :func:`binpack.evaluate.decision_latency` (the harness' own code).
* Training: env frames/s, sampled transitions/s and gradient updates/s of ``binpack.train`` on
  both cores (one process, ``threads=2``; the async row: learner and collection worker one
  thread each) for ``--frames`` frames, for the tuned configuration
  (``+experiment=scale_diffusion``, replay ratio 1) in float32, with the learner in bfloat16
  (``precision=bfloat16``) and with async collection, PPO and the Table II defaults;
  validation is off during the measurement. The bfloat16 row is skipped (and says why) on a CPU
  without native bfloat16 (AVX512-BF16 or AMX), where autocast emulates it: on an AVX2-only AMD
  EPYC it ran at 151 against 1,111 frames/s in float32 (``--emulated-bfloat16``, below).

    python benchmarks/bench_agent.py --out benchmarks/results/agent.json
    python benchmarks/bench_agent.py --rows 0 1 --frames 30000 --decisions 300 --emulated-bfloat16 \
        --out benchmarks/results/agent-bfloat16-emulated.json   # what the skipped row would cost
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
from binpack.factory import agent_dims, build_agent, native_bfloat16
from binpack.io import write_atomic
from binpack.rollout import cpu_model, decision_latency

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


# (label, overrides, share of --frames): the Table II defaults run at about 150 frames/s
TRAINING = [
    ("scale_diffusion (tuned: candidates, 256 envs, batch 256, replay ratio 1)", ["+experiment=scale_diffusion"], 1.0),
    ("scale_diffusion, precision=bfloat16 (the learner's hidden layers in bfloat16, output layers float32)",
     ["+experiment=scale_diffusion", "precision=bfloat16"], 1.0),
    ("scale_diffusion, async collection (a worker process collects while the learner trains, 1 thread each)",
     ["+experiment=scale_diffusion", "collector.sync=false", "threads=1"], 1.0),
    ("scale_ppo categorical (PPO, 4 epochs over 8,192-frame batches)", ["+experiment=scale_ppo", "agent=categorical"],
     0.5),
    ("Table II defaults (grid, DDPM T=100, 16 envs, batch 64, replay ratio 4)", [], 0.05),
    ("scale_small (less compute per frame: 32 candidates, critic width 32, a 2-step training chain, batch 512)",
     ["+experiment=scale_small"], 1.0),
]


def training(frames: int, only: list[int] | None = None, emulated_bfloat16: bool = False) -> list[dict]:
    """The rows of ``TRAINING`` (all, or those indexed by ``only``) trained for their share of
    ``frames``; ``emulated_bfloat16`` runs the bfloat16 row also on a CPU without native bfloat16."""
    from hydra import compose, initialize_config_dir

    from binpack.train import train

    rows = []
    for index, (label, overrides, share) in enumerate(TRAINING):
        if only is not None and index not in only:
            continue
        if "precision=bfloat16" in overrides and native_bfloat16("cpu") is False and not emulated_bfloat16:
            rows.append({"config": label, "overrides": overrides,
                         "skipped": f"no native bfloat16 on this CPU ({cpu_model()}): autocast would emulate it"})
            print(f"{label}: skipped, {rows[-1]['skipped']}", flush=True)
            continue
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            threads = [] if any(o.startswith("threads=") for o in overrides) else ["threads=2"]
            cfg = compose("train", overrides=[*overrides, *threads, "env=rs", "logger.wandb=false", "progress_bar=false",
                                              "validation.every_frames=1000000000",
                                              "validation.num_sequences=10",
                                              f"collector.total_frames={int(frames * share)}"])
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            progress = train(cfg, Path(folder))
            wall = time.perf_counter() - start
        row = {
            "config": label,
            "overrides": overrides,
            "frames": progress["frames"],
            "updates": progress["updates"],
            "sampled": progress["sampled"],
            "wall_s": wall,
            "frames_per_s": progress["frames"] / wall,
            "sampled_per_s": progress["sampled"] / wall,
            "updates_per_s": progress["updates"] / wall,
            "batch_size": cfg.optim.batch_size,
            "threads": cfg.threads,
        }
        rows.append(row)
        print(f"{label}: {row['frames_per_s']:.0f} frames/s, {row['sampled_per_s']:.0f} sampled/s, "
              f"{row['updates_per_s']:.1f} updates/s", flush=True)
    return rows


def replay_bytes_per_transition() -> dict:
    """Bytes one stored transition takes in the replay storage of the tuned config (the
    compact keys of :func:`binpack.factory.stored_transitions`), and 1,000,000 of them."""
    from hydra import compose, initialize_config_dir
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from binpack.factory import make_agent, make_collection_env, stored_transitions
    from binpack.objectives import n_step_transitions

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=["+experiment=scale_diffusion", "env=rs", "logger.wandb=false"])
    env = make_collection_env(cfg, batch_size=8, seed=0)
    actor, _ = make_agent(cfg, env.base_env)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = env.rollout(4, actor, break_when_any_done=False)
    stored = stored_transitions(n_step_transitions(batch, cfg.loss.n_steps, cfg.loss.gamma), env.base_env.container)
    per_key = {"/".join(key if isinstance(key, tuple) else (key,)): value[0].numel() * value.element_size()
               for key, value in stored.items(include_nested=True, leaves_only=True)}
    total = sum(per_key.values())
    return {"bytes_per_transition": total, "gib_per_million": total * 1e6 / 2**30, "per_key": per_key}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "agent.json")
    parser.add_argument("--decisions", type=int, default=500)
    parser.add_argument("--frames", type=int, default=200000)
    parser.add_argument("--rows", type=int, nargs="*", help="train only these rows of TRAINING (0-based)")
    parser.add_argument("--emulated-bfloat16", action="store_true",
                        help="run the bfloat16 row also where the CPU has no native bfloat16")
    args = parser.parse_args()
    if args.rows is not None and not set(args.rows) <= set(range(len(TRAINING))):
        parser.error(f"--rows: each must be in 0..{len(TRAINING) - 1}, got {args.rows}")
    replay = replay_bytes_per_transition()
    print(f"replay: {replay['bytes_per_transition']} bytes per transition, "
          f"{replay['gib_per_million']:.2f} GiB per 1,000,000", flush=True)
    results = {"machine": platform.platform(), "cpu": cpu_model(), "replay": replay, "latency": latency(args.decisions),
               "training": training(args.frames, args.rows, args.emulated_bfloat16)}
    write_atomic(args.out, json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

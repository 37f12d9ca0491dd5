"""Where the training loop's time goes, and what the network choices of the tuned config buy.

Trains ``+experiment=scale_diffusion`` on RS for ``--frames`` frames (one process, both cores,
validation off) three ways, from the networks the loop started with to the shipped ones, and
profiles the last one with cProfile (the top entries by own time):

* ``wide``: encoder (16, 32, 32), denoiser width 64, two critics with their own encoders, critic
  width 128;
* ``shared critic``: the same with one encoder for both critic heads, critic width 64;
* ``features recomputed``: the tuned networks below, with the candidate features computed
  by the policy and again by the loss for every replayed state (``collector.candidate_features=false``);
* ``tuned``: encoder (16, 32), denoiser width 32, shared critic encoder, critic width 64 (the
  ``scale`` config), the candidate features computed once per collected state.

Three more variants are not trained anywhere, only timed: ``narrow critic`` (critic width 32),
``batch 512`` (the same replay ratio in half the updates) and ``collection only`` (a replay
ratio so small that no update is made: what collecting alone costs). Then ``small``
(``+experiment=scale_small``: 32 candidates, critic width 32, a 2-step training chain, batch
512) and three steps further from it, each trained in experiments/README.md ("Less compute
per frame"), and two steps back towards the tuned config (its 64 candidates; then its critic
width too), which leaves only its 2-step training chain and batch 512; and that one acting with the
2-step chain too (DDIM 2 steps instead of 5). ``--only`` times the named variants; ``--no-profile`` times ``tuned`` without
cProfile too.

    python benchmarks/profile_training.py --out benchmarks/results/profile.json
    python benchmarks/profile_training.py --no-profile --frames 102400 --only tuned small \
        "small, encoder (8, 16)" "small, encoder (8, 16), embedding 64" "small, 512 envs, batch 1024" \
        --out benchmarks/results/profile-small.json
    python benchmarks/profile_training.py --no-profile --frames 102400 --only tuned small "small, 64 candidates" \
        "small, 64 candidates, critic width 64" --out benchmarks/results/profile-small-k64.json
    python benchmarks/profile_training.py --no-profile --frames 102400 --only tuned \
        "small, 64 candidates, critic width 64" "small, 64 candidates, critic width 64, acting with 2 steps" \
        --out benchmarks/results/profile-chain2.json
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import platform
import pstats
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = {
    "wide": ["agent.channels=[16,32,32]", "agent.hidden=64", "agent.critic_hidden=128",
             "agent.shared_critic_encoder=false"],
    "shared critic": ["agent.channels=[16,32,32]", "agent.hidden=64", "agent.critic_hidden=64"],
    "features recomputed": ["collector.candidate_features=false"],
    "tuned": [],
    "narrow critic": ["agent.critic_hidden=32"],
    "batch 512": ["optim.batch_size=512"],
    "collection only": ["optim.replay_ratio=0.0001"],
}
SMALL = ["+experiment=scale_small"]  # in place of scale_diffusion
VARIANTS.update({"small": SMALL, "small, encoder (8, 16)": [*SMALL, "agent.channels=[8,16]"],
                 "small, encoder (8, 16), embedding 64": [*SMALL, "agent.channels=[8,16]", "agent.embedding=64"],
                 "small, 512 envs, batch 1024": [*SMALL, "collector.envs=512", "optim.batch_size=1024"],
                 # back towards the tuned config: its 64 candidates, then its critic width too
                 "small, 64 candidates": [*SMALL, "env.num_candidates=64"],
                 "small, 64 candidates, critic width 64": [*SMALL, "env.num_candidates=64", "agent.critic_hidden=64"]})
# the last step: the tuned config but for small's 2-step training chain and batch 512; then acting with that chain too
VARIANTS["small, 64 candidates, critic width 64, acting with 2 steps"] = [
    *VARIANTS["small, 64 candidates, critic width 64"], "agent.diffusion.sample_steps=2"]


def run(frames: int, overrides: list[str], profile: bool) -> dict:
    from hydra import compose, initialize_config_dir

    from binpack.train import train

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        experiment = [o for o in overrides if o.startswith("+experiment=")] or ["+experiment=scale_diffusion"]
        cfg = compose("train", overrides=[*experiment, "env=rs", "logger.wandb=false",
                                          "progress_bar=false", "threads=2", "validation.every_frames=1000000000",
                                          "validation.num_sequences=10", f"collector.total_frames={frames}",
                                          *[o for o in overrides if o not in experiment]])
    profiler = cProfile.Profile() if profile else None
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        if profiler:
            profiler.enable()
        progress = train(cfg, Path(folder))
        if profiler:
            profiler.disable()
        wall = time.perf_counter() - start
    row = {"overrides": overrides, "frames": progress["frames"], "updates": progress["updates"],
           "wall_s": wall, "frames_per_s": progress["frames"] / wall, "sampled_per_s": progress["sampled"] / wall}
    if profiler:
        stream = io.StringIO()
        pstats.Stats(profiler, stream=stream).sort_stats("tottime").print_stats(15)
        row["profile_top"] = [line for line in stream.getvalue().splitlines() if line.strip()][-16:]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "profile.json")
    parser.add_argument("--frames", type=int, default=100000)
    parser.add_argument("--only", nargs="+", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--no-profile", dest="profile", action="store_false")
    args = parser.parse_args()
    from binpack.io import write_atomic

    results = {"machine": platform.platform(), "frames": args.frames, "variants": {}}
    for name in args.only:
        results["variants"][name] = run(args.frames, VARIANTS[name], profile=args.profile and name == "tuned")
        row = results["variants"][name]
        print(f"{name:14s} {row['frames_per_s']:6.0f} frames/s  {row['sampled_per_s']:6.0f} sampled/s", flush=True)
    if "profile_top" in results["variants"].get("tuned", {}):
        print("\n".join(results["variants"]["tuned"]["profile_top"]))
    write_atomic(args.out, json.dumps(results, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

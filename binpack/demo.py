"""``make demo``: what this codebase is for, in under 5 minutes on 2 CPU cores.

1. The shipped diffusion agent (``checkpoints/paper-rs.pt``) against the best heuristics on the
   first ``--sequences`` RS test sequences (the paper's setting: 6 orientations, ``com``
   support), through the one evaluation harness: a small table of utilisation, items and
   decision latency.
2. A render of the agent's packing of test sequence 0 (``outputs/demo/packing.png``).
3. A short training run of the same configuration (``+experiment=scale_diffusion``) with its
   progress: frames/s, updates and validation utilisation as it learns.

    python -m binpack.demo [--sequences 200] [--frames 60000] [any binpack.train override ...]

Everything lands in ``outputs/demo/``.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import sys
from pathlib import Path

from binpack.evaluate import CONFIG_DIR, RESOURCE_ROOT, evaluate, exit_on_bad_input, trained_env
from binpack.render import render_png

CHECKPOINT = "checkpoints/paper-rs.pt"
HEURISTICS = ("best_fit", "macs", "online_bph", "dbl")
OUT = Path("outputs/demo")


def comparison(num_sequences: int) -> list[tuple[str, dict, list]]:
    """(policy, summary, records) of the shipped agent and the heuristics on the RS test file."""
    setting = {"container": (10, 10, 10), "orientations": 6, "support": "com"}
    rows = []
    for policy in (CHECKPOINT, *HEURISTICS):
        env = trained_env(setting, policy) if policy.endswith(".pt") else setting
        summary, records = evaluate(policy, env, "data/test/rs.npz", num_sequences=num_sequences,
                                    latency_decisions=100, progress=False)
        rows.append((policy, summary, records))
        print(f"  evaluated {policy}", flush=True)
    return rows


def table(rows) -> str:
    lines = ["| policy | utilisation | #items | decision ms p50 / p99 |", "|---|---|---|---|"]
    for policy, summary, _ in rows:
        name = f"**diffusion agent** ({Path(policy).name})" if policy.endswith(".pt") else policy
        lines.append(f"| {name} | {100 * summary['utilization_mean']:.1f}% ± {100 * summary['utilization_std']:.1f} "
                     f"| {summary['items_mean']:.1f} | {summary['decision_ms_p50']:.2f} / "
                     f"{summary['decision_ms_p99']:.2f} |")
    return "\n".join(lines)


def short_training(frames: int, overrides: list[str]) -> dict:
    from hydra import compose, initialize_config_dir

    from binpack.train import train

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("train", overrides=[
            "+experiment=scale_diffusion", "env=rs", f"collector.total_frames={frames}", "collector.init_frames=4096",
            f"validation.every_frames={max(frames // 3, 1)}", "validation.num_sequences=50", "logger.wandb=false",
            "logger.log_every=8", "resume=false", *overrides])
    run_dir = OUT / "training"
    shutil.rmtree(run_dir, ignore_errors=True)  # the demo's own folder: each demo trains afresh
    return train(cfg, run_dir)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sequences", type=int, default=200, help="RS test sequences in the comparison")
    parser.add_argument("--frames", type=int, default=60000, help="frames of the short training run")
    args, overrides = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    with exit_on_bad_input("binpack.demo"):
        if not (RESOURCE_ROOT / CHECKPOINT).exists():
            raise FileNotFoundError(f"{CHECKPOINT}: the shipped agent is part of the repository checkout")
        print(f"1. The shipped agent against the heuristics, first {args.sequences} RS test sequences "
              f"(6 orientations, com support):", flush=True)
        rows = comparison(args.sequences)
        print(table(rows))
        agent_records = rows[0][2]
        picture = render_png((10, 10, 10), agent_records[0].placements, OUT / "packing.png",
                             title=f"diffusion agent, RS test sequence 0: {100 * agent_records[0].utilization:.1f}%")
        print(f"\n2. Render of the agent's packing of test sequence 0: {picture}\n")
        print(f"3. A short training run ({args.frames} frames, +experiment=scale_diffusion):", flush=True)
        progress = short_training(args.frames, overrides)
    print(f"trained {progress['frames']} frames with {progress['updates']} updates in {progress['wall_s']:.0f} s "
          f"({progress['frames'] / progress['wall_s']:.0f} frames/s); best validation utilisation "
          f"{100 * progress['best_validation']:.1f}% (run folder {OUT / 'training'})")


if __name__ == "__main__":
    main()

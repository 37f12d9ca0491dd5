"""Validate PPO diffusion checkpoints in any setting, also ones they were not trained in.

Each (checkpoint, dataset, setting) is the training app's validation: the deterministic policy
on 200 (``--num-sequences``) sequences of the dataset's training generator at seed 7777 (never
the test files), with the checkpoint's actor loaded as ``init_from`` loads it (the same agent
config, possibly another env). Results go to ``results/cross_setting.json`` (one entry per
triple and sequence count; later calls add to it).

    python experiments/cross_setting.py --checkpoint checkpoints/zhao-cut2.pt --datasets cut2 rs --settings zhao2
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from train_all import SETTINGS

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "cross_setting.json"


def cross_validation(checkpoint: Path, dataset: str, setting: str, num_sequences: int = 200) -> float:
    from hydra import compose, initialize_config_dir

    from binpack.evaluate import CONFIG_DIR
    from binpack.factory import agent_config, make_agent, make_env
    from binpack.train import init_weights, run_config, validate

    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        cfg = compose("train", overrides=["+experiment=scale_ppo_diffusion", "agent=diffusion", f"env={dataset}",
                                          *SETTINGS[setting], f"validation.num_sequences={num_sequences}"])
    probe = make_env(cfg, batch_size=1)
    actor, critic = make_agent(cfg, probe)
    init_weights(checkpoint, actor, critic, agent_config(cfg), run_config(cfg, probe))
    return validate(actor, cfg)


def main() -> None:
    import torch

    from binpack.io import write_atomic

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--datasets", nargs="+", choices=["rs", "cut1", "cut2"], required=True)
    parser.add_argument("--settings", nargs="+", choices=list(SETTINGS), required=True)
    parser.add_argument("--num-sequences", type=int, default=200,
                        help="validation sequences (200 as in training; more to tell close checkpoints apart)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = json.loads(OUT.read_text()) if OUT.exists() else {}
    name = str(args.checkpoint.resolve().relative_to(ROOT)) if args.checkpoint.resolve().is_relative_to(ROOT) \
        else str(args.checkpoint)
    for dataset in args.datasets:
        for setting in args.settings:
            score = cross_validation(args.checkpoint, dataset, setting, args.num_sequences)
            key = f"{name} {dataset} {setting}" + (f" {args.num_sequences}" if args.num_sequences != 200 else "")
            results[key] = {"checkpoint": name, "dataset": dataset, "setting": setting,
                            "num_sequences": args.num_sequences, "validation_utilization": score}
            write_atomic(OUT, json.dumps(results, indent=2, sort_keys=True) + "\n")  # each result as it comes
            print(f"{name} on {dataset}, {setting}, {args.num_sequences} sequences: {100 * score:.1f}%")


if __name__ == "__main__":
    main()

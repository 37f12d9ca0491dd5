"""``make demo``: a few minutes of CPU training on RS, then the evaluation harness on 200 test
sequences, printing the summary and writing a render of the first packing.

    python -m binpack.demo [any binpack.train override ...]

Everything lands in ``outputs/demo/`` (the run folder: checkpoints, logs, ``evaluation/``,
``packing.png``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from binpack.config import env_kwargs
from binpack.evaluate import REPO_ROOT, evaluate, exit_on_bad_input, markdown_table, write_evaluation

DEMO_OVERRIDES = [
    "env=rs",
    "agent=diffusion",
    "collector.total_frames=12000",
    "validation.every_frames=6000",
    "validation.num_sequences=50",
    "resume=false",
]


def main(argv: list[str] | None = None) -> None:
    from hydra import compose, initialize_config_dir

    from binpack.render import render_png
    from binpack.train import train

    overrides = DEMO_OVERRIDES + list(sys.argv[1:] if argv is None else argv)
    with initialize_config_dir(config_dir=str(REPO_ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=overrides)
    run_dir = Path("outputs/demo")
    with exit_on_bad_input("binpack.demo"):
        progress = train(cfg, run_dir)
        print(f"trained {progress['frames']} frames, {progress['updates']} updates, "
              f"best validation utilisation {progress['best_validation']:.3f}")
        summary, records = evaluate(str(run_dir / "best.pt"), env_kwargs(cfg.env), cfg.env.test_file,
                                    num_sequences=200, latency_decisions=200, progress=True)
    write_evaluation(run_dir / "evaluation", summary, records)
    render_png(cfg.env.container, records[0].placements, run_dir / "packing.png",
               title=f"RS sequence 0: {100 * records[0].utilization:.1f}%")
    print(markdown_table(summary))
    print(f"wrote {run_dir / 'evaluation'} and {run_dir / 'packing.png'}")


if __name__ == "__main__":
    main()

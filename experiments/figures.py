"""Figures of the experiments report, from the committed runs' logs and evaluations.

* ``training_curves.png``: actor loss against frames (the paper's Fig. 7) and utilisation
  (training episodes and held-out validation) against frames, diffusion vs categorical, per
  dataset, from ``outputs/runs/*/logs/csv``;
* ``packings.png``: one packing per dataset by the diffusion agent (the paper's Fig. 8);
* ``cut2_steps.png``: a step sequence on CUT-2 (the paper's Fig. 9);
  both from the agent evaluations' ``placements.jsonl``.

    python experiments/figures.py
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "results" / "figures"
DATASETS = ("rs", "cut1", "cut2")


def series(run: Path, name: str) -> tuple[list[float], list[float]]:
    path = run / "logs" / "csv" / "scalars" / f"{name}.csv"
    if not path.exists():
        return [], []
    kept: list[tuple[float, float]] = []
    with path.open() as stream:
        for row in csv.reader(stream):
            if not row:
                continue
            step = float(row[0])
            while kept and kept[-1][0] >= step:  # a run restarted from an earlier frame: its later log wins
                kept.pop()
            kept.append((step, float(row[1])))
    return [s for s, _ in kept], [v for _, v in kept]


def smooth(values: list[float], window: int = 10) -> list[float]:
    return [sum(values[max(0, i - window + 1) : i + 1]) / len(values[max(0, i - window + 1) : i + 1])
            for i in range(len(values))]


def training_curves() -> None:
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(2, len(DATASETS), figsize=(4.2 * len(DATASETS), 6.4))
    for column, dataset in enumerate(DATASETS):
        for label, run_name, color in (("diffusion", f"paper-{dataset}", "tab:blue"),
                                       ("categorical", f"categorical-paper-{dataset}", "tab:orange")):
            run = ROOT / "outputs" / "runs" / run_name
            frames, loss = series(run, "loss_actor")
            if frames:
                axes[0, column].plot(frames, smooth(loss), color=color, label=label)
            frames, util = series(run, "train_utilization")
            if frames:
                axes[1, column].plot(frames, [100 * u for u in smooth(util)], color=color, alpha=0.5,
                                     label=f"{label} (training episodes)")
            frames, util = series(run, "validation_utilization")
            if frames:
                axes[1, column].plot(frames, [100 * u for u in util], "o-", color=color,
                                     label=f"{label} (validation, deterministic)")
        axes[0, column].set(title=f"{dataset.upper()}: actor loss", xlabel="env frames")
        axes[1, column].set(title=f"{dataset.upper()}: utilisation %", xlabel="env frames")
        for ax in axes[:, column]:
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    axes[1, 0].legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(OUT / "training_curves.png", dpi=120)


def packings() -> None:
    import matplotlib.pyplot as plt

    from binpack.placements import load_placements
    from binpack.render import draw_packing, render_steps

    figure = plt.figure(figsize=(4.2 * len(DATASETS), 4.4))
    for column, dataset in enumerate(DATASETS):
        path = ROOT / "outputs" / "agent-eval" / f"paper-{dataset}" / "trained_chain" / "placements.jsonl"
        if not path.exists():
            continue
        records = [json.loads(line) for line in path.read_text().splitlines()]
        best = max(records[:50], key=lambda r: r["utilization"])
        ax = figure.add_subplot(1, len(DATASETS), column + 1, projection="3d")
        draw_packing((10, 10, 10), best["placements"], ax=ax,
                     title=f"{dataset.upper()} #{best['index']}: {100 * best['utilization']:.1f}%")
        if dataset == "cut2":
            _, placed = load_placements(path, best["index"])
            render_steps((10, 10, 10), placed, OUT / "cut2_steps.png")
    figure.tight_layout()
    figure.savefig(OUT / "packings.png", dpi=120)


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    OUT.mkdir(parents=True, exist_ok=True)
    training_curves()
    packings()
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()

"""Figures of the experiments report, from the committed runs' logs and evaluations.

* ``training_curves.png``: held-out validation utilisation and the actor loss (the paper's
  Fig. 7) against frames, per dataset, for the paper-setting runs at scale against the previous
  agents, from ``results/curves/*.json`` (collected from ``outputs/runs/*/logs/csv`` when those
  exist); ``zhao_curves.png``: the same for the Zhao-setting runs (1 and 2 orientations, pilots);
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
RESULTS_V1 = ROOT / "experiments" / "results" / "agents_v1"


CURVES = ROOT / "experiments" / "results" / "curves"
SCALARS = ("validation_utilization", "train_utilization", "loss_actor", "loss_teacher", "frames_per_s")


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


def collect_curves(every: int = 20000) -> None:
    """Each run's logged scalars, thinned to one point per ``every`` frames (validation: every
    point), into ``results/curves/<run>.json``: the figure is redrawn from committed files."""
    CURVES.mkdir(parents=True, exist_ok=True)
    from binpack.io import write_atomic

    for run in sorted((ROOT / "outputs" / "runs").glob("*/logs")):
        curves = {}
        for name in SCALARS:
            frames, values = series(run.parent, name)
            keep = [i for i, f in enumerate(frames) if name == "validation_utilization" or i == 0
                    or int(f // every) != int(frames[i - 1] // every)]
            if keep:
                curves[name] = {"frames": [frames[i] for i in keep], "values": [values[i] for i in keep]}
        write_atomic(CURVES / f"{run.parent.name}.json", json.dumps(curves) + "\n")


PAPER_LINES = [("paper", "best_fit", "gray"), ("paper", "lookahead", "tab:red")]
ZHAO_LINES = [("zhao", "best_fit", "gray"), ("zhao2", "best_fit", "tab:brown")]


def baselines() -> dict:
    """The heuristics on the validation sequences of the training runs (the generator at the
    validation seed, 200 sequences), ``<setting>/<dataset>/<heuristic>``: the reference lines of
    the validation curves (cached in ``results/curves/baselines.json``; missing ones computed)."""
    path = CURVES / "baselines.json"
    result = json.loads(path.read_text()) if path.exists() else {}
    wanted = [(s, d, h) for s, h, _ in PAPER_LINES + ZHAO_LINES for d in DATASETS]
    if all(f"{s}/{d}/{h}" in result for s, d, h in wanted):
        return result
    from common import validation_env
    from train_all import ENV_SETTINGS

    from binpack.heuristics import make_heuristic
    from binpack.io import write_atomic
    from binpack.rollout import run_episodes

    for setting, dataset, name in wanted:
        if f"{setting}/{dataset}/{name}" in result:
            continue
        env = validation_env(dataset, batch_size=200, **ENV_SETTINGS[setting])
        records, _ = run_episodes(make_heuristic(name, env), env, 200, progress=False)
        result[f"{setting}/{dataset}/{name}"] = sum(r.utilization for r in records) / len(records)
    write_atomic(path, json.dumps(result, indent=2) + "\n")
    return result


def smooth(values: list[float], window: int = 10) -> list[float]:
    return [sum(values[max(0, i - window + 1) : i + 1]) / len(values[max(0, i - window + 1) : i + 1])
            for i in range(len(values))]


def curve(name: str, scalar: str):
    path = CURVES / f"{name}.json"
    if not path.exists():
        return [], []
    data = json.loads(path.read_text()).get(scalar, {"frames": [], "values": []})
    return data["frames"], data["values"]


PAPER_RUNS = [("diffusion (shipped)", "paper-{d}", "tab:blue", "-"),
              ("diffusion + search teacher", "paper-{d}-teacher", "tab:purple", "-"),
              ("diffusion, centred chain", "paper-{d}-centre", "tab:cyan", "-"),
              ("centred chain + teacher (confidence 0.5)", "paper-{d}-centre-teacher", "tab:pink", "-"),
              ("diffusion, seed 1", "paper-{d}-seed1", "tab:blue", ":"),
              ("diffusion, seed 2", "paper-{d}-seed2", "tab:blue", "--"),
              ("diffusion, seed 1, bfloat16 learner", "paper-{d}-seed1-bf16", "tab:brown", ":"),
              ("diffusion, scale_small (less compute per frame), to 4.4M", "paper-{d}-small-long", "tab:gray", "-"),
              ("diffusion, 2-step training chain, seed 1", "paper-{d}-seed1-chain2", "tab:red", ":"),
              ("2-step chain, actor lr 1e-4, seed 1", "paper-{d}-seed1-chain2-lr", "tab:red", "--"),
              ("2-step chain, acting with it too, seed 1", "paper-{d}-seed1-chain2-act2", "tab:red", "-."),
              ("2-step chain, acting with it too, seed 0, to 4.4M", "paper-{d}-chain2-act2-long", "tab:red", "-"),
              ("categorical", "categorical-paper-{d}", "tab:orange", "-"),
              ("categorical, PPO", "ppo-paper-{d}", "tab:green", "-"),
              ("diffusion, PPO", "ppo-diffusion-paper-{d}", "tab:olive", "-")]
ZHAO_RUNS = [("diffusion, 1 orientation, SAC (shipped on RS)", "zhao-{d}", "tab:blue", "-"),
             ("diffusion, 2 orientations, SAC", "zhao2-{d}", "tab:brown", "-"),
             ("1 or., categorical PPO", "zhao-{d}-ppo", "tab:green", "-"),
             ("1 or., diffusion PPO (shipped on CUT-1)", "zhao-{d}-ppo-diffusion", "tab:olive", "-"),
             ("1 or., diffusion PPO continued, lr annealed (shipped on CUT-2)", "zhao-{d}-ppo-diffusion-anneal",
              "tab:red", ":"),
             ("2 or., diffusion PPO", "zhao2-{d}-ppo-diffusion", "tab:olive", "--"),
             ("2 or., diffusion PPO, rates restarted at 1.4M", "zhao2-{d}-ppo-diffusion-restart", "tab:red", "--"),
             ("1 or., diffusion PPO, fresh, lr annealed from 400k, bf16", "zhao-{d}-ppo-diffusion-schedule",
              "tab:purple", ":"),
             ("2 or., diffusion PPO, networks twice as wide", "zhao2-{d}-ppo-diffusion-wide", "tab:purple", "--"),
             ("2 or., fine-tuned from a shipped 1-or. PPO agent (its frames only)", "zhao2-{d}-ppo-diffusion-transfer",
              "tab:pink", "--"),
             ("1 or., shipped CUT-2 agent fine-tuned at 1/3 the rates (its frames only)",
              "zhao-{d}-ppo-diffusion-finetune", "tab:pink", ":"),
             ("2 or., the same fine-tuning acting with the chain's noise", "zhao2-{d}-ppo-diffusion-transfer-noise",
              "tab:gray", "--"),
             ("1 or., the same fine-tuning acting with the chain's noise", "zhao-{d}-ppo-diffusion-finetune-noise",
              "tab:gray", ":"),
             ("2 or., the same fine-tuning, exact ratios from its first batch", "zhao2-{d}-ppo-diffusion-transfer-exact",
              "black", "--"),
             ("1 or., the same fine-tuning, exact ratios from its first batch", "zhao-{d}-ppo-diffusion-finetune-exact",
              "black", ":"),
             ("1 or., shipped CUT-2 agent fine-tuned at the configured rates, exact ratios",
              "zhao-{d}-ppo-diffusion-finetune-full", "tab:orange", ":"),
             ("2 or., exact-ratio fine-tuning with 8 PPO epochs", "zhao2-{d}-ppo-diffusion-transfer-epochs8",
              "tab:orange", "--"),
             ("1 or., the configured-rate fine-tuning with 8 PPO epochs", "zhao-{d}-ppo-diffusion-finetune-epochs8",
              "tab:brown", ":"),
             ("1 or., critic alone first 300k", "zhao-{d}-critic-first", "tab:cyan", "-")]


def training_curves(file: str, runs: list[tuple[str, str, str, str]], lines: list[tuple[str, str, str]]) -> None:
    """Validation utilisation (deterministic policy, 200 held-out generated sequences, 1,000 where
    a run says) and the actor loss against frames of ``runs`` (label, run name pattern, colour,
    line style) against the previous 40,000-frame agents of the first run pattern (their best
    validation, a marker at their last frame) and the heuristics' ``lines`` (setting, heuristic,
    colour)."""
    import matplotlib.pyplot as plt

    reference = baselines()
    figure, axes = plt.subplots(2, len(DATASETS), figsize=(4.6 * len(DATASETS), 7.0))
    for column, dataset in enumerate(DATASETS):
        top, bottom = axes[0, column], axes[1, column]
        for label, pattern, color, style in runs:
            frames, values = curve(pattern.format(d=dataset), "validation_utilization")
            if frames:
                top.plot(frames, [100 * v for v in values], style, color=color, marker=".", label=label)
            frames, values = curve(pattern.format(d=dataset), "loss_actor")
            if frames:
                bottom.plot(frames, smooth(values, 5), style, color=color, label=label)
        previous = RESULTS_V1 / f"{runs[0][1].format(d=dataset)}.json"
        if previous.exists():
            progress = json.loads(previous.read_text())["progress"]
            top.plot([progress["frames"]], [100 * progress["best_validation"]], "k*", markersize=10,
                     label="previous agent (40k frames, best validation)")
        for line_setting, name, color in lines:
            top.axhline(100 * reference[f"{line_setting}/{dataset}/{name}"], color=color, linestyle="--",
                        linewidth=1, label=f"{name} ({line_setting}, validation)")
        top.set(title=f"{dataset.upper()}: validation utilisation %", xlabel="env frames")
        bottom.set(title=f"{dataset.upper()}: actor loss", xlabel="env frames")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    # each column names its own runs (the pilots ran on one dataset), below its panels, off the curves
    for top, bottom in zip(axes[0], axes[1]):
        handles, labels = top.get_legend_handles_labels()
        bottom.legend(handles, labels, fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.24))
    figure.tight_layout()
    figure.savefig(OUT / file, dpi=120, bbox_inches="tight")


def packings() -> None:
    """The best of the first 50 test packings of each shipped paper-setting agent, from its
    evaluation's placements (``outputs/agent-eval``); left as it is when those are missing (a
    fresh checkout), not redrawn empty."""
    import matplotlib.pyplot as plt

    from binpack.placements import load_placements
    from binpack.render import draw_packing, render_steps

    paths = [ROOT / "outputs" / "agent-eval" / f"paper-{d}" / "trained_chain" / "placements.jsonl" for d in DATASETS]
    if not all(path.exists() for path in paths):
        print("packings.png left as it is: no evaluation placements under outputs/agent-eval")
        return
    figure = plt.figure(figsize=(4.2 * len(DATASETS), 4.4))
    for column, (dataset, path) in enumerate(zip(DATASETS, paths)):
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
    collect_curves()
    training_curves("training_curves.png", PAPER_RUNS, PAPER_LINES)
    training_curves("zhao_curves.png", ZHAO_RUNS, ZHAO_LINES)
    packings()
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()

"""Which support rule predicts physical stability? (issue: physics check)

For each policy, dataset and support rule (6 orientations), pack the test sequences through
the evaluation harness, replay every packing in MuJoCo (``binpack.physics``, sequential
drops) and record utilisation against the stable fraction. Writes
``experiments/results/physics/physics.json``, ``table.md`` and ``tradeoff.png``.

    python experiments/physics_rules.py --policies dbl --num 2000
    python experiments/physics_rules.py --policies "checkpoints/paper-{dataset}.pt" --num 500

``{dataset}`` in a policy stands for the dataset (each dataset's own shipped agent). Each
(policy, dataset, rule) cell is cached in ``outputs/physics/`` (its evaluation folder and a
``physics.json``, with the checkpoint's digest: a retrained agent at the same path is checked
again), so an interrupted run resumes. The report keeps the rows of its earlier
``physics.json`` and replaces those of the cells cached here, leaving out any row whose
checkpoint has changed since, so calls with different ``--policies`` or ``--num`` add up.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RULES = ("none", "com", "zhao", "full")
DATASETS = ("rs", "cut1", "cut2")


def cell(policy: str, dataset: str, rule: str, num: int, cache: Path, workers: int) -> dict:
    from binpack.compare import env_preset
    from binpack.config import env_kwargs
    from binpack.evaluate import evaluate, test_file, trained_env, write_evaluation
    from binpack.io import write_atomic
    from binpack.physics import check_packings

    concrete = policy.format(dataset=dataset)
    folder = cache / Path(concrete).stem / dataset / rule
    result_path = folder / "physics.json"
    digest = checkpoint_digest(concrete)
    if result_path.exists():
        cached = json.loads(result_path.read_text())
        if cached.get("checkpoint_sha256") == digest:
            return cached
    preset = env_preset(dataset)
    # an agent acts in the action space it was trained in; the study sets orientations and rule
    env = trained_env(env_kwargs({**preset, "orientations": 6, "support": rule}), concrete,
                      explicit={"orientations", "support"})
    summary, records = evaluate(concrete, env, test_file(preset), num_sequences=num,
                                latency_decisions=20, progress=False)
    write_evaluation(folder, summary, records)
    start = time.perf_counter()
    _, physics = check_packings(preset["container"], [r.placements for r in records], workers=workers)
    result = {
        "policy": policy, "dataset": dataset, "rule": rule, "num_sequences": num,
        "utilization_mean": summary["utilization_mean"], "items_mean": summary["items_mean"],
        "physics_wall_s": time.perf_counter() - start, "checkpoint_sha256": digest, **physics,
    }
    write_atomic(result_path, json.dumps(result, indent=2) + "\n")
    return result


def checkpoint_digest(policy: str) -> str | None:
    """The SHA-256 of a checkpoint policy's file (None for a heuristic)."""
    from binpack.evaluate import file_sha256

    path = ROOT / policy
    return file_sha256(path) if policy.endswith(".pt") and path.exists() else None


def label(policy: str) -> str:
    return Path(policy).stem.replace("{dataset}", "*")


def write_report(results: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    (out / "physics.json").write_text(json.dumps(results, indent=2) + "\n")
    lines = ["| policy | dataset | sequences | rule | utilisation | stable packings | boxes moved | mean displacement | check s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        lines.append(
            f"| {label(r['policy'])} | {r['dataset']} | {r['num_sequences']} | {r['rule']} | {100 * r['utilization_mean']:.1f}% | "
            f"{100 * r['stable_fraction']:.1f}% | {100 * r['moved_box_fraction']:.2f}% | "
            f"{r['mean_displacement']:.4f} | {r['physics_wall_s']:.0f} |"
        )
    (out / "table.md").write_text("\n".join(lines) + "\n")
    figure, axes = plt.subplots(1, len(DATASETS), figsize=(4 * len(DATASETS), 3.6), sharey=True)
    markers = {"none": "x", "com": "o", "zhao": "s", "full": "^"}
    for ax, dataset in zip(axes, DATASETS):
        for policy in dict.fromkeys(r["policy"] for r in results):
            rows = [r for r in results if r["dataset"] == dataset and r["policy"] == policy]
            rows.sort(key=lambda r: RULES.index(r["rule"]))
            ax.plot([100 * r["utilization_mean"] for r in rows], [100 * r["stable_fraction"] for r in rows],
                    "-", color="grey", alpha=0.4)
            for r in rows:
                ax.scatter(100 * r["utilization_mean"], 100 * r["stable_fraction"], marker=markers[r["rule"]],
                           label=f"{label(policy)} {r['rule']}")
        ax.set_title(dataset.upper().replace("CUT", "CUT-"))
        ax.set_xlabel("utilisation %")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("physically stable packings %")
    axes[-1].legend(fontsize=7, loc="lower left")
    figure.tight_layout()
    figure.savefig(out / "tradeoff.png", dpi=130)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policies", nargs="+", default=["dbl"])
    parser.add_argument("--datasets", nargs="+", default=list(DATASETS))
    parser.add_argument("--rules", nargs="+", default=list(RULES))
    parser.add_argument("--num", type=int, default=2000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--cache", type=Path, default=ROOT / "outputs" / "physics")
    parser.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "physics")
    args = parser.parse_args()
    for policy in args.policies:
        for dataset in args.datasets:
            for rule in args.rules:
                result = cell(policy, dataset, rule, args.num, args.cache, args.workers)
                print(f"{label(policy):12s} {dataset:5s} {rule:5s} util {100 * result['utilization_mean']:5.1f}% "
                      f"stable {100 * result['stable_fraction']:5.1f}% ({result['physics_wall_s']:.0f} s)", flush=True)
    def key(r):
        return r["policy"], r["dataset"], r["rule"]

    def current(r):  # a row of a checkpoint since replaced (or of unknown provenance) is left out
        return r.get("checkpoint_sha256") == checkpoint_digest(r["policy"].format(dataset=r["dataset"]))

    earlier = args.out / "physics.json"
    rows = json.loads(earlier.read_text()) if earlier.exists() else []
    rows += [json.loads(path.read_text()) for path in args.cache.glob("*/*/*/physics.json")]
    results = {key(r): r for r in rows if current(r)}  # the cache's rows replace the earlier file's
    results = sorted(results.values(), key=lambda r: (r["policy"], DATASETS.index(r["dataset"]), RULES.index(r["rule"])))
    write_report(results, args.out)


if __name__ == "__main__":
    main()

"""Evaluate the trained agents on the 2,000-sequence test files and ship their checkpoints.

For every finished run of ``experiments/train_all.py`` (``outputs/runs/<name>/best.pt``, and the
shipped agents' committed exports where their run folders are not here):
export the checkpoint (weights in float16, no optimiser state) to ``checkpoints/<name>.pt``
for the shipped ones (``paper-*``, ``zhao-*``, and ``zhao2-*``, Zhao's setting with 2 orientations;
``SHIPPED`` names the run of each), then
evaluate it through the harness with the chain it was trained with, with decision-time critic search
(:class:`binpack.modules.search.CriticLookahead`; "weighted critic search": the actor's top 5 and its
log-probability in the score, the PPO agents' setting, run by default on PPO agents only) and,
for diffusion agents, also DDPM over all T = 100 steps (the paper's sampler) and with critic
best-of-8. Results: ``experiments/results/agents/*.json``;
a later call with other ``--variants`` adds to a run's file rather than replacing it.

    python experiments/evaluate_agents.py [--only paper-rs ...] [--num 2000] [--variants "DDPM T=100" ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# run -> the shipped checkpoint it is exported to (checkpoints/<name>.pt): per env config the run
# with the best validation (in Zhao's CUT sets, PPO with the same diffusion actor; CUT-2 its
# continuation with annealed learning rates); with 2 orientations (zhao2-*) the exact-ratio
# fine-tunings of RS and CUT-2 and CUT-1's with 8 PPO epochs, the agents of the afterstate search
SHIPPED = {"paper-rs": "paper-rs", "paper-cut1": "paper-cut1", "paper-cut2": "paper-cut2", "zhao-rs": "zhao-rs",
           "zhao-cut1-ppo-diffusion": "zhao-cut1", "zhao-cut2-ppo-diffusion-anneal": "zhao-cut2",
           "zhao2-rs-ppo-diffusion-transfer-exact": "zhao2-rs", "zhao2-cut2-ppo-diffusion-transfer-exact": "zhao2-cut2",
           "zhao2-cut1-ppo-diffusion-transfer-epochs8": "zhao2-cut1"}
VARIANTS = {
    "trained chain": {},
    "DDPM T=100": {"sampler": "ddpm"},
    "best of 8": {"best_of": 8},
    "critic search": {"search": {"top_k": 3, "samples": 4, "next_candidates": 16}},
    # the PPO agents' V-backup search at the settings that validated best (experiments/search_sweep.py;
    # which actor weight each agent takes: SEARCH_WEIGHTS in experiments/report.py)
    "weighted critic search": {"search": {"top_k": 5, "samples": 4, "actor_weight": 0.03}},
    "weighted critic search 0.1": {"search": {"top_k": 5, "samples": 4, "actor_weight": 0.1}},
    "weighted critic search 0.3": {"search": {"top_k": 5, "samples": 4, "actor_weight": 0.3}},
    # the smaller searches (top 3 with 4 or 2 probes), for the decision budget on slower CPUs
    **{f"weighted critic search top 3{probes} {weight}": {"search": {"top_k": 3, "samples": samples,
                                                                     "actor_weight": weight}}
       for samples, probes in ((4, ""), (2, ", 2 probes")) for weight in (0.03, 0.1, 0.3)},
    # the same search with the agent's fitted afterstate value network in place of the probes
    # (experiments/afterstate_fit.py: evaluated on that copy of the checkpoint, where there is one)
    **{f"afterstate search top {top_k} {weight:g}": {"search": {"top_k": top_k, "afterstate": True,
                                                              "actor_weight": weight}}
       for top_k, weight in [(k, w) for k in (5, 8) for w in (0.03, 0.1, 0.3)] + [(5, 0.01), (5, 0.0)]},
}
DIFFUSION_ONLY = ("DDPM T=100", "best of 8")


def main() -> None:
    from binpack.checkpoint import export, load_checkpoint
    from binpack.compare import env_preset
    from binpack.config import env_kwargs
    from binpack.evaluate import evaluate, file_sha256, test_file, trained_env, write_evaluation
    from binpack.io import write_atomic

    from afterstate_fit import afterstate_path

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*")
    parser.add_argument("--num", type=int, default=2000)
    parser.add_argument("--threads", type=int, default=None, help="torch threads of the batched pass (default: all)")
    parser.add_argument("--variants", nargs="*", choices=list(VARIANTS),
                        help="default: every variant that applies to the agent (the weighted searches to PPO agents)")
    args = parser.parse_args()
    out = ROOT / "experiments" / "results" / "agents"
    out.mkdir(parents=True, exist_ok=True)
    runs = {path.parent.name: path for path in (ROOT / "outputs" / "runs").glob("*/best.pt")}
    # a shipped agent whose run folder is not here (trained in an earlier session) is evaluated
    # from its committed export
    runs.update({name: None for name, shipped in SHIPPED.items()
                 if name not in runs and (ROOT / "checkpoints" / f"{shipped}.pt").exists()})
    for name in sorted(runs):
        if args.only and name not in args.only:
            continue
        policy = runs[name]
        if name in SHIPPED:
            policy = ROOT / "checkpoints" / f"{SHIPPED[name]}.pt"
            if runs[name] is not None:  # the run's best.pt is what ships: exported over the committed file
                before = file_sha256(policy) if policy.exists() else None
                export(runs[name], policy)
                if file_sha256(policy) != before:
                    print(f"shipped {runs[name].relative_to(ROOT)} as {policy.relative_to(ROOT)}, replacing the "
                          f"committed one", flush=True)
        trained = load_checkpoint(policy)
        dataset = trained["config"]["env"]["dataset"]
        preset = env_preset(dataset)
        env = trained_env(env_kwargs(preset), str(policy))
        ppo = trained["config"].get("loss", {}).get("name") == "ppo"
        asked = args.variants if args.variants is not None else [
            label for label in VARIANTS if ppo or "actor_weight" not in VARIANTS[label].get("search", {})]
        chosen = [v for v in asked if trained["agent"]["name"] == "diffusion" or v not in DIFFUSION_ONLY]
        file = out / f"{name}.json"
        earlier = json.loads(file.read_text()) if file.exists() else {}
        earlier = earlier["variants"] if earlier.get("progress") == trained.get("progress") else {}
        results = {"run": name, "checkpoint": str(policy.relative_to(ROOT)), "dataset": dataset,
                   "env": env, "progress": trained.get("progress"), "variants": earlier}
        for label in chosen:
            options = VARIANTS[label]
            evaluated = policy
            if options.get("search", {}).get("afterstate"):
                evaluated = afterstate_path(policy)
                if not evaluated.exists():
                    if args.variants is not None:
                        raise SystemExit(f"{name}: {label} needs {evaluated} (experiments/afterstate_fit.py)")
                    continue
            summary, records = evaluate(str(evaluated), env, test_file(preset), num_sequences=args.num,
                                        latency_decisions=300, policy_options=options, progress=False,
                                        threads=args.threads)
            write_evaluation(ROOT / "outputs" / "agent-eval" / name / label.replace(" ", "_"), summary, records)
            results["variants"][label] = {k: summary[k] for k in (
                "utilization_mean", "utilization_std", "items_mean", "decision_ms_p50", "decision_ms_p99",
                "items_per_s", "num_sequences")}
            if evaluated != policy:
                results["variants"][label]["checkpoint"] = str(evaluated.relative_to(ROOT))
            print(f"{name:24s} {label:14s} {100 * summary['utilization_mean']:5.1f}% {summary['items_mean']:5.1f} items "
                  f"p99 {summary['decision_ms_p99']:.2f} ms", flush=True)
            write_atomic(file, json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

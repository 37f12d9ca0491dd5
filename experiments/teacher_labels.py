"""How good are the search teacher's labels? Utilisation of the policies the teacher is made of.

For each run (``outputs/runs/<name>/<checkpoint>``), on 200 validation sequences of its dataset
(seed 7777, the paper setting): the actor acting deterministically (what validation measures),
the actor sampling (the behaviour policy of the collector), decision-time critic search on the
deterministic actor's proposals (what evaluation's ``policy_options.search`` does), and the same
search on sampled proposals, which is how ``binpack.train`` labels the collected states (the
labelling runs under the collector's exploration mode). Where the last is no better than the
actor itself, the teacher has nothing to teach.

    python experiments/teacher_labels.py [--runs paper-rs-centre-teacher:checkpoint.pt ...]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SEARCH = {"top_k": 3, "samples": 4, "next_candidates": 16}


def main() -> None:
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from common import validation_env

    from binpack.checkpoint import load_checkpoint, policy_from_checkpoint
    from binpack.io import write_atomic
    from binpack.rollout import run_episodes

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="*", default=["paper-rs-centre-teacher:checkpoint.pt",
                                                      "paper-rs-centre:checkpoint.pt"])
    parser.add_argument("--num", type=int, default=200)
    parser.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "teacher_labels.json")
    args = parser.parse_args()
    torch.manual_seed(0)
    results = json.loads(args.out.read_text()) if args.out.exists() else {}
    for spec in args.runs:
        name, _, file = spec.partition(":")
        path = ROOT / "outputs" / "runs" / name / (file or "best.pt")
        trained = load_checkpoint(path)
        dataset = trained["config"]["env"]["dataset"]

        def env(batch_size=args.num):
            return validation_env(dataset, 6, "com", batch_size)

        def sampling(policy):
            def act(td):
                with set_exploration_type(ExplorationType.RANDOM):
                    return policy(td)
            return act

        actor = policy_from_checkpoint(path, env(1))
        search = policy_from_checkpoint(path, env(1), search=SEARCH)
        policies = {"actor": actor, "actor, sampling": sampling(actor),
                    "search": search, "search on sampled proposals (the training labels)": sampling(search)}
        row = {"checkpoint": str(path.relative_to(ROOT)), "frames": trained["progress"]["frames"]}
        for label, policy in policies.items():
            records, _ = run_episodes(policy, env(), args.num, progress=False)
            row[label] = sum(r.utilization for r in records) / len(records)
            print(f"{name:26s} {label:52s} {100 * row[label]:5.1f}%", flush=True)
        results[name] = row
        write_atomic(args.out, json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

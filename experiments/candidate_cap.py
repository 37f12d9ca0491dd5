"""Does the agents' candidate cap (K = 64 ranked placements) cost best fit anything in Zhao's setting?

Best fit on 300 generated validation sequences (seed 7777) of each dataset, 1 orientation and
the ``zhao`` rule, choosing among every feasible cell (grid actions) and among the env's first
K = 64 and 128 ranked candidates. Equal numbers mean the cap is not what limits the agents there.

    python experiments/candidate_cap.py
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODES = {"grid": {"action_mode": "grid"},
         "candidates, K = 64": {"action_mode": "candidates", "num_candidates": 64},
         "candidates, K = 128": {"action_mode": "candidates", "num_candidates": 128}}


def main() -> None:
    from binpack.envs import PackingEnv
    from binpack.heuristics import make_heuristic
    from binpack.io import write_atomic
    from binpack.rollout import run_episodes

    results = {}
    for dataset in ("rs", "cut1", "cut2"):
        for label, mode in MODES.items():
            env = PackingEnv(batch_size=300, items=dataset, orientations=1, support="zhao", seed=7777, **mode)
            records, _ = run_episodes(make_heuristic("best_fit", env), env, 300, progress=False)
            results[f"{dataset}/{label}"] = sum(r.utilization for r in records) / len(records)
            print(f"{dataset:5s} {label:20s} {100 * results[f'{dataset}/{label}']:.2f}%", flush=True)
    write_atomic(ROOT / "experiments" / "results" / "candidate_cap.json", json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

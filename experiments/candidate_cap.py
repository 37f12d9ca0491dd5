"""Does the agents' candidate cap (K = 64 ranked placements) cost anything in Zhao's setting?

1. Best fit on 300 generated validation sequences (seed 7777) of each dataset, 1 and 2
   orientations and the ``zhao`` rule, choosing among every feasible cell (grid actions) and
   among the env's first K = 64 and 128 ranked candidates.
2. The shipped PPO agents of CUT-1 and CUT-2 (``checkpoints/zhao-cut{1,2}.pt``, K = 64) on 1,000
   validation sequences with 1 and 2 orientations: how often the cap binds (more than K feasible
   ranked placements), which ranks the agent picks, and its utilisation acting with K = 64, 128
   and 256. Their networks score each candidate with one shared denoiser, so they act with any K;
   only the auxiliary feasibility head (``mask_predictor``, unused when acting on the env's mask)
   is K-shaped, and it is left out of the larger agents.

Equal numbers mean the cap is not what limits the agents there.

    python experiments/candidate_cap.py
"""

from __future__ import annotations

import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODES = {"grid": {"action_mode": "grid"},
         "candidates, K = 64": {"action_mode": "candidates", "num_candidates": 64},
         "candidates, K = 128": {"action_mode": "candidates", "num_candidates": 128}}
AGENTS = {"cut1": ROOT / "checkpoints" / "zhao-cut1.pt", "cut2": ROOT / "checkpoints" / "zhao-cut2.pt"}
AGENT_CAPS = (64, 128, 256)
AGENT_SEQUENCES = 1000


def best_fit(dataset: str, orientations: int, mode: dict) -> float:
    from common import validation_env

    from binpack.heuristics import make_heuristic
    from binpack.rollout import run_episodes

    env = validation_env(dataset, orientations, "zhao", batch_size=300, **mode)
    records, _ = run_episodes(make_heuristic("best_fit", env), env, 300, progress=False)
    return sum(r.utilization for r in records) / len(records)


def actor_with_cap(path: Path, env):
    """The checkpoint's actor for ``env``, whose K or number of orientations may differ from its own
    (the networks score each candidate alike; the K-shaped feasibility head is left out)."""
    from binpack.checkpoint import load_checkpoint
    from binpack.factory import agent_dims, build_agent
    from binpack.modules import logits_module_of

    payload = load_checkpoint(path)
    actor, _ = build_agent(dict(payload["agent"]), agent_dims(env))
    shared = {key: value for key, value in payload["actor"].items() if not key.startswith("mask_predictor.")}
    missing, unexpected = logits_module_of(actor).load_state_dict(shared, strict=False)
    if unexpected or any(not key.startswith("mask_predictor.") for key in missing):
        raise SystemExit(f"{path}: weights other than the feasibility head do not fit K={env.num_candidates} "
                         f"with {env.num_orientations} orientations")
    return actor.eval()


def agent_run(path: Path, dataset: str, orientations: int, cap: int) -> dict:
    """Utilisation over the validation sequences, with the cap's binding rate and the chosen ranks."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from common import validation_env

    env = validation_env(dataset, orientations, "zhao", batch_size=AGENT_SEQUENCES, num_candidates=cap)
    actor = actor_with_cap(path, env)
    decisions = binding = 0
    ranks = torch.zeros(cap, dtype=torch.long)
    utilization = torch.zeros(AGENT_SEQUENCES)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()  # one episode per slot: each slot plays its own sequence once
        live = torch.ones(AGENT_SEQUENCES, dtype=torch.bool)
        while live.any():
            td = actor(td)
            decisions += int(live.sum())
            binding += int((td["action_mask"].sum(-1) == cap)[live].sum())
            ranks += torch.bincount(td["action"][live], minlength=cap)
            td = env.step(td)["next"]
            finished = live & td["done"].squeeze(-1)
            utilization[finished] = td["utilization"][finished].float().view(-1)
            live &= ~finished
    rank_share = ranks.double() / max(decisions, 1)
    return {"utilization": float(utilization.mean()), "decisions": decisions,
            "cap_binding_share": binding / max(decisions, 1),
            "chosen_rank_share": {"0-7": float(rank_share[:8].sum()), "8-15": float(rank_share[8:16].sum()),
                                  "16-63": float(rank_share[16:64].sum()), "64+": float(rank_share[64:].sum())}}


def main() -> None:
    import torch

    from binpack.io import write_atomic

    torch.set_num_threads(1)
    results = {}
    for orientations in (1, 2):
        for dataset in ("rs", "cut1", "cut2"):
            for label, mode in MODES.items():
                key = f"best_fit/{orientations} or./{dataset}/{label}"
                results[key] = best_fit(dataset, orientations, mode)
                print(f"{key:45s} {100 * results[key]:.2f}%", flush=True)
    for dataset, path in AGENTS.items():
        for orientations in (1, 2):
            for cap in AGENT_CAPS:
                key = f"{path.name}/{orientations} or./{dataset}/K = {cap}"
                results[key] = agent_run(path, dataset, orientations, cap)
                print(f"{key:45s} {100 * results[key]['utilization']:.2f}%  cap binds in "
                      f"{100 * results[key]['cap_binding_share']:.1f}% of decisions", flush=True)
    write_atomic(ROOT / "experiments" / "results" / "candidate_cap.json", json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

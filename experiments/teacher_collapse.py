"""Why the search-teacher runs act as best fit: their learned logits, without the prior.

For each run (``outputs/runs/<name>/best.pt``), on 15 steps of 200 validation episodes (RS,
seed 7777, deterministic policy): the share of decisions equal to best fit's, and the range
(max - min over the feasible candidates) of the actor's logits with ``prior_scale`` set to 0,
i.e. what the networks add to the best-fit prior.

    python experiments/teacher_collapse.py [--runs paper-rs-teacher paper-rs-seed1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from common import validation_env

    from binpack.checkpoint import policy_from_checkpoint
    from binpack.heuristics import make_heuristic
    from binpack.modules.policy import logits_module_of

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", nargs="*", default=["paper-rs-teacher", "paper-rs-seed1"])
    args = parser.parse_args()
    for name in args.runs:
        env = validation_env("rs", 6, "com", batch_size=200)
        best_fit = make_heuristic("best_fit", env)
        policy = policy_from_checkpoint(ROOT / "outputs" / "runs" / name / "best.pt", env)
        logits = logits_module_of(policy)
        prior_scale = logits.prior_scale
        td, agree, decisions, ranges, values = env.reset(), 0, 0, [], []
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(15):
                action = policy(td.clone())["action"]
                live = td["action_mask"].any(-1)
                agree += int(((action == best_fit(td.clone())["action"]) & live).sum())
                decisions += int(live.sum())
                logits.prior_scale = 0.0
                learned = logits.compute(td.clone())["logits"]
                logits.prior_scale = prior_scale
                mask = td["action_mask"]
                spread = learned.masked_fill(~mask, -torch.inf).amax(-1) - learned.masked_fill(~mask, torch.inf).amin(-1)
                ranges.append(spread[live].median())
                values.append(learned[mask].median())
                td = env.step(td.set("action", action))["next"]
        print(f"{name:20s} decisions equal to best fit's: {agree / decisions:6.1%}   "
              f"learned logits without the prior: median range {float(torch.stack(ranges).median()):6.2f}, "
              f"median value {float(torch.stack(values).median()):6.2f}", flush=True)


if __name__ == "__main__":
    main()

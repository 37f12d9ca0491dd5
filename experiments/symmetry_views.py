"""Decision-time averaging over the container's symmetries: does it lift the PPO agents?

The floor's 8 symmetries (the reflections in x and y, each with and without the transposition
x <-> y of the square floor) map a state and its placement candidates onto states that the
generators make as often. Each feature a candidate is described by (``CANDIDATE_FEATURES``) is
the same in every view. Here the agent scores the same candidates in each view, and the views'
log-probabilities are averaged before the deterministic choice. The identity view alone must
reproduce the plain policy (checked before anything else).

Each agent is validated on 1,000 generated sequences of its dataset (seed 7777, as
``validation.num_sequences=1000``; never the test files) with 1 view (the plain policy) and
with all 8, and the mean per-sequence difference is given with its standard error. The results
go to ``results/symmetry_views.json``.

    python experiments/symmetry_views.py
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from binpack.batched import PackingModule

ROOT = Path(__file__).resolve().parents[1]
# (checkpoint, dataset, orientations): the shipped 1-orientation CUT agents, acting with 1 and 2,
# then the shipped agents of Zhao's setting in their own (RS with 1, and the 2-orientation ones)
AGENTS = [("checkpoints/zhao-cut1.pt", "cut1", 1), ("checkpoints/zhao-cut2.pt", "cut2", 1),
          ("checkpoints/zhao-cut1.pt", "cut1", 2), ("checkpoints/zhao-cut2.pt", "cut2", 2),
          ("checkpoints/zhao-rs.pt", "rs", 1), ("checkpoints/zhao2-rs.pt", "rs", 2),
          ("checkpoints/zhao2-cut1.pt", "cut1", 2), ("checkpoints/zhao2-cut2.pt", "cut2", 2)]
# (transpose, flip x, flip y); the identity first
VIEWS = [(transpose, flip_x, flip_y) for transpose in (False, True) for flip_x in (False, True)
         for flip_y in (False, True)]
SEQUENCES = 1000


class SymmetricLogits(PackingModule):
    """The mean log-probabilities of ``inner`` (a candidates-mode logits module) over ``views``
    of each state: the same candidates, moved with the floor."""

    def __init__(self, inner, views) -> None:
        super().__init__()
        self.inner, self.views = inner, list(views)
        self.in_keys, self.out_keys = list(inner.in_keys), ["logits"]
        self.env_shape, self.mask_key = inner.env_shape, inner.mask_key

    def compute(self, td):
        L, W, _ = self.inner.container
        viewed = []
        for transpose, flip_x, flip_y in self.views:
            height_map, candidates, items = td["height_map"], td["candidates"].clone(), td["items"]
            if transpose:
                height_map = height_map.transpose(1, 2)
                candidates = candidates[..., [1, 0, 2, 4, 3, 5]]
                items = items[..., [1, 0, 2]]
            real = candidates[..., 3] > 0  # padding candidates stay at the origin
            if flip_x:
                height_map = height_map.flip(1)
                candidates[..., 0] = torch.where(real, L - candidates[..., 0] - candidates[..., 3], 0)
            if flip_y:
                height_map = height_map.flip(2)
                candidates[..., 1] = torch.where(real, W - candidates[..., 1] - candidates[..., 4], 0)
            view = td.clone(False)
            view.update({"height_map": height_map.contiguous(), "candidates": candidates, "items": items.contiguous()})
            viewed.append(view)
        logits = self.inner.compute(torch.cat(viewed, 0))["logits"]
        return {"logits": torch.log_softmax(logits.view(len(self.views), *td.batch_size, -1), -1).mean(0)}


def validation(checkpoint: str, dataset: str, orientations: int, views) -> list[float]:
    from candidate_cap import actor_with_cap
    from common import validation_env

    from binpack.modules import logits_module_of, make_actor
    from binpack.rollout import run_episodes

    env = validation_env(dataset, orientations, "zhao", batch_size=250)
    actor = actor_with_cap(ROOT / checkpoint, env)  # also with 2 orientations, as init_from loads it
    policy = make_actor(SymmetricLogits(logits_module_of(actor), views)).eval() if views else actor
    records, _ = run_episodes(policy, env, SEQUENCES, progress=False)
    return [r.utilization for r in records]


def main() -> None:
    from search_sweep import paired_difference

    from binpack.io import write_atomic

    torch.set_num_threads(1)
    results = {}
    for checkpoint, dataset, orientations in AGENTS:
        plain = validation(checkpoint, dataset, orientations, None)
        if (checkpoint, dataset, orientations) == AGENTS[0]:
            identity = validation(checkpoint, dataset, orientations, VIEWS[:1])
            if identity != plain:
                raise SystemExit(f"the identity view gives {identity}, the plain policy {plain}")
        averaged = validation(checkpoint, dataset, orientations, VIEWS)
        difference, error = paired_difference(averaged, plain)
        key = f"{checkpoint} {dataset} {orientations} or."
        results[key] = {"plain": sum(plain) / len(plain), "8 views": sum(averaged) / len(averaged),
                        "paired difference": difference, "paired standard error": error}
        print(f"{key}: plain {100 * results[key]['plain']:.2f}%, 8 views {100 * results[key]['8 views']:.2f}% "
              f"(paired {100 * difference:+.2f} +- {100 * error:.2f})", flush=True)
    write_atomic(ROOT / "experiments" / "results" / "symmetry_views.json", json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

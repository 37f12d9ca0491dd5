r"""Fit an afterstate value network to a trained agent's critic, for a search without probe items.

The search (``CriticLookahead``) values each of the actor's top-k afterstates by the mean over a
few probe items of the critic's value of the state the item would make: most of its cost. This
script fits :class:`binpack.modules.afterstate.AfterstateValue` W(h) to that mean instead, so the
search (option ``afterstate: true``) makes one small CNN pass over its k afterstate maps:

1. play ``--states`` decisions of the agent (sampling from its actor) on sequences of the
   training generator (``--seed``, never the validation seed 7777 nor the test files);
2. at each state, build the afterstates of the actor's top ``--top-k`` candidates (the ones the
   search will value) and, as the target, the critic's mean value over ``--probes`` item types
   drawn afresh for every batch of states (so W learns the mean over the item distribution, not
   over one fixed draw); or, with ``--targets rollout``, the actor's own return from each afterstate
   on the episode's real next items (to its end, or over ``--horizon`` items and the critic's value;
   ``--horizon 0``: the critic's value with the real next item, which follows the generator's order
   where the probe mean assumes any item may come next; noisier, but 8 times cheaper to collect, it
   validated best on 2-orientation CUT-1 from 432,000 states and is shipped there); or, with
   ``--targets upcoming``, the critic's mean over the episode's next ``--probes`` items;
3. fit W (Adam, ``--epochs`` passes) to the differences between the targets of one state's
   afterstates, which are all the search compares (a plain regression fitted the values across
   states, R^2 0.98, but not their order within a state: its search gained a third of the probe
   search's points), plus a small term for each state's mean; a tenth of the states is held out;
4. write the agent's checkpoint plus W (``afterstate`` entry, with what it was fitted on and the
   held-out metrics) to ``--out`` (default: ``afterstate_path``, ``checkpoints/afterstate/`` for a
   shipped checkpoint). The collected targets are kept (``targets_path``) and reused by a refit
   with the same collection arguments; ``--extend`` a kept file of fewer states to value only the
   states past it (the same states, since the collection is seeded).

    python experiments/afterstate_fit.py --checkpoint checkpoints/zhao-cut2.pt [--states 12000]
    python experiments/afterstate_fit.py --checkpoint checkpoints/zhao2-cut1.pt --states 216000 --epochs 10 \
        --targets rollout --horizon 0
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRAINING_SEED = 20261218  # the generator's seed for the fitted states (validation: 7777)


def afterstate_path(checkpoint: Path) -> Path:
    """Where the fitted copy of ``checkpoint`` goes: ``checkpoints/afterstate/<stem>.pt`` (shipped
    beside it) for a shipped checkpoint, ``outputs/afterstate/<run>.pt`` for a run's ``best.pt``."""
    if checkpoint.parent == ROOT / "checkpoints":
        return ROOT / "checkpoints" / "afterstate" / checkpoint.name
    name = checkpoint.parent.name if checkpoint.name == "best.pt" else checkpoint.stem
    return ROOT / "outputs" / "afterstate" / f"{name}.pt"


def targets_path(out: Path) -> Path:
    """Where the collected targets of the fitted copy ``out`` are kept: beside it
    (``<name>.targets.pt``), or in ``outputs/afterstate/`` for a shipped one (tens of MB, not shipped)."""
    folder = ROOT / "outputs" / "afterstate" if out.parent == ROOT / "checkpoints" / "afterstate" else out.parent
    return folder / f"{out.stem}.targets.pt"


def agent_env(path: Path, batch_size: int, seed: int):
    """A :class:`~binpack.envs.PackingEnv` of the checkpoint's dataset and trained settings, its
    reward scale included (the rollout targets' rewards are on the critic's scale)."""
    from binpack.checkpoint import load_checkpoint
    from binpack.compare import env_preset
    from binpack.config import env_kwargs
    from binpack.envs import PackingEnv
    from binpack.evaluate import trained_env

    payload = load_checkpoint(path)
    dataset = payload["config"]["env"]["dataset"]
    settings = env_kwargs(trained_env(env_kwargs(env_preset(dataset)), str(path)))
    return PackingEnv(batch_size=batch_size, items=dataset, seed=seed,
                      **{**settings, "reward_scale": payload["env"].get("reward_scale", 1.0)})


def rollout_values(env, actor, state, actions, gamma: float, critic=None, horizon: int | None = None):
    """(n,) the return after each of ``actions`` (n,) from the rows of ``state`` (``env.get_state()``
    rows; ``env`` has n slots): the discounted sum of the rewards the actor, acting
    deterministically, collects from the next item on (the action's own reward, which the search
    adds itself, excluded; 0 where the action is infeasible or the episode ends with it). With a
    ``horizon``, the actor plays that many items and the ``critic``'s value of the state it reaches
    (:func:`~binpack.modules.search.critic_state_values`) stands for the rest (horizon 0: the
    critic's value of the state with the real next item)."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from binpack.modules.search import critic_state_values

    td = env.set_state(state)
    td["action"] = actions
    td = env.step(td)["next"]
    value, discount, played = torch.zeros(len(actions)), 1.0, 0
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        while not td["done"].all() and (horizon is None or played < horizon):
            td = env.step(actor(td))["next"]
            value += discount * td["reward"].view(-1)
            discount, played = discount * gamma, played + 1
        if horizon is not None:
            value += discount * critic_state_values(critic, td, td["action_mask"] & ~td["done"].view(-1, 1))
    return value


def upcoming_items(state, count: int):
    """(n, count, 3) the items that follow the current one in each row of ``state``
    (``env.get_state()`` rows) and (n, count) which of them the sequence holds."""
    import torch

    position = state["cursor"].view(-1, 1) + 1 + torch.arange(count)
    exists = position < state["length"].view(-1, 1)
    position = torch.minimum(position, (state["length"] - 1).clamp(min=0).view(-1, 1))
    return state["items"].gather(1, position.unsqueeze(-1).expand(-1, -1, 3)), exists


def upcoming_values(search, after, items, exists):
    """(n,) the mean over each afterstate's ``items`` (n, m, 3) that ``exists`` (n, m) of the
    critic's value of the state that item makes in the afterstate map ``after`` (n, L, W);
    0 where none exists."""
    values = search.next_state_values(after, items)
    return (values * exists).sum(1) / exists.sum(1).clamp(min=1)


def afterstate_targets(path: Path, states: int, top_k: int, probes: int, batch: int, seed: int,
                       targets: str = "critic", horizon: int | None = None, known: dict | None = None):
    """(maps (S, k, L, W) int16, targets (S, k), valid (S, k) bool) for ``states`` decisions:
    the afterstates of the actor's top-k candidates, the value of each (``targets``: ``"critic"``,
    the critic's probe mean; ``"rollout"``, the actor's own return from it on the episode's real
    next items, to the end or over ``horizon`` items and the critic's value, :func:`rollout_values`),
    and which candidates are feasible (the others are padding). ``known``: the maps, targets and
    valid of a collection of fewer states with the same other arguments; its states are played
    again (the sampling is seeded) but not valued, and its targets are kept."""
    import torch
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from binpack.checkpoint import policy_from_checkpoint
    from binpack.heuristics.base import item_types_of, probe_items

    torch.manual_seed(seed)  # the actor's sampling: the same arguments collect the same states
    env = agent_env(path, batch, seed)
    actor = policy_from_checkpoint(path, env)
    search = policy_from_checkpoint(path, env, search={"top_k": top_k, "samples": probes})
    types = item_types_of(env.source)
    copies = {}  # rollout envs by number of slots
    maps, values, valid, draw = [], [], [], 0
    td = env.reset()
    while sum(len(m) for m in maps) < states:
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            acted = actor(td.clone())
        live = ~td["done"].view(-1)
        chosen, feasible, _, after = search.top_afterstates(td[live], acted["logits"][live])
        n, k = chosen.shape
        if known is not None and sum(len(m) for m in maps) + n <= len(known["maps"]):
            draw += 1  # the probe draws follow the batches, valued or not
            value = torch.zeros(n, k)
        elif targets == "rollout":
            if n * k not in copies:
                copies[n * k] = agent_env(path, n * k, seed)
            state = env.get_state()[live.nonzero().squeeze(1).repeat_interleave(k)]
            value = rollout_values(copies[n * k], actor, state, chosen.reshape(-1), search.gamma, search.critic,
                                   horizon).view(n, k)
        elif targets == "upcoming":
            items, exists = upcoming_items(env.get_state()[live], probes)
            value = upcoming_values(search, after, items.repeat_interleave(k, 0),
                                    exists.repeat_interleave(k, 0)).view(n, k)
        else:
            draw += 1
            search.probes = probe_items(types, probes, seed * 1000 + draw)
            value = search.next_state_values(after).mean(1).view(n, k)
        maps.append(after.view(n, k, *after.shape[1:]).to(torch.int16))
        values.append(torch.where(feasible, value, 0.0))
        valid.append(feasible)
        td = env.step(acted)["next"]
        if td["done"].all():
            td = env.reset()
    maps, values, valid = torch.cat(maps)[:states], torch.cat(values)[:states], torch.cat(valid)[:states]
    if known is not None:
        played = len(known["maps"])
        if not (torch.equal(maps[:played], known["maps"]) and torch.equal(valid[:played], known["valid"])):
            raise ValueError("the known collection's states differ from those played again")
        values[:played] = known["targets"]
    return maps, values, valid


def centred(values, valid):
    """``values`` (S, k) minus each state's mean over its valid entries (0 where not valid)."""
    import torch

    mean = (values * valid).sum(1, keepdim=True) / valid.sum(1, keepdim=True).clamp(min=1)
    return torch.where(valid, values - mean, torch.zeros_like(values))


def fit(maps, targets, valid, container, epochs: int, seed: int, level_weight: float = 0.1, **network):
    """W fitted on nine tenths of the states (split by state) to the targets' differences between
    the afterstates of one state, which are all the search compares (plus ``level_weight`` x the
    error of each state's mean, to keep W on the critic's scale); (W, metrics on the held-out
    states: R^2 of the within-state differences and of the values, and how often W's best
    afterstate is the target's)."""
    import torch

    from binpack.modules.afterstate import AfterstateValue

    torch.manual_seed(seed)
    order = torch.randperm(len(maps))
    held, train = order[: len(maps) // 10], order[len(maps) // 10:]
    value = AfterstateValue(container, **network)
    optimizer = torch.optim.Adam(value.parameters(), lr=1e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, epochs)

    def predict(rows):
        return value(maps[rows].long())

    def loss_of(rows):
        mask = valid[rows].float()
        error = predict(rows) - targets[rows]
        within = centred(error, valid[rows])
        level = (error * mask).sum(1) / mask.sum(1).clamp(min=1)
        return (within.pow(2).sum(1) / mask.sum(1).clamp(min=1)).mean() + level_weight * level.pow(2).mean()

    for _ in range(epochs):
        for rows in train[torch.randperm(len(train))].split(64):
            loss = loss_of(rows)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        schedule.step()
    value.eval()
    with torch.no_grad():
        predicted, target, mask = predict(held), targets[held], valid[held]
    several = mask.sum(1) > 1
    within_error = centred(predicted - target, mask)[several][mask[several]]
    within_target = centred(target, mask)[several][mask[several]]
    error, truth = (predicted - target)[mask], target[mask]
    best = predicted.masked_fill(~mask, -torch.inf).argmax(1) == target.masked_fill(~mask, -torch.inf).argmax(1)
    return value, {"held_out_states": len(held),
                   "held_out_within_state_r2": float(1 - within_error.pow(2).mean() / within_target.pow(2).mean()),
                   "held_out_r2": float(1 - error.pow(2).mean() / truth.var()),
                   "held_out_same_best_afterstate": float(best[several].float().mean()),
                   "target_std": float(truth.std()), "within_state_target_std": float(within_target.std())}


def main() -> None:
    import torch

    from binpack.checkpoint import load_checkpoint, with_afterstate
    from binpack.evaluate import file_sha256
    from binpack.io import save_torch

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--states", type=int, default=12000)
    parser.add_argument("--top-k", type=int, default=5)
    parser.add_argument("--targets", choices=["critic", "upcoming", "rollout"], default="critic",
                        help="the afterstates' values: the critic's mean over probe items or over the episode's "
                             "next items, or the actor's return from them")
    parser.add_argument("--horizon", type=int, help="items the rollout targets play before the critic's value "
                        "stands for the rest (default: to the episode's end)")
    parser.add_argument("--probes", type=int, default=8, help="items of the critic targets: probe items drawn "
                        "afresh, or the episode's next ones (upcoming)")
    parser.add_argument("--batch", type=int, default=200, help="envs played at once")
    parser.add_argument("--epochs", type=int, default=30)
    parser.add_argument("--channels", type=int, nargs="+", default=[16, 32], help="the CNN's widths")
    parser.add_argument("--embedding", type=int, default=128)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--extend", type=Path, help="a kept targets file of fewer states with the same other "
                        "collection arguments: its states are played again but not valued")
    parser.add_argument("--seed", type=int, default=TRAINING_SEED)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    path = args.checkpoint if args.checkpoint.is_absolute() else ROOT / args.checkpoint
    out = args.out or afterstate_path(path)
    started = time.perf_counter()
    # "sampling_seeded": targets cached before the actor's sampling was seeded are collected again
    collection = {"states": args.states, "top_k": args.top_k, "targets": args.targets, "horizon": args.horizon,
                  "probes": args.probes, "batch": args.batch, "seed": args.seed, "sampling_seeded": True,
                  "source_sha256": file_sha256(path)}
    cache = targets_path(out)
    cached = torch.load(cache, weights_only=True) if cache.exists() else {}
    if cached.get("collection") == collection:
        maps, targets, valid = cached["maps"], cached["targets"], cached["valid"]
    else:
        known = None
        if args.extend:
            known = torch.load(args.extend, weights_only=True)
            shorter = known.get("collection", {})
            if {**shorter, "states": args.states} != collection or shorter["states"] >= args.states:
                parser.error(f"--extend {args.extend}: not a collection of fewer states with these arguments "
                             f"({shorter})")
        maps, targets, valid = afterstate_targets(path, args.states, args.top_k, args.probes, args.batch, args.seed,
                                                  args.targets, args.horizon, known)
        save_torch(cache, {"collection": collection, "maps": maps, "targets": targets, "valid": valid})
    collected = time.perf_counter() - started
    network = {"channels": args.channels, "embedding": args.embedding, "hidden": args.hidden}
    container = load_checkpoint(path)["env"]["container"]
    value, metrics = fit(maps, targets, valid, container, args.epochs, args.seed, **network)
    record = {"source": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path),
              "source_sha256": collection["source_sha256"],
              "states": args.states, "afterstates": int(valid.sum()), "top_k": args.top_k, "targets": args.targets,
              "horizon": args.horizon, "probes": args.probes,
              "seed": args.seed, "epochs": args.epochs, "network": network, **metrics, "collect_s": collected,
              "fit_s": time.perf_counter() - started - collected}
    with_afterstate(path, out, value, record)
    print(json.dumps({"out": str(out), **record}, indent=2))


if __name__ == "__main__":
    main()

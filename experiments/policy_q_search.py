"""Critic search for the PPO agents with a Q critic fitted to their own policy.

PPO trains a state-value critic V, and critic search backing up V of probe states packs less
than the plain policy (experiments/README.md). Search needs Q(s, a) of every candidate, so this
script fits Q of a frozen PPO agent afterwards (policy evaluation, no change to the actor):

1. collect ``--frames`` frames with the agent's own stochastic policy on the training generator
   (256 envs, a seed apart from training and validation);
2. regress a twin Q critic (the SAC agents' architecture, a fresh one) on the taken actions,
   at two sampled transitions per collected frame from a 300,000-transition replay, towards
   the one-step target r + gamma V(s') of the frozen V (the default, ``--lmbda 0``) or GAE's
   lambda-return (``--lmbda L``);
3. validate on the run's own validation sequences (``validation.num_sequences`` at
   ``validation.seed``; 200 for the runs of ``train_all.py``): the plain
   policy, :class:`~binpack.modules.search.CriticLookahead` with the fitted Q (top 3 and 2),
   the fitted Q's argmax over the actor's top 3, and the re-ranking
   ``argmax log pi(a|s) + Q(s, a) / eta`` (one step of KL-regularised policy improvement).

    python experiments/policy_q_search.py --only zhao2-cut2-ppo-diffusion [--frames 600000] [--lmbda 0.95]

Results: ``experiments/results/policy_q_search.json`` (one entry per run and lambda); the fitted
checkpoints stay in ``outputs/policy_q/``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "experiments" / "results" / "policy_q_search.json"
SEARCHES = {"critic search (top 3)": {"top_k": 3, "samples": 4, "next_candidates": 16},
            "critic search (top 2)": {"top_k": 2, "samples": 4, "next_candidates": 16}}
ETAS = (1.0, 0.3, 0.1)
ENVS, STEPS, BATCH, REPLAY = 256, 32, 256, 300_000


class QRerank(TensorDictModuleBase):
    """Deterministic action: ``argmax log pi(a|s) + Q(s, a) / eta`` over the feasible
    candidates (``eta`` None: the argmax of Q over the actor's ``top_k`` candidates), Q the
    mean of the twin critic."""

    def __init__(self, logits, critic, eta: float | None, top_k: int = 3) -> None:
        super().__init__()
        self.logits, self.critic, self.eta, self.top_k = logits, critic, eta, top_k
        self.in_keys, self.out_keys = list(logits.in_keys), ["action"]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        mask = td["action_mask"]
        logits = self.logits.compute(td)["logits"].masked_fill(~mask, -1e9)
        q = self.critic.q_values(td).mean(1)
        if self.eta is None:
            keep = torch.zeros_like(mask).scatter(1, logits.topk(self.top_k, 1).indices, True)
            score = q.masked_fill(~keep, -1e9)
        else:
            score = torch.log_softmax(logits, -1) + q / self.eta
        return td.set("action", score.masked_fill(~mask, -1e9).argmax(1))


def fit(run: str, frames: int, lmbda: float, out: Path) -> dict:
    """Fit Q of ``run``'s best.pt; writes the checkpoint (the actor and the fitted Q) to ``out``."""
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, RandomSampler, TensorDictReplayBuffer

    from binpack.checkpoint import agent_from_checkpoint, load_checkpoint, save_checkpoint
    from binpack.factory import agent_dims, build_agent, make_advantage, make_collection_env, make_env, \
        stored_transitions
    from binpack.modules import logits_module_of

    source = ROOT / "outputs" / "runs" / run / "best.pt"
    payload = load_checkpoint(source)
    cfg = OmegaConf.create(payload["config"])
    if cfg.loss.name != "ppo":
        raise SystemExit(f"{run} was trained with {cfg.loss.name}; this fits Q for PPO agents")
    probe = make_env(cfg, 1)
    actor, value = agent_from_checkpoint(source, probe)
    dims = agent_dims(probe)
    agent = dict(payload["agent"], critic="twin_q")
    _, q_critic = build_agent(agent, dims)
    cfg.loss.lmbda = lmbda
    advantage = make_advantage(cfg, value)
    replay = TensorDictReplayBuffer(storage=LazyTensorStorage(REPLAY), sampler=RandomSampler(), batch_size=BATCH)
    optimizer = torch.optim.Adam(q_critic.parameters(), lr=5e-4)
    env = make_collection_env(cfg, ENVS, seed=424242)
    collector = Collector(env, actor, frames_per_batch=ENVS * STEPS, total_frames=frames, max_frames_per_traj=-1,
                          auto_register_policy_transforms=False)
    start, seen, error = time.perf_counter(), 0, []
    for batch in collector:
        with torch.no_grad():
            advantage(batch)
        transitions = stored_transitions(batch, cfg.env.container).exclude("chain_noise")
        transitions.set("value_target", batch["value_target"].reshape(-1, 1))
        replay.extend(transitions)
        seen += batch.numel()
        error = []
        for _ in range(2 * batch.numel() // BATCH):
            sample = replay.sample()
            q = q_critic.q_values(sample)
            taken = q.gather(2, sample["action"].view(-1, 1, 1).expand(-1, q.shape[1], 1)).squeeze(2)
            loss = torch.nn.functional.mse_loss(taken, sample["value_target"].expand_as(taken))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            error.append(loss.item())
        target_variance = batch["value_target"].var().item()
        print(f"{run} lambda {lmbda}: {seen} frames, Q error {sum(error) / len(error):.3f} "
              f"(target variance {target_variance:.3f})", flush=True)
    collector.shutdown()
    wall = time.perf_counter() - start
    save_checkpoint(out, env_config=payload["env"], agent=agent, config=payload["config"],
                    actor=logits_module_of(actor), critic=q_critic, progress=payload.get("progress"))
    # the last batch's training error (in-sample) against the spread of its targets over states
    return {"frames": seen, "wall_s": wall, "final_q_mse": sum(error) / len(error),
            "target_variance": target_variance}


def validate(path: Path) -> dict:
    """Mean validation utilisation of each decision rule on the run's validation sequences."""
    from binpack.checkpoint import agent_from_checkpoint, load_checkpoint, policy_from_checkpoint
    from binpack.factory import make_env
    from binpack.modules import logits_module_of
    from binpack.rollout import run_episodes

    cfg = OmegaConf.create(load_checkpoint(path)["config"])
    count = cfg.validation.num_sequences

    def score(make_policy) -> float:
        env = make_env(cfg, batch_size=count, seed=cfg.validation.seed)
        with torch.no_grad():
            records, _ = run_episodes(make_policy(env), env, count, progress=False)
        return sum(r.utilization for r in records) / count

    def rerank(eta):
        def make(env):
            actor, critic = agent_from_checkpoint(path, env)
            return QRerank(logits_module_of(actor), critic, eta)
        return make

    rows = {"plain": score(lambda env: policy_from_checkpoint(path, env))}
    for label, options in SEARCHES.items():
        rows[label] = score(lambda env, options=options: policy_from_checkpoint(path, env, search=options))
    rows["argmax Q over top 3"] = score(rerank(None))
    for eta in ETAS:
        rows[f"log pi + Q / {eta}"] = score(rerank(eta))
    for label, value in rows.items():
        print(f"  {label:24s} {100 * value:.2f} %", flush=True)
    return rows


def main() -> None:
    from binpack.io import write_atomic

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="+", required=True)
    parser.add_argument("--frames", type=int, default=600_000)
    parser.add_argument("--lmbda", type=float, default=0.0)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for run in args.only:
        torch.manual_seed(0)
        out = ROOT / "outputs" / "policy_q" / f"{run}-lambda{args.lmbda:g}.pt"
        out.parent.mkdir(parents=True, exist_ok=True)
        fitted = fit(run, args.frames, args.lmbda, out)
        results[f"{run} lambda={args.lmbda:g}"] = {"run": run, "lambda": args.lmbda, **fitted,
                                                   "validation": validate(out)}
        write_atomic(RESULTS, json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()

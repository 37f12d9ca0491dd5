"""TorchRL's PPO (``ClipPPOLoss`` + ``GAE``) with binpack's categorical actor on ``PackingEnv``.

Shows that binpack's actor is an ordinary TorchRL ``ProbabilisticActor``: ``make_actor`` puts
``binpack.modules.CategoricalLogits`` (infeasible placements already masked) under a
``MaskedCategorical``, ``binpack.modules.ValueNetwork`` writes ``state_value``, and TorchRL's
``Collector``, ``GAE``, a replay buffer with ``SamplerWithoutReplacement`` for the minibatches
and ``ClipPPOLoss`` do the rest. Prints the mean final utilisation of a deterministic
evaluation against random play.

Run from the repository root (the defaults take under a minute on one CPU core):

    python examples/ppo.py
    python examples/ppo.py --frames 50000 --envs 32 --seed 1
"""

import argparse

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from binpack.envs import PackingEnv
from binpack.modules import CategoricalLogits, ValueNetwork, make_actor

ENV = dict(items="cut2", orientations=2, support="com")
NET = dict(container=(10, 10, 10), orientations=2, channels=(16, 16), embedding=64, hidden=32)


def evaluate(policy, seed, envs=64):
    """Mean final utilisation of ``envs`` sequences (an ended episode stays put until reset)."""
    env = PackingEnv(batch_size=envs, seed=seed, **ENV)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(1000, policy, break_when_any_done=False, break_when_all_done=True)
    return rollout["next", "utilization"][:, -1].mean().item()


def main():
    parser = argparse.ArgumentParser(description="PPO on PackingEnv")
    parser.add_argument("--frames", type=int, default=20_480, help="environment steps to collect")
    parser.add_argument("--envs", type=int, default=16, help="bins stepped together")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    print(f"random utilisation {evaluate(None, args.seed + 1):.3f}")  # the env samples feasible actions

    env = PackingEnv(batch_size=args.envs, seed=args.seed, **ENV)
    actor, critic = make_actor(CategoricalLogits(**NET)), ValueNetwork(**NET)
    steps = 32  # per env and batch
    collector = Collector(env, actor, frames_per_batch=steps * args.envs, total_frames=args.frames,
                          auto_register_policy_transforms=False)
    advantage = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=True)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.01, critic_coeff=1.0)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(steps * args.envs),
                                    sampler=SamplerWithoutReplacement(), batch_size=128)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)

    for i, batch in enumerate(collector):
        for _ in range(4):  # epochs over each batch
            with torch.no_grad():
                advantage(batch)
            buffer.extend(batch.reshape(-1))
            for minibatch in buffer:
                terms = loss(minibatch)
                total = terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]
                optimizer.zero_grad()
                total.backward()
                optimizer.step()
        ended = batch["next", "done"].squeeze(-1)
        print(f"frames {(i + 1) * batch.numel():6d}  utilisation of the episodes ended "
              f"{batch['next', 'utilization'][ended].mean().item():.3f}")
    collector.shutdown()
    print(f"ppo utilisation {evaluate(actor, args.seed + 1):.3f}")


if __name__ == "__main__":
    main()

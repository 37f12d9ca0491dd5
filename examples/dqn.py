"""TorchRL's DQN on binpack's ``PackingEnv`` with binpack's Q-network.

Shows that the pieces TorchRL expects plug in unchanged: ``QValueActor`` over
``binpack.modules.QValueNetwork`` (one Q value per grid placement, infeasible placements masked
through ``action_mask_key``), ``EGreedyModule`` exploring among feasible placements only, a
``Collector``, a ``TensorDictReplayBuffer`` and ``DQNLoss`` with a ``SoftUpdate`` target.
Prints the mean final utilisation of a deterministic evaluation against random play.

Run from the repository root (the defaults take about a minute on one CPU core):

    python examples/dqn.py
    python examples/dqn.py --frames 50000 --envs 32 --seed 1
"""

import argparse

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, SoftUpdate

from binpack.envs import PackingEnv
from binpack.modules import QValueNetwork

ENV = dict(items="cut2", orientations=2, support="com")
NET = dict(container=(10, 10, 10), orientations=2, channels=(16, 16), embedding=64, hidden=32)


def evaluate(policy, seed, envs=64):
    """Mean final utilisation of ``envs`` sequences (an ended episode stays put until reset)."""
    env = PackingEnv(batch_size=envs, seed=seed, **ENV)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(1000, policy, break_when_any_done=False, break_when_all_done=True)
    return rollout["next", "utilization"][:, -1].mean().item()


def main():
    parser = argparse.ArgumentParser(description="DQN on PackingEnv")
    parser.add_argument("--frames", type=int, default=20_480, help="environment steps to collect")
    parser.add_argument("--envs", type=int, default=16, help="bins stepped together")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    print(f"random utilisation {evaluate(None, args.seed + 1):.3f}")  # the env samples feasible actions

    env = PackingEnv(batch_size=args.envs, seed=args.seed, **ENV)
    qvalue = QValueActor(QValueNetwork(**NET), in_keys=["height_map", "items", "action_mask"],
                         spec=env.action_spec_unbatched, action_mask_key="action_mask")
    greedy = EGreedyModule(env.action_spec_unbatched, eps_init=1.0, eps_end=0.05,
                           annealing_num_steps=args.frames // 2, action_mask_key="action_mask")
    collector = Collector(env, TensorDictSequential(qvalue, greedy), frames_per_batch=4 * args.envs,
                          total_frames=args.frames, auto_register_policy_transforms=False)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.frames), batch_size=128)
    loss = DQNLoss(qvalue, action_space="categorical", delay_value=True)
    loss.make_value_estimator(gamma=0.99)
    target = SoftUpdate(loss, tau=0.02)
    optimizer = torch.optim.Adam(loss.parameters(), lr=1e-3)

    for i, batch in enumerate(collector):
        buffer.extend(batch.reshape(-1))
        greedy.step(batch.numel())
        for _ in range(4):  # updates per batch
            loss_value = loss(buffer.sample())["loss"]
            optimizer.zero_grad()
            loss_value.backward()
            optimizer.step()
            target.step()
        if i % 20 == 0:
            print(f"frames {(i + 1) * batch.numel():6d}  loss {loss_value.item():.4f}  "
                  f"epsilon {greedy.eps.item():.2f}")
    collector.shutdown()
    print(f"dqn utilisation {evaluate(qvalue, args.seed + 1):.3f}")


if __name__ == "__main__":
    main()

"""Collection on Ray (``collector.backend=ray``): TorchRL's ``RayCollector``, for runs that
outgrow one machine. Needs the optional ``distributed`` extra (``pip install -e ".[distributed]"``).

:func:`make_ray_collector` starts ``collector.workers`` Ray actors, each running a TorchRL
``Collector`` over one batched :class:`~binpack.envs.PackingEnv` of ``collector.envs`` bins
(its own seed) for ``collector.steps`` steps per batch, and collects from all of them
synchronously (``sync=True``): every batch holds one rollout of every worker, all made with
the same policy weights, which PPO's on-policy batches and the replay ratio of SAC rely on.

**Batch layout.** ``RayCollector`` stacks the workers' ``[envs, steps]`` rollouts into
``[workers, envs, steps]``; :class:`PackingRayCollector` flattens that to
``[workers * envs, steps]`` (worker ``w``'s bins are rows ``w * envs ... (w + 1) * envs - 1``,
time last), the ``[envs, T]`` layout :func:`binpack.objectives.n_step_transitions` and the
training loop read. ``("collector", "traj_ids")`` counts trajectories per worker; the wrapper
makes it unique over workers (``traj_id * workers + w``) and adds ``("collector", "worker")``.

**Weights.** The policy is pickled into every actor at start; ``update_policy_weights_()``
(no argument: the learner's current policy parameters) sends them to every actor through
TorchRL's ``RayWeightSyncScheme`` and returns once they are applied. (The critic that a
diffusion actor keeps for guidance is outside its parameters, so the actors keep the critic
of their start, as ``MultiSyncCollector``'s worker processes do.)

**Ray.** With ``collector.ray_address: null`` the collector starts a private local Ray
instance (``num_cpus`` = ``collector.ray_num_cpus`` or ``workers * ray_cpus_per_worker``, no
dashboard, a ``ray_object_store_mb`` object store, worker logs not forwarded) and shuts it down
with the collector; ``"auto"`` joins the cluster started with ``ray start`` on this machine (or
``RAY_ADDRESS``), ``"host:port"`` a cluster's head node (every node needs this package and
the same Python environment installed; a ``ray://`` Ray Client address also needs ``ray[client]``). If Ray is already initialised in the process (a
script or a test called ``ray.init``), the collector uses that instance and leaves it running.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl.collectors.distributed import RayCollector  # imports without Ray (checked below)

# keys of make_collector's common arguments that RayCollector hands to each worker's Collector
COLLECTOR_KWARGS = ("auto_register_policy_transforms", "exploration_type")


RAY_MISSING = ("collector.backend=ray needs Ray: install the 'distributed' extra (pip install 'binpack[distributed]'; "
               "from a checkout: pip install -e '.[distributed]')")


def ray_init_config(cfg) -> dict[str, Any]:
    """``ray.init`` keyword arguments from ``cfg.collector`` (see the module docstring)."""
    collector = cfg.collector
    address = collector.get("ray_address")
    config: dict[str, Any] = {
        "include_dashboard": False,
        "log_to_driver": False,
        "configure_logging": False,
        "ignore_reinit_error": True,
    }
    if address and address != "local":  # an existing cluster brings its own resources
        config["address"] = str(address)
        return config
    num_cpus = collector.get("ray_num_cpus") or collector.workers * cpus_per_worker(cfg)
    config.update(address="local", num_cpus=math.ceil(num_cpus),
                  object_store_memory=int(collector.get("ray_object_store_mb") or 200) * 1024**2)
    if str(cfg.get("device", "cpu")).startswith("cuda"):
        config["num_gpus"] = 1
    return config


def cpus_per_worker(cfg) -> float:
    return float(cfg.collector.get("ray_cpus_per_worker") or 1)


def remote_config(cfg) -> dict[str, Any]:
    """``ray.remote`` resources of each collector actor: ``ray_cpus_per_worker`` CPUs, and on
    a CUDA ``device`` a ``ray_gpus_per_worker`` share of a GPU (default ``1 / workers``: the
    actors unpickle the learner's CUDA policy)."""
    config: dict[str, Any] = {"num_cpus": cpus_per_worker(cfg)}
    if str(cfg.get("device", "cpu")).startswith("cuda"):
        gpus = cfg.collector.get("ray_gpus_per_worker")
        config["num_gpus"] = float(gpus) if gpus is not None else 1.0 / cfg.collector.workers
    return config


def flatten_workers(batch: TensorDictBase, workers: int) -> TensorDictBase:
    """``[workers, envs, T]`` -> ``[workers * envs, T]``, with trajectory ids unique over workers."""
    if batch.batch_dims != 3 or batch.batch_size[0] != workers:
        raise ValueError(f"expected a [workers={workers}, envs, T] batch, got {tuple(batch.batch_size)}")
    _, envs, steps = batch.batch_size
    if ("collector", "traj_ids") in batch.keys(True):
        worker = torch.arange(workers).view(workers, 1, 1).expand(batch.batch_size)
        batch.set(("collector", "traj_ids"), batch["collector", "traj_ids"] * workers + worker)
        batch.set(("collector", "worker"), worker.clone())
    batch = batch.reshape(workers * envs, steps)
    if batch.names[-1] != "time":  # as the local collectors name it
        batch.refine_names(None, "time")
    return batch


class PackingRayCollector(RayCollector):
    """TorchRL's ``RayCollector`` yielding ``[workers * envs, T]`` batches (module docstring)."""

    @property
    def requested_frames_per_batch(self) -> int:
        # what BaseCollector.__len__ reads (and list(collector) calls); RayCollector never sets it
        return self.frames_per_batch

    def iterator(self):
        for batch in super().iterator():
            yield None if batch is None else flatten_workers(batch, self.num_collectors)


def make_ray_collector(cfg, policy, env_factories, *, frames_per_batch: int, total_frames: int,
                       max_frames_per_traj: int = -1, **collector_kwargs) -> PackingRayCollector:
    """A synchronous :class:`PackingRayCollector` of one Ray actor per env factory (each a
    TorchRL ``Collector`` over one batched env), ``frames_per_batch`` frames per batch over all
    of them. ``collector_kwargs`` (``auto_register_policy_transforms``) go to the actors'
    collectors. Raises ``ImportError`` without the ``distributed`` extra."""
    try:
        import ray  # noqa: F401
    except ImportError as error:
        raise ImportError(RAY_MISSING) from error
    from torchrl.collectors import Collector

    unknown = set(collector_kwargs) - set(COLLECTOR_KWARGS)
    if unknown:
        raise TypeError(f"make_ray_collector got unexpected collector arguments {sorted(unknown)}")
    workers = len(env_factories)
    if workers < 1 or frames_per_batch % workers:
        raise ValueError(f"frames_per_batch={frames_per_batch} must split evenly over {workers} workers")
    collector = PackingRayCollector(
        list(env_factories),
        policy,
        frames_per_batch=frames_per_batch,  # split evenly: envs * steps per worker
        # endless at -1, as the local collectors (RayCollector itself would stop at once)
        total_frames=total_frames if total_frames is not None and total_frames >= 0 else float("inf"),
        max_frames_per_traj=max_frames_per_traj,
        collector_class=Collector,
        collector_kwargs=dict(collector_kwargs),
        num_collectors=workers,
        sync=True,
        ray_init_config=ray_init_config(cfg),
        remote_configs=remote_config(cfg),
    )
    # start every actor from the learner's weights now (before the first batch): the actors
    # unpickled a copy at construction, this also connects TorchRL's weight sync scheme
    collector.update_policy_weights_()
    return collector

"""Checks shared by several test modules."""

import torch


def logits_made_by(module, batch) -> bool:
    """Whether ``batch``'s ``logits`` (written by a collector, possibly in another process) are
    what ``module`` computes for its observations: the same weights agree to float rounding
    (other threads, other sums), other weights by far more."""
    observation = batch.select(*module.in_keys).reshape(-1)
    with torch.no_grad():
        expected = module(observation.clone())["logits"]
    return torch.allclose(batch["logits"].reshape(expected.shape), expected, rtol=1e-4, atol=1e-4)

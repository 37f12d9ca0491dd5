"""Diffusion-steps ablation: one trained diffusion agent sampled with other chains.

Every row evaluates the checkpoint through the evaluation harness with the chain replaced:
``sampler="ddim"`` over ``steps`` of the T-step schedule, ``eta`` 0 (DDIM) or 1 (DDPM-style
ancestral updates on the same sub-sequence; with all T steps this is the paper's DDPM), and a
critic-guidance scale. Used by ``notebooks/diffusion_steps_ablation.ipynb``.

Example:
    >>> rows = diffusion_steps_ablation("checkpoints/paper-rs.pt", "rs", steps=[5], etas=[0.0],
    ...                                 guidance=[0.0], num_sequences=4)  # doctest: +SKIP
"""

from __future__ import annotations

from pathlib import Path

from binpack.compare import env_preset
from binpack.config import env_kwargs
from binpack.evaluate import evaluate, test_file, trained_env


def diffusion_steps_ablation(
    checkpoint: str | Path,
    dataset: str,
    steps=(1, 2, 5, 10, 20, 50, 100),
    etas=(0.0, 1.0),
    guidance=(0.0,),
    num_sequences: int = 200,
    latency_decisions: int = 200,
) -> list[dict]:
    """One row per (eta, steps, guidance): utilisation, #items and decision latency, on the
    dataset's test file in the env the checkpoint was trained in (:func:`binpack.evaluate.trained_env`)."""
    preset = env_preset(dataset)
    env_config = trained_env(env_kwargs(preset), str(checkpoint))
    rows = []
    for eta in etas:
        for count in steps:
            for scale in guidance:
                options = {"sampler": "ddim", "sample_steps": int(count), "eta": float(eta),
                           "guidance_scale": float(scale)}
                summary, _ = evaluate(str(checkpoint), env_config, test_file(preset),
                                      num_sequences=num_sequences, latency_decisions=latency_decisions,
                                      policy_options=options, progress=False)
                rows.append({
                    "sampler": "ddim" if eta == 0 else "ddpm-style",
                    "eta": float(eta), "steps": int(count), "guidance_scale": float(scale),
                    "utilization_mean": summary["utilization_mean"], "items_mean": summary["items_mean"],
                    "decision_ms_p50": summary["decision_ms_p50"], "decision_ms_p99": summary["decision_ms_p99"],
                })
    return rows

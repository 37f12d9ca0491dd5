"""A parameterised smoke run of the diffusion-steps ablation notebook (tiny budget)."""

import json
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from binpack.checkpoint import save_checkpoint
from binpack.envs import PackingEnv
from binpack.factory import agent_dims, build_agent

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "diffusion_steps_ablation.ipynb"


@pytest.mark.slow
def test_ablation_notebook_runs_with_a_tiny_budget(tmp_path):
    env = PackingEnv(items="cut1", orientations=2, support="zhao")
    agent = {"name": "diffusion", "channels": [8], "embedding": 16, "hidden": 16, "critic_hidden": 16,
             "diffusion": {"steps": 10}}
    actor, critic = build_agent(agent, agent_dims(env))
    checkpoint = tmp_path / "tiny.pt"
    save_checkpoint(checkpoint, env_config={"container": [10, 10, 10], "orientations": 2, "support": "zhao",
                                             "action_mode": "grid", "num_candidates": 64, "lookahead": 1},
                    agent=agent, config={}, actor=actor, critic=critic)
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    parameters = next(c for c in notebook.cells if "parameters" in c.metadata.get("tags", []))
    parameters.source = (
        f'CHECKPOINT = "{checkpoint}"\nDATASET = "cut1"\nSTEPS = [1, 2]\nETAS = [0.0, 1.0]\n'
        f'GUIDANCE = [0.0, 1.0]\nGUIDANCE_STEPS = 2\nNUM_SEQUENCES = 3\nLATENCY_DECISIONS = 5\nOUT = "out"'
    )
    elsewhere = tmp_path / "elsewhere"  # a folder of one's own, outside the repository: the results land there
    elsewhere.mkdir()
    NotebookClient(notebook, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(elsewhere)}}).execute()
    out = elsewhere / "out"
    result = json.loads((out / "ablation.json").read_text())
    assert len(result["steps"]) == 4 and len(result["guidance"]) == 2
    assert all(0 < row["utilization_mean"] <= 1 for row in result["steps"])
    assert (out / "ablation.png").stat().st_size > 1000

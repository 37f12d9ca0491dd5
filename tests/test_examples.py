"""The examples/ scripts run end to end with a tiny budget (each as a user would run it)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = {
    "dqn.py": ["--frames", "256", "--envs", "4"],
    "ppo.py": ["--frames", "256", "--envs", "4"],
    "diffusion_sac.py": ["--frames", "192", "--envs", "4", "--warmup", "64"],
}


@pytest.mark.parametrize("script", sorted(TINY))
def test_example_runs_and_reports_utilisation(script):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}  # tiny networks: one thread, no oversubscription
    done = subprocess.run([sys.executable, f"examples/{script}", *TINY[script], "--seed", "3"], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    found = dict(re.findall(r"^(.*) utilisation ([0-9.]+)$", done.stdout, re.MULTILINE))
    assert "random" in found and len(found) == 2, done.stdout  # random play and the trained agent
    assert all(0 < float(value) <= 1 for value in found.values()), found

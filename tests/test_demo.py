"""``make demo`` with a tiny budget: the comparison table, the render and a short training run."""

import pytest

from helpers import run_python


@pytest.mark.slow
def test_demo_shows_the_agent_against_heuristics_a_render_and_training(tmp_path):
    result = run_python(
        ["-m", "binpack.demo", "--sequences", "4", "--frames", "4096", "collector.envs=32",
         "validation.num_sequences=4", "progress_bar=false", "threads=1"],
        cwd=tmp_path, timeout=600,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    out = result.stdout
    assert "**diffusion agent** (paper-rs.pt)" in out and "| best_fit |" in out
    assert (tmp_path / "outputs" / "demo" / "packing.png").stat().st_size > 1000
    assert "validation utilisation" in result.stderr  # the training run's progress lines (logging)
    assert (tmp_path / "outputs" / "demo" / "training" / "best.pt").exists()

"""Options of the library that no other test, experiment or benchmark exercises."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from binpack.checkpoint import CheckpointError, export, load_checkpoint, policy_from_checkpoint, save_checkpoint
from binpack.envs import PackingEnv
from binpack.factory import agent_dims, build_agent
from binpack.heuristics import make_heuristic
from binpack.rollout import run_episodes

ROOT = Path(__file__).resolve().parents[1]
CUT1 = ROOT / "data" / "test" / "cut1.npz"


def test_run_episodes_from_a_first_sequence_plays_the_same_episodes():
    env = PackingEnv(batch_size=2, items=str(CUT1), orientations=2, support="zhao")
    later, _ = run_episodes(make_heuristic("dbl", env), env, num_sequences=3, progress=False, first_sequence=5)
    assert [r.index for r in later] == [5, 6, 7]
    every, _ = run_episodes(make_heuristic("dbl", env), env, num_sequences=8, progress=False)
    assert [r.placements for r in later] == [r.placements for r in every[5:]]


@pytest.fixture
def tiny_diffusion_checkpoint(tmp_path):
    env = PackingEnv(batch_size=1, container=(4, 4, 4), items=[[[2, 2, 2]]], orientations=1)
    agent = {"name": "diffusion", "channels": [8], "embedding": 16, "hidden": 16, "critic_hidden": 16,
             "mask_predictor": False, "diffusion": {"steps": 4}}
    actor, critic = build_agent(agent, agent_dims(env))
    path = tmp_path / "tiny.pt"
    save_checkpoint(path, env_config={"container": [4, 4, 4], "orientations": 1, "action_mode": "grid",
                                      "num_candidates": 64, "lookahead": 1},
                    agent=agent, config={}, actor=actor, critic=critic, progress={"frames": 1})
    return path, env


@pytest.mark.parametrize("half, dtype", [(True, torch.float16), (False, torch.float32)])
def test_export_keeps_float32_weights_unless_half(tiny_diffusion_checkpoint, tmp_path, half, dtype):
    path, env = tiny_diffusion_checkpoint
    target = tmp_path / "shipped.pt"
    export(path, target, half=half)
    payload = load_checkpoint(target)
    assert {v.dtype for v in payload["actor"].values() if v.is_floating_point()} == {dtype}
    assert payload["progress"] == {"frames": 1} and "optimizers" not in payload
    assert policy_from_checkpoint(target, env)(env.reset())["action"].shape == (1,)


def test_an_export_again_of_the_same_checkpoint_writes_the_same_bytes(tiny_diffusion_checkpoint, tmp_path):
    """Records key on the shipped files' SHA-256 (physics caches, the afterstate fit's targets):
    the archive must not carry the name of the temporary file it was written through."""
    path, _ = tiny_diffusion_checkpoint
    export(path, tmp_path / "a.pt")
    export(path, tmp_path / "b.pt")
    assert (tmp_path / "a.pt").read_bytes() == (tmp_path / "b.pt").read_bytes()


def test_an_export_to_a_folder_is_refused_by_name(tiny_diffusion_checkpoint, tmp_path):
    from binpack.checkpoint import CheckpointError

    path, _ = tiny_diffusion_checkpoint
    before = sorted(tmp_path.iterdir())
    with pytest.raises(CheckpointError, match=f"export target {tmp_path} is a directory, not a file"):
        export(path, tmp_path)
    assert sorted(tmp_path.iterdir()) == before  # no temporary file left beside it


def test_the_schedule_length_of_a_checkpoint_is_not_an_option(tiny_diffusion_checkpoint):
    path, env = tiny_diffusion_checkpoint
    policy_from_checkpoint(path, env, sampler="ddim", sample_steps=2)
    with pytest.raises(CheckpointError, match=r"unknown policy options \['steps'\]"):
        policy_from_checkpoint(path, env, steps=10)


def test_draw_packing_style_options():
    from binpack.render import draw_packing, draw_steps

    boxes = [[0, 0, 0, 2, 2, 2], [2, 0, 0, 2, 2, 2]]
    plain = draw_packing((4, 4, 4), boxes)
    assert plain.get_xlabel() == ""
    styled = draw_packing((4, 4, 4), boxes, highlight=1, show_axes=True, fade_others=False, edge_color="red",
                          edge_width=2.0)
    assert (styled.get_xlabel(), styled.get_ylabel(), styled.get_zlabel()) == ("x", "y", "z")
    widths = {float(w) for c in styled.collections if hasattr(c, "get_linewidths") for w in c.get_linewidths()}
    assert 2.0 in widths
    figure = draw_steps((4, 4, 4), boxes, panel_size=2.0)
    assert tuple(figure.get_size_inches()) == pytest.approx((2 * 2.0, 2.0 * 1.08))


def test_physics_cross_checks_agree_with_the_default_settings():
    """``use_sleep=False`` (the slower cross-check of MuJoCo's sleeping islands) and the elliptic
    friction cone give the default verdicts on a tower and an overhang."""
    pytest.importorskip("mujoco")
    from binpack.physics import PhysicsConfig, simulate_packing

    tower = [[3, 3, 2 * i, 3, 3, 2] for i in range(3)]
    overhang = [[3, 3, 0, 1, 4, 2], [3, 3, 2, 4, 4, 2]]
    for config in (PhysicsConfig(use_sleep=False), PhysicsConfig(cone="elliptic")):
        assert simulate_packing((10, 10, 10), tower, mode="all", config=config).stable
        assert not simulate_packing((10, 10, 10), overhang, mode="all", config=config).stable

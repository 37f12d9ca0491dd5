"""Checkpoints are plain data: loading never unpickles objects (a crafted file runs no code)."""

import pickle
from pathlib import Path

import pytest
import torch

from binpack.checkpoint import FORMAT, CheckpointError, load_checkpoint

ROOT = Path(__file__).resolve().parents[1]


class _Payload:
    """Unpickling this object creates ``marker``: proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_a_malicious_pickle_is_refused_without_running(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"format": FORMAT, "env": {}, "payload": _Payload(marker)}, path)
    with pytest.raises(CheckpointError, match="evil.pt"):
        load_checkpoint(path)
    assert not marker.exists()
    # the same payload loaded the unsafe way does run: the test would catch a regression
    with open(path, "rb"):
        torch.load(path, weights_only=False)
    assert marker.exists()


def test_a_plain_pickle_that_is_not_a_zip_checkpoint_is_refused(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    path.write_bytes(pickle.dumps(_Payload(marker)))
    with pytest.raises(CheckpointError):
        load_checkpoint(path)
    assert not marker.exists()


SHIPPED = ["paper-rs", "paper-cut1", "paper-cut2", "zhao-rs", "zhao-cut1", "zhao-cut2", "zhao2-rs", "zhao2-cut1",
           "zhao2-cut2"]
# the shipped agents' copies with a fitted afterstate value network (experiments/afterstate_fit.py)
SHIPPED_AFTERSTATE = ["zhao-cut2", "zhao2-rs", "zhao2-cut1", "zhao2-cut2"]


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_checkpoints_are_plain_data(name):
    payload = load_checkpoint(ROOT / "checkpoints" / f"{name}.pt")
    assert payload["env"]["items"] == name.split("-")[1]
    assert payload["env"]["orientations"] == (2 if name.startswith("zhao2-") else 1 if name.startswith("zhao-") else 6)


def test_each_shipped_afterstate_copy_is_its_shipped_agent_plus_the_fitted_network():
    """A copy goes stale when its agent is exported again without a refit: its actor and critic
    must be the shipped checkpoint's (the network was fitted to that critic)."""
    folder = ROOT / "checkpoints" / "afterstate"
    assert sorted(p.stem for p in folder.glob("*.pt")) == sorted(SHIPPED_AFTERSTATE)
    for name in SHIPPED_AFTERSTATE:
        agent, copy = load_checkpoint(ROOT / "checkpoints" / f"{name}.pt"), load_checkpoint(folder / f"{name}.pt")
        fit = copy.pop("afterstate")["fit"]
        assert fit["source"] == f"checkpoints/{name}.pt"
        assert copy.keys() == agent.keys()
        for key in ("actor", "critic"):
            assert copy[key].keys() == agent[key].keys(), name
            assert all(torch.equal(copy[key][k], agent[key][k]) for k in agent[key]), (name, key)

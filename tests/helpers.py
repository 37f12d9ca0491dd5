"""Checks shared by several test modules."""

import atexit
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from binpack.heuristics import Heuristic
from binpack.modules import LogitsModule

ROOT = Path(__file__).resolve().parents[1]


def logits_made_by(module, batch) -> bool:
    """Whether ``batch``'s ``logits`` (written by a collector, possibly in another process) are
    what ``module`` computes for its observations: the same weights agree to float rounding
    (other threads, other sums), other weights by far more."""
    observation = batch.select(*module.in_keys).reshape(-1)
    with torch.no_grad():
        expected = module(observation.clone())["logits"]
    return torch.allclose(batch["logits"].reshape(expected.shape), expected, rtol=1e-4, atol=1e-4)


_server: "subprocess.Popen | None" = None


def _message(server: "subprocess.Popen", timeout: float | None) -> dict | None:
    """The server's next JSON line, or None when ``timeout`` seconds pass first."""
    deadline = None if timeout is None else time.monotonic() + timeout
    line = b""
    while not line.endswith(b"\n"):
        left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
        if not select.select([server.stdout], [], [], left)[0]:
            return None
        chunk = os.read(server.stdout.fileno(), 1)
        if not chunk:
            raise RuntimeError(f"the test fork server ended (status {server.wait()})")
        line += chunk
    return json.loads(line)


def _fork_server() -> "subprocess.Popen":
    global _server
    if _server is None or _server.poll() is not None:
        _server = subprocess.Popen([sys.executable, str(Path(__file__).with_name("forkserver.py"))],
                                   stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=ROOT, bufsize=0)
        atexit.register(_server.stdin.close)
        assert _message(_server, 300) == {"ready": True}
    return _server


def run_python(args: list[str], *, cwd=ROOT, env: dict | None = None, timeout: float | None = None
               ) -> subprocess.CompletedProcess:
    """``subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=cwd, env=env,
    timeout=timeout)`` for ``args`` = ``["-m", module, ...]`` or ``[script, ...]``, run as a child of
    a process that has already imported the package (tests/forkserver.py): the same command line,
    output, exit status and TimeoutExpired, without its seconds of imports."""
    server = _fork_server()
    with tempfile.TemporaryDirectory() as folder:
        out, err = Path(folder, "stdout"), Path(folder, "stderr")
        request = {"argv": [str(a) for a in args], "cwd": str(cwd), "env": dict(os.environ if env is None else env),
                   "stdout": str(out), "stderr": str(err)}
        server.stdin.write((json.dumps(request) + "\n").encode())
        pid = _message(server, 60)["pid"]
        answer = _message(server, timeout)
        if answer is None:
            os.kill(pid, signal.SIGKILL)
            _message(server, None)
        command = [sys.executable, *request["argv"]]
        stdout, stderr = (p.read_text(errors="replace") if p.exists() else "" for p in (out, err))
    if answer is None:
        raise subprocess.TimeoutExpired(command, timeout, output=stdout, stderr=stderr)
    return subprocess.CompletedProcess(command, answer["returncode"], stdout, stderr)


class LowestFirst(Heuristic):
    """A rule of a user's own, for the tests that name one by import path
    (``"helpers:LowestFirst"``): the lowest resting placement, ties in grid order."""

    name = "lowest_first"

    def score(self, p):
        L, W, _ = p.container
        return p.z.expand(p.shape) + (p.grid("x") * W + p.grid("y")).expand(p.shape) / (L * W)


class CandidateMLP(LogitsModule):
    """A logits network of a user's own, for the tests that name one by import path
    (``agent.name=helpers:CandidateMLP``): an MLP of ``width`` units on each candidate's
    placement (position and oriented sides), no state embedding."""

    def __init__(self, width: int = 8, **options):
        super().__init__(**options)
        self.score = torch.nn.Sequential(torch.nn.Linear(6, width), torch.nn.ReLU(), torch.nn.Linear(width, 1))

    def raw_logits(self, td, observation, train):
        return self.score(observation.candidates.float()).squeeze(-1), None


class NoParameters(LogitsModule):
    """A logits network of one's own with nothing to learn (lowest placement first): refused."""

    def raw_logits(self, td, observation, train):
        return -observation.candidates[..., 2].float(), None

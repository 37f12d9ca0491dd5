"""Run `python -m module ...` and `python script.py ...` command lines without paying for their
imports each time: a server process imports the package's heavy modules once and forks a child per
command line. The child is a new process like the one `subprocess.run` starts (its own pid, argv,
cwd, environment, stdout and stderr files, exit status, atexit handlers run at its end), so the
tests still see the real entry point, its output and its exit code; only the imports are shared.
About 7 of the 8 seconds a training command line takes to start on 2 cores are imports.

Used through :func:`helpers.run_python`. Protocol (one JSON line each way, on stdin/stdout):
the client sends ``{"argv", "cwd", "env", "stdout", "stderr"}``; the server answers
``{"pid": ...}`` once the child runs and ``{"returncode": ...}`` when it has ended (``-N`` for a
child ended by signal N, as ``subprocess`` reports it).

The server itself runs no torch op before forking, so no thread pool is forked half-started.
"""

from __future__ import annotations

import json
import os
import sys

PRELOAD = ("binpack.train", "binpack.evaluate", "binpack.compare")


def _entries(python_path: str) -> list[str]:
    return [os.path.abspath(entry) for entry in python_path.split(os.pathsep) if entry]


def _run_child(request: dict) -> None:
    """In the forked child: become the requested command line, run it, exit as Python would."""
    import atexit
    import runpy
    import traceback

    os.chdir(request["cwd"])
    # the interpreter's own path, with the command's PYTHONPATH in place of the server's (and of
    # the server's folder, which an import may have added again)
    own = {*_entries(os.environ.get("PYTHONPATH", "")), os.path.dirname(os.path.abspath(__file__))}
    sys.path[:] = ["", *_entries(request["env"].get("PYTHONPATH", "")), *(p for p in sys.path if p not in own)]
    os.environ.clear()
    os.environ.update(request["env"])
    for fd, path, flags in ((0, os.devnull, os.O_RDONLY), (1, request["stdout"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
                            (2, request["stderr"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)):
        target = os.open(path, flags, 0o644)
        os.dup2(target, fd)
        os.close(target)
    sys.stdin = open(0, closefd=False)
    sys.stdout = open(1, "w", closefd=False)
    # line-buffered, as Python's own stderr is
    sys.stderr = open(2, "w", buffering=1, errors="backslashreplace", closefd=False)
    argv = request["argv"]
    code = 0
    try:
        if argv[0] == "-m":
            sys.argv = [argv[1], *argv[2:]]
            sys.path[0] = request["cwd"]
            sys.modules.pop(argv[1], None)  # executed afresh as __main__, as `python -m` does
            runpy.run_module(argv[1], run_name="__main__", alter_sys=True)
        else:
            script = os.path.abspath(argv[0])
            sys.argv = [argv[0], *argv[1:]]
            sys.path[0] = os.path.dirname(script)
            runpy.run_path(script, run_name="__main__")
    except SystemExit as stop:
        if stop.code is None:
            code = 0
        elif isinstance(stop.code, int):
            code = stop.code
        else:
            print(stop.code, file=sys.stderr)
            code = 1
    except BaseException:  # an uncaught exception: the traceback, status 1
        traceback.print_exc()
        code = 1
    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        os._exit(code)


def serve() -> None:
    for name in PRELOAD:
        __import__(name)
    channel = sys.stdout
    sys.stdout = sys.stderr  # nothing but the protocol goes to the client
    print(json.dumps({"ready": True}), file=channel, flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        channel.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            _run_child(request)
        print(json.dumps({"pid": pid}), file=channel, flush=True)
        _, status = os.waitpid(pid, 0)
        code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        print(json.dumps({"returncode": code}), file=channel, flush=True)


if __name__ == "__main__":
    serve()

"""tests/forkserver.py runs a command line as `subprocess.run` would: the same output, exit status,
working folder, environment and timeout, for scripts and for `-m` modules."""

import subprocess
import sys

import pytest

from helpers import run_python

SCRIPT = """
import atexit, os, signal, sys
atexit.register(lambda: print("atexit ran"))
print("argv", sys.argv[1:], "cwd", os.path.basename(os.getcwd()), "env", os.environ.get("FORK_TEST"))
print("to stderr", file=sys.stderr)
how = sys.argv[1]
if how == "code":
    sys.exit(3)
if how == "message":
    sys.exit("a message")
if how == "raise":
    raise ValueError("boom")
if how == "signal":
    os.kill(os.getpid(), signal.SIGKILL)
if how == "sleep":
    import time; time.sleep(60)
"""


@pytest.mark.parametrize("how", ["code", "message", "raise", "signal", "normal"])
def test_a_script_ends_as_it_does_in_a_fresh_interpreter(tmp_path, how):
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    env = {"FORK_TEST": "yes", "PATH": "/usr/bin:/bin"}
    expected = subprocess.run([sys.executable, str(script), how], capture_output=True, text=True, cwd=tmp_path,
                              env=env, timeout=60)
    forked = run_python([str(script), how], cwd=tmp_path, env=env, timeout=60)
    assert (forked.returncode, forked.stdout) == (expected.returncode, expected.stdout)
    # the traceback's frames differ (runpy's), its last line does not
    assert forked.stderr.splitlines()[0] == expected.stderr.splitlines()[0] == "to stderr"
    assert forked.stderr.splitlines()[-1] == expected.stderr.splitlines()[-1]


def test_a_module_sees_its_own_argv_and_a_timeout_kills_it(tmp_path):
    (tmp_path / "probe.py").write_text(SCRIPT)
    forked = run_python(["-m", "probe", "code"], cwd=tmp_path, timeout=60)
    assert forked.returncode == 3 and "argv ['code']" in forked.stdout
    with pytest.raises(subprocess.TimeoutExpired):
        run_python(["-m", "probe", "sleep"], cwd=tmp_path, timeout=2)
    assert run_python(["-m", "probe", "code"], cwd=tmp_path, timeout=60).returncode == 3  # the server goes on


def test_a_command_imports_from_its_own_pythonpath(tmp_path):
    (tmp_path / "lib").mkdir()
    (tmp_path / "lib" / "own_module.py").write_text("WHERE = 'lib'\n")
    code = "import own_module, sys; print(own_module.WHERE)"
    (tmp_path / "probe.py").write_text(code)
    env = {"PYTHONPATH": str(tmp_path / "lib"), "PATH": "/usr/bin:/bin"}
    expected = subprocess.run([sys.executable, "probe.py"], capture_output=True, text=True, cwd=tmp_path, env=env)
    forked = run_python(["probe.py"], cwd=tmp_path, env=env, timeout=60)
    assert (forked.returncode, forked.stdout) == (expected.returncode, expected.stdout) == (0, "lib\n")
    without = run_python(["probe.py"], cwd=tmp_path, env={"PATH": "/usr/bin:/bin"}, timeout=60)
    assert without.returncode == 1 and "No module named 'own_module'" in without.stderr

"""odos.runtime.forkserver: a child forked from the server runs a module as ``python -m`` runs
it, in a process of its own, and ends as one (exit codes, signals, output, environment)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import psutil
import pytest
from conftest import ROOT, wait_for

from odos.runtime import ForkServer, ForkServerError

pytestmark = pytest.mark.timeout(60)

PROGRAM = textwrap.dedent(
    """
    import os, sys, time
    what = sys.argv[1]
    if what == "echo":
        print(os.getcwd(), os.environ.get("ODOS_TEST_VALUE"), sys.argv[2:], os.getppid(), sep="|")
        print("to stderr", file=sys.stderr)
    elif what == "exit":
        sys.exit(int(sys.argv[2]))
    elif what == "message":
        sys.exit("a message")
    elif what == "raise":
        raise ValueError("boom")
    elif what == "stdin":
        print(sys.stdin.read().upper(), end="")
    elif what == "sleep":
        print("ready", flush=True)
        time.sleep(60)
    """
)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("program")
    (folder / "forked_program.py").write_text(PROGRAM)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
    env["PYTHONPATH"] = os.pathsep.join([str(folder), str(ROOT)])
    with ForkServer(["numpy"], env=env, cwd=ROOT) as forks:
        yield forks, env


def start(server, *args, **kwargs):
    forks, env = server
    kwargs.setdefault("env", env)
    kwargs.setdefault("stdout", subprocess.PIPE)
    kwargs.setdefault("stderr", subprocess.PIPE)
    return forks.start("forked_program", args, text=True, **kwargs)


def test_a_child_gets_its_own_arguments_environment_directory_and_output(server, tmp_path):
    forks, env = server
    proc = start(server, "echo", "a b", "c", env={**env, "ODOS_TEST_VALUE": "42"}, cwd=tmp_path)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0
    cwd, value, args, parent = out.rstrip("\n").split("|")
    assert (cwd, value, args) == (str(tmp_path), "42", "['a b', 'c']")
    assert parent == str(forks.pid)  # the server is its parent
    assert err == "to stderr\n"
    assert proc.pid != forks.pid and proc.pid != os.getpid()


@pytest.mark.parametrize(
    ("args", "code", "stderr"),
    [
        (("exit", "3"), 3, ""),
        (("exit", "0"), 0, ""),
        (("message",), 1, "a message\n"),
        (("raise",), 1, "ValueError: boom"),
    ],
)
def test_a_child_ends_with_the_code_python_would_give(server, args, code, stderr):
    proc = start(server, *args)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == code
    assert stderr in err


def test_stdin_reaches_the_child(server):
    proc = start(server, "stdin", stdin=subprocess.PIPE)
    out, _ = proc.communicate("wheels\n", timeout=30)
    assert (proc.returncode, out) == (0, "WHEELS\n")


def test_a_signalled_child_reports_minus_the_signal_and_a_dead_one_is_never_signalled(server):
    proc = start(server, "sleep")
    assert proc.stdout.readline() == "ready\n"
    assert proc.poll() is None
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(0.05)
    proc.terminate()
    assert proc.wait(30) == -signal.SIGTERM
    proc.kill()  # gone: through its pidfd, no other process can be hit
    assert proc.returncode == -signal.SIGTERM
    proc.stdout.close()
    proc.stderr.close()


def test_what_a_python_start_reads_does_not_fit_and_a_missing_module_is_an_error(server):
    forks, env = server
    assert forks.fits(env)
    assert not forks.fits({**env, "PYTHONPATH": "/elsewhere"})
    assert forks.fits({**env, "ODOS_ROBOT": "robot7"})
    proc = start(server, env=env)  # no argument: IndexError, as python -m would
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 1 and "IndexError" in err
    with pytest.raises(ForkServerError, match="did not start"):
        ForkServer(["no_such_module_here"], env=env)


def test_the_children_of_a_server_that_dies_get_sigterm(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
    (tmp_path / "forked_program.py").write_text(PROGRAM)
    env["PYTHONPATH"] = os.pathsep.join([str(tmp_path), str(ROOT)])
    forks = ForkServer([], env=env)
    proc = forks.start("forked_program", ["sleep"], env=env, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "ready\n"
    child = psutil.Process(proc.pid)
    os.kill(forks.pid, signal.SIGKILL)
    forks.close()
    wait_for(lambda: not child.is_running() or child.status() == psutil.STATUS_ZOMBIE, 30)
    assert proc.wait(30) == -signal.SIGTERM
    proc.stdout.close()


def test_a_forked_service_answers_help_as_a_cold_one_does(server):
    forks, env = server
    cold = subprocess.run(
        [sys.executable, "-m", "services.tf_tree", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=60,
    )
    proc = forks.start(
        "services.tf_tree", ["--help"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    out, err = proc.communicate(timeout=30)
    assert (proc.returncode, out.decode(), err.decode()) == (0, cold.stdout, cold.stderr)

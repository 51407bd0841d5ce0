"""odos.runtime.forkserver: a child forked from the server runs a module as ``python -m`` runs
it, in a process of its own, and ends as one (exit codes, signals, output, environment)."""

from __future__ import annotations

import contextlib
import os
import select
import shutil
import signal
import subprocess
import sys
import textwrap
import threading

import psutil
import pytest
from conftest import ROOT, process_gone, wait_for

from odos.runtime import ForkServer, ForkServerError, terminate
from schemas import SERVICE_NAMES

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
    elif what == "sleep_quiet":
        print("ready")  # no flush: seen at once only when unbuffered
        time.sleep(60)
    """
)


def program_env(folder) -> dict:
    """forked_program.py written in ``folder``; the tests' environment (no ODOS_*) with it and
    this checkout on PYTHONPATH."""
    (folder / "forked_program.py").write_text(PROGRAM)
    env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
    env["PYTHONPATH"] = os.pathsep.join([str(folder), str(ROOT)])
    return env


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("program")
    env = program_env(folder)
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
    env = program_env(tmp_path)
    forks = ForkServer([], env=env)
    proc = forks.start("forked_program", ["sleep"], env=env, stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline() == "ready\n"
    child = psutil.Process(proc.pid)
    os.kill(forks.pid, signal.SIGKILL)
    forks.close()
    wait_for(lambda: not child.is_running() or child.status() == psutil.STATUS_ZOMBIE, 30)
    assert proc.wait(30) == -signal.SIGTERM
    proc.stdout.close()


@pytest.mark.parametrize("module", [f"services.{name}" for name in SERVICE_NAMES] + ["odos.cli"])
def test_every_entry_point_answers_help_cold_as_forked(server, module):
    """A forked child finds every odos module imported already: an entry point that forgot an
    import would pass forked and fail for a user. Each is started cold once here."""
    forks, env = server
    cold = subprocess.run(
        [sys.executable, "-m", module, "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=60,
    )
    assert cold.returncode == 0, cold.stderr
    proc = forks.start(
        module, ["--help"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    out, err = proc.communicate(timeout=30)
    assert (proc.returncode, out, err) == (0, cold.stdout, cold.stderr)


def test_communicate_times_out_on_a_child_that_never_reads_and_a_wait_on_a_busy_one(server):
    proc = start(server, "sleep", stdin=subprocess.PIPE)
    assert proc.stdout.readline() == "ready\n"
    with pytest.raises(subprocess.TimeoutExpired):
        proc.communicate("x" * (1 << 20), timeout=0.5)  # more than a pipe holds
    waiter = threading.Thread(target=proc.wait)
    waiter.start()
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(0.2)  # while another thread waits, as Popen's
    proc.kill()
    waiter.join(30)
    assert proc.wait(30) == -signal.SIGKILL
    proc.kill()  # its pidfd is still its own: nothing else is hit
    proc.close()


def test_a_child_writes_through_with_pythonunbuffered_and_is_block_buffered_without(server):
    forks, env = server
    for unbuffered, seen in (("1", "ready\n"), ("", None)):
        child_env = {**env, "PYTHONUNBUFFERED": unbuffered}
        if not unbuffered:
            child_env.pop("PYTHONUNBUFFERED")
        if not forks.fits(child_env):
            continue  # the server's own setting differs: that one starts cold
        proc = start(server, "sleep_quiet", env=child_env)
        ready, _, _ = select.select([proc.stdout], [], [], 1.0 if seen is None else 30)
        assert (proc.stdout.readline() if ready else None) == seen
        proc.kill()
        proc.wait(30)
        proc.stdout.close()
        proc.stderr.close()


def test_a_group_forks_from_a_live_server_and_starts_cold_when_it_died(tmp_path):
    from odos.runtime import ForkedProcess, ServiceGroup

    env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
    forks = ForkServer(["odos"], env=env, module_path=ROOT)
    group = ServiceGroup(tmp_path, cwd=ROOT, clean_env=True, fork_server=forks)
    forked = group.start_service("tf_tree", "--help")
    assert isinstance(forked, ForkedProcess) and forked.wait(30) == 0
    os.kill(forks.pid, signal.SIGKILL)
    wait_for(lambda: not forks.alive(), 30, "the server's death")
    cold = group.start_service("tf_tree", "--help")
    assert isinstance(cold, subprocess.Popen) and cold.wait(60) == 0
    assert group.log(forked) == group.log(cold) and "usage:" in group.log(cold)
    forks.close()


def test_ps_shows_a_child_with_its_own_command_line_cut_to_the_servers(server):
    """ps, top, pgrep and psutil read a child's command line where the fork left the
    server's: each shows its own, exactly as a Python start would (as setproctitle(3) shows
    one: arguments joined by spaces; padding after it read as empty arguments and defeated
    `pgrep -f 'odos.toml$'`), and one too long for the room is cut, never written past it.
    The server's names none of the modules it imported (a `pkill -f services.localisation`
    found the server too) and shows no padding."""
    proc = start(server, "sleep", "--params-file", "/tmp/x/odos.toml")
    long = start(server, "sleep", "x" * 5000)
    try:
        for child in (proc, long):
            assert child.stdout.readline() == "ready\n"
        shown = psutil.Process(proc.pid).cmdline()
        assert shown == [
            sys.executable,
            "-m",
            "forked_program",
            "sleep",
            "--params-file",
            "/tmp/x/odos.toml",
        ]
        if shutil.which("pgrep"):  # procps: an end-anchored pattern finds the child alone
            ends = subprocess.run(
                ["pgrep", "-f", "forked_program sleep --params-file /tmp/x/odos.toml$"],
                capture_output=True,
                text=True,
            )
            assert ends.stdout.split() == [str(proc.pid)]
        server_line = psutil.Process(server[0].pid).cmdline()
        assert server_line[-3:] == ["-m", "odos.runtime.forkserver", server_line[-1]]
        assert server_line[-1].isdigit()  # its socket: no module, no padding
        cut = " ".join(psutil.Process(long.pid).cmdline())
        assert cut.startswith(f"{sys.executable} -m forked_program sleep xxx")
        assert set(cut.rsplit(" ", 1)[1]) == {"x"} and 1000 < len(cut) < 5000
    finally:
        for child in (proc, long):
            child.kill()
            child.wait(10)


def test_a_hung_server_neither_hides_a_childs_end_nor_hangs_a_start(tmp_path):
    """A hung server (here stopped, and not resumed: resume_stopped=False) reaps nothing and
    answers nothing. A child's end is still seen, with its own exit code (read from its
    zombie: a supervisor never learnt that a service had died, so never started it again); a
    start gives up after reply_timeout instead of holding its caller for ever, and kills the
    server, whose other children get SIGTERM (the caller starts them again, cold)."""
    env = program_env(tmp_path)
    forks = ForkServer([], env=env, cwd=ROOT, reply_timeout=1.0, resume_stopped=False)
    children = []
    try:

        def start_child(*args, **kwargs):
            child = forks.start("forked_program", args, env=env, text=True, **kwargs)
            children.append(child)
            return child

        killed = start_child("sleep", stdout=subprocess.PIPE)
        ends = start_child("stdin", stdin=subprocess.PIPE, stdout=subprocess.DEVNULL)
        stays = start_child("sleep", stdout=subprocess.PIPE)
        for child in (killed, stays):
            assert child.stdout.readline() == "ready\n"
        os.kill(forks.pid, signal.SIGSTOP)
        wait_for(lambda: psutil.Process(forks.pid).status() == psutil.STATUS_STOPPED, 10)
        killed.kill()
        assert killed.wait(10) == -signal.SIGKILL
        ends.stdin.write("bye\n")
        ends.stdin.close()
        assert ends.wait(10) == 0  # its own code, not a guess
        assert stays.poll() is None
        with pytest.raises(ForkServerError, match="did not answer a start in 1 s"):
            start_child("sleep")
        assert not forks.alive()
        assert stays.wait(10) == -signal.SIGTERM  # its parent killed: it went with it
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(forks.pid, signal.SIGCONT)
        for child in children:
            with contextlib.suppress(OSError):
                child.kill()
        forks.close()


def test_a_stopped_server_goes_with_its_starter_and_takes_its_children(tmp_path):
    """A stopped server never sees its starter's socket close: its children (whose parent
    death signal is the server's) outlived a killed odos up, the router holding its port. The
    server now has its own parent death signal, SIGKILL, which a stopped process gets too."""
    env = program_env(tmp_path)
    starter_code = textwrap.dedent(
        """
        import os, subprocess, sys, time
        from odos.runtime import ForkServer
        forks = ForkServer([], env=dict(os.environ))
        child = forks.start("forked_program", ["sleep"], env=dict(os.environ),
                            stdout=subprocess.PIPE, text=True)
        assert child.stdout.readline() == "ready\\n"
        print(forks.pid, child.pid, flush=True)
        time.sleep(60)
        """
    )
    starter = subprocess.Popen(
        [sys.executable, "-c", starter_code], env=env, cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    server_pid, child_pid = (int(p) for p in starter.stdout.readline().split())
    server, child = psutil.Process(server_pid), psutil.Process(child_pid)
    try:
        server.suspend()
        wait_for(lambda: server.status() == psutil.STATUS_STOPPED, 10)
        starter.kill()
        starter.wait(10)

        wait_for(lambda: process_gone(server) and process_gone(child), 15)
    finally:
        for p in (child, server):
            with contextlib.suppress(psutil.NoSuchProcess):
                p.kill()


def stopped_server_with_children(tmp_path, n: int):
    env = program_env(tmp_path)
    forks = ForkServer([], env=env, cwd=ROOT)
    children = [
        forks.start("forked_program", ["sleep"], env=env, stdout=subprocess.PIPE, text=True)
        for _ in range(n)
    ]
    for child in children:
        assert child.stdout.readline() == "ready\n"
    os.kill(forks.pid, signal.SIGSTOP)
    wait_for(lambda: psutil.Process(forks.pid).status() == psutil.STATUS_STOPPED, 10)
    return forks, env, children


def test_a_stopped_server_is_resumed_at_a_start_and_its_other_children_go_on(tmp_path):
    """Stopped (SIGSTOP, a job control stop), the server was taken for hung at the next start
    and killed, and every healthy service with it (an outside tester's: one crash beside a
    stopped server restarted the whole stack, router included, 8.7 s without odom). A start
    resumes it: the child starts, forked, and the others never stopped."""
    forks, env, (crashed, healthy) = stopped_server_with_children(tmp_path, 2)
    try:
        crashed.kill()
        assert crashed.wait(10) == -signal.SIGKILL  # seen ended, its own code
        again = forks.start("forked_program", ["sleep"], env=env, stdout=subprocess.PIPE, text=True)
        assert again.stdout.readline() == "ready\n"
        assert forks.alive() and healthy.poll() is None
        assert psutil.Process(again.pid).ppid() == forks.pid
        again.kill()
        assert again.wait(10) == -signal.SIGKILL
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(forks.pid, signal.SIGCONT)
        healthy.kill()
        forks.close()


def test_children_of_a_stopped_server_stop_together_within_the_timeout(tmp_path):
    """terminate() waited for one child after the other, and each one's end, unsaid by a
    stopped server, came after a grace of its own: with 8 of them the graces passed the
    timeout and the rest, ended already, were SIGKILLed as if they had not stopped (an
    outside tester's: a fleet's Ctrl-C took 19 s). Looked at together, all are seen ended by
    their SIGTERM."""
    forks, _, children = stopped_server_with_children(tmp_path, 8)
    try:
        forced = terminate(children, timeout=3.0)
        assert forced == []
        assert [c.returncode for c in children] == [-signal.SIGTERM] * 8
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(forks.pid, signal.SIGCONT)
        forks.close()

"""Start Python programs by forking one interpreter that imported the heavy modules once.

A cold ``python -m services.X`` spends 0.2-0.4 CPU-s here before it does anything (numpy 0.11,
site 0.04, msgspec, zenoh and urdfdom-py 0.03 each, odos itself). A process that starts many
short programs (a test suite: ~570 of them; ``odos up``, which starts and respawns a stack: see
ServiceGroup's ``fork_services``) pays that each time. The
fork server pays it once: a process that imports the ``preload`` modules, then forks a child per
request. The child is its own OS process, with its own session if asked, its own stdin, stdout
and stderr, environment, working directory and arguments, and runs the module as ``python -m``
does (``runpy``, as ``__main__``); its parent is the server, which reaps it and reports its exit
code to the starter.

Fork is safe here because the server never has a second thread: it is one ``select`` loop, and
importing numpy (OPENBLAS_NUM_THREADS=1, odos/__init__), msgspec or zenoh starts none (zenoh's
runtime starts with the first session, which a server never opens; checked at start).

Identity is never a pid: each child comes with a pidfd (signals go through it, so a reused pid
is never signalled) and a status pipe that the server writes the exit code to.

What a child does not get from its request: the interpreter's own options and what a start
reads (the ``PYTHON*``, BLAS thread and locale variables: :meth:`ForkServer.fits` says when a
request's differ, and the caller starts that one cold), its own hash seed (every child of a
server shares the server's), and modules imported fresh (the preloaded ones are already in
``sys.modules``: an entry point that forgets an import can pass forked, so the tests start each
entry point cold once). Its stdin, stdout and stderr are made again from its descriptors, as
at a start (line-buffered on a terminal, PYTHONUNBUFFERED honoured), and TZ is read again."""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import IO, Any

_STATUS = struct.Struct("i")
#: s a child's end may go unsaid by its server (stopped, hung) before its status is read from
#: the zombie itself (a supervisor never learnt that a child had died)
UNSAID_S = 1.0
#: s the server has to answer a start (a fork takes ms, tens on a loaded machine); then it counts
#: as hung, is killed, and every start is cold
REPLY_TIMEOUT_S = 5.0
_ROOM = 1024  # bytes of command line a child can show (ps), kept blank on the server's
_MAX_REQUEST = 1 << 20  # bytes: an environment and arguments, with room to spare
_PR_SET_PDEATHSIG = 1


class ForkServerError(RuntimeError):
    """The fork server could not start, or could not start a child."""


class ForkedProcess:
    """A child of the fork server, with the part of ``subprocess.Popen``'s interface that odos
    uses: pid, args, returncode, stdin/stdout/stderr, poll, wait, communicate, send_signal,
    terminate, kill."""

    def __init__(self, args: list[str], pid: int, pidfd: int, status_fd: int, pipes: dict):
        self.args = args
        self.pid = pid
        self.returncode: int | None = None
        self.stdin: IO | None = pipes.get("stdin")
        self.stdout: IO | None = pipes.get("stdout")
        self.stderr: IO | None = pipes.get("stderr")
        self._pidfd = pidfd
        self._status_fd = status_fd
        self._lock = threading.Lock()
        self._io: list[threading.Thread] | None = None  # communicate's threads
        self._output: dict[str, Any] = {}
        self._ended_at: float | None = None  # when its pidfd said it ended (monotonic s)

    def __repr__(self) -> str:
        return f"<ForkedProcess pid={self.pid} returncode={self.returncode} args={self.args!r}>"

    def _reap(self, timeout: float | None) -> int | None:
        """The exit code, waiting up to ``timeout`` (None: for ever) for it. A poll while
        another thread waits returns at once, as Popen's does (a watcher thread polls while
        a stop waits)."""
        if timeout == 0:
            got = self._lock.acquire(blocking=False)
        else:
            got = self._lock.acquire(timeout=-1 if timeout is None else timeout)
        if not got:
            return self.returncode
        try:
            if self.returncode is not None:
                return self.returncode
            deadline = None if timeout is None else time.monotonic() + timeout
            while True:
                code = self._status(deadline)
                if code is not None or (deadline is not None and time.monotonic() >= deadline):
                    break
            if code is None:
                return None
            self.returncode = code
            # the status pipe is done; the pidfd stays open until close() or the end of this
            # object: a send_signal racing this wait must never find its number reused
            with contextlib.suppress(OSError):
                os.close(self._status_fd)
            self._status_fd = -1
            return self.returncode
        finally:
            self._lock.release()

    def _status(self, deadline: float | None) -> int | None:
        """One wait (until ``deadline``) for the server's word, or for the child's end when the
        server cannot give it (a stopped or hung server reaps nothing and writes nothing: the
        child's own exit status is read from its zombie after UNSAID_S)."""
        now = time.monotonic()
        left = None if deadline is None else max(0.0, deadline - now)
        if self._ended_at is None:
            fds = [self._status_fd, self._pidfd]
        else:  # it ended: the server has until UNSAID_S after that to say how
            fds = [self._status_fd]
            grace = max(0.0, self._ended_at + UNSAID_S - now)
            left = grace if left is None else min(left, grace)
        ready, _, _ = select.select(fds, [], [], left)
        if self._status_fd in ready:
            data = os.read(self._status_fd, _STATUS.size)
            if len(data) == _STATUS.size:
                return _STATUS.unpack(data)[0]
            # the server died before it could say: its children get SIGTERM (their parent
            # death signal); wait for this one to be gone through its pidfd
            if not select.select([self._pidfd], [], [], left)[0]:
                return None
            return -signal.SIGTERM
        if self._pidfd in ready:
            self._ended_at = time.monotonic()
            return None
        if self._ended_at is not None and time.monotonic() >= self._ended_at + UNSAID_S:
            return _zombie_exit_code(self.pid)
        return None

    def close(self) -> None:
        """Let go of the process's descriptors (once it has ended: else it can no longer be
        waited for or signalled through this object)."""
        with self._lock:
            for fd in (self._status_fd, self._pidfd):
                if fd >= 0:
                    with contextlib.suppress(OSError):
                        os.close(fd)
            self._status_fd = self._pidfd = -1

    def poll(self) -> int | None:
        return self._reap(0)

    def wait(self, timeout: float | None = None) -> int:
        code = self._reap(timeout)
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout)
        return code

    def communicate(self, input: bytes | str | None = None, timeout: float | None = None):
        """Write ``input``, read stdout and stderr to their ends, wait: (stdout, stderr), as
        Popen's; TimeoutExpired when the child, or a stream's end (a grandchild holding it),
        is not reached within ``timeout`` (the streams stay open: call again, or kill)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        if self._io is None:
            self._io = self._start_io(input)
        for worker in self._io:
            worker.join(None if deadline is None else max(0.0, deadline - time.monotonic()))
            if worker.is_alive():
                raise subprocess.TimeoutExpired(self.args, timeout)
        self.wait(None if deadline is None else max(0.0, deadline - time.monotonic()))
        return self._output.get("stdout"), self._output.get("stderr")

    def _start_io(self, input: bytes | str | None) -> list[threading.Thread]:
        """Threads that write ``input`` and read stdout and stderr to their ends."""

        def drain(name: str, stream: IO) -> None:
            self._output[name] = stream.read()
            stream.close()

        def feed(stream: IO) -> None:
            with contextlib.suppress(BrokenPipeError, ValueError):
                if input:
                    stream.write(input)
                stream.close()

        workers = [
            threading.Thread(target=drain, args=(name, stream), daemon=True)
            for name, stream in (("stdout", self.stdout), ("stderr", self.stderr))
            if stream is not None
        ]
        if self.stdin is not None:
            workers.append(threading.Thread(target=feed, args=(self.stdin,), daemon=True))
        for worker in workers:
            worker.start()
        return workers

    def send_signal(self, sig: int) -> None:
        if self.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError, OSError):
            signal.pidfd_send_signal(self._pidfd, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


class ForkServer:
    """One fork server process (see the module's docstring); ``start`` forks a child of it.

    ``env`` and ``cwd`` are the server's own (what its imports see); ``preload`` the modules it
    imports before it forks anything. Thread-safe. ``close`` (or the end of the process that
    started it: its end of the socket closes) stops the server, whose children then get SIGTERM
    (a parent death signal, as ServiceGroup's children have)."""

    def __init__(
        self,
        preload: Iterable[str] = (),
        env: Mapping[str, str] | None = None,
        cwd: str | Path | None = None,
        timeout: float = 60.0,
        module_path: str | Path | None = None,
        reply_timeout: float = REPLY_TIMEOUT_S,
        resume_stopped: bool = True,
    ):
        """``module_path``: first on the server's sys.path (as ``-m`` puts the working
        directory there), so that its imports, and so every child's, are that checkout's and
        not another one an installed package points to; None: nothing (``-P``).
        ``reply_timeout``: s a start waits for the server's answer; a server that leaves one
        unanswered (hung) is killed (``alive`` is False: starts are cold). ``resume_stopped``:
        a server found stopped at a start is resumed first (False: left stopped, so hung)."""
        self.reply_timeout = reply_timeout  # s a start may wait for the server's answer
        self.resume_stopped = resume_stopped
        self._hung = False
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        env = dict(os.environ if env is None else env)
        self._interpreter_env = _interpreter_env(env)
        safe = ["-P"] if module_path is None else []
        with theirs:
            self._proc = subprocess.Popen(
                # the modules go over the socket, not on the command line: `pgrep -f
                # services.localisation` (or a pkill) finds the service, never the server; the
                # blank argument is the room each child's own command line is written into
                [sys.executable, *safe, "-m", __name__, str(theirs.fileno()), " " * _ROOM],
                pass_fds=[theirs.fileno()],
                env=env,
                cwd=module_path if module_path is not None else cwd,
                stdin=subprocess.DEVNULL,
            )
        ours.send(json.dumps({"preload": list(preload)}).encode())
        self._sock = ours
        self._lock = threading.Lock()
        self.pid = self._proc.pid
        ours.settimeout(timeout)
        try:
            ready = json.loads(ours.recv(_MAX_REQUEST) or b'{"error": "it exited"}')
        except (TimeoutError, OSError, ValueError) as exc:
            self.close()
            raise ForkServerError(f"the fork server did not start: {exc}") from None
        if "error" in ready:
            self.close()
            raise ForkServerError(f"the fork server did not start: {ready['error']}")
        ours.settimeout(None)
        #: where the server imported each preloaded module from (module name -> file)
        self.modules: dict[str, str] = ready["modules"]

    def alive(self) -> bool:
        """Running and answering (a server that left a start unanswered is never asked again)."""
        return self._proc.poll() is None and not self._hung

    def fits(self, env: Mapping[str, str]) -> bool:
        """Whether a child with ``env`` would run as a Python start with it runs: the same
        PYTHON* variables as the server's (PYTHONPATH, a sitecustomize on it, PYTHONHASHSEED:
        read once, at the server's start). A caller starts cold what does not fit."""
        return self.alive() and _interpreter_env(env) == self._interpreter_env

    def start(
        self,
        module: str,
        args: Iterable[str] = (),
        env: Mapping[str, str] | None = None,
        cwd: str | Path | None = None,
        stdin: Any = subprocess.DEVNULL,
        stdout: Any = None,
        stderr: Any = None,
        text: bool = False,
        start_new_session: bool = False,
        module_path: str | None = None,
    ) -> ForkedProcess:
        """``python -m MODULE ARGS`` in a child of the server. ``stdin``/``stdout``/``stderr``
        as Popen's: None (this process's own), PIPE, DEVNULL, STDOUT (stderr), a file or a
        descriptor. ``module_path`` goes first on the child's sys.path, as ``-m`` puts the
        working directory there (None: nothing, as ``-P``)."""
        args = list(args)
        opened: list[int] = []  # descriptors this call made, closed when it returns
        pipes: dict[str, IO] = {}

        def descriptor(name: str, spec: Any, default: int) -> int:
            if spec is None:
                return default
            if spec == subprocess.DEVNULL:
                fd = os.open(os.devnull, os.O_RDWR)
                opened.append(fd)
                return fd
            if spec == subprocess.PIPE:
                r, w = os.pipe()
                mine, theirs = (w, r) if name == "stdin" else (r, w)
                opened.append(theirs)
                mode = ("w" if name == "stdin" else "r") + ("" if text else "b")
                buffering = 1 if text and name == "stdin" else -1
                pipes[name] = open(mine, mode, buffering=buffering)  # noqa: SIM115 - the caller's
                return theirs
            return spec if isinstance(spec, int) else spec.fileno()

        status_r, status_w = os.pipe()
        try:
            fds = [descriptor("stdin", stdin, 0), descriptor("stdout", stdout, 1)]
            fds.append(fds[1] if stderr == subprocess.STDOUT else descriptor("stderr", stderr, 2))
            fds.append(status_w)
            request = {
                "module": module,
                "args": args,
                "env": dict(os.environ if env is None else env),
                "cwd": str(cwd) if cwd is not None else os.getcwd(),
                "module_path": module_path,
                "new_session": start_new_session,
            }
            with self._lock:
                if self._hung:
                    raise TimeoutError(f"it did not answer a start in {self.reply_timeout:g} s")
                if self.resume_stopped and _stopped(self.pid):
                    # stopped (SIGSTOP, a job control stop): resumed, not taken for hung and
                    # killed (its healthy children with it: every service started again)
                    with contextlib.suppress(ProcessLookupError):
                        os.kill(self.pid, signal.SIGCONT)
                self._sock.settimeout(self.reply_timeout)
                try:
                    socket.send_fds(self._sock, [json.dumps(request).encode()], fds)
                    reply, got, _, _ = socket.recv_fds(self._sock, _MAX_REQUEST, 1)
                except TimeoutError:
                    # stopped or hung: killed, so that it can never fork this start late
                    # (a second instance beside the cold one) nor answer the next start with
                    # this one's reply; its children get SIGTERM and are started again, cold
                    self._hung = True
                    self._proc.kill()
                    raise
        except OSError as exc:
            for stream in pipes.values():
                stream.close()
            os.close(status_r)
            if self._hung:
                raise ForkServerError(
                    f"the fork server did not answer a start in {self.reply_timeout:g} s"
                ) from None
            raise ForkServerError(f"the fork server is gone: {exc}") from None
        finally:
            os.close(status_w)
            for fd in opened:
                os.close(fd)
        answer = json.loads(reply or b'{"error": "the fork server is gone"}')
        if "error" in answer:
            for fd in got:
                os.close(fd)
            os.close(status_r)
            for stream in pipes.values():
                stream.close()
            raise ForkServerError(f"could not start {module}: {answer['error']}")
        return ForkedProcess(["-m", module, *args], answer["pid"], got[0], status_r, pipes)

    def close(self) -> None:
        """Stop the server (its running children get SIGTERM) and wait for it."""
        with contextlib.suppress(OSError):
            self._sock.close()
        try:  # a live server leaves at once; one that does not is stopped or hung
            self._proc.wait(2)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()

    def __enter__(self) -> ForkServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: what a Python start (or numpy's import) reads once: a child that differs starts cold
_READ_AT_START = ("PYTHON", "OPENBLAS_", "OMP_", "MKL_", "LANG", "LC_")


def _stat(pid: int | str) -> list[bytes]:
    """The fields of /proc/PID/stat after the command name (which may hold spaces and
    parentheses): [0] is field 3, the state. OSError if it cannot be read."""
    with open(f"/proc/{pid}/stat", "rb") as fh:
        return fh.read().rsplit(b")", 1)[1].split()


def _stopped(pid: int) -> bool:
    """Whether a process is stopped (its state T or t in /proc/PID/stat)."""
    try:
        return _stat(pid)[0] in (b"T", b"t")
    except (OSError, IndexError):
        return False


def _zombie_exit_code(pid: int) -> int:
    """The exit code of an ended child its parent (the server) has not reaped: the wait status
    the kernel keeps in /proc/PID/stat (field 52, since Linux 3.5; the pid stays the child's
    until it is reaped). -SIGTERM, a death from outside, where it cannot be read."""
    try:
        return os.waitstatus_to_exitcode(int(_stat(pid)[49]))
    except (OSError, IndexError, ValueError):
        return -signal.SIGTERM


def _interpreter_env(env: Mapping[str, str]) -> dict[str, str]:
    return {k: v for k, v in env.items() if k.startswith(_READ_AT_START)}


# --- the server process ------------------------------------------------------------------------


def _serve(sock: socket.socket) -> None:
    """Fork a child per request until the starter's end of ``sock`` closes."""
    children: dict[int, tuple[int, int]] = {}  # pidfd -> (pid, status pipe's write end)
    while True:
        ready, _, _ = select.select([sock, *children], [], [])
        for fd in ready:
            if fd is sock:
                try:
                    data, fds, _, _ = socket.recv_fds(sock, _MAX_REQUEST, 4)
                except OSError:
                    return
                if not data:
                    return
                _fork(sock, json.loads(data), fds, children)
            else:
                pid, status_w = children.pop(fd)
                _, status = os.waitpid(pid, 0)
                with contextlib.suppress(OSError):  # the starter closed its end: no one asks
                    os.write(status_w, _STATUS.pack(os.waitstatus_to_exitcode(status)))
                os.close(status_w)
                os.close(fd)


def _fork(sock: socket.socket, request: dict, fds: list[int], children: dict) -> None:
    if len(fds) != 4:
        for fd in fds:
            os.close(fd)
        sock.send(json.dumps({"error": f"{len(fds)} descriptors, not 4"}).encode())
        return
    try:
        pid = os.fork()
    except OSError as exc:
        for fd in fds:
            os.close(fd)
        sock.send(json.dumps({"error": f"fork: {exc}"}).encode())
        return
    if pid == 0:
        _child(request, fds)  # never returns
    for fd in fds[:3]:
        os.close(fd)
    pidfd = os.pidfd_open(pid)  # not reaped before this: only this loop reaps
    children[pidfd] = (pid, fds[3])
    socket.send_fds(sock, [json.dumps({"pid": pid}).encode()], [pidfd])


def _child(request: dict, fds: list[int]) -> None:
    """In the forked child: become the requested program, then end with its exit code."""
    code = 1
    try:
        parent = os.getppid()
        for target, fd in enumerate(fds[:3]):
            os.dup2(fd, target)
        os.closerange(3, 1 << 16)  # the server's socket, other children's pipes and pidfds
        if request["new_session"]:
            os.setsid()
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the server died between fork and prctl
            os._exit(1)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        time.tzset()
        _reopen_stdio(bool(request["env"].get("PYTHONUNBUFFERED")))
        if request["module_path"] is not None:
            sys.path.insert(0, request["module_path"])
        sys.argv = ["-m", *request["args"]]
        _show_command_line([sys.executable, "-m", request["module"], *request["args"]])
        code = _run_module(request["module"])
    except BaseException:  # noqa: BLE001 - a child must end here, never go back to the loop
        with contextlib.suppress(Exception):
            import traceback

            traceback.print_exc()
    finally:
        os._exit(code)


def _show_command_line(argv: list[str]) -> None:
    """The child's own command line where ps, top and psutil read it (/proc/self/cmdline: the
    server's argv area, which a fork copies), as a Python start would show it; cut to the
    server's (a blank argument of _ROOM bytes). Written as setproctitle(3) writes it: the
    arguments joined by spaces and ended by a NUL, and the area's last byte not a NUL, so the
    kernel shows the text up to that NUL (NUL-separated, the rest of the area read as empty
    arguments or padding). Best effort: without the area's bounds in /proc/self/stat the
    server's stays."""
    try:
        fields = _stat("self")
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end (stat fields 48, 49)
    except (OSError, IndexError, ValueError):
        return
    room = end - start
    if room <= 2:
        return
    text = " ".join(argv).encode(errors="replace").replace(b"\0", b" ")[: room - 2]
    ctypes.memmove(start, (text + b"\0").ljust(room, b" "), room)


def _reopen_stdio(unbuffered: bool) -> None:
    """sys.stdin, stdout and stderr made from descriptors 0-2 as a Python start makes them
    (the server's were made for its own: /dev/null, a terminal)."""
    import io

    def text(fd: int, mode: str, like: IO, line_buffering: bool) -> io.TextIOWrapper:
        raw = io.FileIO(fd, mode, closefd=False)
        if mode == "r":
            buffered = io.BufferedReader(raw)
        else:  # unbuffered: the raw file itself, as a start makes it
            buffered = raw if unbuffered else io.BufferedWriter(raw)
        return io.TextIOWrapper(
            buffered,
            encoding=like.encoding,
            errors=like.errors,
            line_buffering=line_buffering,
            write_through=unbuffered and mode == "w",
        )

    sys.stdin = sys.__stdin__ = text(0, "r", sys.__stdin__, False)
    sys.stdout = sys.__stdout__ = text(1, "w", sys.__stdout__, os.isatty(1))
    sys.stderr = sys.__stderr__ = text(2, "w", sys.__stderr__, True)  # always, since 3.9


def _run_module(module: str) -> int:
    """``python -m module``, and the exit code the interpreter would give. odos's own programs
    end inside (run_process); this is for any other."""
    import runpy

    from .exiting import end_process

    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        code: object = 0
    except SystemExit as stop:
        code = stop.code
    except KeyboardInterrupt:  # 130, as odos's own programs and a shell say it
        code = 130
    except BaseException:  # noqa: BLE001 - as the interpreter: the traceback and 1
        sys.excepthook(*sys.exc_info())
        code = 1
    end_process(code)
    return 1  # not reached: end_process leaves with os._exit


def _main(argv: list[str]) -> int:
    sock = socket.socket(fileno=int(argv[0]))
    starter = os.getppid()
    # SIGKILL when the starter dies, even stopped (a stopped server never sees its socket
    # close: its children, whose parent death signal is the server's, outlived a killed
    # odos up, the router holding its port)
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != starter:  # the starter died before the prctl
        return 1
    try:
        import importlib

        preload = json.loads(sock.recv(_MAX_REQUEST) or b"{}").get("preload", [])
        for name in preload:
            importlib.import_module(name)
        threads = len(os.listdir("/proc/self/task"))
        if threads != 1:
            raise ForkServerError(f"{threads} threads after the imports: forking is unsafe")
    except BaseException as exc:  # noqa: BLE001 - said to the starter, which raises it
        sock.send(json.dumps({"error": f"{type(exc).__name__}: {exc}"}).encode())
        return 1
    modules = {name: getattr(sys.modules[name], "__file__", None) or "" for name in preload}
    _show_command_line(sys.orig_argv[:-1])  # ps shows its command, not the blank room
    sock.send(json.dumps({"ready": os.getpid(), "modules": modules}).encode())
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a Ctrl-C is for the starter, which closes us
    _serve(sock)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))

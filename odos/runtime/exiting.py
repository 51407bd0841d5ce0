"""How an odos process ends: its own orderly close, then no interpreter teardown.

Zenoh runs Rust threads, and zenoh-python releases the GIL inside every call into them. When
CPython finalises, a thread that then takes the GIL back (a daemon thread inside a put, a Rust
thread dropping a Zenoh object, a garbage collection freeing one) is ended with pthread_exit,
whose unwinding through Rust frames aborts the process: "FATAL: exception not rethrown", exit
code -6 after a clean stop (seen: `odos up --secure` said "encoder_bridge ended with code -6
while stopping" after the service had logged "stopped"). Python gives no way to stop Zenoh's
threads first, so an odos process does what finalisation does that matters (join the threads
that are not daemons, run the atexit functions: logging's flush, temporary folders), flushes
its streams and leaves with ``os._exit``, before any teardown begins. Every program's entry
point (``python -m services.X``, ``odos``) goes through :func:`run_process`; ``main(argv)``
itself still returns, so tests and other programs call it in-process."""

from __future__ import annotations

import atexit
import contextlib
import importlib
import os
import sys
import threading
from collections.abc import Callable
from typing import NoReturn


def run_process(main: Callable[[], int | None] | str) -> NoReturn:
    """Run a program's ``main()`` and end the process with its exit status (see the module's
    docstring): an int as is, None as 0, anything else (a SystemExit's message) printed to
    stderr and 1, as ``sys.exit`` does. An exception that escapes ``main`` prints its
    traceback and gives 1, as Python does; Ctrl-C gives 130, as a shell reports it. ``main``
    may be named ("package.module:function"): it is then imported here, so a Ctrl-C during
    the imports (a second or more on a loaded robot computer) is that quiet 130 too, not a
    traceback of whatever module was loading."""
    try:
        if isinstance(main, str):
            module, _, function = main.partition(":")
            main = getattr(importlib.import_module(module), function)
        code = main()
    except SystemExit as stop:  # argparse's exit(2), an explicit sys.exit(...)
        code = stop.code
    except KeyboardInterrupt:
        code = 130
    except BaseException:
        sys.excepthook(*sys.exc_info())
        code = 1
    end_process(code)


def end_process(code: object = 0) -> NoReturn:
    """Run threading's exit hooks and join the threads that are not daemons, run the atexit
    functions, flush stdout and stderr, then ``os._exit`` with ``code`` (as ``sys.exit``
    reads it): the interpreter's own calls, made here before any teardown."""
    status = _exit_status(code)
    # what finalisation does first, in its order: threading's exit hooks (a ThreadPoolExecutor
    # tells its workers to end; joined without them, they waited forever), then the join of
    # the threads that are not daemons (a writer thread's last file), then atexit
    threading._shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed pipe (`odos echo | head`)
            stream.flush()
    os._exit(status)


def _exit_status(code: object) -> int:
    if code is None:
        return 0
    if isinstance(code, bool):
        return int(code)
    if isinstance(code, int):
        return code % 256  # what the shell sees of sys.exit(-1): 255
    with contextlib.suppress(Exception):
        print(code, file=sys.stderr)
    return 1

"""The ``odos`` program's entry point, kept apart from the commands so that it loads nothing:
a Ctrl-C while the commands load is a quiet exit 130, not a traceback."""

from typing import NoReturn


def run() -> NoReturn:
    """:func:`odos.cli.main.main` on ``sys.argv``, imported only now; the process then ends
    without the interpreter's teardown (odos.runtime.exiting says why)."""
    from ..runtime.exiting import run_process

    run_process("odos.cli.main:main")

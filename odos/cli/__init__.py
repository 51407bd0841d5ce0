"""``odos``: the command line (thin commands: parse, call the library, print)."""

from typing import TYPE_CHECKING

from .._lazy import lazy_exports

if TYPE_CHECKING:  # the names a type checker and a reader see; loaded on first use
    from .common import CliError
    from .entry import run
    from .main import build_parser, main

__getattr__ = lazy_exports(
    __name__, {"CliError": "common", "build_parser": "main", "main": "main", "run": "entry"}
)

__all__ = ["CliError", "build_parser", "main", "run"]

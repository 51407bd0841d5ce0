"""``odos``: the command line (thin commands: parse, call the library, print)."""

from .common import CliError
from .main import build_parser, main, run

__all__ = ["CliError", "build_parser", "main", "run"]

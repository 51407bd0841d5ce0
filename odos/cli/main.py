# PYTHON_ARGCOMPLETE_OK
"""``odos``: the command line. One subcommand per module; every error a user can cause is
mapped to one line here (and nowhere else)."""

from __future__ import annotations

import argparse
import os
import sys

from .. import __version__
from ..config import OdosError, OneLineArgumentParser

#: Every error a user can cause is an OdosError (ConfigError, LogFormatError, BagError, UrdfError,
#: TransformError, CalibrationError, CliError, ...) whose message is the line printed here.
USER_ERRORS = (OdosError,)


def build_parser() -> argparse.ArgumentParser:
    from . import (
        bag_cmd,
        calibrate_cmd,
        calibrate_live_cmd,
        evaluate_cmd,
        inspect_cmds,
        plot_cmd,
        replay_cmd,
        tf_cmd,
        topic_cmd,
        umbmark_cmd,
        up,
        view_cmd,
    )

    parser = OneLineArgumentParser(
        prog="odos",
        description="Dead-reckoning localisation for differential-drive robots, "
        "as Zenoh microservices.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"odos {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    up.add_parser(sub)
    r = sub.add_parser(
        "router", help="run a Zenoh router (tcp/127.0.0.1:7447 by default)", add_help=False
    )
    r.set_defaults(func=None)
    for module in (
        inspect_cmds,
        replay_cmd,
        evaluate_cmd,
        calibrate_cmd,
        calibrate_live_cmd,
        umbmark_cmd,
        tf_cmd,
        topic_cmd,
        bag_cmd,
        plot_cmd,
        view_cmd,
    ):
        module.add_parsers(sub)
    parser.epilog = (
        "commands: " + ", ".join(" ".join(words) for words in leaf_commands(parser)) + "\n"
        "(odos COMMAND --help for each)\nexample: odos up --duration 10"
    )
    return parser


def leaf_commands(parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()):
    """The words of every command that runs (``tf lookup``, ``topic info``, ...)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield prefix
        return
    for name, sub in subs[0].choices.items():
        yield from leaf_commands(sub, (*prefix, name))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["calibrate", "umbmark"]:  # the tape-measure calibration, as documented
        argv = ["umbmark", *argv[2:]]
    if argv[:2] == ["calibrate", "live"]:  # the guided calibration that drives the robot
        argv = ["calibrate-live", *argv[2:]]
    if argv[:1] == ["router"]:  # the router parses its own flags (the same as every service)
        from ..runtime.router import main as router_main

        return router_main(argv[1:])
    parser = build_parser()
    try:  # shell completion: eval "$(register-python-argcomplete odos)"
        import argcomplete

        argcomplete.autocomplete(parser)
    except ImportError:
        pass
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except USER_ERRORS as exc:
        print(f"odos {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `odos topic echo ... | head`: the reader left, which is fine
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0

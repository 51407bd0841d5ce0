# PYTHON_ARGCOMPLETE_OK
"""``odos``: the command line. One subcommand per module; every error a user can cause is
mapped to one line here (and nowhere else)."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from .. import __version__
from ..config import OdosError, OneLineArgumentParser

#: Every error a user can cause is an OdosError (ConfigError, LogFormatError, BagError, UrdfError,
#: TransformError, CalibrationError, CliError, ...) whose message is the line printed here.
USER_ERRORS = (OdosError,)


#: Each command word and the module (of this package) that declares it. ``odos COMMAND`` imports
#: only that module, so `odos nodes` does not load numpy, rosbags, the URDF parser or the web
#: page (tests/unit/test_cli_inputs.py checks this map against the whole parser).
COMMAND_MODULES = {
    "up": "up",
    "set-pose": "inspect_cmds",
    "param": "inspect_cmds",
    "certs": "inspect_cmds",
    "probe": "inspect_cmds",
    "nodes": "inspect_cmds",
    "config": "inspect_cmds",
    "replay": "replay_cmd",
    "eval": "evaluate_cmd",
    "calibrate": "calibrate_cmd",
    "calibrate-live": "calibrate_live_cmd",
    "umbmark": "umbmark_cmd",
    "tf": "tf_cmd",
    "topic": "topic_cmd",
    "bag": "bag_cmd",
    "record": "bag_cmd",
    "play": "bag_cmd",
    "plot": "plot_cmd",
    "view": "view_cmd",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole parser, or with ``command`` (a word of COMMAND_MODULES) only that command's."""
    from importlib import import_module

    parser = OneLineArgumentParser(
        prog="odos",
        description="Dead-reckoning localisation for differential-drive robots, "
        "as Zenoh microservices.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"odos {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    names = [COMMAND_MODULES[command]] if command in COMMAND_MODULES else None
    if names is None:
        r = sub.add_parser(
            "router", help="run a Zenoh router (tcp/127.0.0.1:7447 by default)", add_help=False
        )
        r.set_defaults(func=None)
        names = list(dict.fromkeys(COMMAND_MODULES.values()))
    for name in names:
        module = import_module(f".{name}", __package__)
        # up declares one command (add_parser), the others one or several (add_parsers)
        (module.add_parser if name == "up" else module.add_parsers)(sub)
    if command not in COMMAND_MODULES:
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

        return router_main(argv[1:], prog="odos router")
    # one command's module only, unless completing (argcomplete needs every command)
    command = argv[0] if argv and "_ARGCOMPLETE" not in os.environ else None
    parser = build_parser(command)
    try:  # shell completion: eval "$(register-python-argcomplete odos)"
        import argcomplete

        argcomplete.autocomplete(parser)
    except ImportError:
        pass
    args = parser.parse_args(argv)
    # a batch command (replay, eval, calibrate) stopped by SIGTERM unwinds as Ctrl-C does, so
    # a file it was writing is left as it was (odos.files); a live one installs its own stop
    on_sigterm = (
        _sigterm_unwinds() if threading.current_thread() is threading.main_thread() else None
    )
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
    except OSError as exc:  # the file system said no (a full disk, a file gone): one line
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"odos {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        if on_sigterm is not None:
            signal.signal(signal.SIGTERM, on_sigterm)


#: the exit status of a command SIGTERM stopped (128 + 15, as a shell reports a killed one)
_SIGTERM_EXIT = 128 + signal.SIGTERM


def _sigterm_unwinds():
    """SIGTERM raises SystemExit(143) from now on; returns the handler it replaces."""

    def unwind(_signum, _frame):
        raise SystemExit(_SIGTERM_EXIT)

    return signal.signal(signal.SIGTERM, unwind)

"""What the odos subcommands share: their parser shape and a client session."""

from __future__ import annotations

import argparse
import sys

import zenoh

from ..config import ConfigError, LoadedConfig, add_config_arguments, config_from_args
from ..runtime import open_session as _open
from ..runtime import zenoh_reason


class CliError(Exception):
    """A one-line error that tells the user what to do; the command exits 2."""


def add_zenoh(parser: argparse.ArgumentParser, sections=()) -> None:
    add_config_arguments(parser, list(sections))


def load(args: argparse.Namespace) -> LoadedConfig:
    try:
        return config_from_args(args)
    except ConfigError as exc:
        raise CliError(str(exc)) from None


def client_session(loaded: LoadedConfig) -> zenoh.Session:
    for key, flag in (("zenoh.listen", "-l/--listen"), ("zenoh.mode", "-m/--mode")):
        if loaded.source_of(key).startswith("flag"):  # said, and would be ignored: refuse
            raise CliError(f"{flag}: a command-line tool is a client of the router and "
                           f"neither listens nor changes mode; give the router with -e ENDPOINT")
    try:
        # a command-line tool is a client of the router and never listens itself
        return _open(loaded.settings.zenoh, mode="client", listen=[])
    except ConfigError as exc:
        raise CliError(str(exc)) from None
    except Exception as exc:
        raise CliError(f"cannot reach the Zenoh router at {','.join(loaded.settings.zenoh.connect)}"
                       f" ({zenoh_reason(exc)}); start one with `odos router` or pass -e "
                       f"ENDPOINT") from None



def progress(iterable=None, total=None, desc: str = "", unit: str = "it"):
    """A progress bar on a terminal (tqdm), silent otherwise."""
    from tqdm import tqdm
    return tqdm(iterable, total=total, desc=desc, unit=unit, disable=not sys.stderr.isatty(),
                leave=False)

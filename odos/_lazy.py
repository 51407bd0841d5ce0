"""One rule for the package ``__init__`` files: their public names load on first use (PEP 562).

A process imports only what it uses: the router and most CLI commands read the configuration
(odos.odometry's parameters) and talk Zenoh, and start without numpy, rosbags or the CDR
typestore (about 0.2 CPU-s of every start, measured with `python -X importtime`)."""

from __future__ import annotations

import sys
from importlib import import_module


def lazy_exports(package: str, homes: dict[str, str]):
    """The ``__getattr__`` of ``package`` for ``homes`` (public name -> its submodule): the
    submodule is imported the first time the name is read, and the name is then a plain
    attribute of the package."""

    def __getattr__(name: str):
        try:
            home = homes[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        value = getattr(import_module(f".{home}", package), name)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__

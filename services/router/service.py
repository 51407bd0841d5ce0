"""``python -m services.router``: the Zenoh router process; its logic is the library's
(:mod:`odos.runtime.router`, shared with ``odos router``)."""

from odos.runtime.router import main

__all__ = ["main"]

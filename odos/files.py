"""Files odos writes whole: a new content replaces the old one atomically, or not at all."""

from __future__ import annotations

import contextlib
import os
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO


@contextlib.contextmanager
def replacing(path: str | Path, through_links: bool = False) -> Iterator[BinaryIO]:
    """A binary file for ``path``'s new content. It is written to ``<path>.tmp``, created
    exclusively and never through a symlink (a leftover or planted one is unlinked: the link,
    not its target), fsynced, and renamed over ``path`` when the block ends. When the block
    raises (a full disk, Ctrl-C, a SIGTERM turned into SystemExit) the .tmp is removed and
    ``path`` keeps what it had: a stopped `odos replay --out old.tum` cut the old file short
    and left a valid-looking part (an outside tester's). ``through_links``: a ``path`` that is
    a symlink has its target replaced (a user's output link), not the link (a state file).
    What is not a regular file (a device such as /dev/full, a FIFO) is written in place:
    there is nothing to swap, and a device is never renamed over."""
    target = os.path.realpath(path) if through_links else os.fspath(path)
    try:
        mode = os.lstat(target).st_mode
    except FileNotFoundError:
        mode = None
    if mode is not None and not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
        with open(target, "wb") as out:
            yield out
        return
    tmp = f"{target}.tmp"
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        fd = os.open(tmp, flags, 0o644)
    except FileExistsError:
        os.unlink(tmp)
        fd = os.open(tmp, flags, 0o644)
    try:
        with os.fdopen(fd, "wb") as out:
            yield out
            out.flush()
            os.fsync(out.fileno())
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    os.replace(tmp, target)

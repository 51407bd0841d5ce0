"""Files odos writes whole: a new content replaces the old one atomically, or not at all."""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO


@contextlib.contextmanager
def replacing(path: str | Path, through_links: bool = False) -> Iterator[BinaryIO]:
    """A binary file for ``path``'s new content. It is written to ``<path>.<random>.tmp``,
    created exclusively and never through a symlink, with the old file's permissions (else the
    umask's), fsynced, and renamed over ``path`` when the block ends; a hard link to the old
    file keeps the old content, as with any atomic replacement. When the block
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
    # a name of its own: two writers of one output never write into each other's file
    tmp = f"{target}.{secrets.token_hex(4)}.tmp"
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    fd = os.open(tmp, flags, 0o666)  # the umask applies, as to any new file
    try:
        with os.fdopen(fd, "wb") as out:
            if mode is not None and stat.S_ISREG(mode):  # the old file's permissions (a 600
                os.fchmod(out.fileno(), stat.S_IMODE(mode))  # output stays private)
            yield out
            out.flush()
            os.fsync(out.fileno())
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    os.replace(tmp, target)

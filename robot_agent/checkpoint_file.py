"""An agent's checkpoint file, rewritten in place of the one before the last.

Each checkpoint is streamed into a spare file beside it, `<name>.tmp`, which then trades
places with the checkpoint in one atomic rename (Linux's `renameat2(RENAME_EXCHANGE)`): the
file name always holds a whole checkpoint, and the spare keeps the older one's pages for
the next write to overwrite. A fresh file per checkpoint, renamed over the old one, makes
the kernel allocate and zero every page of the new file and free every page of the old:
for a checkpoint of megabytes that is most of its cost. Where the exchange is not to be
had (another system or file system), the spare is renamed over the checkpoint as before.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

AT_FDCWD = -100
RENAME_EXCHANGE = 2


def _renameat2() -> Callable[..., int] | None:
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _renameat2()


def exchange(a: Path, b: Path) -> bool:
    """Swap the files `a` and `b` in one atomic step; False where this cannot be done (one
    of them missing, or no support for it), and then nothing changed."""
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOENT, errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.EXDEV,
               errno.EPERM):
        return False
    raise OSError(err, os.strerror(err), str(a))


class CheckpointFile:
    """The checkpoint at `path` and its spare, written as the module says."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.spare = self.path.with_name(self.path.name + ".tmp")

    @contextlib.contextmanager
    def open(self) -> Iterator[BinaryIO]:
        """A file to stream the next checkpoint into: it becomes `path` when the block ends
        without an error (no fsync: a killed process leaves the previous checkpoint or this
        one, a power cut may not); an error leaves `path` as it was."""
        fd = os.open(self.spare, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            with os.fdopen(fd, "r+b") as f:
                yield f
                f.truncate()  # the older checkpoint may have been longer
        except BaseException:
            self.spare.unlink(missing_ok=True)
            raise
        if not exchange(self.spare, self.path):
            os.replace(self.spare, self.path)

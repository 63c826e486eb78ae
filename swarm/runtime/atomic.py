"""Crash-safe file writes (checkpoints, summaries).

A checkpoint rewritten often (`CheckpointFile`) is streamed into a spare file beside it,
`<name>.tmp`, which then trades places with the checkpoint in one atomic rename (Linux's
`renameat2(RENAME_EXCHANGE)`): the name always holds a whole checkpoint, and the spare keeps
the older one's pages for the next write to overwrite, where a fresh file per checkpoint
makes the kernel allocate and zero every page of it. Where the exchange is not to be had
(another system or file system), the spare is renamed over the checkpoint.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import struct
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO


def write_atomic(path: Path, data: bytes, *, fsync: bool = True) -> None:
    """Write a file so that a crash leaves the old or the new version, never half of one.

    `fsync=False` still survives a killed process (the rename is atomic), not a power cut.
    """
    with open_atomic(path) as f:
        f.write(data)
        if fsync:
            f.flush()
            os.fsync(f.fileno())


@contextlib.contextmanager
def open_atomic(path: Path) -> Iterator[BinaryIO]:
    """A file to stream into that replaces `path` only when the block ends without an
    error (no fsync: survives a killed process, not a power cut). Streaming spares the
    whole-file bytes object that `write_atomic` needs (large for an agent's checkpoint)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "wb") as f:
            yield f
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)


class SlotFile:
    """A checkpoint file written in place, every tick if need be, at the cost of a pwrite.

    The file holds two slots; each write goes to the older one as
    `magic | seq | length | crc32 | payload`, so a process killed in the middle of a write
    leaves the other slot, one write older, intact, and `read` returns the newest slot
    whose checksum holds. Like `write_atomic(fsync=False)` this survives a killed process
    (the page cache keeps what was written), not a power cut; unlike it, a write costs no
    open, rename or directory update, each far dearer than the pwrite itself.

    A payload larger than the slots re-lays the file (atomically) with bigger ones.
    """

    MAGIC = b"SWK1"
    HEAD = struct.Struct("<4sQII")  # magic, seq, length, crc32

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fd: int | None = None
        self._capacity = 0
        self._seq = 0

    # -- reading --------------------------------------------------------------------
    @classmethod
    def read(cls, path: Path) -> bytes | None:
        """The newest intact payload in the file, or None (missing, empty or all torn)."""
        try:
            blob = Path(path).read_bytes()
        except FileNotFoundError:
            return None
        best = cls._slots(blob)
        return best[1] if best else None

    @classmethod
    def _slots(cls, blob: bytes) -> tuple[int, bytes] | None:
        if len(blob) < cls.HEAD.size:
            return None
        half = len(blob) // 2
        best: tuple[int, bytes] | None = None
        for off in (0, half):
            if off + cls.HEAD.size > len(blob):
                continue
            magic, seq, length, crc = cls.HEAD.unpack_from(blob, off)
            start = off + cls.HEAD.size
            body = blob[start:start + length]
            if magic != cls.MAGIC or len(body) != length or start + length > off + half:
                continue
            if zlib.crc32(body) != crc:
                continue
            if best is None or seq > best[0]:
                best = (seq, body)
        return best

    # -- writing --------------------------------------------------------------------
    def write(self, payload: bytes) -> None:
        need = self.HEAD.size + len(payload)
        if self._fd is None or need > self._capacity:
            self._relay(max(need * 2, 4096))
        assert self._fd is not None
        self._seq += 1
        head = self.HEAD.pack(self.MAGIC, self._seq, len(payload), zlib.crc32(payload))
        os.pwrite(self._fd, head + payload, (self._seq % 2) * self._capacity)

    def _relay(self, capacity: int) -> None:
        """A fresh file of two `capacity`-byte slots, holding the last intact payload."""
        self.close()
        try:  # on a first open this is a restarted process's file: go on after its newest
            found = self._slots(self.path.read_bytes())
        except FileNotFoundError:
            found = None
        old = None
        if found:
            self._seq, old = found
        image = bytearray(2 * capacity)
        if old is not None and self.HEAD.size + len(old) <= capacity:
            head = self.HEAD.pack(self.MAGIC, self._seq, len(old), zlib.crc32(old))
            off = (self._seq % 2) * capacity
            image[off:off + len(head) + len(old)] = head + old
        write_atomic(self.path, bytes(image), fsync=False)
        self._capacity = capacity
        self._fd = os.open(self.path, os.O_RDWR)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> SlotFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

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

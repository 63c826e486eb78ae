"""Crash-safe file writes (checkpoints, summaries)."""

from __future__ import annotations

import os
from pathlib import Path


def write_atomic(path: Path, data: bytes, *, fsync: bool = True) -> None:
    """Write a file so that a crash leaves the old or the new version, never half of one.

    `fsync=False` still survives a killed process (the rename is atomic), not a power cut.
    """
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        if fsync:
            os.fsync(f.fileno())
    os.replace(tmp, path)

"""Errors shared by the pure core."""

from __future__ import annotations


class MessageError(ValueError):
    """A wire message (or a block inside one) was refused.

    `reason` is a short, stable code used to count rejections (`msgpack`, `type`, `shape`,
    `value`, `oversized`, `zstd`, `version`, `sender`, ...); `detail` says what was wrong.
    """

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason
        self.detail = detail

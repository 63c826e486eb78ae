"""What a log's Foxglove views hold: `light`, `full` or `none` (docs/design.md, the log).

The views are derived data (`swarm log views` rebuilds them from the wire channels, which
stay exact), so they may be lossy where that makes the recorder cheaper:

- `full`: the grids of every map snapshot, τ as float32, chunks compressed with zstd;
- `light` (the default): τ as uint8 in 1/255 steps (`views.tau_uint8`), a robot's grids
  once every `every` ticks and with its last snapshot, chunks compressed with lz4, which
  costs a fraction of zstd's CPU. By default `every` is a robot's keyframe interval
  (`log_every` x `KEYFRAME_EVERY` ticks), so that the snapshots between, which a keyframe
  supersedes, need no decoding;
- `none`: the wire channels alone (what the summary, replay and experiments read).

Everything else of the views (scans, `/tf`, `/scene`, `/log`, the explored fractions)
is the same in `light` and `full`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from swarm.core.settings import Settings

VIEW_MODES = ("light", "full", "none")
# the chunk compression of a log by its views: lz4 where the views are light (and where
# there are none: the wire channels' map snapshots and shares are zstd frames already)
CHUNK_COMPRESSION = {"light": "lz4", "full": "zstd", "none": "lz4"}


@dataclass(frozen=True)
class ViewOptions:
    """The views a recorder builds: `mode` light or full, a robot's grids every `every`
    ticks at most (None: at each keyframe in light views, at every snapshot in full ones;
    never more often than the snapshots come, every `log_every` ticks)."""

    mode: str = "light"
    every: int | None = None

    def __post_init__(self) -> None:
        if self.mode not in ("light", "full"):
            raise ValueError(f"views {self.mode!r}: a recorder builds light or full views")
        if self.every is not None and self.every < 1:
            raise ValueError(f"view_every {self.every}: must be at least 1 tick")

    @property
    def light(self) -> bool:
        return self.mode == "light"

    def interval(self, s: Settings) -> int | None:
        """Ticks between a robot's grids in a run of settings `s`, or None: with every
        snapshot."""
        from swarm.core.robot import KEYFRAME_EVERY  # the brain: loaded where views are built

        if self.every is not None:
            return max(self.every, s.log_every)
        return s.log_every * KEYFRAME_EVERY if self.light else None


LIGHT = ViewOptions()  # the default views


def view_options(mode: str, every: int | None = None) -> ViewOptions | None:
    """The `ViewOptions` of a `--views` value (None for `none`: no views).

    Raises:
        ValueError: for a mode that is not one of `VIEW_MODES`, or `every` below 1.
    """
    if mode not in VIEW_MODES:
        raise ValueError(f"views {mode!r}: use {', '.join(VIEW_MODES)}")
    return None if mode == "none" else ViewOptions(mode, every)

"""What `swarm replay --check-agent` reports: the first output that differs between a
recorded agent and its replay (`Divergence`), and the whole check's result."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from swarm.core.errors import MessageError
from swarm.core.keys import Topics
from swarm.core.messages import Share
from swarm.core.settings import Settings
from swarm.core.snapshot import decode_tiles
from swarm.runlog.recording import key_kind


class ReplayError(ValueError):
    """The log cannot be replayed for this robot (not in the run, inputs missing...)."""


@dataclass(frozen=True)
class Divergence:
    """The first output that differs: at which tick, on which topic, in which field."""

    tick: int
    topic: str
    message: str  # the message type: cmd, share, map
    field: str | None  # None: the message itself is missing on one side
    recorded: str
    replayed: str

    def __str__(self) -> str:
        where = f"tick {self.tick}, {self.message} on {self.topic}"
        if self.field is None:
            return f"{where}: recorded {self.recorded}, replayed {self.replayed}"
        return (f"{where}, field {self.field!r}: recorded {self.recorded}, "
                f"replayed {self.replayed}")


@dataclass(frozen=True)
class CheckResult:
    """What `check_agent` found; `ok` when every compared output was identical."""

    robot: int
    ticks: int  # ticks replayed
    first_tick: int
    last_tick: int
    compared: int  # output messages compared byte for byte
    divergence: Divergence | None = None
    notes: tuple[str, ...] = field(default=())

    @property
    def ok(self) -> bool:
        return self.divergence is None

    def describe(self) -> str:
        head = (f"robot {self.robot}: replayed ticks {self.first_tick}..{self.last_tick} "
                f"({self.ticks} ticks), compared {self.compared} messages")
        lines = [head]
        lines += [f"  note: {n}" for n in self.notes]
        if self.divergence is None:
            lines.append("  identical: every cmd, share and map snapshot matches bit for bit")
        else:
            lines.append(f"  DIVERGES at {self.divergence}")
        return "\n".join(lines)


# -- explaining a difference -----------------------------------------------------------


def _short(v: Any, limit: int = 80) -> str:
    if isinstance(v, bytes):
        return f"<{len(v)} bytes>"
    text = repr(v)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _bytes_difference(a: bytes, b: bytes) -> str:
    n = min(len(a), len(b))
    at = next((i for i in range(n) if a[i] != b[i]), n)
    return f"first difference at byte {at}"


def _tiles_difference(a: bytes, b: bytes, s: Settings) -> tuple[str, str, str] | None:
    """(field, recorded, replayed) naming the first differing tile and cell, if decodable."""
    try:
        ta = {(t[0], t[1], t[2]): t[3] for t in decode_tiles(a, s.tile_cells,
                                                             s.max_message_bytes)}
        tb = {(t[0], t[1], t[2]): t[3] for t in decode_tiles(b, s.tile_cells,
                                                             s.max_message_bytes)}
    except MessageError:
        return None
    for key in sorted(set(ta) | set(tb)):
        va, vb = ta.get(key), tb.get(key)
        name = f"tiles[{key[0]} tile ({key[1]}, {key[2]})]"
        if va is None or vb is None:
            return name, "absent" if va is None else "present", "absent" if vb is None \
                else "present"
        if va.tobytes() != vb.tobytes():
            diff = np.argwhere(~((va == vb) | (np.isnan(va) & np.isnan(vb))
                                 if va.dtype.kind == "f" else va == vb))
            iy, ix = (int(v) for v in diff[0])
            return (f"{name} cell (ix={ix}, iy={iy}), {len(diff)} cells differ",
                    _short(va[iy, ix].item()), _short(vb[iy, ix].item()))
    return None


def first_difference(recorded: bytes, replayed: bytes,
                     settings: Settings | None = None) -> tuple[str, str, str]:
    """(field, recorded value, replayed value) of the first field where two payloads differ."""
    try:
        a = msgpack.unpackb(recorded, raw=False)
        b = msgpack.unpackb(replayed, raw=False)
    except Exception:
        return "(payload)", "undecodable", _bytes_difference(recorded, replayed)
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return "(payload)", _short(a), _short(b)
    for key in list(a) + [k for k in b if k not in a]:
        va, vb = a.get(key, "<absent>"), b.get(key, "<absent>")
        if va == vb and type(va) is type(vb):
            continue
        if key == "tiles" and isinstance(va, bytes) and isinstance(vb, bytes):
            if settings is not None and a.get("type") == "map":
                found = _tiles_difference(va, vb, settings)
                if found is not None:
                    return found
            return ("tiles", f"<{len(va)} bytes>",
                    f"<{len(vb)} bytes>, {_bytes_difference(va, vb)}")
        if isinstance(va, bytes) and isinstance(vb, bytes):
            return str(key), f"<{len(va)} bytes>", f"<{len(vb)} bytes>, " \
                + _bytes_difference(va, vb)
        return str(key), _short(va), _short(vb)
    return "(encoding)", f"<{len(recorded)} bytes>", \
        f"<{len(replayed)} bytes>, {_bytes_difference(recorded, replayed)}"


def logged_shares(shares_in: dict[tuple[int, int], list[bytes]], stamp: int,
                  senders: list[int], k: int, cap: int) -> list[Share]:
    """Every logged copy of the shares stamped `stamp` from `senders` to robot k that
    decodes, by ascending sender, each sender's in arrival order: the brain picks."""
    out: list[Share] = []
    for j in sorted(senders):
        for raw in shares_in.get((stamp, j), []):
            try:
                share = Share.decode(raw, sender=j, max_bytes=cap)
            except MessageError:
                continue
            if share.to == k:
                out.append(share)
    return out


def unreplayed(outputs: dict[tuple[str, int], bytes],
               produced: set[tuple[str, int]]) -> Divergence | None:
    """The first recorded output the replay did not produce, as a divergence."""
    extra = sorted((t, topic) for topic, t in set(outputs) - produced)
    if not extra:
        return None
    t, topic = extra[0]
    kind = key_kind(Topics.stripped_key(topic))
    return Divergence(t, topic, kind, None, f"a {kind} message", "nothing")

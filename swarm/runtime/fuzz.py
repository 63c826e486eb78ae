"""Hostile input for a running deployment: `swarm fuzz` publishes garbage to every key.

The payloads (`hostile_payloads`) cover what the validating decoders must refuse:
random bytes, truncated msgpack, wrong types, missing and extra fields, NaN and
infinity, huge arrays, zstd decompression bombs, stale and future ticks, messages whose
sender does not match the key, and shares from robots out of range. A run under fuzzing
must give the same figures and map digests as the same run without it.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Iterator
from dataclasses import dataclass

import msgpack
import numpy as np
import zstandard

from swarm.core.keys import Keys
from swarm.core.messages import PROTOCOL_VERSION


@functools.cache
def bomb() -> bytes:
    """A zstd frame of a few kB that inflates to 200 MB of zeros."""
    return zstandard.ZstdCompressor(level=3).compress(bytes(200 * 1024 * 1024))


def _pack(d: object) -> bytes:
    return msgpack.packb(d, use_bin_type=True)


def _base(msg_type: str, **fields) -> dict:
    return {"v": PROTOCOL_VERSION, "type": msg_type, **fields}


@dataclass(frozen=True)
class Target:
    key: str
    kind: str  # sense, cmd, share, map, status, truth, events
    robot: int  # the robot named by the key (-1 for world keys)
    other: int  # for shares: the receiving robot


def targets(keys: Keys, robots: int) -> list[Target]:
    """Every key a process of the run subscribes to."""
    out = []
    per_robot = {"sense": keys.sense, "cmd": keys.cmd, "map": keys.map, "status": keys.status}
    for k in range(robots):
        for kind, key_of in per_robot.items():
            out.append(Target(key_of(k), kind, k, -1))
        for j in range(robots):
            if j != k:
                out.append(Target(keys.share(k, j), "share", k, j))
    out.append(Target(keys.truth, "truth", -1, -1))
    out.append(Target(keys.events, "events", -1, -1))
    return out


def _valid_shaped(t: Target, tick: int) -> dict:
    """A message of the right type and shape for the key (to be spoiled by the caller)."""
    k = max(t.robot, 0)
    if t.kind == "sense":
        return _base("sense", t=tick, robot=k, pose=[0.0, 0.0, 0.0],
                     ranges=np.full(181, 8.0, "<f4").tobytes(), neighbours=[], collided=False,
                     final=False, share_to=[], await_from=[])
    if t.kind == "cmd":
        return _base("cmd", t=tick, robot=k, heading=0.0)
    if t.kind == "share":
        return _base("share", t=tick, sender=k, to=t.other, pose=[0.0, 0.0, 0.0], bearing=0.0,
                     map_time=tick - 1, tiles=bomb(), tile_count=1, full_bytes=1, seq=0,
                     base=-1, want_full=False)
    if t.kind == "map":
        return _base("map", t=tick, robot=k, keyframe=False, pose=[0.0, 0.0, 0.0],
                     map_time=tick - 1, tiles=bomb(), tile_count=1)
    if t.kind == "status":
        return _base("status", t=tick, robot=k, counters={"integrations": 1})
    if t.kind == "truth":
        return _base("truth", t=tick, robots=[[0, 1.0, 1.0, 0.0, "yes", 0, False]], starts=[],
                     links=[])
    return _base("event", t=tick, kind="x" * 100, robot=-1, source="fuzz", reason="fuzz",
                 text="fuzz")


STALE = 50  # ticks behind the last truth heard: far behind any robot, however late it heard


def hostile_payloads(t: Target, tick: int, rng: np.random.Generator) -> Iterator[tuple[str, bytes]]:
    """(what, payload) pairs that every receiver of `t` must drop. `tick` is the current
    tick, so that stale and future ticks are near the real ones."""
    good = _valid_shaped(t, tick)
    yield "random-bytes", rng.bytes(int(rng.integers(1, 2000)))
    yield "truncated", _pack(good)[: max(1, len(_pack(good)) // 2)]
    yield "not-a-map", _pack([1, 2, 3])
    yield "wrong-version", _pack({**good, "v": 99})
    yield "wrong-type", _pack({**good, "type": "cmd" if t.kind != "cmd" else "sense"})
    field = next(iter(k for k in good if k not in ("v", "type")))
    yield "missing-field", _pack({k: v for k, v in good.items() if k != field})
    yield "extra-field", _pack({**good, "surprise": 1})
    yield "wrong-field-type", _pack({**good, field: "abc"})
    if "heading" in good:
        yield "nan", _pack({**good, "heading": float("nan")})
        yield "infinity", _pack({**good, "heading": float("inf")})
    if "pose" in good:
        yield "nan", _pack({**good, "pose": [float("nan"), 0.0, 0.0]})
    if "ranges" in good:
        yield "infinity", _pack({**good, "ranges": np.full(181, np.inf, "<f4").tobytes()})
        yield "huge-array", _pack({**good, "ranges": bytes(8 * 1024 * 1024)})
    yield "huge-array", _pack({**good, "pad": [0] * 200_000})
    if "robot" in good or "sender" in good:
        who = "sender" if "sender" in good else "robot"
        yield "sender-mismatch", _pack({**good, who: (good[who] + 1) % 64})
    if "t" in good and t.kind in ("sense", "cmd", "share"):
        if tick >= STALE:  # earlier, tick - STALE would be the tick the run awaits, not stale
            yield "stale-tick", _pack({**good, "t": tick - STALE})
        yield "future-tick", _pack({**good, "t": tick + 1000})
    if t.kind in ("share", "map"):
        yield "zstd-bomb", _pack(good)  # current tick, right sender: only the cap stops it


def run_fuzz(conf, run_id: str, robots: int, *, duration: float, seed: int = 0,
             rate: float = 200.0) -> dict[str, int]:
    """Publish hostile payloads to every key of a run for `duration` seconds at about
    `rate` messages per second; returns how many of each kind were sent."""
    import zenoh

    from swarm.core.messages import MessageError, Truth
    from swarm.runtime.transport.session import StopFlag, open_session, put

    keys = Keys(run_id)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, 0xF022])))
    stop = StopFlag()
    sent: dict[str, int] = {}
    try:
        with open_session(conf) as z:
            sub = z.declare_subscriber(keys.truth, zenoh.handlers.RingChannel(4))
            tick = 0
            end = time.monotonic() + duration
            ts = targets(keys, robots)
            while time.monotonic() < end and not stop.is_set():
                sample = sub.try_recv()
                if sample is not None:
                    try:
                        tick = Truth.decode(sample.payload.to_bytes()).t
                    except MessageError:
                        pass
                target = ts[int(rng.integers(len(ts)))]
                for what, payload in hostile_payloads(target, tick, rng):
                    put(z, target.key, payload)
                    sent[what] = sent.get(what, 0) + 1
                    time.sleep(1.0 / rate)
                    if stop.is_set():
                        break
            sub.undeclare()
    finally:
        stop.restore()
    return sent

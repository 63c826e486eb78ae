"""Every payload `swarm fuzz` sends is refused by the decoder of its key, for the reason the
receivers count (the run under fuzzing itself: tests/runtime/test_faults.py)."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from swarm.core import messages as m
from swarm.core.keys import Keys
from swarm.runtime.fuzz import hostile_payloads, targets

pytestmark = pytest.mark.unit

DECODERS = {"sense": m.Sense, "cmd": m.Cmd, "share": m.Share, "map": m.MapSnapshot,
            "status": m.Status, "truth": m.Truth, "events": m.Event}
REASONS = {"truncated": "msgpack", "not-a-map": "shape", "wrong-version": "version",
           "wrong-type": "wrong-type", "missing-field": "shape", "extra-field": "shape",
           "wrong-field-type": "type", "nan": "value", "infinity": "value",
           "sender-mismatch": "sender"}
PASSED_ON = ("stale-tick", "future-tick", "zstd-bomb")  # refused after decoding, by tick or cap


def _one_msgpack_object(data: bytes) -> bool:
    try:
        msgpack.unpackb(data)
    except Exception:
        return False
    return True


@pytest.mark.parametrize("seed", range(4))
def test_every_hostile_payload_is_refused_for_its_reason(seed):
    rng = np.random.Generator(np.random.PCG64(seed))
    seen = set()
    for t in targets(Keys("fuzz"), 3):
        cls = DECODERS[t.kind]
        sender = t.robot if t.kind in ("cmd", "share", "map", "status") else None
        for what, payload in hostile_payloads(t, 100, rng):
            try:
                cls.decode(payload, sender=sender)
                reason = "accepted"
            except m.MessageError as err:
                reason = err.reason
            if t.kind in ("truth", "events"):  # their base is spoiled already: any refusal
                assert reason != "accepted", (t.key, what)
                continue
            if what in PASSED_ON or (what == "sender-mismatch" and sender is None):
                want = "accepted"
            elif what == "random-bytes":
                want = "shape" if _one_msgpack_object(payload) else "msgpack"
            elif what == "huge-array":  # 8 MB of ranges, or 200 000 items in a new field
                want = "oversized" if len(payload) > 4 * 10 ** 6 else "shape"
            else:
                want = REASONS[what]
            assert reason == want, (t.key, what)
            seen.add(what)
    assert seen >= set(REASONS) | set(PASSED_ON) | {"random-bytes", "huge-array"}

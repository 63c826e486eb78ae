"""swarm.runtime.transport against real Zenoh sessions in separate OS processes on loopback.

Children are started with subprocess (exec, never a bare fork after zenoh is open), each
waited for with a timeout and killed in a `finally`. The `unit` tests check the Zenoh
configuration and the stop flag without opening a session. No test bounds a wall time:
each waits for the event it checks, with a deadline (`HUNG`) that only ends a hung test.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from swarm.analysis.roundtrip import roundtrip_benchmark
from swarm.core.keys import Keys
from swarm.runtime.transport.config import TransportError, free_tcp_endpoint, zenoh_config
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import Presence, declare_token
from swarm.runtime.transport.session import StopFlag, open_session, put

HUNG = 60.0  # [s] a deadline that only ends a hung test

ROUTER = """
import sys
from swarm.runtime.router import run_router
run_router(["tcp/127.0.0.1:0"], ready_file=sys.argv[1])
"""

# argv: router endpoint, prefix, count. Sends count messages once the receiver is alive,
# then stays until the receiver has left so that nothing is still queued when it closes.
SENDER = """
import sys
from swarm.runtime.transport.presence import Presence
from swarm.runtime.transport.session import open_session, publisher
from swarm.runtime.transport.config import zenoh_config
router, prefix, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
with open_session(zenoh_config(mode="peer", connect=[router])) as s:
    presence = Presence(s, prefix)
    assert presence.wait_for("receiver", 60), "receiver never came up"
    pub = publisher(s, prefix + "data")
    for i in range(count):
        pub.put(i.to_bytes(4, "big") + bytes(60))
    assert presence.wait_gone("receiver", 60), "receiver never left"
    presence.close()
"""

# argv: router endpoint, prefix, count. Prints the received sequence numbers as JSON.
RECEIVER = """
import json, sys
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.presence import declare_token
from swarm.runtime.transport.session import open_session
from swarm.runtime.transport.config import zenoh_config
router, prefix, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
got = []
with open_session(zenoh_config(mode="peer", connect=[router])) as s:
    mailbox = Mailbox(s, prefix + "data")
    token = declare_token(s, prefix, "receiver")
    while len(got) < count:
        msg = mailbox.get(60.0)
        if msg is None:
            break
        assert msg[0] == prefix + "data"
        got.append(int.from_bytes(msg[1][:4], "big"))
    token.undeclare()
print(json.dumps(got))
"""

# argv: router endpoint, prefix, suffix. Holds a token until SIGINT/SIGTERM, then closes.
HOLDER = """
import sys
from swarm.runtime.transport.mailbox import Mailbox
from swarm.runtime.transport.session import StopFlag, open_session
from swarm.runtime.transport.presence import declare_token
from swarm.runtime.transport.config import zenoh_config
router, prefix, suffix = sys.argv[1], sys.argv[2], sys.argv[3]
stop = StopFlag()
with open_session(zenoh_config(mode="peer", connect=[router])) as s:
    mailbox = Mailbox(s, prefix + "inbox")
    token = declare_token(s, prefix, suffix)
    while not stop.is_set():
        mailbox.get(0.2)
print("closed", stop.signum)
"""


def spawn(code: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", code, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.communicate(timeout=HUNG)


def finish(proc: subprocess.Popen, timeout: float) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


@pytest.fixture(scope="module")
def router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A router process; its endpoint, read from the ready file. Must stop on SIGTERM."""
    ready = tmp_path_factory.mktemp("router") / "ready.json"
    proc = spawn(ROUTER, str(ready))
    try:
        deadline = time.monotonic() + HUNG
        while not ready.exists():
            assert proc.poll() is None, proc.communicate()[1]
            assert time.monotonic() < deadline, "router did not write its ready file"
            time.sleep(0.02)
        endpoints = json.loads(ready.read_text())
        assert len(endpoints) == 1 and not endpoints[0].endswith(":0"), endpoints
        yield endpoints[0]
        proc.send_signal(signal.SIGTERM)
        rc, _, err = finish(proc, HUNG)
        assert rc == 0, err
    finally:
        kill(proc)


@pytest.fixture
def keys() -> Keys:
    return Keys(f"test-{uuid.uuid4().hex[:8]}")


@pytest.fixture
def prefix(keys: Keys) -> str:
    return keys.prefix


@pytest.fixture(scope="module")
def session(router: str) -> Iterator:
    with open_session(zenoh_config(mode="peer", connect=[router])) as s:
        yield s


@pytest.mark.net
def test_two_peers_through_router_lose_nothing_and_keep_order(router: str, prefix: str) -> None:
    receiver = spawn(RECEIVER, router, prefix, "100")
    sender = spawn(SENDER, router, prefix, "100")
    try:
        rc, out, err = finish(receiver, HUNG)
        assert rc == 0, err
        assert json.loads(out) == list(range(100))
        rc, _, err = finish(sender, HUNG)
        assert rc == 0, err
    finally:
        kill(receiver)
        kill(sender)


@pytest.mark.net
def test_sigkilled_process_leaves(session, router: str, prefix: str) -> None:
    joined, left = [], []
    presence = Presence(session, prefix, on_join=joined.append, on_leave=left.append)
    proc = spawn(HOLDER, router, prefix, "robot/7")
    try:
        assert presence.wait_for("robot/7", HUNG), proc.stderr
        assert presence.alive() == {"robot/7"}
        proc.kill()
        assert presence.wait_gone("robot/7", HUNG)
        assert not presence.is_alive("robot/7")
        assert joined == ["robot/7"] and left == ["robot/7"]
    finally:
        kill(proc)
        presence.close()


@pytest.mark.net
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_closes_session_and_exits_0(session, router: str, prefix: str, sig) -> None:
    presence = Presence(session, prefix)
    proc = spawn(HOLDER, router, prefix, "world")
    try:
        assert presence.wait_for("world", HUNG)
        proc.send_signal(sig)
        rc, out, err = finish(proc, HUNG)
        assert rc == 0, err
        assert out.split() == ["closed", str(int(sig))]
        assert presence.wait_gone("world", HUNG)
    finally:
        kill(proc)
        presence.close()


@pytest.mark.net
def test_client_without_router_raises_transport_error() -> None:
    missing = free_tcp_endpoint()
    conf = zenoh_config(mode="client", connect=[missing], connect_timeout_ms=0)
    with pytest.raises(TransportError, match="cannot reach the router at " + missing):
        with open_session(conf):
            pass


@pytest.mark.net
def test_a_full_mailbox_holds_zenoh_back_and_loses_nothing(router: str, session,
                                                            prefix: str) -> None:
    mailbox = Mailbox(session, prefix + "flood", capacity=3)
    try:
        conf = zenoh_config(mode="peer", connect=[router])
        with open_session(conf) as other:
            pub = other.declare_publisher(prefix + "flood",
                                          congestion_control=zenoh.CongestionControl.BLOCK)
            deadline = time.monotonic() + HUNG
            while not pub.matching_status.matching:  # the subscription has reached it
                assert time.monotonic() < deadline, "the subscription never reached the sender"
                time.sleep(0.01)
            for k in range(10):  # 3 fit in the mailbox, zenoh holds the rest back
                pub.put(bytes([k]))
            got: list[bytes] = []
            deadline = time.monotonic() + HUNG
            while len(got) < 10 and time.monotonic() < deadline:
                item = mailbox.get(0.1)
                if item is not None:
                    got.append(item[1])
            assert got == [bytes([k]) for k in range(10)]
            assert mailbox.get(0) is None
            pub.undeclare()
    finally:
        mailbox.close()


@pytest.mark.net
def test_mailbox_get_wakes_for_a_further_key_and_times_out(session, keys: Keys) -> None:
    """The first key is read from zenoh's channel, the others through a callback: a
    message on either ends a get blocked with no timeout; with none, get returns once its
    timeout has passed, and a wake-up of another mailbox of the session is never a
    message."""
    mailbox = Mailbox(session, [keys.sense(1), keys.shares_to(1)])
    other = Mailbox(session, keys.sense(1))  # its wake-ups reach `mailbox` too
    try:
        for timeout in (0.05, 0.2):
            t0 = time.monotonic()
            assert mailbox.get(timeout) is None
            assert time.monotonic() - t0 >= timeout
        assert other.get(0.1) is None  # woke itself on the sense key
        assert mailbox.drain() == []

        for key in (keys.sense(1), keys.share(4, 1)):
            got: list = []
            reader = threading.Thread(target=lambda out=got: out.append(mailbox.get(None)),
                                      daemon=True)
            reader.start()
            deadline = time.monotonic() + HUNG
            while mailbox._blocking is None:  # until the get blocks (forever: no timeout)
                assert time.monotonic() < deadline, "the get never blocked"
                time.sleep(0.01)
            put(session, key, b"x")
            reader.join(HUNG)
            assert not reader.is_alive(), f"a message on {key} did not end the blocked get"
            assert got == [(key, b"x")]
        assert other.get(HUNG) == (keys.sense(1), b"x")
    finally:
        other.close()
        mailbox.close()
    assert mailbox.get(0.1) is None and mailbox.drain() == []  # closed: nothing, no error


@pytest.mark.net
def test_a_short_get_after_a_long_one_ends_at_its_own_timeout(session, keys: Keys) -> None:
    """A get with a long timeout that a message ends leaves the waker asleep until that
    timeout; a shorter get after it still returns at its own, long before a message put
    seconds later (it would return that message if it overran)."""
    mailbox = Mailbox(session, keys.sense(3))
    try:
        long_get: list = []
        reader = threading.Thread(target=lambda: long_get.append(mailbox.get(30.0)),
                                  daemon=True)
        reader.start()
        deadline = time.monotonic() + HUNG
        while mailbox._until == float("inf"):  # until the waker sleeps for the long get
            assert time.monotonic() < deadline, "the waker never slept for the long get"
            time.sleep(0.01)
        put(session, keys.sense(3), b"a")
        reader.join(HUNG)
        assert long_get == [(keys.sense(3), b"a")], "the message ends the long get"
        late = threading.Timer(3.0, lambda: put(session, keys.sense(3), b"late"))
        late.start()
        try:
            assert mailbox.get(0.05) is None, "the short get overran its timeout"
        finally:
            late.join(HUNG)
        assert mailbox.get(HUNG) == (keys.sense(3), b"late")
    finally:
        mailbox.close()


@pytest.mark.net
def test_mailbox_waker_sleeps_while_no_get_blocks(session, keys: Keys) -> None:
    """Between gets the waker waits to be kicked (no polling), and a get that blocks
    after that still ends at its timeout; a message ends it sooner."""
    class Counted(threading.Event):
        waits = 0

        def wait(self, timeout=None):
            Counted.waits += 1
            return super().wait(timeout)

    mailbox = Mailbox(session, keys.sense(2))
    mailbox._kick = Counted()  # before the first get starts the waker
    try:
        for _ in range(3):
            assert mailbox.get(0.05) is None
            deadline = time.monotonic() + HUNG
            while not mailbox._idle:  # the waker has nothing to wait for
                assert time.monotonic() < deadline, "the waker never went idle"
                time.sleep(0.01)
            assert mailbox._waker is not None and mailbox._waker.is_alive()
        t0 = time.monotonic()
        assert mailbox.get(0.1) is None
        assert time.monotonic() - t0 >= 0.1
        # four gets, each a kick out of the idle wait and a wait for its deadline (a
        # stray kick can cost one more): the waker never spins on a kick
        assert Counted.waits <= 4 * 3
        put(session, keys.sense(2), b"y")
        assert mailbox.get(HUNG) == (keys.sense(2), b"y")
    finally:
        mailbox.close()
    assert mailbox._waker is not None
    mailbox._waker.join(HUNG)
    assert not mailbox._waker.is_alive()  # close ends an idle waker


@pytest.mark.net
def test_mailbox_timeout_drain_and_order(session, keys: Keys) -> None:
    mailbox = Mailbox(session, keys.shares_to(3))
    try:
        t0 = time.monotonic()
        assert mailbox.get(0.1) is None
        assert time.monotonic() - t0 >= 0.1
        assert mailbox.get(0) is None and mailbox.drain() == []
        for k in range(5):
            put(session, keys.share(k, 3), bytes([k]))
        put(session, keys.share(9, 4), b"not for 3")
        first = mailbox.get(HUNG)
        assert first == (keys.share(0, 3), b"\x00")
        deadline = time.monotonic() + HUNG
        rest: list = []
        while len(rest) < 4 and time.monotonic() < deadline:
            rest += mailbox.drain()
        assert [payload for _, payload in rest] == [bytes([k]) for k in range(1, 5)]
        assert mailbox.drain() == []
    finally:
        mailbox.close()


@pytest.mark.unit
def test_stop_flag_set_by_signal_and_restored() -> None:
    before = signal.getsignal(signal.SIGINT)
    with StopFlag() as stop:
        assert not stop.is_set() and not stop.wait(0.01)
        signal.raise_signal(signal.SIGINT)
        assert stop.wait(1.0) and stop.signum == signal.SIGINT
    assert signal.getsignal(signal.SIGINT) is before


@pytest.mark.unit
def test_config_flags_override_file(tmp_path: Path) -> None:
    path = tmp_path / "zenoh.json5"
    path.write_text(
        '{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7000"] },'
        " transport: { link: { tx: { lease: 5000 } } } }"
    )
    conf = zenoh_config(config_file=str(path), mode="peer", lease_ms=1000, shared_memory=False)
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7000"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 1000
    assert json.loads(conf.get_json("transport/shared_memory/enabled")) is False
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    client = zenoh_config(mode="client", connect=["tcp/10.0.0.1:7447"], connect_timeout_ms=-1)
    assert json.loads(client.get_json("connect/timeout_ms")) == -1


@pytest.mark.unit
def test_router_skips_the_scouting_delay(tmp_path: Path) -> None:
    """With multicast off a router has nobody to scout: `open` must not wait 500 ms for it,
    unless the user's file asks for a delay."""
    router = zenoh_config(mode="router", listen=["tcp/127.0.0.1:0"])
    assert json.loads(router.get_json("scouting/delay")) == 0
    peer = zenoh_config(mode="peer")
    assert json.loads(peer.get_json("scouting/delay")) == json.loads(
        zenoh.Config().get_json("scouting/delay"))
    path = tmp_path / "zenoh.json5"
    path.write_text("{ scouting: { delay: 250 } }")
    own = zenoh_config(mode="router", config_file=str(path))
    assert json.loads(own.get_json("scouting/delay")) == 250


@pytest.mark.unit
@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mode": "robot"}, "mode: 'robot'"),
        ({"connect": ["127.0.0.1:7447"]}, "connect/endpoints: endpoint '127.0.0.1:7447'"),
        ({"listen": ["tcp/127.0.0.1"]}, "listen/endpoints: endpoint 'tcp/127.0.0.1'"),
        ({"listen": "tcp/127.0.0.1:0"}, "listen/endpoints: expected a list"),
        ({"lease_ms": 0}, "transport/link/tx/lease: expected an integer >= 1, got 0"),
        ({"connect_timeout_ms": -2}, "connect/timeout_ms: expected an integer >= -1"),
        ({"shared_memory": "no"}, "transport/shared_memory/enabled"),
        ({"config_file": "/nonexistent/zenoh.json5"}, "/nonexistent/zenoh.json5"),
    ],
)
def test_config_rejects_bad_values(kwargs: dict, message: str) -> None:
    with pytest.raises(TransportError, match=message.replace("(", r"\(")):
        zenoh_config(**kwargs)


@pytest.mark.net
def test_declare_token_is_seen_locally(session, prefix: str) -> None:
    with Presence(session, prefix) as presence:
        token = declare_token(session, prefix, "recorder")
        assert presence.wait_for("recorder", HUNG)
        token.undeclare()
        assert presence.wait_gone("recorder", HUNG)


@pytest.mark.net
def test_roundtrip_benchmark_64_bytes() -> None:
    result = roundtrip_benchmark(300)
    print(f"\n64 B round trip peer<->peer: {result}")
    assert result["n"] == 300
    assert 0 < result["median_us"] <= result["p99_us"] <= result["max_us"]

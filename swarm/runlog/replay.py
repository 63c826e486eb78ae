"""Run one robot's agent code again on its recorded inputs and compare its outputs.

`check_agent(log, k)` feeds a fresh `RobotBrain` exactly what robot k's process fed it:
its `sense` messages in tick order, and at each tick the shares that the sense's plan
(`await_from`) announced for k and that were logged (every copy that decodes as the agent
decodes it), in ascending sender id. It then requires the recorded outputs bit for bit, in
the order the agent publishes them: its shares (phase 1), its `cmd` and map snapshot (phase 2).
`status` is not compared: it carries wall-clock timings.

What the process layer does besides the brain is read from the log, as
`robot_agent.agent` leaves it: a tick the agent took up shows as its `cmd` or its shares
(or, when a frozen process closed it unpublished, as the tick of its `resync` event); a
tick with no `cmd` before a later one was closed without shares and without publishing; a
share the agent stopped waiting for (`share-timeout`) is left out; a repeated sense (a
restarted world) is answered with the same messages, which must then be equal copies; a
restart resumes from the state of the checkpoint tick its `restart` event names (or from
empty maps) at the event's tick.
"""

from __future__ import annotations

import re
from collections import defaultdict
from dataclasses import dataclass, field

import msgpack

from swarm.core.errors import MessageError
from swarm.core.keys import Topics
from swarm.core.messages import Event, Message, Sense, Share
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.runlog.reader import RunLog
from swarm.runlog.recording import key_kind
from swarm.runlog.replay_diff import (
    CheckResult,
    Divergence,
    ReplayError,
    first_difference,
    logged_shares,
    unreplayed,
)
from swarm.runlog.summary import run_header

__all__ = ["CheckResult", "Divergence", "ReplayError", "check_agent", "first_difference"]

_CHECKPOINT_TICK = re.compile(r"checkpoint of tick (\d+)")
_MISSING_SHARES = re.compile(r"no share from \[([0-9, ]*)\]")



# -- the recorded streams ---------------------------------------------------------------


def _tick_of(payload: bytes) -> int | None:
    try:
        head = msgpack.unpackb(payload, raw=False)
    except Exception:
        return None
    t = head.get("t") if isinstance(head, dict) else None
    return t if isinstance(t, int) and not isinstance(t, bool) else None


@dataclass
class _Streams:
    """Robot k's recorded inputs and outputs, by tick (first copy of each kept)."""

    senses: dict[int, bytes] = field(default_factory=dict)
    shares_in: dict[tuple[int, int], list[bytes]] = field(default_factory=dict)  # (t, sender)
    outputs: dict[tuple[str, int], bytes] = field(default_factory=dict)  # (topic, t)
    duplicates: list[tuple[str, int, bytes]] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)


def _read_streams(log: RunLog, k: int) -> _Streams:
    own = Topics.robot_prefix(k)
    share_in = Topics.shares_to(k)
    outputs = {own + "cmd", own + "map"}
    topics = [t for t in log.topics() if t == own + "sense"
              or t in outputs or t.startswith(own + "share/") or share_in.match(t)
              or t == Topics.WORLD_EVENTS]
    st = _Streams()
    for topic, _ns, payload in log.iter_raw(topics=topics):
        if topic == Topics.WORLD_EVENTS:
            try:
                st.events.append(Event.decode(payload))
            except MessageError:
                pass
            continue
        t = _tick_of(payload)
        if t is None:
            continue
        if topic == own + "sense":
            st.senses.setdefault(t, payload)
        elif (m := share_in.match(topic)) is not None:
            st.shares_in.setdefault((t, int(m.group(1))), []).append(payload)  # every copy
        else:  # one of k's outputs
            if (topic, t) in st.outputs:
                st.duplicates.append((topic, t, payload))
            else:
                st.outputs[(topic, t)] = payload
    return st


def _settings(log: RunLog) -> Settings:
    return run_header(log)[1]


def _restarts(st: _Streams, k: int) -> list[tuple[int, int | None]]:
    """(join tick of the new process, checkpoint tick or None for empty maps) per restart.

    The agent stamps its `restart` event with the world's tick at its join: its first
    tick is at or after it.
    """
    out = []
    for ev in st.events:
        if ev.kind == "restart" and ev.robot == k and ev.source == f"robot/{k}":
            m = _CHECKPOINT_TICK.search(ev.text)
            out.append((ev.t, int(m.group(1)) if m else None))
    return sorted(out)


def _ranges(ticks: list[int]) -> str:
    """[3, 4, 5, 9] -> '3..5, 9'."""
    parts: list[str] = []
    for t in sorted(ticks):
        if parts and t == int(parts[-1].split("..")[-1]) + 1:
            parts[-1] = f"{parts[-1].split('..')[0]}..{t}"
        else:
            parts.append(str(t))
    return ", ".join(parts)


def _timeouts(st: _Streams, k: int) -> dict[int, set[int]]:
    """Tick -> senders robot k stopped waiting for (its `share-timeout` events)."""
    out: dict[int, set[int]] = defaultdict(set)
    for ev in st.events:
        if ev.kind == "share-timeout" and ev.source == f"robot/{k}":
            m = _MISSING_SHARES.search(ev.text)
            if m:
                out[ev.t] |= {int(x) for x in m.group(1).replace(" ", "").split(",") if x}
    return out


# -- the replay -------------------------------------------------------------------------


def check_agent(log: RunLog, k: int) -> CheckResult:
    """Replay robot k's agent on its recorded inputs; compare every output bit for bit.

    Raises:
        ReplayError: k is not a robot of the run, or the log lacks inputs the check needs.
    """
    s = _settings(log)
    if not 0 <= k < s.robots:
        raise ReplayError(f"the run has robots 0..{s.robots - 1}, not {k}")
    st = _read_streams(log, k)
    if not st.senses:
        raise ReplayError(f"the log holds no sense message of robot {k}")
    from swarm.runlog.replay_ros2 import check_ros2_agent, is_ros2_agent

    if is_ros2_agent(st.events, k):  # it drove a ROS 2 robot: no world's plan to follow
        return check_ros2_agent(st, k, s)
    ticks = sorted(st.senses)
    first_out = min((t for _, t in st.outputs), default=ticks[0])
    if first_out < ticks[0]:
        raise ReplayError(f"the log lacks robot {k}'s inputs before tick {ticks[0]} but holds "
                          f"its outputs from tick {first_out} (the recorder started late?)")
    cap = s.max_message_bytes
    own = Topics.robot_prefix(k)
    restarts = _restarts(st, k)
    timeouts = _timeouts(st, k)
    notes: list[str] = []
    checkpoints: dict[int, bytes] = {}
    brain = RobotBrain(k, s)
    compared = 0
    replayed = 0
    produced: set[tuple[str, int]] = set()

    def compare(topic: str, t: int, msg: Message) -> Divergence | None:
        nonlocal compared
        mine = msg.encode()
        produced.add((topic, t))
        theirs = st.outputs.get((topic, t))
        kind = msg.TYPE
        if theirs is None:
            return Divergence(t, topic, kind, None, "nothing", f"a {kind} message")
        compared += 1
        if theirs != mine:
            name, a, b = first_difference(theirs, mine, s)
            return Divergence(t, topic, kind, name, a, b)
        return None

    started = ticks[0]

    def result(div: Divergence | None) -> CheckResult:
        return CheckResult(robot=k, ticks=replayed, first_tick=ticks[0], last_tick=started,
                           compared=compared, divergence=div, notes=tuple(notes))

    # A tick the agent took up shows as its `cmd` or its shares, or, when a frozen process
    # closed it without publishing, as the tick of its `resync` event.
    out_ticks = {t for _, t in st.outputs}
    unpublished = {ev.t for ev in st.events if ev.kind == "resync"
                   and ev.source == f"robot/{k}" and ev.t in st.senses
                   and (own + "cmd", ev.t) not in st.outputs}
    taken = sorted(t for t in ticks if t in out_ticks or t in unpublished)
    skipped = [t for t in ticks if t not in taken]
    if skipped:
        notes.append(f"ticks the agent did not take up (no output: dead, frozen or left "
                     f"behind): {_ranges(skipped)}")
    for i, t in enumerate(taken):
        while restarts and t >= restarts[0][0]:
            first, resume = restarts.pop(0)
            if resume is None:
                brain = RobotBrain(k, s)
                notes.append(f"restarted with empty maps, joined at tick {first}")
            elif resume in checkpoints:
                brain = RobotBrain.restore(checkpoints[resume])
                notes.append(f"restarted from its checkpoint of tick {resume}, joined at tick "
                             f"{first}")
            else:
                raise ReplayError(f"robot {k} resumed from a checkpoint of tick {resume} that "
                                  "the replay did not reach")
        # the agent's process ends after this tick (killed, or the log stops): a kill
        # between its cmd and its map snapshot leaves the cmd alone in the log
        ends_here = i + 1 == len(taken) or bool(restarts and taken[i + 1] >= restarts[0][0])
        if t <= brain.last_tick:
            continue  # the agent answers a repeated sense with its earlier outputs
        try:
            sense = Sense.decode(st.senses[t], max_bytes=cap)
        except MessageError as err:
            notes.append(f"tick {t}: the recorded sense does not decode ({err}); the agent "
                         "dropped it")
            continue
        if sense.robot != k:
            continue
        replayed += 1
        # phase 1: the scan and the shares the plan names
        shares = brain.on_sense(sense)
        started = t
        lost = [m.to for m in shares if (f"{own}share/{m.to}", t) not in st.outputs]
        if t in unpublished and lost:
            notes.append(f"tick {t}: the agent was left behind mid-tick; its shares to "
                         f"{lost} never arrived, so they are not compared")
            shares = [m for m in shares if m.to not in lost]
        for share in shares:
            div = compare(f"{own}share/{share.to}", t, share)
            if div:
                return result(div)
        # phase 2: the shares the plan announced (and that came), then steer and publish
        published = (own + "cmd", t) in st.outputs
        received: list[Share] = []
        if published:
            senders = sorted(set(sense.await_from) - timeouts.get(t, set()))
            received = logged_shares(st.shares_in, t, senders, k, cap)
        elif not published and t == taken[-1]:
            notes.append(f"tick {t}: no cmd after its shares (the agent or the log "
                         "stopped there); phase 2 not compared")
            break
        elif not published:
            notes.append(f"tick {t}: no recorded cmd; closed without shares, as an agent "
                         "does when the world moved on")
        cmd = brain.on_shares(received)
        if brain.snapshot_due(t, sense.final):
            snap = brain.snapshot(t, keyframe=sense.final)
            if (own + "map", t) in st.outputs or (published and not ends_here):
                div = compare(own + "map", t, snap)
                if div:
                    return result(div)
            elif published:
                notes.append(f"tick {t}: the cmd went out but not the map snapshot (the "
                             "process ended in between); the snapshot is not compared")
        if published:
            div = compare(own + "cmd", t, cmd)
            if div:
                return result(div)
        if brain.checkpoint_due(t) and restarts:
            checkpoints[t] = brain.checkpoint()
    for topic, t, payload in st.duplicates:
        if payload != st.outputs[(topic, t)]:
            kind = key_kind(Topics.stripped_key(topic))
            name, a, b = first_difference(st.outputs[(topic, t)], payload, s)
            return result(Divergence(t, topic, kind, name, a, f"{b} (a repeated copy)"))
    return result(unreplayed(st.outputs, produced))

"""`swarm replay --check-agent K` of an agent that drove a ROS 2 robot (`--ros2-robot`).

Without a world's lock-step plan the agent decides itself which shares it integrates and
when (docs/design.md, shares without a lock-step world), and logs it: an `integrate` event
at the tick it integrates names the shares' stamp, their senders and the observation it
took for them (its own of that tick, or the nearest it kept). The replay feeds a fresh
`RobotBrain` robot k's senses in tick order and, at each tick with such an event, every
logged copy of those shares (in ascending sender id, each sender's in arrival order) with
that observation re-stamped, as the agent did; it requires its shares, `cmd` and map
snapshots bit for bit. A `ros2-robot` event marks where a process of the agent started:
with empty maps, or from its checkpoint of a tick the replay has passed. A process's
last tick may lack some of its outputs (the process was killed, or the log ended, while it
put them): what is missing there is named in a note, and the rest of that tick is not
compared; anywhere else a missing output is a divergence.
"""

from __future__ import annotations

import re

import msgspec

from swarm.core.errors import MessageError
from swarm.core.keys import Topics
from swarm.core.messages import Message, Sense, Share
from swarm.core.robot import RobotBrain
from swarm.core.settings import Settings
from swarm.runlog.replay_diff import (
    CheckResult,
    Divergence,
    ReplayError,
    first_difference,
    logged_shares,
    unreplayed,
)

_INTEGRATE = re.compile(r"the shares of tick (\d+) from \[([0-9, ]*)\] with "
                        r"(?:its observation of tick (\d+)|no observation kept)")
_RESUMED = re.compile(r"resumed from its checkpoint of tick (\d+)")


def is_ros2_agent(events: list, k: int) -> bool:
    return any(ev.kind == "ros2-robot" and ev.source == f"robot/{k}" for ev in events)


def check_ros2_agent(st, k: int, s: Settings) -> CheckResult:
    """Replay robot k's brain on `st` (`replay._Streams`); a `replay.CheckResult`."""

    src = f"robot/{k}"
    lives = sorted((ev.t, int(m.group(1)) if (m := _RESUMED.search(ev.text)) else None)
                   for ev in st.events if ev.kind == "ros2-robot" and ev.source == src)
    integrated: dict[int, tuple[int, list[int], int | None]] = {}
    for ev in st.events:
        if ev.kind == "integrate" and ev.source == src and (m := _INTEGRATE.search(ev.text)):
            senders = [int(x) for x in m.group(2).replace(" ", "").split(",") if x]
            integrated[ev.t] = (int(m.group(1)), senders,
                                int(m.group(3)) if m.group(3) is not None else None)
    own = Topics.robot_prefix(k)
    cap = s.max_message_bytes
    ticks = sorted(st.senses)
    notes: list[str] = []
    checkpoints: dict[int, bytes] = {}
    compared = replayed = 0
    produced: set[tuple[str, int]] = set()
    brain = RobotBrain(k, s)
    last = ticks[0]

    def result(div: Divergence | None) -> CheckResult:
        return CheckResult(robot=k, ticks=replayed, first_tick=ticks[0], last_tick=last,
                           compared=compared, divergence=div, notes=tuple(notes))

    def compare(topic: str, t: int, msg: Message) -> Divergence | None:
        nonlocal compared
        produced.add((topic, t))
        theirs = st.outputs.get((topic, t))
        if theirs is None:
            return Divergence(t, topic, msg.TYPE, None, "nothing", f"a {msg.TYPE} message")
        compared += 1
        mine = msg.encode()
        if theirs != mine:
            name, a, b = first_difference(theirs, mine, s)
            return Divergence(t, topic, msg.TYPE, name, a, b)
        return None

    def cut(i: int, t: int, topic: str, what: str) -> bool:
        """True (and a note) when `topic` at t is missing at the end of a process's life."""
        if (topic, t) in st.outputs:
            return False
        if i + 1 < len(ticks) and not (lives and ticks[i + 1] >= lives[0][0]):
            return False
        notes.append(f"tick {t}: no {what} (the process or the log ended there); the rest "
                     "of that tick is not compared")
        return True

    def decoded(t: int) -> Sense:
        return Sense.decode(st.senses[t], max_bytes=cap)

    first_life = True
    for i, t in enumerate(ticks):
        while lives and t >= lives[0][0]:
            _, resume = lives.pop(0)
            if resume is None:
                if not first_life:
                    notes.append(f"a new process with empty maps from tick {t}")
                brain = RobotBrain(k, s)
            elif resume in checkpoints:
                brain = RobotBrain.restore(checkpoints[resume])
                notes.append(f"a new process from its checkpoint of tick {resume}, at tick {t}")
            else:
                raise ReplayError(f"robot {k} resumed from a checkpoint of tick {resume} that "
                                  "the replay did not reach (the log starts later?)")
            first_life = False
        if t <= brain.last_tick:
            continue
        try:
            sense = decoded(t)
        except MessageError as err:
            notes.append(f"tick {t}: the recorded sense does not decode ({err})")
            continue
        replayed += 1
        last = t
        ended = False
        for share in brain.on_sense(sense):
            if ended or cut(i, t, f"{own}share/{share.to}", f"share to robot {share.to}"):
                ended = True
            elif div := compare(f"{own}share/{share.to}", t, share):
                return result(div)
        if ended:
            continue
        received: list[Share] = []
        observed: Sense | None = None
        if t in integrated:
            stamp, senders, seen = integrated[t]
            received = logged_shares(st.shares_in, stamp, senders, k, cap)
            if seen is not None:
                if seen not in st.senses:
                    raise ReplayError(f"tick {t}: robot {k} integrated with its observation "
                                      f"of tick {seen}, which the log lacks")
                observed = msgspec.structs.replace(decoded(seen), t=stamp)  # as the agent
        cmd = brain.decide(received, observed=observed)
        if cut(i, t, own + "cmd", "cmd"):
            continue
        if div := compare(own + "cmd", t, cmd):
            return result(div)
        brain.settle()
        if brain.snapshot_due(t, sense.final):
            snap = brain.snapshot(t, keyframe=sense.final)
            if not cut(i, t, own + "map", "map snapshot") and \
                    (div := compare(own + "map", t, snap)):
                return result(div)
        if brain.checkpoint_due(t) and lives:
            checkpoints[t] = brain.checkpoint()
    return result(unreplayed(st.outputs, produced))

"""One robot's decision step, with no I/O: (state, sense, shares) -> (state, cmd, shares).

A tick has two phases (docs/design.md, the tick):
1. `on_sense(sense)`: update the occupancy and trace from the scan and return the shares
   the world's plan in the sense says are due (`share_to`: Algorithm 1's schedule, from
   iteration itbegin_threshold on, once every more than it_interval iterations per peer,
   kept by the world for every pair); the first share to a peer carries every tile, later
   ones only changed tiles.
2. `on_shares(shares)`: integrate the shares received this tick in ascending sender id,
   steer (the `strategy`: swarm.core.strategy), deposit pheromone and evaporate, and
   return the `Cmd`.
   The process layer splits it as `decide(shares)` (integrate, steer: the cmd) and
   `settle()` (deposit), so that the cmd goes out before the deposit is done.
   With `merge_cost_ticks` or `merge_cost_kbit_s`, a merge costs time: the robot's next
   cmds, from this tick's on, stand it still (`merge_cost`); it keeps mapping and
   depositing, and draws no turn while it stands.

A tick whose plan has no share for this robot either way (most ticks) may instead run as
`steer_first(sense)` then `settle()`: IAS-SS and uniform steering read only the pheromone
layer and the scan's ranges, which mapping the scan and marking the trace do not touch, so
steering before mapping ends in the same state, bit for bit, and the cmd leaves at once (a
strategy that reads the occupancy has the scan mapped first).

The process layer (`robot_agent`) only moves these messages over Zenoh.
"""

from __future__ import annotations

import functools
import math
import pickle
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np

from swarm.core import receive
from swarm.core import share as share_codec
from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D, wrap_angle
from swarm.core.ias import reflex, turn_of
from swarm.core.integration import IntegrationSchedule, frame_transform, merge_codes
from swarm.core.maps import LAYERS, RobotMap, beam_angles
from swarm.core.messages import Cmd, MapSnapshot, Sense, Share
from swarm.core.seeding import robot_rng
from swarm.core.settings import Settings
from swarm.core.snapshot import SnapshotTracker
from swarm.core.strategy import View, checked_turn, reads_occupancy
from swarm.core.strategy_registry import load_strategy

CHECKPOINT_VERSION = 7  # 2: int32 stamps; 3: PeerLink.fresh; 4: still_ticks; 5: the strategy;
# 6: the maps' settings attribute named `settings`; 7: the kept copies' trace and pheromone forms
KEYFRAME_EVERY = 10  # snapshots between keyframes


@dataclass
class Counters:
    """What a robot reports on `status` and the summary reads back."""

    integrations: int = 0
    shares_sent: int = 0
    shares_received: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0
    full_map_bytes: int = 0
    merges_deferred: int = 0
    stood_still: int = 0  # ticks stood still for merges (`merge_cost_*`)
    rejected: dict[str, int] = field(default_factory=dict)
    strategy: dict[str, int] = field(default_factory=dict)  # the strategy's own `stats`
    # wall-clock split for `swarm bench` (not part of the deterministic figures)
    timing: dict[str, int] = field(default_factory=lambda: {"work_us": 0, "wait_us": 0})

    def reject(self, reason: str) -> None:
        """Count one rejected message under its reason."""
        self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def as_dict(self) -> dict[str, int]:
        """Every counter as a flat name -> int dict, with `rejected.`, `strategy.` and
        `timing.` prefixes for the nested ones (the status message's form)."""
        out = {k: v for k, v in self.__dict__.items()
               if k not in ("rejected", "timing", "strategy")}
        out.update({f"rejected.{k}": v for k, v in sorted(self.rejected.items())})
        out.update({f"strategy.{k}": v for k, v in sorted(self.strategy.items())})
        out.update({f"timing.{k}": v for k, v in sorted(self.timing.items())})
        return out


def merge_cost(merges: int, received_bytes: int, s: Settings) -> int:
    """Ticks a robot stands still for a tick's merges (`merge_cost_ticks` each) and for
    the time its received shares take at `merge_cost_kbit_s`, rounded up to whole ticks."""
    ticks = merges * s.merge_cost_ticks
    if s.merge_cost_kbit_s > 0 and received_bytes > 0:
        # less a hair, so that a transfer of exactly n ticks is not rounded to n + 1
        ticks += math.ceil(received_bytes * 8 / (s.merge_cost_kbit_s * 1000 * s.dt) - 1e-9)
    return ticks


class RobotBrain:
    """The state of one robot and its two-phase tick."""

    def __init__(self, robot: int, settings: Settings):
        self.id = robot
        self.settings = settings
        self.map = RobotMap(settings)
        self.rng = robot_rng(settings.seed, robot)
        self.angles = beam_angles(settings)
        self.strategy = load_strategy(settings.strategy)  # its state is the checkpoint's too
        self.merge_schedule = IntegrationSchedule.from_settings(settings)  # when i merges
        self.snapshot_tracker = SnapshotTracker()  # what the log's map snapshots sent
        self.links: dict[int, share_codec.PeerLink] = {}  # per peer: the shares' coding state
        self.counters = Counters()
        self.sense: Sense | None = None
        self.snapshots = 0
        # after a restore the log holds tiles of ticks this map never reached: the next
        # snapshot has every tile, so that the log's copy of the map is this one again
        self.keyframe_next = False
        self.last_tick = -1  # last tick fully processed (cmd produced)
        self.observe_pending = False  # steer_first ran: the scan is mapped in settle()
        self.still_ticks = 0  # ticks still to stand still for merges (`merge_cost_*`)

    # -- phase 1 ---------------------------------------------------------------------
    def on_sense(self, sense: Sense) -> list[Share]:
        """Map the scan; return the shares the plan says are due (ascending id), to
        neighbours this robot measures in range (a plan naming any other is ignored)."""
        self.sense = sense
        self._observe(sense)
        out: list[Share] = []
        if not self.settings.integration:
            return out
        # the whole map's size (for `full_map_bytes`) is the same for every peer this tick
        full_size = functools.cache(lambda: share_codec.full_map_bytes(self.map, self.settings))
        links: dict[int, share_codec.PeerLink] = {}
        bearings: dict[int, float] = {}
        for j in sorted(sense.share_to):
            n = sense.neighbour(j)
            if n is None or n.robot == self.id or n.range > self.settings.radius:
                self.counters.reject("plan")
                continue
            links[n.robot] = self.links.setdefault(n.robot, share_codec.PeerLink())
            bearings[n.robot] = n.bearing
        want_full = {j: link.want_full for j, link in links.items()}
        if self.settings.exchange == "radio" and links:
            # one broadcast to every peer due: the radio carries its bytes once
            encoded = share_codec.encode_broadcast(self.map, links, self.settings, full_size)
            first = next(iter(encoded.values()))
            self.counters.bytes_sent += len(first.blob)
            self.counters.full_map_bytes += first.full_bytes
        else:
            encoded = {j: share_codec.encode_share(self.map, link, self.settings, full_size)
                       for j, link in links.items()}
            for enc in encoded.values():
                self.counters.bytes_sent += len(enc.blob)
                self.counters.full_map_bytes += enc.full_bytes
        for j, enc in encoded.items():
            out.append(Share(t=sense.t, sender=self.id, to=j, pose=sense.pose,
                             bearing=bearings[j], map_time=self.map.time, tiles=enc.blob,
                             tile_count=enc.tiles, full_bytes=enc.full_bytes, seq=enc.seq,
                             base=enc.base, want_full=want_full[j]))
            self.counters.shares_sent += 1
        return out

    def _observe(self, sense: Sense) -> None:
        """Map the scans of the sweep along the last command, oldest first, then the
        sense's own: each into the occupancy from its pose, the trace marked there."""
        for scan in sense.swept():
            at = Pose2D(*scan.pose)
            self.map.occupancy.update_from_scan(at, scan.ranges, self.angles)
            self.map.trace.mark(at)
        pose = Pose2D(*sense.pose)
        self.map.occupancy.update_from_scan(pose, sense.ranges, self.angles)
        self.map.trace.mark(pose)

    def steer_first(self, sense: Sense) -> Cmd:
        """A tick with no share to send or take: the cmd first, the scan mapped in
        `settle()` (the same state as `on_sense` + `on_shares([])`, bit for bit)."""
        if sense.share_to or sense.await_from:
            raise ValueError(f"tick {sense.t} has shares in its plan; use on_sense")
        self.sense = sense
        if reads_occupancy(self.strategy):
            self._observe(sense)
        else:
            self.observe_pending = True
        return self._steer()

    # -- phase 2 ---------------------------------------------------------------------
    def accept_share(self, share: Share, observed: Sense | None = None) -> str | None:
        """Why a decoded share must be refused this tick (None: accept); `observed`: the
        observation it is integrated with (this tick's sense by default)."""
        sense = observed or self.sense
        if sense is None:
            return "no-sense"
        if share.to != self.id:
            return "wrong-recipient"
        if share.t != sense.t:
            return "stale" if share.t < sense.t else "future"
        n = sense.neighbour(share.sender)
        if n is None or n.range > self.settings.radius:
            return "out-of-range"
        return None

    def on_shares(self, shares: list[Share]) -> Cmd:
        """Integrate this tick's shares, steer, deposit, evaporate; the tick's command."""
        cmd = self.decide(shares)
        self.settle()
        return cmd

    def decide(self, shares: list[Share],
               progress: Callable[[int, int], None] | None = None,
               observed: Sense | None = None) -> Cmd:
        """Integrate this tick's shares and steer: the tick's command (`settle` follows).
        `progress(done, of)` is called after each sender's share is dealt with (the
        process layer tells the world that a long tick is still under way). `observed`:
        the earlier sense whose tick, pose and neighbours the shares were stamped with
        (an agent without a world's plan integrates a share after its tick)."""
        assert self.sense is not None, "on_sense must come first"
        sense = observed or self.sense
        t = sense.t
        pose = Pose2D(*sense.pose)
        # candidates per sender, in arrival order: the first that decodes is the share, so a
        # forged or broken copy next to the real one changes nothing
        by_sender: dict[int, list[Share]] = {}
        for share in shares:
            why = self.accept_share(share, sense)
            if why is not None:
                self.counters.reject(why)
                continue
            by_sender.setdefault(share.sender, []).append(share)
        received = merged = 0
        for done, sender in enumerate(sorted(by_sender)):
            if progress is not None and done:
                progress(done, len(by_sender))
            link = self.links.setdefault(sender, share_codec.PeerLink())
            # one peer's decoded map at a time: the previous one is let go before the next
            # decode (in a large swarm a whole map's arrays weigh on the agent's peak)
            chosen = decoded = tiles = None
            base_missing = False
            for share in by_sender[sender]:
                if chosen is not None:
                    self.counters.reject("duplicate")
                    continue
                try:
                    decoded = receive.decode_share(share, link, self.settings)
                except MessageError as err:
                    self.counters.reject(err.reason)
                    base_missing |= err.reason == "delta-base"
                    continue
                chosen = (share, decoded)
            if chosen is None:
                if base_missing:
                    link.want_full = True  # ask for a full share next time
                continue
            share, decoded = chosen
            decoded.commit(link)
            self.counters.shares_received += 1
            self.counters.bytes_received += len(share.tiles)
            received += len(share.tiles)
            if share.want_full:
                link.peer_wants_full = True
            if not self.merge_schedule.eligible(t, sender):
                # Algorithm 1 on the receiving side too: a peer whose schedule disagrees
                # (restarted, misbehaving) is not merged early; its tiles wait in the copy
                self.counters.merges_deferred += 1
                continue
            self.merge_schedule.record(t, sender)
            n = sense.neighbour(sender)
            assert n is not None
            transform = frame_transform(pose, Pose2D(*share.pose), n.range, n.bearing,
                                        share.bearing)
            tiles = receive.take_unmerged(link, share.map_time, self.settings)
            merge_codes(self.map, tiles, transform)
            self.counters.integrations += 1
            merged += 1
        self.still_ticks += merge_cost(merged, received, self.settings)
        return self._steer()

    def _steer(self) -> Cmd:
        sense = self.sense
        assert sense is not None
        pose = Pose2D(*sense.pose)
        if self.still_ticks > 0:  # no turn drawn: the robot is busy with a merge
            self.still_ticks -= 1
            self.counters.stood_still += 1
            return Cmd(t=sense.t, robot=self.id, heading=wrap_angle(pose.theta), still=True)
        view = View(t=sense.t, robot=self.id, maps=self.map, pose=pose, ranges=sense.ranges,
                    beam_angles=self.angles, settings=self.settings)
        turn = checked_turn(self.strategy, view, self.rng)
        stats = getattr(self.strategy, "stats", None)
        if stats:
            self.counters.strategy = {str(k): int(v) for k, v in stats.items()}
        dtheta = reflex(sense.ranges, self.angles, self.settings)
        if dtheta is None:
            dtheta = turn_of(turn, self.settings)
        heading = wrap_angle(pose.theta + dtheta)
        return Cmd(t=sense.t, robot=self.id, heading=heading)

    def settle(self) -> None:
        """The rest of the tick once its cmd is out: map the scan if `steer_first` left
        it, deposit pheromone (equations 3-6); the tick is then done."""
        sense = self.sense
        assert sense is not None
        if self.observe_pending:
            self._observe(sense)
            self.observe_pending = False
        self.map.pheromone.deposit(sense.t, Pose2D(*sense.pose), sense.ranges, self.angles)
        self.map.time = sense.t
        self.last_tick = sense.t

    # -- the log ---------------------------------------------------------------------
    def snapshot_due(self, t: int, final: bool) -> bool:
        """Every `log_every` ticks, staggered by robot id so that the robots of a run do
        not all pay for a snapshot on the same tick of the lock-step; and the last tick."""
        return final or (t + self.id) % self.settings.log_every == 0

    def checkpoint_due(self, t: int) -> bool:
        """Every `checkpoint_every` ticks, staggered like the snapshots."""
        return (t + self.id) % self.settings.checkpoint_every == 0

    def snapshot(self, t: int, keyframe: bool = False) -> MapSnapshot:
        """The tiles changed since the last snapshot; every KEYFRAME_EVERY-th has all."""
        keyframe = keyframe or self.keyframe_next or self.snapshots % KEYFRAME_EVERY == 0
        self.keyframe_next = False
        layers = LAYERS if keyframe or self.settings.snapshot_layers == "all" else ("trace",)
        blob, count, versions = self.snapshot_tracker.delta(self.map, full=keyframe,
                                                           layers=layers)
        self.snapshot_tracker.commit(versions, layers)
        self.snapshots += 1
        pose = self.sense.pose if self.sense is not None else (0.0, 0.0, 0.0)
        return MapSnapshot(t=t, robot=self.id, keyframe=keyframe, pose=pose,
                           map_time=self.map.time, tiles=blob, tile_count=count)

    # -- checkpoints -----------------------------------------------------------------
    def _checkpoint_state(self) -> dict:
        state = {k: v for k, v in self.__dict__.items() if k not in ("settings", "angles")}
        state["rng"] = self.rng.bit_generator.state
        return {"version": CHECKPOINT_VERSION, "settings": self.settings.to_dict(), "state": state}

    def checkpoint(self) -> bytes:
        """Everything needed to resume bit for bit (maps, bookkeeping, RNG state)."""
        return pickle.dumps(self._checkpoint_state(), protocol=pickle.HIGHEST_PROTOCOL)

    def checkpoint_into(self, f: BinaryIO) -> None:
        """`checkpoint()` streamed into a file, without holding all its bytes at once."""
        pickle.dump(self._checkpoint_state(), f, protocol=pickle.HIGHEST_PROTOCOL)

    @classmethod
    def restore(cls, blob: bytes) -> RobotBrain:
        """The brain saved by `checkpoint`, ready to go on bit for bit (ValueError: not a
        checkpoint of this version)."""
        data = pickle.loads(blob)
        if not isinstance(data, dict) or data.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"not a swarm-map robot checkpoint of version {CHECKPOINT_VERSION} "
                             "(one from another release of swarm-map can not be resumed)")
        settings = Settings.from_dict(data["settings"])
        state = data["state"]
        brain = cls(state["id"], settings)
        rng_state = state.pop("rng")
        brain.__dict__.update(state)
        brain.rng = np.random.Generator(np.random.PCG64())
        brain.rng.bit_generator.state = rng_state
        brain.keyframe_next = True
        # links keep their coding state: if the peers moved on while this robot was down,
        # the next shares are coded against copies the other side lacks, which both sides
        # detect (`delta-base`) and answer with full shares, so nothing is lost
        return brain

"""The field's exploration metrics (Explore-Bench's), from a run's log alone.

- `time_to_90`, `time_to_99` [ticks]: the first tick by which the team's lasers have seen
  90 % (99 %) of the explorable free area; a time never reached is the run's length.
- `coverage` per robot: the share of that area the robot's own laser has seen, from its
  logged senses and true poses (`swarm/core/coverage.py`), not from its merged map, at the
  tick the team reaches 99 % (the run's end if it never does): Explore-Bench's moment.
- `coverage_spread`: the standard deviation of those shares over the robots;
  `overlap_rate`: their sum minus 1 (Explore-Bench's definitions).
- `path_length` per robot [m]: the length of its true track, tick to tick.
- `bytes_sent` per robot: its shares' bytes (its status counter), which no public
  benchmark reports; `bytes_sent_per_robot` is their mean.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from swarm.core.coverage import Coverage, explorable, first_reached
from swarm.core.errors import MessageError
from swarm.core.keys import Topics
from swarm.core.maps import beam_angles
from swarm.core.messages import Sense, Status, Truth
from swarm.core.settings import Settings
from swarm.core.world import World, rasterise
from swarm.runlog.reader import RunLog

__all__ = ["CSV_COLUMNS", "FieldMetrics", "csv_figures", "field_metrics", "figures"]

# trials.csv's columns of these figures (swarm/analysis/experiment/table.py)
CSV_COLUMNS = ("time_to_90", "time_to_99", "coverage_spread", "overlap_rate",
               "path_length_mean", "bytes_sent_per_robot")


def figures(cov: Coverage, ticks: int, tracks: dict[int, list[tuple[float, float]]],
            bytes_sent: dict[int, int], dt: float) -> dict[str, Any]:
    """The metrics of a marked coverage over a run of `ticks` ticks (see the module)."""
    robots = len(cov.first)
    total = cov.free_cells
    counts = cov.team_counts(ticks)
    t90, t99 = first_reached(counts, total, 0.90), first_reached(counts, total, 0.99)
    at = ticks - 1 if t99 is None else t99
    own = cov.seen_by(at)
    lengths = {}
    for k in range(robots):
        xy = np.asarray(tracks.get(k, []), dtype=np.float64).reshape(-1, 2)
        lengths[str(k)] = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
    sent = {str(k): int(bytes_sent.get(k, 0)) for k in range(robots)}
    return {
        "explorable_area_m2": total * cov.cell ** 2,
        "time_to_90": ticks if t90 is None else t90,
        "time_to_99": ticks if t99 is None else t99,
        "reached_90": t90 is not None, "reached_99": t99 is not None,
        "time_to_90_s": (ticks if t90 is None else t90) * dt,
        "time_to_99_s": (ticks if t99 is None else t99) * dt,
        "team_coverage": float(counts.sum() / total) if total else 0.0,
        "coverage_at": at,
        "coverage": {str(k): float(v) for k, v in enumerate(own)},
        "coverage_spread": float(np.std(own)) if robots else 0.0,
        "overlap_rate": float(own.sum() - 1.0) if robots else 0.0,
        "path_length": lengths,
        "bytes_sent": sent,
        "bytes_sent_per_robot": (sum(sent.values()) / robots) if robots else 0.0,
    }


class FieldMetrics:
    """Explore-Bench's metrics of a run of settings `s` in `world`, fed its logged
    truths, senses and status counters in log order (`summary.load` feeds them in its
    one pass over the log; `field_metrics` reads them from a log on their own)."""

    def __init__(self, s: Settings, world: World) -> None:
        truth = rasterise(world, s.cell_size)
        self.robots = s.robots
        self.dt = s.dt
        self.cov = Coverage(truth, explorable(world, truth), beam_angles(s), s.laser_range,
                            s.robots)
        self.poses: dict[int, dict[int, tuple[float, float, float]]] = {}
        self.waiting: dict[int, dict[int, np.ndarray]] = {}  # senses whose truth is yet to come
        self.seen: set[tuple[int, int]] = set()
        self.tracks: dict[int, list[tuple[float, float]]] = {}
        self.sent: dict[int, int] = {}
        self.ticks = 0

    def truth(self, msg: Truth) -> None:
        """A decoded truth (one already seen for its tick, as a resumed world repeats its
        last, is skipped)."""
        if msg.t in self.poses:
            return
        poses = self.poses[msg.t] = {r.robot: (r.x, r.y, r.theta) for r in msg.robots}
        self.ticks = max(self.ticks, msg.t + 1)
        for r in msg.robots:
            self.tracks.setdefault(r.robot, []).append((r.x, r.y))
        for k, ranges in self.waiting.pop(msg.t, {}).items():
            if k in poses:
                self.cov.add(k, msg.t, poses[k], ranges)

    def sense(self, payload: bytes, sender: int) -> None:
        """A logged sense on robot `sender`'s channel (MessageError: malformed)."""
        t, k, _pose, ranges = Sense.decode_scan(payload)
        if k != sender or (t, k) in self.seen or k >= self.robots:
            return
        self.seen.add((t, k))
        if t in self.poses:
            if k in self.poses[t]:
                self.cov.add(k, t, self.poses[t][k], ranges)
        else:
            self.waiting.setdefault(t, {})[k] = ranges

    def status(self, st: Status) -> None:
        """A decoded status: its robot's shares' bytes so far."""
        self.sent[st.robot] = int(dict(st.counters).get("bytes_sent", 0))

    def figures(self) -> dict[str, Any]:
        """The metrics of what was fed (module docstring)."""
        return figures(self.cov, self.ticks, self.tracks, self.sent, self.dt)


def field_metrics(log: RunLog, s: Settings, world: World) -> dict[str, Any]:
    """Explore-Bench's metrics of a logged run of settings `s` in `world` (its header,
    `summary.run_header`; module docstring), from one pass over its senses, truths and
    status counters."""
    acc = FieldMetrics(s, world)
    topics = [t for t in log.topics() if Topics.is_raw(t) and
              (t.endswith("/sense") or t.endswith("/status") or t == Topics.WORLD_TRUTH)]
    for topic, _ns, payload in log.iter_raw(topics=topics):
        try:
            if topic == Topics.WORLD_TRUTH:
                acc.truth(Truth.decode(payload))
            elif topic.endswith("/sense"):
                acc.sense(payload, Topics.sender_of(topic))
            else:
                acc.status(Status.decode(payload, sender=Topics.sender_of(topic)))
        except MessageError:
            continue  # counted by the process that received it
    return acc.figures()


def csv_figures(summary: dict[str, Any]) -> dict[str, Any]:
    """A summary's field metrics as trials.csv's columns (none for a summary without them)."""
    fig = summary.get("field")
    if not fig:
        return {}
    paths = list(fig["path_length"].values())
    return {"time_to_90": fig["time_to_90"], "time_to_99": fig["time_to_99"],
            "coverage_spread": fig["coverage_spread"], "overlap_rate": fig["overlap_rate"],
            "path_length_mean": float(np.mean(paths)) if paths else None,
            "bytes_sent_per_robot": fig["bytes_sent_per_robot"]}

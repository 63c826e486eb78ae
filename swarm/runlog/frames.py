"""Pictures of a logged run at chosen ticks, and an animated GIF of the whole of it.

From the raw wire channels alone: the world's `truth` (true poses, radio links, who is
alive) and each robot's map snapshots (`/zenoh/robot/<k>/map`, rebuilt tile by tile into a
`TileMap`, as the recorder and the metrics see them). At a tick T a picture shows the
latest snapshot at or before T. Per tick:

- `world_tNNNNN.png`: walls, true poses and headings, trajectories so far, radio links,
  and each sector shaded by the robots whose map covers it (trace layer mapped to W with
  the robot's true start pose, as the explored-fraction metric counts it);
- `robotK_tNNNNN.png`: robot K's occupancy grid and pheromone map in its own frame.

`run.gif` animates the world picture over the whole run. matplotlib, PIL and tqdm are
imported only when drawing, so that reading a log does not load them.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.core import metrics
from swarm.core.errors import MessageError
from swarm.core.geometry import Pose2D
from swarm.core.keys import Topics
from swarm.core.messages import MapSnapshot, Truth
from swarm.core.settings import Settings
from swarm.core.snapshot import TileMap, decode_tiles
from swarm.core.world import World
from swarm.runlog.reader import RunLog
from swarm.runlog.render import draw_sector_grid, map_panel
from swarm.runlog.summary import run_header
from swarm.runlog.view_bytes import robot_color

__all__ = ["RenderReport", "Timeline", "load_timeline", "render_replay", "select_ticks"]

MAX_GIF_FRAMES = 200


@dataclass
class Timeline:
    """What the pictures need, read in one pass over the log."""

    settings: Settings
    world: World
    run_id: str
    truth: dict[int, Truth] = field(default_factory=dict)
    snapshots: dict[int, list[MapSnapshot]] = field(default_factory=dict)  # by robot, by t
    starts: dict[int, Pose2D] = field(default_factory=dict)

    @property
    def ticks(self) -> list[int]:
        return sorted(self.truth)

    @property
    def robots(self) -> list[int]:
        return list(range(self.settings.robots))


def load_timeline(log: RunLog) -> Timeline:
    run_id, settings, world = run_header(log)
    tl = Timeline(settings, world, run_id)
    topics = [t for t in log.topics()
              if t == Topics.WORLD_TRUTH or Topics.is_robot_channel(t, "map")]
    for topic, _ns, payload in log.iter_raw(topics=topics):
        try:
            if topic == Topics.WORLD_TRUTH:
                msg = Truth.decode(payload)
                tl.truth.setdefault(msg.t, msg)
                for k, x, y, th in msg.starts:
                    tl.starts.setdefault(k, Pose2D(x, y, th))
            else:
                snap = MapSnapshot.decode(payload)
                if topic == Topics.robot_map(snap.robot):
                    tl.snapshots.setdefault(snap.robot, []).append(snap)
        except MessageError:
            continue
    for snaps in tl.snapshots.values():
        snaps.sort(key=lambda m: m.t)
    return tl


def select_ticks(tl: Timeline, at: Iterable[int] = (), every: int | None = None) -> list[int]:
    """The ticks to draw: `at`, plus every `every`-th tick; the last tick when neither.

    Raises:
        ValueError: a tick outside the logged range.
    """
    ticks = tl.ticks
    if not ticks:
        raise ValueError("the log holds no world truth: nothing to draw")
    first, last = ticks[0], ticks[-1]
    chosen = set()
    for t in at:
        if not first <= t <= last:
            raise ValueError(f"--at {t}: the log covers ticks {first}..{last}")
        chosen.add(int(t))
    if every:
        chosen |= {t for t in range(0, last + 1, every) if t >= first} | {last}
    return sorted(chosen) if chosen else [last]


class _Maps:
    """Robot maps replayed forward in time: the state at tick t is the latest snapshot <= t."""

    def __init__(self, tl: Timeline):
        self.tl = tl
        s = tl.settings
        self.maps = {k: TileMap(s.tile_cells, s.cell_size, s.rho) for k in tl.snapshots}
        self.next = {k: 0 for k in tl.snapshots}
        self.known = {k: np.zeros(tl.world.n_sectors, dtype=bool) for k in tl.snapshots}
        self.current: dict[int, MapSnapshot] = {}

    def advance(self, t: int) -> None:
        s = self.tl.settings
        for k, snaps in self.tl.snapshots.items():
            changed = False
            while self.next[k] < len(snaps) and snaps[self.next[k]].t <= t:
                snap = snaps[self.next[k]]
                self.next[k] += 1
                try:
                    tiles = decode_tiles(snap.tiles, s.tile_cells, s.max_message_bytes)
                except MessageError:
                    continue
                self.maps[k].apply(tiles, snap.keyframe, snap.map_time)
                self.current[k] = snap
                changed = True
            if changed and k in self.tl.starts:
                trace, corner = self.maps[k].dense("trace")
                self.known[k] = (metrics.explored_sectors(trace, corner, s.cell_size,
                                                          self.tl.starts[k], self.tl.world)
                                 if trace.size else np.zeros(self.tl.world.n_sectors, bool))


def _truth_at(tl: Timeline, ticks: list[int], t: int) -> Truth | None:
    i = bisect_right(ticks, t)
    return tl.truth[ticks[i - 1]] if i else None


class _Paths:
    """True trajectories: per robot the ticks and (x, y) points, cut at any tick."""

    def __init__(self, tl: Timeline):
        rows: dict[int, list[tuple[int, float, float]]] = {}
        for t in tl.ticks:
            for r in tl.truth[t].robots:
                rows.setdefault(r.robot, []).append((t, r.x, r.y))
        self.ticks = {k: [row[0] for row in v] for k, v in rows.items()}
        self.points = {k: np.asarray([row[1:] for row in v]) for k, v in rows.items()}

    def upto(self, t: int) -> dict[int, np.ndarray]:
        return {k: pts[: bisect_right(self.ticks[k], t)] for k, pts in self.points.items()}


class _WorldView:
    """The world picture on one figure, its artists updated in place from frame to frame."""

    def __init__(self, tl: Timeline, width_in: float, dpi: int, compact: bool = False):
        """`compact` (GIF frames): no axis ticks nor sector labels, which cost most of a draw."""
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection
        from matplotlib.figure import Figure
        from matplotlib.patches import Circle, Rectangle

        self.tl = tl
        self.compact = compact
        world = tl.world
        self.fig = Figure(figsize=(width_in, width_in * world.height / world.width + 0.5),
                          dpi=dpi)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.ax = self.fig.add_subplot(1, 1, 1)
        sw, sh = world.sector_size
        self.sectors = []
        self.labels = []
        for i in range(world.n_sectors):
            x0, y0, _, _ = world.sector_bounds(i)
            self.sectors.append(ax.add_patch(Rectangle((x0, y0), sw, sh, edgecolor="none",
                                                       facecolor="white", alpha=0.0)))
            self.labels.append(ax.text(x0 + 0.15, y0 + sh - 0.15, "", fontsize=6, ha="left",
                                       va="top", color="0.25"))
        draw_sector_grid(ax, world, color="0.75", linewidth=0.6)
        ax.add_collection(LineCollection(world.all_walls.reshape(-1, 2, 2),  # type: ignore[arg-type]  # matplotlib's stub wants a Sequence; an (N, 2, 2) array works
                                         colors="black", linewidths=1.8))
        self.links = LineCollection([], colors="tab:purple", linestyles=":", linewidths=1.2)
        ax.add_collection(self.links)
        radius = max(tl.settings.robot_radius, 0.25)
        self.paths, self.headings, self.names = {}, {}, {}
        self.bodies: dict[int, Circle] = {}
        for k in tl.robots:
            colour = robot_color(k)[:3]
            (self.paths[k],) = ax.plot([], [], linewidth=0.8, color=colour, alpha=0.8)
            body = Circle((-10.0, -10.0), radius, facecolor=colour, edgecolor="black",
                          linewidth=0.6, visible=False)
            ax.add_patch(body)
            self.bodies[k] = body
            (self.headings[k],) = ax.plot([], [], color="black", linewidth=1.0)
            self.names[k] = ax.text(0, 0, "", fontsize=7)
        ax.set_xlim(-0.5, world.width + 0.5)
        ax.set_ylim(-0.5, world.height + 0.5)
        ax.set_aspect("equal")
        if compact:
            ax.set_xticks([])
            ax.set_yticks([])
        else:
            ax.tick_params(labelsize=7)
            ax.set_xlabel("x [m]", fontsize=7)
            ax.set_ylabel("y [m]", fontsize=7)
        self.title = ax.set_title(" ", fontsize=9)
        self.fig.tight_layout()

    def update(self, t: int, truth: Truth | None, trajectories: dict[int, np.ndarray],
               known: dict[int, np.ndarray]) -> None:
        for i, (patch, label) in enumerate(zip(self.sectors, self.labels, strict=True)):
            who = [k for k in sorted(known) if known[k][i]]
            if who:
                patch.set_facecolor(np.mean([robot_color(k)[:3] for k in who], axis=0))
                patch.set_alpha(min(0.12 + 0.08 * len(who), 0.6))
            else:
                patch.set_alpha(0.0)
            label.set_text("" if self.compact else ",".join(map(str, who)))
        for k, line in self.paths.items():
            pts = trajectories.get(k)
            if pts is not None and len(pts):
                line.set_data(pts[:, 0], pts[:, 1])
            else:
                line.set_data([], [])
        pos = {r.robot: r for r in truth.robots} if truth is not None else {}
        self.links.set_segments([[(pos[i].x, pos[i].y), (pos[j].x, pos[j].y)]
                                 for i, j in (truth.links if truth is not None else ())
                                 if i in pos and j in pos])
        for k in self.bodies:
            r = pos.get(k)
            self.bodies[k].set_visible(r is not None)
            if r is None:
                self.headings[k].set_data([], [])
                self.names[k].set_text("")
                continue
            self.bodies[k].set_center((r.x, r.y))
            self.bodies[k].set_facecolor(robot_color(k)[:3] if r.alive else (0.35, 0.35, 0.35))
            self.headings[k].set_data([r.x, r.x + 0.8 * math.cos(r.theta)],
                                      [r.y, r.y + 0.8 * math.sin(r.theta)])
            self.names[k].set_position((r.x + 0.35, r.y + 0.35))
            self.names[k].set_text(str(k) + ("" if r.alive else " (dead)"))
        team = float(np.any(list(known.values()), axis=0).mean()) if known else 0.0
        self.title.set_text(f"{self.tl.world.name}, run {self.tl.run_id}: tick {t} "
                            f"(t = {t * self.tl.settings.dt:.1f} s), team knows "
                            f"{100 * team:.0f}% of sectors")

    def save(self, path: Path) -> None:
        self.fig.savefig(path)

    def image(self):
        from PIL import Image

        self.canvas.draw()
        rgba = np.asarray(self.canvas.buffer_rgba())
        return Image.fromarray(rgba[..., :3]).quantize(colors=64)


def _draw_robot(fig, tl: Timeline, k: int, t: int, tm: TileMap, snap: MapSnapshot | None) -> None:
    cell = tl.settings.cell_size
    layers = tm.layers()
    for col, (layer, kind) in enumerate((("occupancy", "occupancy"), ("pheromone", "pheromone"))):
        ax = fig.add_subplot(1, 2, col + 1)
        arr, corner = layers[layer]
        when = "no snapshot yet" if snap is None else f"snapshot of tick {snap.t}"
        if arr.size:
            map_panel(ax, arr, corner, cell, kind, f"robot {k} {layer} at tick {t} ({when})")
            if snap is not None:
                x, y, th = snap.pose
                ax.plot([x], [y], "o", color=robot_color(k)[:3], markersize=5)
                ax.plot([x, x + 1.0 * math.cos(th)], [y, y + 1.0 * math.sin(th)], color="white"
                        if kind == "occupancy" else "black", linewidth=1.0)
        else:
            ax.set_title(f"robot {k} {layer} at tick {t} ({when})", fontsize=9)
            ax.set_axis_off()


@dataclass(frozen=True)
class RenderReport:
    """The files written."""

    pngs: tuple[Path, ...]
    gif: Path | None
    gif_frames: int


def _gif_step(tl: Timeline, every: int | None) -> int:
    span = len(tl.ticks)
    step = every or max(1, tl.settings.log_every)
    return max(step, math.ceil(span / MAX_GIF_FRAMES))


def render_replay(log: RunLog, out_dir: str | Path, *, at: Sequence[int] = (),
                  every: int | None = None, robots: Sequence[int] | None = None,
                  gif: bool = True, progress: bool = True) -> RenderReport:
    """Write the world and robot-map PNGs at the chosen ticks, and `run.gif`, in place of
    the frames an earlier replay left in `out_dir`.

    Raises:
        ValueError: a tick or robot that the log does not have.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from tqdm import tqdm

    tl = load_timeline(log)
    png_ticks = select_ticks(tl, at, every)
    chosen = list(tl.robots if robots is None else robots)
    bad = [k for k in chosen if k not in tl.robots]
    if bad:
        raise ValueError(f"--robots: the run has robots 0..{tl.settings.robots - 1}, not {bad}")
    ticks = tl.ticks
    step = _gif_step(tl, every)
    gif_ticks = sorted(set(ticks[::step]) | {ticks[-1]}) if gif else []
    todo = sorted(set(png_ticks) | set(gif_ticks))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for stale in [*out.glob("world_t*.png"), *out.glob("robot*_t*.png"), out / "run.gif"]:
        stale.unlink(missing_ok=True)  # an earlier replay's frames would mix with these
    width = max(5, len(str(ticks[-1])))
    maps = _Maps(tl)
    paths = _Paths(tl)
    pngs: list[Path] = []
    frames: list = []  # PIL images
    total = len(png_ticks) * (1 + len(chosen)) + len(gif_ticks)
    bar = tqdm(total=total, unit="image", desc="replay", disable=not progress, leave=False)
    world_png = _WorldView(tl, 10.0, 100)
    gif_view = _WorldView(tl, 7.0, 72, compact=True)
    try:
        for t in todo:
            maps.advance(t)
            truth = _truth_at(tl, ticks, t)
            trajectories = paths.upto(t)
            if t in png_ticks:
                world_png.update(t, truth, trajectories, maps.known)
                path = out / f"world_t{t:0{width}d}.png"
                world_png.save(path)
                pngs.append(path)
                bar.update()
                for k in chosen:
                    fig = Figure(figsize=(12.0, 5.0), dpi=90)
                    FigureCanvasAgg(fig)
                    tm = maps.maps.get(k) or TileMap(tl.settings.tile_cells,
                                                     tl.settings.cell_size)
                    _draw_robot(fig, tl, k, t, tm, maps.current.get(k))
                    fig.tight_layout()
                    path = out / f"robot{k}_t{t:0{width}d}.png"
                    fig.savefig(path)
                    pngs.append(path)
                    bar.update()
            if t in gif_ticks:
                gif_view.update(t, truth, trajectories, maps.known)
                frames.append(gif_view.image())
                bar.update()
    finally:
        bar.close()
    gif_path = None
    if frames:
        gif_path = out / "run.gif"
        frames[0].save(gif_path, save_all=True, append_images=frames[1:], duration=100, loop=0)
    return RenderReport(tuple(pngs), gif_path, len(frames))

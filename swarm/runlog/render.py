"""Pictures of worlds (PNG via matplotlib's Agg canvas, imported only when drawing)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from swarm.core.world import World
from swarm.runlog.reader import open_run
from swarm.runlog.summary import RunData, load


def draw_sector_grid(ax, world: World, *, color: str, linewidth: float) -> None:
    """The sector boundaries as dashed lines (the world's outline is drawn as walls)."""
    cols, rows = world.sectors
    sw, sh = world.sector_size
    for c in range(1, cols):
        ax.axvline(c * sw, color=color, linestyle="--", linewidth=linewidth)
    for r in range(1, rows):
        ax.axhline(r * sh, color=color, linestyle="--", linewidth=linewidth)


def render_world(
    world: World,
    path: str | Path,
    trajectories: Mapping[object, np.ndarray] | None = None,
    title: str | None = None,
) -> Path:
    """Draw a world to a PNG: walls, the numbered sector grid (dashed), the start region
    shaded and optional trajectories {robot_id: (n, 2) points in W}. Returns the path."""
    # matplotlib is heavy and only the evaluator draws: import it here, never at module load
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    w, h = world.width, world.height
    fig = Figure(figsize=(10.0, 10.0 * h / w + 0.6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)

    x0, y0, x1, y1 = world.start
    ax.add_patch(
        Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor="tab:green", alpha=0.15, label="start")
    )

    draw_sector_grid(ax, world, color="0.6", linewidth=0.7)
    for i in range(world.n_sectors):
        sx0, sy0, _, _ = world.sector_bounds(i)
        ax.text(sx0 + 0.15, sy0 + 0.15, str(i), fontsize=7, color="0.45", ha="left", va="bottom")

    segs = world.all_walls.reshape(-1, 2, 2)
    ax.add_collection(LineCollection(segs, colors="black", linewidths=2.0))  # type: ignore[arg-type]  # matplotlib's stub wants a Sequence; an (N, 2, 2) array works

    for robot_id, traj in (trajectories or {}).items():
        pts = np.asarray(traj, dtype=np.float64).reshape(-1, 2)
        if len(pts):
            (line,) = ax.plot(pts[:, 0], pts[:, 1], linewidth=1.0, label=f"robot {robot_id}")
            ax.plot(pts[-1, 0], pts[-1, 1], "o", color=line.get_color(), markersize=4)

    ax.set_xlim(-0.5, w + 0.5)
    ax.set_ylim(-0.5, h + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title if title is not None else f"{world.name} ({w:g} m x {h:g} m)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, framealpha=0.8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, format="png")
    return out


def map_panel(ax, arr: np.ndarray, corner, cell: float, kind: str, title: str) -> None:
    """One robot map in its own frame: occupancy (grey unknown, black free, white
    occupied, as in the paper's Figure 5) or pheromone (blue low to red high, Figure 7)."""
    h, w = arr.shape
    extent = (corner[0], corner[0] + w * cell, corner[1], corner[1] + h * cell)
    if kind == "occupancy":
        img = np.full(arr.shape, 0.5)
        img[arr < 0] = 0.0
        img[arr > 0] = 1.0
        ax.imshow(img, origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1,
                  interpolation="nearest")
        from matplotlib.patches import Patch

        ax.legend(handles=[Patch(facecolor=c, edgecolor="0.3", label=n) for c, n in
                           (("black", "free"), ("white", "wall"), ("0.5", "unknown"))],
                  loc="upper center", bbox_to_anchor=(0.5, -0.1), ncols=3, fontsize=6,
                  frameon=False)
    else:
        ax.imshow(np.ma.masked_invalid(arr), origin="lower", extent=extent, cmap="jet",
                  vmin=0.0, vmax=1.0, interpolation="nearest")
        ax.set_facecolor("#00007f")
    ax.plot(0, 0, "r+", markersize=8)
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)


def render_run(run_path: str | Path, path: str | Path, max_robots: int = 10,
               data: RunData | None = None) -> Path:
    """The paper's Figures 5-8 in one picture, from a run's log: the world with the true
    trajectories, then per robot its final occupancy grid and pheromone map (own frame).
    `data`: the log as `swarm.runlog.summary.load` read it, if the caller has it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    if data is None:
        data = load(open_run(run_path), curves=False)
    robots = sorted(data.maps)[:max_robots]
    n = len(robots)
    fig = Figure(figsize=(12, 4.2 + 3.4 * max(n, 1)), dpi=90)
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(1 + max(n, 1), 2, height_ratios=[1.4] + [1.0] * max(n, 1))
    ax = fig.add_subplot(gs[0, :])
    world = data.world
    ax.add_collection(LineCollection(world.all_walls.reshape(-1, 2, 2),  # type: ignore[arg-type]  # matplotlib's stub wants a Sequence; an (N, 2, 2) array works
                                     colors="black", linewidths=1.8))
    draw_sector_grid(ax, world, color="0.75", linewidth=0.6)
    for k, traj in sorted(data.trajectories.items()):
        pts = np.asarray(traj).reshape(-1, 2)
        if len(pts):
            # a legend of the robots drawn below: a hundred entries would cover the world
            (line,) = ax.plot(pts[:, 0], pts[:, 1], linewidth=0.9,
                              label=f"robot {k}" if k in robots else "_robot")
            ax.plot(pts[0, 0], pts[0, 1], "s", color=line.get_color(), markersize=5)
            ax.plot(pts[-1, 0], pts[-1, 1], "o", color=line.get_color(), markersize=5)
    ax.set_xlim(-0.5, world.width + 0.5)
    ax.set_ylim(-0.5, world.height + 0.5)
    ax.set_aspect("equal")
    # beside the world, not on it: inside, it covered the start room
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    ax.set_title(f"{world.name}: true trajectories ({data.ticks} iterations; square = start, "
                 "dot = end)", fontsize=10)
    cell = data.settings.cell_size
    for row, k in enumerate(robots, start=1):
        layers = data.maps[k].layers()
        occ, oc = layers["occupancy"]
        ph, pc = layers["pheromone"]
        if occ.size:
            map_panel(fig.add_subplot(gs[row, 0]), occ, oc, cell, "occupancy",
                       f"robot {k}: occupancy grid (own frame)")
        if ph.size:
            map_panel(fig.add_subplot(gs[row, 1]), ph, pc, cell, "pheromone",
                       f"robot {k}: pheromone map (own frame)")
    fig.tight_layout()
    fig.savefig(str(path))
    return Path(path)

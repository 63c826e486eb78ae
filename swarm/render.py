"""Pictures of worlds (PNG via matplotlib's Agg canvas, imported only when drawing)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from swarm.world import World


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

    cols, rows = world.sectors
    sw, sh = world.sector_size
    for c in range(1, cols):
        ax.axvline(c * sw, color="0.6", linestyle="--", linewidth=0.7)
    for r in range(1, rows):
        ax.axhline(r * sh, color="0.6", linestyle="--", linewidth=0.7)
    for i in range(world.n_sectors):
        sx0, sy0, _, _ = world.sector_bounds(i)
        ax.text(sx0 + 0.15, sy0 + 0.15, str(i), fontsize=7, color="0.45", ha="left", va="bottom")

    segs = world.all_walls.reshape(-1, 2, 2)
    ax.add_collection(LineCollection(segs, colors="black", linewidths=2.0))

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

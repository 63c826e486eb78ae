"""The report's figures: coverage curves, integration and radius plots, maps and trajectories."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.report.claims import NAMES, plural
from swarm.core import metrics
from swarm.runlog.reader import open_run
from swarm.runlog.render import map_panel
from swarm.runlog.summary import load


def new_figure(w: float, h: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def plot_curves(curves: dict[str, Any], strategy: str, path: Path) -> Path:
    """Figures 9-10: explored fraction against iteration, mean and a band of one sd."""
    c = curves[strategy]
    fig = new_figure(8, 4.8)
    ax = fig.add_subplot(1, 1, 1)
    t = np.asarray(c["ticks"])
    for name, line in c["lines"].items():
        m, s = np.asarray(line["mean"]), np.asarray(line["sd"])
        team = name == "team"
        (ln,) = ax.plot(t, m, linewidth=2.2 if team else 1.2, color="black" if team else None,
                        linestyle="--" if team else "-", label=name + (" (union)" if team else ""))
        ax.fill_between(t, m - s, m + s, color=ln.get_color(), alpha=0.15)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("iteration")
    ax.set_ylabel("explored fraction of sectors")
    ax.set_title(f"{NAMES[strategy]}: exploration, mean ± 1 sd over {plural(c['n'], 'trial')}")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_integration(it: dict[str, Any], paper: dict[str, Any], path: Path) -> Path:
    """Tables 5 and 8 as a picture: robot-average coverage against the number of robots."""
    fig = new_figure(11, 4.4)
    counts = it["counts"]
    for i, (st, table) in enumerate((("uniform", "5"), ("ias-ss", "8"))):
        ax = fig.add_subplot(1, 2, i + 1)
        for label, color in (("yes", "tab:blue"), ("no", "tab:orange")):
            cells = [it["averages"][st][str(n)][label] for n in counts]
            m = [np.nan if c["mean"] is None else c["mean"] for c in cells]
            s = [0.0 if c["sd"] is None else c["sd"] for c in cells]
            ax.errorbar(counts, m, yerr=s, color=color, marker="o", capsize=3,
                        label=f"ours, integration {label}")
            pr = paper["tables"][table]["rows"]
            pc = [n for n in counts if str(n) in pr]
            ax.plot(pc, [pr[str(n)][label]["mean"] for n in pc], color=color, marker="x",
                    linestyle=":", label=f"paper, integration {label}")
        ax.set_xticks(counts)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("robots")
        ax.set_ylabel("explored fraction (mean of robots)")
        ax.set_title(f"{NAMES[st]} (Table {table})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_radius(rad: dict[str, Any], paper: dict[str, Any], path: Path) -> Path:
    """Table 9 as a picture: robot-average coverage against the communication radius."""
    fig = new_figure(7, 4.4)
    ax = fig.add_subplot(1, 1, 1)
    radii = sorted(rad, key=float)
    x = [float(r) for r in radii]
    m = [np.nan if rad[r]["average"]["mean"] is None else rad[r]["average"]["mean"]
         for r in radii]
    s = [rad[r]["average"]["sd"] or 0.0 for r in radii]
    ax.errorbar(x, m, yerr=s, marker="o", capsize=3, label="ours (mean of robots ± sd)")
    pr = paper["tables"]["9"]["rows"]
    px = [r for r in radii if r in pr]
    ax.plot([float(r) for r in px], [np.mean([c[0] for c in pr[r]]) for r in px], "x:",
            color="tab:red", label="paper")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("communication radius R_C [m]")
    ax.set_ylabel("explored fraction")
    ax.set_title("IAS-SS with integration, by radius (Table 9)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    return path


def _trajectory_panel(ax, data, k: int, frame_of: Any = None, title: str = "") -> None:
    """Robot k's true path in red over the walls (in W, or in a robot frame via frame_of)."""
    from matplotlib.collections import LineCollection

    pts = np.asarray(data.trajectories.get(k, []), dtype=float).reshape(-1, 2)
    if frame_of is None:
        ax.add_collection(LineCollection(data.world.all_walls.reshape(-1, 2, 2),
                                         colors="black", linewidths=1.5))
        ax.set_xlim(-0.5, data.world.width + 0.5)
        ax.set_ylim(-0.5, data.world.height + 0.5)
        ax.set_aspect("equal")
    else:
        pts = frame_of.inverse().apply(pts) if len(pts) else pts
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], color="red", linewidth=0.8)
        ax.plot(pts[0, 0], pts[0, 1], "s", color="red", markersize=4)
    if title:
        ax.set_title(title, fontsize=9)
    ax.tick_params(labelsize=7)


def run_dir_of(out: Path, text: str) -> Path:
    """The folder a trials.csv `run_dir` names (`experiment.table.run_dir_text`): from the
    working directory, or relative to the suite's --out as older trials.csv files wrote it."""
    path = Path(text)
    return path if path.is_absolute() or path.exists() else out / path


def _load_run(out: Path, run_dir: str):
    return load(open_run(run_dir_of(out, run_dir)), curves=False)


def plot_maps(out: Path, maps: dict[str, Any]) -> list[tuple[str, str]]:
    """Figures 5, 7, 8 and 11 from the maps suite's runs; [(file, caption)]."""
    made: list[tuple[str, str]] = []

    def runs(fig: str):
        a, b = maps.get(f"{fig}/local"), maps.get(f"{fig}/integrated")
        if not a or not b or a["status"] != "ok" or b["status"] != "ok":
            return None
        return _load_run(out, a["run_dir"]), _load_run(out, b["run_dir"])

    pair = runs("fig5")
    if pair:
        local, integ = pair
        robots = sorted(integ.maps)
        fig = new_figure(10, 3.6 * len(robots))
        cell = integ.settings.cell_size
        for i, k in enumerate(robots):
            for j, (d, what) in enumerate(((local, "local"), (integ, "integrated"))):
                occ, corner = d.maps[k].layers()["occupancy"]
                map_panel(fig.add_subplot(len(robots), 2, 2 * i + j + 1), occ, corner, cell,
                           "occupancy", f"robot {k}: {what} map")
        fig.tight_layout()
        fig.savefig(out / "fig5_maps.png")
        made.append(("fig5_maps.png", f"Figure 5 ({integ.world.name}, {integ.ticks} "
                     "iterations): per robot, local map (run without integration, same seed) "
                     "beside integrated map; grey unknown, black free, white occupied"))
    pair = runs("fig7-8")
    if pair:
        local, integ = pair
        robots = sorted(local.maps)
        cell = local.settings.cell_size
        fig = new_figure(10, 3.6 * len(robots))
        for i, k in enumerate(robots):
            _trajectory_panel(fig.add_subplot(len(robots), 2, 2 * i + 1), local, k,
                              title=f"robot {k}: trajectory (W)")
            ph, corner = local.maps[k].layers()["pheromone"]
            map_panel(fig.add_subplot(len(robots), 2, 2 * i + 2), ph, corner, cell,
                       "pheromone", f"robot {k}: local pheromone map")
        fig.tight_layout()
        fig.savefig(out / "fig7_trajectories_pheromone.png")
        made.append(("fig7_trajectories_pheromone.png", f"Figure 7 ({local.world.name}, "
                     f"{local.ticks} iterations, run without integration): per robot, its "
                     "trajectory beside its local pheromone map (red high, blue none)"))
        robots = sorted(integ.maps)
        fig = new_figure(4.2 * len(robots), 4.2)
        for i, k in enumerate(robots):
            ph, corner = integ.maps[k].layers()["pheromone"]
            map_panel(fig.add_subplot(1, len(robots), i + 1), ph, corner, cell, "pheromone",
                       f"robot {k}: integrated pheromone map")
        fig.tight_layout()
        fig.savefig(out / "fig8_integrated_pheromone.png")
        made.append(("fig8_integrated_pheromone.png", f"Figure 8 ({integ.world.name}, same "
                     "seed with integration): each robot's integrated pheromone map"))
    pair = runs("fig11")
    if pair:
        local, integ = pair
        gain = {k: _gain(integ, k) for k in integ.maps}
        k = max(sorted(gain), key=lambda r: gain[r])
        cell = integ.settings.cell_size
        fig = new_figure(15, 4.6)
        occ, corner = local.maps[k].layers()["occupancy"]
        map_panel(fig.add_subplot(1, 3, 1), occ, corner, cell, "occupancy",
                   f"robot {k}: local map")
        ax = fig.add_subplot(1, 3, 2)
        occ, corner = integ.maps[k].layers()["occupancy"]
        map_panel(ax, occ, corner, cell, "occupancy", f"robot {k}: integrated map, own path")
        _trajectory_panel(ax, integ, k, frame_of=integ.starts.get(k))
        _trajectory_panel(fig.add_subplot(1, 3, 3), integ, k, title=f"robot {k}: trajectory (W)")
        fig.tight_layout()
        fig.savefig(out / "fig11_map_trajectory.png")
        made.append(("fig11_map_trajectory.png", f"Figure 11 ({integ.world.name}, "
                     f"{integ.settings.robots} robots with integration): robot {k}, whose map "
                     f"gained most from the others ({gain[k]} sectors beyond the "
                     "ones it visited), beside its local map of the same-seed run without "
                     "integration"))
    return made


def _gain(data, k: int) -> int:
    """Sectors in robot k's map that it never visited itself."""
    trace, corner = data.maps[k].layers()["trace"]
    start = data.starts.get(k)
    if start is None:
        return 0
    have = metrics.explored_sectors(trace, corner, data.settings.cell_size, start, data.world)
    own = data.own_sectors.get(k, np.zeros_like(have))
    return int((have & ~own).sum())

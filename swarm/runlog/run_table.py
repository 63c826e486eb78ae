"""The table `swarm run` prints at the end (and `swarm inspect` under "figures"), and the
definition of each of its columns, which `swarm run --help` lists and the README repeats."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

# header -> what it counts, in one line; the order of the table
COLUMNS: tuple[tuple[str, str], ...] = (
    ("robot", "the robot's id (its process is robot-K)"),
    ("visited", "share of the world's sectors the robot drove through itself"),
    ("explored", "share of sectors in its trace layer, merged traces included"),
    ("in-map", "share of sectors its map represents (mapped_threshold of their free "
               "cells known)"),
    ("mapped", "share of the world's free area its occupancy map knows"),
    ("accuracy", "share of its known map cells that match the world, within a cell"),
    ("integr.", "maps of other robots it merged into its own"),
    ("shares", "map shares it sent to robots in range"),
    ("sent kB", "kilobytes of those shares"),
    ("full kB", "kilobytes the same shares would have cost as whole maps"),
    ("kbit/s", "share bit rate per simulated second (an iteration is dt)"),
    ("collis.", "contacts of its body with walls or other robots"),
    ("alive", "whether its process was alive at the end"),
)

POINTER = ("visited: sectors a robot drove through itself; explored adds the traces it "
           "merged from others.\nEvery column and figure: `swarm run --help`, or the README's "
           "\"The run table\".")


# the summary line under the table: figure -> what it is
TEAM_FIGURES: tuple[tuple[str, str], ...] = (
    ("team explored", "share of sectors in the union of the robots' explored sectors"),
    ("never visited", "sectors no robot drove through"),
    ("SE", "exploration time: the iteration by which every sector was visited"),
    ("SI", "surveillance interval: longest wait between two visits of a sector [iterations]"),
    ("rejected messages", "messages dropped as malformed, stale or forged"),
)


def legend() -> str:
    """One line per column and per figure of the summary line, for `swarm run --help`."""
    w = max(len(h) for h, _ in COLUMNS + TEAM_FIGURES)
    return "\n".join(["The run table's columns:"]
                     + [f"  {h:<{w}}  {doc}" for h, doc in COLUMNS]
                     + ["The summary line under it:"]
                     + [f"  {h:<{w}}  {doc}" for h, doc in TEAM_FIGURES])


def _pct(v: float | None, digits: int = 1) -> str:
    return "-" if v is None else f"{100 * v:.{digits}f}%"


def _row(k: str, r: dict[str, Any]) -> list[str]:
    rate = r.get("share_kbit_s")
    return [k, _pct(r.get("visited_fraction")), _pct(r["explored_fraction"]),
            _pct(r.get("explored_mapped_fraction")), _pct(r["mapped_area_fraction"]),
            _pct(r["map_accuracy"]), str(r["integrations"]), str(r["shares_sent"]),
            f"{r['bytes_sent'] / 1e3:.0f}", f"{r['full_map_bytes'] / 1e3:.0f}",
            "-" if rate is None else f"{rate:.1f}", str(r["collisions"]),
            "yes" if r["alive"] else "no"]


def fault_line(k: str, f: dict[str, Any]) -> str:
    """What a killed robot left behind, in one line."""
    how = (f"killed at {f['fault_tick']}" if f["fault_tick"] is not None
           else f"died at {f['death_tick']}")
    if f.get("dropped_at") is not None:
        how += f", dropped by the world at {f['dropped_at']}"
    elif f["restarted"]:  # killed and started again while the clock held the tick
        how += ", back before the world's next tick (never dropped)"
    else:
        how += ", still listed by the world at the end"
    return (f"robot {k}: {how}; retention {_pct(f['retention'], 0)} of the "
            f"{f['visited_before']} sectors it visited"
            + (f" ({_pct(f['retention_merged'], 0)} only by merging)"
               if f.get("retention_merged") else "")
            + (f", recovered {_pct(f['recovered'], 0)}" if f["restarted"] else "")
            + (f"; no survivor has sectors {f['lost_sectors']}" if f["lost_sectors"] else ""))


def team_line(summary: dict[str, Any]) -> str:
    """The summary line: the team's coverage, SE and SI."""
    team = summary["team"]
    se, si = team["exploration_time"], team.get("surveillance_interval")
    unvisited = team.get("sectors_unvisited")
    text = (f"team explored {100 * team['explored_fraction']:.1f}% of "
            f"{summary['config']['world']}'s sectors in {summary['iterations']}"
            + (f" of {planned} iterations (the run stopped early)"
               if (planned := summary['config'].get("iterations", 0)) > summary['iterations']
               else " iterations"))
    if unvisited is not None:
        text += f", {unvisited} never visited"
    if se is not None:
        text += f"; SE = {se} iterations"
    else:
        text += "; SE = not reached" + (" (a sector was never visited)" if unvisited else "")
    if si is not None:
        text += f", SI = {si} iterations"
        if unvisited and team.get("surveillance_interval_visited") is not None:
            text += f" ({team['surveillance_interval_visited']} over the visited sectors)"
    return text + f"; rejected messages: {summary['rejected_messages']['total']}"


def table(summary: dict[str, Any]) -> str:
    """Per-robot figures as a text table, then the team's figures."""
    rows = [[h for h, _ in COLUMNS]]
    rows += [_row(k, r) for k, r in summary["robots"].items()]
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)) for row in rows]
    lines.append("")
    still = {k: r.get("stood_still", 0) for k, r in summary["robots"].items()}
    if any(still.values()):  # merges cost time (`merge_cost_*`)
        lines.append("stood still for merges: " + ", ".join(
            f"robot {k} {n} ticks" for k, n in still.items()))
    lines += [fault_line(k, f) for k, f in summary.get("faults", {}).get("robots", {}).items()]
    fell = {k: r["strategy"]["fallback_at"] for k, r in summary["robots"].items()
            if "fallback_at" in r.get("strategy", {})}
    if fell:  # the frontier strategy ran out of frontiers: IAS-SS steered from then on
        lines.append("no frontier left, IAS-SS steering since: " + ", ".join(
            f"robot {k} at tick {t}" for k, t in fell.items()))
    team = summary["team"]
    if team.get("explored_fraction_survivors") is not None:
        lines.append(f"survivors explored {100 * team['explored_fraction_survivors']:.1f}%")
    lines.append(team_line(summary))
    if n := summary.get("faults", {}).get("timeouts"):
        lines.append(f"not deterministic: {n} timeouts (a patience decided; see the events)")
    if summary.get("field"):  # Explore-Bench's figures (runlog/field_metrics.py)
        lines.append(field_line(summary["field"]))
    if team.get("share_kbit_s_per_robot") is not None:
        lines.append(f"shares: {team['share_kbit_s_per_robot']:.1f} kbit/s per robot in "
                     f"simulated time (dt = {summary['config']['dt']:g} s)")
    return "\n".join(lines)


def field_line(fig: dict[str, Any]) -> str:
    """One line of the field metrics (`summary.json`'s `field`), under the run table."""
    def when(key: str) -> str:
        reached = fig[f"reached_{key}"]
        return f"{fig[f'time_to_{key}']}" + ("" if reached else " (not reached)")

    paths = [v for v in fig["path_length"].values() if math.isfinite(v)]
    return (f"field metrics: T90 {when('90')}, T99 {when('99')} ticks; coverage spread "
            f"{fig['coverage_spread']:.3f}, overlap {fig['overlap_rate']:.3f}; path "
            f"{np.mean(paths) if paths else 0.0:.1f} m and "
            f"{fig['bytes_sent_per_robot'] / 1e3:.0f} kB sent per robot")

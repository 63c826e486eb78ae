"""The targets `swarm bench --system` judges, each on the figure of one robot count.

A target names the robot count it is judged at, the row figure it reads, how that figure
must compare with the limit and, where the figure only means something at one run length,
the ticks the run must have. The verdict is "met" or "not met" from the measured figure,
None when that count was not run or the figure is missing.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from swarm.analysis.bench.tables import figure_text, text_table

MET, NOT_MET = "met", "not met"
BENCH_DT = 0.1  # [s] per iteration of every bench run (the share bit rate is per sim second)


@dataclass(frozen=True)
class Target:
    key: str  # its name in `--json`
    robots: int  # the count it is judged at
    figure: str  # the row's figure it reads (a dotted path into the row)
    op: str  # "<=", "<" or ">="
    limit: float
    unit: str
    label: str  # what the figure is, for the table
    ticks: int | None = None  # the run length it needs (None: any)

    @property
    def text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        at = f"{self.robots} robots" + (f", {self.ticks} ticks" if self.ticks else "")
        return f"{self.label} {self.op} {self.limit:g}{unit} at {at}"


_OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": operator.le, "<": operator.lt, ">=": operator.ge}

TARGETS = (
    Target("cpu_ratio_5", 5, "cpu_ratio", "<=", 1.8, "", "cpu_ratio (recorder counted)"),
    Target("cpu_ratio_20", 20, "cpu_ratio", "<=", 1.5, "", "cpu_ratio (recorder counted)"),
    Target("recorder_cpu_20", 20, "recorder_cpu_ms_per_tick", "<=", 10.0, "ms per tick",
           "recorder CPU"),
    Target("share_kbit_s_20", 20, "share_kbit_s_per_robot", "<=", 250.0, "kbit/s",
           f"shares per robot (dt = {BENCH_DT:g} s)"),
    Target("harness_cpu_100", 100, "harness.cpu_s", "<=", 100.0, "s",
           "harness CPU", ticks=300),
    Target("ticks_per_s_100", 100, "ticks_per_s", ">=", 2.0, "ticks/s", "tick loop"),
    Target("agent_rss_100", 100, "agent_peak_rss_mb", "<", 100.0, "MB", "agent peak RSS"),
)

def judge(value: float | None, op: str, limit: float) -> str | None:
    """MET or NOT_MET for a measured figure against a limit; None when not measured."""
    if value is None:
        return None
    return MET if _OPS[op](value, limit) else NOT_MET


def figure(row: dict[str, Any], path: str) -> Any:
    """The row's figure at a dotted path (`harness.cpu_s`); None where any part is missing."""
    v: Any = row
    for part in path.split("."):
        if not isinstance(v, dict):
            return None
        v = v.get(part)
    return v


def targets(rows: list[dict[str, Any]],
            table: tuple[Target, ...] = TARGETS) -> list[dict[str, Any]]:
    """Every target of `table` with the figure it is judged on and its verdict."""
    by_n = {r["robots"]: r for r in rows}
    out = []
    for tg in table:
        row = by_n.get(tg.robots)
        where = f"{tg.robots} robots" if row is not None else "not run"
        value = None if row is None else figure(row, tg.figure)
        if row is not None and tg.ticks is not None and row.get("ticks") != tg.ticks:
            where, value = f"needs {tg.ticks} ticks, ran {row.get('ticks')}", None
        out.append({"key": tg.key, "target": tg.text, "robots": tg.robots, "value": value,
                    "limit": tg.limit, "op": tg.op, "unit": tg.unit, "where": where,
                    "verdict": judge(value, tg.op, tg.limit)})
    return out


def row_verdicts(rows: list[dict[str, Any]], tgts: list[dict[str, Any]]) -> None:
    """Put each row's own verdicts in it, as `verdicts` {target key: verdict}."""
    for r in rows:
        r["verdicts"] = {t["key"]: t["verdict"] for t in tgts if t["robots"] == r["robots"]}


def targets_table(tgts: list[dict[str, Any]]) -> str:
    rows = [[t["target"], f"{figure_text(t['value'], '.2f')} {t['unit']}".rstrip()
             if t["value"] is not None else "n/a", t["where"], t["verdict"] or "n/a"]
            for t in tgts]
    return text_table(["target", "measured", "on", "verdict"], rows)

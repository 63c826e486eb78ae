"""`swarm bench --faults`: the fault table of docs/design.md, measured by one real
`swarm run` per scenario, each with a planned fault of one process.

A scenario's figures come from its run's summary.json (events, clock stalls and holds,
sensing lost) and its MCAP (which ticks the log holds). `--write FILE` puts the table in
FILE between the two marker lines, so the design document's table is always this command's.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.analysis.bench.tables import figure_text
from swarm.core.keys import Topics
from swarm.core.messages import Truth
from swarm.runlog.reader import open_run

BEGIN = "<!-- fault table: begin (written by `swarm bench --faults --write`) -->"
END = "<!-- fault table: end -->"
WORLD = "rooms1"
ROBOTS = 3
ITERATIONS = 400  # the table's run length; the fault ticks are fractions of it


class FaultTableError(ValueError):
    """A document without the fault table's markers, or with them out of order."""


@dataclass(frozen=True)
class Scenario:
    """A fault of one process: its row's name and its `swarm run` options, with `{a}` for
    the tick of the fault, `{b}` for that of the recovery and `{last}` for the last robot's
    id (robot 1 is killed, the last robot frozen: two robots at least)."""

    name: str
    args: tuple[str, ...]
    fault_at: float  # the fault's tick, a fraction of the run
    back_at: float | None  # the recovery's; None: the tick after the fault

    def argv(self, at: int, back: int, robots: int) -> list[str]:
        """The `swarm run` options of the fault at tick `at` and the recovery at `back`."""
        return [a.format(a=at, b=back, last=robots - 1) for a in self.args]


SCENARIOS = (
    Scenario("agent killed at tick {a}, restarted at {b} (planned)",
             ("--kill", "robot-1@{a}", "--restart", "robot-1@{b}"), 0.375, 0.5),
    Scenario("world SIGKILLed at tick {a}, restarted",
             ("--kill", "world@{a}", "--restart", "world@{b}"), 0.5, None),
    Scenario("recorder SIGKILLed at tick {a}, restarted",
             ("--kill", "recorder@{a}", "--restart", "recorder@{b}"), 0.5, None),
    Scenario("router SIGKILLed at tick {a}, restarted",
             ("--kill", "router@{a}", "--restart", "router@{b}"), 0.5, None),
    Scenario("agent frozen from tick {a} to {b} (planned)",
             ("--freeze", "robot-{last}@{a}:{b}"), 0.375, 0.5),
)


def fault_ticks(scenario: Scenario, iterations: int) -> tuple[int, int]:
    """The scenario's fault and recovery ticks in a run of `iterations` ticks."""
    at = max(1, round(scenario.fault_at * iterations))
    back = at + 1 if scenario.back_at is None else round(scenario.back_at * iterations)
    return at, max(back, at + 1)


def fault_run(scenario: Scenario, out: Path, *, iterations: int = ITERATIONS, seed: int = 0,
              robots: int = ROBOTS, world: str = WORLD,
              timeout: float | None = None) -> dict[str, Any]:
    """One scenario as a real `swarm run` in `out`: its row of the table and its figures."""
    at, back = fault_ticks(scenario, iterations)
    argv = [sys.executable, "-m", "swarm", "run", "--world", world, "--robots", str(robots),
            "--iterations", str(iterations), "--seed", str(seed), "--quiet",
            *scenario.argv(at, back, robots), "--out", str(out)]
    row: dict[str, Any] = {"scenario": scenario.name.format(a=at, b=back), "argv": argv[3:],
                           "out": str(out)}
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {**row, "exit_code": None, "error": f"no end after {timeout:g} s"}
    row["exit_code"] = proc.returncode
    if proc.returncode != 0:
        return {**row, "error": (proc.stderr.strip().splitlines() or [""])[-1]}
    return {**row, **_figures(out, iterations)}


def _figures(out: Path, iterations: int) -> dict[str, Any]:
    """What survived, what was lost and how the run recovered, from its summary and log."""
    s = json.loads((out / "summary.json").read_text())
    f = s["faults"]
    ticks = {Truth.decode(p).t for _, _, p in open_run(out).iter_raw(
        topics=[Topics.WORLD_TRUTH])}
    robots = s["robots"].values()
    holds = f.get("fault_holds", [])  # agent faults: the clock held for each step
    resumed = [i["clock_resumed_after_s"] for i in f.get("injected", [])
               if i.get("clock_resumed_after_s") is not None]
    return {
        "completed": int(s["iterations"]), "iterations": iterations,
        "alive_at_end": all(r["alive"] for r in robots),
        "digests": all(r["map_digest"] for r in robots),
        "sensing_lost": {k: v for k, v in f["sensing_lost_ticks"].items() if v},
        "deaths": {k: r["deaths"] for k, r in s["robots"].items() if r["deaths"]},
        "truth_ticks_missing": int(s["iterations"]) - len(ticks),
        "longest_tick_s": max((w for _, w in f.get("clock_stalls", [])), default=0.0),
        "holds": [(step, wall) for _, step, _, wall in holds],
        "events": [f"{e[1]}@{e[0]}" for e in f["events"] if e[2] == "world"
                   and e[1] in ("death", "rejoin", "freeze", "thaw", "restart-failed")],
        "resumed_after_s": max(resumed, default=None),
    }


def fault_bench(out: Path, *, iterations: int = ITERATIONS, seed: int = 0,
                robots: int = ROBOTS, world: str = WORLD, timeout: float | None = None,
                scenarios: Sequence[Scenario] = SCENARIOS,
                echo: Callable[[str], None] = print) -> list[dict[str, Any]]:
    """Every scenario's run, in out/fault-1, out/fault-2, ...: their rows."""
    rows = []
    for i, scenario in enumerate(scenarios, 1):
        row = fault_run(scenario, out / f"fault-{i}", iterations=iterations, seed=seed,
                        robots=robots, world=world, timeout=timeout)
        echo(f"{row['scenario']}: " + ("done" if row["exit_code"] == 0 else
                                       f"failed (exit {row['exit_code']}, {row['error']})"))
        rows.append(row)
    return rows


def _robots(counts: dict[str, int], template: str) -> str:
    """`template` for each robot `k` with a count `n`, comma-separated; `none` without."""
    return ", ".join(template.format(k=k, n=n) for k, n in sorted(counts.items())) or "none"


def _cells(row: dict[str, Any]) -> list[str]:
    """A row's four cells: the scenario, what survived, what was lost, the recovery."""
    if row["exit_code"] != 0:
        return [row["scenario"], f"run failed (exit {row['exit_code']})", "", ""]
    survived = (f"run completed {row['completed']}/{row['iterations']} ticks; "
                + ("every robot alive at the end" if row["alive_at_end"]
                   else "a robot dead at the end")
                + ("; every map digest present" if row["digests"] else "; a map digest missing"))
    lost = (f"sensing lost: {_robots(row['sensing_lost'], 'robot {k} for {n} ticks')}; "
            f"deaths: {_robots(row['deaths'], 'robot {k} ({n})')}; "
            f"{row['truth_ticks_missing']} ticks missing from the log")
    parts = []
    if row["holds"]:
        parts.append(f"clock held for the {', '.join(f'{a} {w:.2f} s' for a, w in row['holds'])}")
    if row["resumed_after_s"] is not None:
        parts.append(f"clock moving again {row['resumed_after_s']:.2f} s after the restart")
    if row["holds"]:
        parts.append(f"events {', '.join(row['events']) or 'none'}")
    recovery = "; ".join(parts) or "the clock never stopped"
    stall = row["longest_tick_s"]
    return [row["scenario"], survived, lost,
            recovery + (f"; longest tick {figure_text(stall, '.2f')} s" if stall else "")]


def fault_table(rows: Sequence[dict[str, Any]], *, iterations: int, seed: int, robots: int,
                world: str) -> str:
    """The table as Markdown, after a line that says how it was measured."""
    lines = [f"Measured with `swarm bench --faults --write docs/design.md` ({robots} robots, "
             f"`{world}`, {iterations} ticks, seed {seed}; one run per row, loopback, "
             f"{os.cpu_count()} CPUs):", "",
             "| scenario | what survived | what was lost | recovery |", "|---|---|---|---|"]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in rows]
    return "\n".join(lines)


def table_span(text: str, doc: Path | str = "the document") -> tuple[int, int]:
    """Where the fault table sits in `text`: from after its first marker to its second
    (FaultTableError without both, in order)."""
    begin, end = text.find(BEGIN), text.find(END)
    if begin < 0 or end < begin:
        raise FaultTableError(f"{doc}: no fault table to rewrite: put the lines {BEGIN!r} "
                              f"and {END!r} around it")
    return begin + len(BEGIN), end


def write_fault_table(doc: Path, table: str) -> None:
    """Put `table` between the marker lines of `doc`, in place of what was there."""
    text = doc.read_text()
    begin, end = table_span(text, doc)
    doc.write_text(text[:begin] + "\n" + table + "\n" + text[end:])


def faults_main(*, robots: int = ROBOTS, iterations: int = ITERATIONS, seed: int = 0,
                world: str = WORLD, out: Path | None = None, write: Path | None = None,
                json_path: Path | None = None, timeout: float | None = None) -> int:
    """`swarm bench --faults`: print the table (and write it into `write`); 1 if a run
    failed, and then nothing is written."""
    root = out or Path("runs") / f"bench-faults-{time.strftime('%Y%m%d-%H%M%S')}"
    rows = fault_bench(root, iterations=iterations, seed=seed, robots=robots, world=world,
                       timeout=timeout)
    table = fault_table(rows, iterations=iterations, seed=seed, robots=robots, world=world)
    print(f"\n{table}\n\nruns: {root}")
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps({"faults": rows}, indent=1))
        print(f"figures: {json_path}")
    failed = [r for r in rows if r["exit_code"] != 0]
    for r in failed:
        print(f"swarm bench: {r['scenario']}: the run failed (exit {r['exit_code']}; "
              f"{r['error']}); see {r['out']}/logs/", file=sys.stderr)
    if failed:
        return 1
    if write is not None:
        write_fault_table(write, table)
        print(f"fault table written: {write}")
    return 0

"""`swarm check determinism`: the same `swarm run` twice, once beside CPU hogs, compared.

The design promises that a seed (and a fault plan) fixes the run bit for bit at any load.
This runs the given arguments once on the machine as it is and once beside `hogs` busy
loops it starts and stops itself, then compares every robot's map digest and then every
field of `summary.comparable`, and reports the first difference. The timeouts of each run
(`summary.faults.timeouts`: a wall-clock patience decided something) are reported beside:
a run with any is not expected to reproduce.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.runlog.summary import comparable

HOG = "while True: pass"
OWN_FLAGS = ("--out", "--overwrite", "--quiet")  # the check sets these itself


@dataclass(frozen=True)
class Outcome:
    """The two runs' comparison: the first difference (None: the same) and timeouts."""

    difference: str | None
    timeouts: tuple[int, int]
    robots: int

    @property
    def same(self) -> bool:
        return self.difference is None

    def text(self) -> str:
        alone, loaded = self.timeouts
        head = (f"deterministic: the same {self.robots} map digests and comparable figures"
                if self.same else f"not deterministic: first difference at {self.difference}")
        tail = f"; timeouts: {alone} alone, {loaded} beside the hogs"
        return head + tail + ("" if alone == loaded == 0 else " (a patience decided)")


def first_difference(a: Any, b: Any, path: str = "") -> str | None:
    """The path of the first place two JSON values differ, with both values; None if equal.
    Maps are walked in sorted key order, lists by index."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            where = f"{path}.{k}" if path else str(k)
            if k not in a or k not in b:
                return f"{where}: only in the {'first' if k in a else 'second'} run"
            found = first_difference(a[k], b[k], where)
            if found is not None:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list):
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            found = first_difference(x, y, f"{path}[{i}]")
            if found is not None:
                return found
        if len(a) != len(b):
            return f"{path}: {len(a)} items against {len(b)}"
        return None
    return None if a == b else f"{path}: {a!r} against {b!r}"


def compare(first: dict[str, Any], second: dict[str, Any]) -> Outcome:
    """Two runs' summaries compared: the robots' map digests first, then the rest."""
    digests = [{k: r.get("map_digest") for k, r in s.get("robots", {}).items()}
               for s in (first, second)]
    found = first_difference(digests[0], digests[1], "map_digest")
    if found is None:
        found = first_difference(comparable(first), comparable(second))
    timeouts = [int(s.get("faults", {}).get("timeouts", 0)) for s in (first, second)]
    return Outcome(found, (timeouts[0], timeouts[1]), len(digests[0]))


def check_args(args: list[str]) -> None:
    """Raises ValueError for a flag the check sets itself."""
    for a in args:
        if a.split("=", 1)[0] in OWN_FLAGS:
            raise ValueError(f"{a.split('=', 1)[0]}: the check sets it (use --dir for "
                             "where the runs go)")


def run_once(args: list[str], out: Path, hogs: int = 0) -> dict[str, Any]:
    """`swarm run ARGS --out OUT --quiet --overwrite`, beside `hogs` CPU-bound busy loops
    (started before, killed after); returns its summary. Raises ValueError when `swarm run`
    refuses ARGS (exit 2), RuntimeError on any other failure."""
    loops = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(hogs)]
    try:
        proc = subprocess.run([sys.executable, "-m", "swarm", "run", *args, "--out", str(out),
                               "--quiet", "--overwrite"], capture_output=True, text=True)
    finally:
        for loop in loops:
            loop.kill()
            loop.wait()
    if proc.returncode == 2:  # a usage error of RUN_ARGS: its own message names the flag
        raise ValueError(proc.stderr.strip()[-3000:])
    if proc.returncode != 0:
        raise RuntimeError(f"swarm run {' '.join(args)} exited {proc.returncode}:\n"
                           f"{proc.stderr[-3000:]}")
    return json.loads((out / "summary.json").read_text())


def check_determinism(args: list[str], where: Path, hogs: int = 2) -> Outcome:
    """Run `args` alone into WHERE/alone and beside `hogs` busy loops into WHERE/loaded."""
    check_args(args)
    alone = run_once(args, where / "alone")
    loaded = run_once(args, where / "loaded", hogs)
    return compare(alone, loaded)

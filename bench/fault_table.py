"""Measure the README's fault table: one real run per scenario (`python bench/fault_table.py`).

Each scenario is `swarm run` with a planned fault; the figures come from its summary.json
(events, clock stalls, sensing lost) and its MCAP (which ticks the log holds).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from swarm.core.messages import Truth
from swarm.runlog.reader import open_run

BASE = ["--world", "rooms1", "--robots", "3", "--iterations", "400", "--seed", "5", "--quiet"]
SCENARIOS = [
    ("agent killed at 150, restarted at 200", ["--kill", "robot-1@150", "--restart", "robot-1@200"]),
    ("world killed at 200, restarted", ["--kill", "world@200", "--restart", "world@201"]),
    ("recorder killed at 200, restarted", ["--kill", "recorder@200", "--restart", "recorder@201"]),
    ("router killed at 200, restarted", ["--kill", "router@200", "--restart", "router@201"]),
    ("agent frozen from 150 to 200", ["--freeze", "robot-2@150:200"]),
]


def main() -> None:
    rows = []
    for name, args in SCENARIOS:
        out = Path(tempfile.mkdtemp(prefix="fault-"))
        proc = subprocess.run([sys.executable, "-m", "swarm", "run", *BASE, *args, "--out",
                               str(out)], capture_output=True, text=True)
        if proc.returncode != 0:
            rows.append((name, f"run failed ({proc.returncode})", "", ""))
            continue
        s = json.loads((out / "summary.json").read_text())
        f = s["faults"]
        ticks = {Truth.decode(p).t for _, _, p in open_run(out).iter_raw(
            topics=["/zenoh/world/truth"])}
        missing = s["iterations"] - len(ticks)
        stall = max((w for _, w in f.get("clock_stalls", [])), default=0.0)
        resumed = [i.get("clock_resumed_after_s") for i in f.get("injected", [])
                   if i.get("clock_resumed_after_s") is not None]
        holds = f.get("fault_holds", [])  # agent faults: the clock held for each step
        events = [f"{e[1]}@{e[0]}" for e in f["events"] if e[2] == "world"
                  and e[1] in ("death", "rejoin", "freeze", "thaw", "restart-failed")]
        lost = {k: v for k, v in f["sensing_lost_ticks"].items() if v}
        deaths = {k: r["deaths"] for k, r in s["robots"].items() if r["deaths"]}
        survived = (f"run completed {s['iterations']}/400 ticks; all robots alive at the end: "
                    f"{all(r['alive'] for r in s['robots'].values())}; maps digests present: "
                    f"{all(r['map_digest'] for r in s['robots'].values())}")
        lost_txt = (f"sensing lost (ticks) {lost or 'none'}; deaths {deaths or 'none'}; "
                    f"truth ticks missing from the log {missing}")
        recovery = (f"clock held {', '.join(f'{a} {w:.2f} s' for _, a, _, w in holds)}; "
                    f"events {', '.join(events)}" if holds else
                    f"clock moving again {max(resumed, default=0.0):.2f} s after the fault")
        rows.append((name, survived, lost_txt, f"{recovery}; longest tick {stall:.2f} s"))
        print(name, "|", survived, "|", lost_txt, "|", stall, flush=True)
    print("\n| scenario | what survived | what was lost | recovery |\n|---|---|---|---|")
    for r in rows:
        print("| " + " | ".join(r) + " |")


if __name__ == "__main__":
    main()

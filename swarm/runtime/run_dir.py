"""A run's output directory: what an earlier run left there, and what a run writes there
once its processes have stopped (`summary.json`, `maps.png` and the table, from the MCAP)."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path
from typing import Any

RUN_FILES = ("summary.json", "maps.png", "processes.json", "config.json", "router.ready",
             "recorder.ready", "faults.json")
RUN_DIRS = ("checkpoints", "logs")


def previous_run(out: Path) -> list[Path]:
    """What an earlier run left in `out`: its log segments, summary, checkpoints, logs.

    A new run must not start on top of them: the recorder would write its log as the next
    segment of the old one, the summary would read both, and agents started with the
    same run id would resume from the old checkpoints."""
    from swarm.runlog.reader import segment_paths

    if not out.is_dir():
        return []
    found = segment_paths(out / "run.mcap") + [out / n for n in RUN_FILES]
    found += [out / n for n in RUN_DIRS]
    return [p for p in found if p.exists()]


def clear_previous_run(out: Path) -> None:
    for p in previous_run(out):
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()


def clear_ready(out: Path) -> None:
    """Remove the processes' ready files: they mean something only while the run goes."""
    for name in ("router.ready", "recorder.ready"):
        (out / name).unlink(missing_ok=True)


def write_results(out: Path, *, injected: list[dict[str, Any]], wall: float, code: int,
                  interrupted: bool, logs: Path, draw_maps: bool = True,
                  quiet: bool = False) -> tuple[int, dict[str, Any] | None]:
    """After the run's processes have stopped: mend a log segment the recorder did not
    finish, write the summary (with the faults the launcher carried out, `injected`) and
    maps.png, print the table. Returns the run's exit code and its summary (None: no log
    was written)."""
    from swarm.runlog.run_table import POINTER, table
    from swarm.runtime.recorder import repair_segments

    mcap = out / "run.mcap"
    for path, report in repair_segments(mcap):
        print(f"swarm run: the recorder did not finish {path.name}; kept {report.kept} "
              f"messages up to the break", file=sys.stderr)
    if not mcap.exists():
        print(f"swarm run: no log was written; see {logs}/", file=sys.stderr)
        return (code or 1), None
    from swarm.runlog.reader import open_run
    from swarm.runlog.summary import load, summarize_data

    data = load(open_run(out))  # one pass over the log for the summary and maps.png
    summary = summarize_data(data)
    summary["wall_time_s"] = summary.get("wall_time_s") or round(wall, 3)
    summary["faults"]["injected"] = injected
    (out / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
    try:
        if draw_maps:
            from swarm.runlog.render import render_run
            render_run(out, out / "maps.png", data=data)
    except Exception as exc:  # a picture must never cost the run its summary
        print(f"swarm run: could not draw maps.png: {exc}", file=sys.stderr)
    if not quiet:
        print(table(summary))
        print(POINTER)
        print(f"\nlog: {mcap}\nsummary: {out / 'summary.json'}\n"
              f"maps: {out / 'maps.png'}")
    if interrupted:
        print(f"swarm run: interrupted at tick {summary['iterations']}; the log is complete "
              "up to there (a run cannot be continued: run it again to redo it)",
              file=sys.stderr)
        return 130, summary
    return code, summary

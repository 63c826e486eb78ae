"""What a run was, read from its MCAP log alone: the `swarm inspect` report.

The report has the summary's figures (docs/design.md, the log, from `swarm.runlog.summary`) at its top
level, so its JSON form compares equal to the run's `summary.json` under
`summary.comparable` once the `log` section is set aside; `log` says what the file holds:
segments, settings, world, topics with message counts, and the run's events (joins,
deaths, restarts, rejected messages by reason).
"""

from __future__ import annotations

import json
import shutil
import textwrap
from collections import Counter
from pathlib import Path
from typing import Any

from swarm.core.keys import Topics
from swarm.core.messages import Event
from swarm.runlog.reader import RunLog, open_run
from swarm.runlog.recover import recover
from swarm.runlog.summary import RunData, load, summarize_data, table

__all__ = ["LOG_KEY", "event_text", "inspect_log", "inspect_run", "recover_log", "report_json", "report_text"]

LOG_KEY = "log"  # the report's section that is not in summary.json
EVENT_GROUPS = {  # event kind -> what the report calls it
    "world-start": "joins", "start": "joins", "rejoin": "joins", "join": "joins",
    "resume": "restarts", "restart": "restarts",
    "death": "deaths", "leave": "deaths", "world-lost": "world-lost", "resync": "late",
    "rejected": "rejected", "late": "late", "share-timeout": "late",
    "end": "end", "stopped": "end", "fault": "faults",
}
LISTED_EVENTS = 40  # events quoted in full in the text report (the rest are counted)


def _event_record(ev: Event) -> dict[str, Any]:
    return {"t": ev.t, "kind": ev.kind, "robot": ev.robot, "source": ev.source,
            "reason": ev.reason, "text": ev.text}


def _events(data: RunData) -> dict[str, Any]:
    kinds = Counter(ev.kind for ev in data.events)
    rejected = Counter(ev.reason or "?" for ev in data.events if ev.kind == "rejected")
    per_robot: dict[str, dict[str, int]] = {}
    for ev in data.events:
        group = EVENT_GROUPS.get(ev.kind, "other")
        if ev.robot >= 0 and group in ("joins", "deaths", "restarts", "rejected"):
            counts = per_robot.setdefault(str(ev.robot), {})
            counts[group] = counts.get(group, 0) + 1
    return {
        "total": len(data.events),
        "by_kind": dict(sorted(kinds.items())),
        "rejected_by_reason": dict(sorted(rejected.items())),
        "per_robot": dict(sorted(per_robot.items(), key=lambda kv: int(kv[0]))),
        "list": [_event_record(ev) for ev in data.events],
    }


def _segments(log: RunLog) -> list[dict[str, Any]]:
    return [{"path": str(p), "bytes": p.stat().st_size} for p in log.segments]


def inspect_log(log: RunLog) -> dict[str, Any]:
    """The report of an opened run: summary figures plus the `log` section."""
    from swarm.runlog.ros2_run import inspect_robots, is_robots_log

    if is_robots_log(log):  # no world, no truth: what the log holds, said so
        return inspect_robots(log)
    data = load(log)
    report = summarize_data(data)
    span = log.time_span()
    counts = log.topics()
    channels = log.channels()
    try:
        recorder = log.metadata("recorder")
    except KeyError:
        recorder = None
    world = data.world
    report[LOG_KEY] = {
        "segments": _segments(log),
        "recorder": recorder,
        "log_time_s": None if span is None else [span[0] / 1e9, span[1] / 1e9],
        "messages": sum(counts.values()),
        "world": {"name": world.name, "width": world.width, "height": world.height,
                  "sectors": list(world.sectors), "walls": int(len(world.walls))},
        "topics": {t: {"messages": n, "encoding": channels.get(t, ("",))[0],
                       "schema": channels.get(t, ("", ""))[1]}
                   for t, n in sorted(counts.items())},
        "events": _events(data),
        "metadata": log.metadata_names(),
        "attachments": sorted(log.attachments()),
    }
    return report


def inspect_run(path: str | Path) -> dict[str, Any]:
    """`inspect_log` of the run at `path` (a `.mcap` file or a run directory).

    Raises:
        BrokenLogError: a segment is not a complete MCAP file (see `swarm log recover`).
    """
    return inspect_log(open_run(path))


def _kb(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e6 else f"{n / 1e3:.1f} kB"


def event_text(e: dict[str, Any]) -> str:
    """An event's text for people: the world's `end`/`stopped` carry JSON figures."""
    if e["source"] != "world" or e["kind"] not in ("end", "stopped"):
        return str(e["text"])
    try:
        end = json.loads(e["text"])
        ticks = int(end["ticks"])
    except (ValueError, KeyError, TypeError):
        return str(e["text"])
    n = f"{ticks} tick{'' if ticks == 1 else 's'}"
    said = (f"the run ended after {n}" if e["kind"] == "end"
            else f"the world stopped (interrupted) after {n}")
    parts = [f"{end.get('stalled_ticks', 0)} stalled ticks"]
    lost = end.get("lost") or {}
    parts.append("lost ticks " + ", ".join(f"robot {k}: {n}" for k, n in sorted(lost.items()))
                 if lost else "no robot lost a tick")
    rejected = sum((end.get("rejected") or {}).values())
    parts.append(f"{rejected} messages rejected")
    if end.get("stalls"):
        parts.append(f"{len(end['stalls'])} clock stalls over 0.5 s")
    if end.get("fault_holds"):
        parts.append(f"the clock held for {len(end['fault_holds'])} planned faults")
    if end.get("wall_s") is not None:
        parts.append(f"{float(end['wall_s']):.1f} s of wall time")
    return f"{said}: " + "; ".join(parts)


def report_text(report: dict[str, Any], width: int | None = None) -> str:
    """The report for people: what the run was, its topics, its events, its figures;
    event texts wrap at `width` columns [the terminal's]."""
    if width is None:
        width = shutil.get_terminal_size((100, 24)).columns
    lg = report[LOG_KEY]
    if lg.get("ros2_robots"):
        from swarm.runlog.ros2_run import robots_report_text

        return robots_report_text(report)
    cfg = report["config"]
    w = lg["world"]
    lines = [f"run {report['run_id'] or '(no id)'}"]
    for seg in lg["segments"]:
        lines.append(f"  file      {seg['path']} ({_kb(seg['bytes'])})")
    wall = report["wall_time_s"]
    span = lg["log_time_s"]
    lines += [
        f"  world     {w['name']}: {w['width']:g} x {w['height']:g} m, "
        f"{w['sectors'][0]} x {w['sectors'][1]} sectors, {w['walls']} walls",
        f"  robots    {cfg['robots']}, strategy {cfg['strategy']}, integration "
        f"{'on' if cfg['integration'] else 'off'} (fusion {cfg['fusion']}), radius "
        f"{cfg['radius']:g} m, seed {cfg['seed']}",
        f"  ticks     {report['iterations']} of {cfg['iterations']} (dt {cfg['dt']:g} s"
        + ("" if span is None else f", log time {span[0]:.1f}-{span[1]:.1f} s") + ")",
        f"  wall time {'unknown' if wall is None else f'{wall:.1f} s'}",
    ]
    rec = lg["recorder"]
    if rec is None:
        lines.append("  recorder  wrote no closing record (killed, or a recovered file)")
    elif not rec.get("ended", True):
        lines.append("  recorder  stopped before the world's end event")
    if lg["topics"] and all(Topics.is_raw(t) for t in lg["topics"]):
        lines.append("  views     none (recorded with --views none): `swarm log views "
                     f"{lg['segments'][0]['path']} -o views.mcap` adds the Foxglove topics")
    elif rec is not None and rec.get("views") in ("light", "full"):
        every = rec.get("view_every")
        lines.append(f"  views     {rec['views']}, a robot's grids "
                     + (f"every {every} ticks" if every else "at each snapshot"))
    settings = ", ".join(f"{k}={v}" for k, v in sorted(cfg.items())
                         if k not in ("robots", "strategy", "integration", "fusion", "radius",
                                      "seed", "iterations", "dt", "world"))
    lines += ["", "settings:", *textwrap.wrap(settings, 96, initial_indent="  ",
                                              subsequent_indent="  "), "",
              f"topics ({len(lg['topics'])}, {lg['messages']} messages):"]
    name_w = max((len(t) for t in lg["topics"]), default=0)
    for topic, info in lg["topics"].items():
        lines.append(f"  {topic:<{name_w}}  {info['messages']:>7}  {info['encoding']} "
                     f"{info['schema']}")
    ev = lg["events"]
    lines += ["", *textwrap.wrap(f"events ({ev['total']}): " + (", ".join(
        f"{k} {n}" for k, n in ev["by_kind"].items()) or "none"), width,
        subsequent_indent="    ", break_on_hyphens=False)]
    if ev["rejected_by_reason"]:
        lines.append("  rejected messages by reason: " + ", ".join(
            f"{r} {n}" for r, n in ev["rejected_by_reason"].items()))
    for k, counts in ev["per_robot"].items():
        lines.append(f"  robot {k}: " + ", ".join(f"{g} {n}" for g, n in sorted(counts.items())))
    quoted = ev["list"]
    for e in quoted[:LISTED_EVENTS]:
        head = f"  t={e['t']:<6} {e['kind']:<12} {e['source']:<9} "
        lines += textwrap.wrap(event_text(e), max(width, len(head) + 20), initial_indent=head,
                               subsequent_indent=" " * len(head), break_on_hyphens=False)
    if len(quoted) > LISTED_EVENTS:
        lines.append(f"  ... {len(quoted) - LISTED_EVENTS} more (see --json)")
    lines += ["", "figures:", table(report)]
    return "\n".join(lines)


def report_json(report: dict[str, Any]) -> str:
    return json.dumps(report, indent=1, sort_keys=True)


def recover_log(broken: str | Path, fixed: str | Path) -> str:
    """Salvage the complete messages of a killed writer's file into `fixed`; say what was kept.

    Raises:
        ValueError: `broken` is not an MCAP file at all, or `fixed` is the same file.
    """
    src, dst = Path(broken), Path(fixed)
    with open(src, "rb") as f:
        if f.read(8) != b"\x89MCAP0\r\n":
            raise ValueError(f"{src} is not an MCAP file (no MCAP magic at the start)")
    if dst.exists() and dst.resolve() == src.resolve():
        raise ValueError("write the recovered log to a new file (-o), not over the broken one")
    rep = recover(src, dst)
    lines = [f"kept {rep.kept} messages of {src} in {dst}", f"stopped: {rep.stopped_at}"]
    if rep.last_log_time_ns is not None:
        where = f"last message at log time {rep.last_log_time_ns / 1e9:.2f} s"
        try:
            dt = float(open_run(dst).metadata().get("dt", 0.0))
            if dt > 0:
                where += f" (tick {round(rep.last_log_time_ns / 1e9 / dt)})"
        except (KeyError, ValueError, TypeError):
            pass
        lines.append(where)
    return "\n".join(lines)

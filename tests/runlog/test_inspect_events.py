"""`swarm inspect` tells what happened: every event in full, the world's end in words, the
recorder's loss, the wall time; and an interrupted run's agents say so."""

from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest
from click.testing import CliRunner

from swarm.cli import cli
from swarm.runlog.inspection import LOG_KEY, inspect_run, report_text
from swarm.runlog.summary import comparable
from tests.conftest import ROOT, run_swarm, swarm_cmd

SHORT = ("--robots", "3", "--iterations", "120")


def _events_section(text: str) -> list[str]:
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if ln.startswith("events ("))
    end = lines.index("figures:", start)
    return lines[start:end]


def _check_report(out, summary: dict, width: int = 60) -> tuple[dict, list[str]]:
    """The report's figures equal summary.json's, wall time included; every event kind is
    listed and every event's words are there, wrapped within `width`."""
    report = inspect_run(out)
    assert report["wall_time_s"] is not None and report["wall_time_s"] > 0
    assert report["wall_time_s"] == summary["wall_time_s"]
    figures = {k: v for k, v in report.items() if k != LOG_KEY}
    assert comparable(figures) == comparable(summary)
    text = report_text(report, width=width)
    assert "wall time unknown" not in text
    section = _events_section(text)
    assert all(len(ln) <= width for ln in section), section
    first = next(i for i, ln in enumerate(section) if ln.startswith("  t="))
    header = " ".join(" ".join(section[:first]).split())
    listed = " ".join(section[first:])
    events = report[LOG_KEY]["events"]
    for kind, n in events["by_kind"].items():
        assert f"{kind} {n}" in header
        assert sum(ln.split()[1] == kind for ln in section if ln.startswith("  t=")) == n, kind
    for e in events["list"]:
        if e["kind"] not in ("end", "stopped"):
            assert " ".join(e["text"].split()) in " ".join(listed.split()), e["text"]
    assert "{" not in listed, "no raw JSON"
    return report, section


@pytest.mark.net
def test_inspect_lists_every_event_in_full_with_the_end_in_words(tmp_path):
    summary = run_swarm(tmp_path / "run", *SHORT)
    report, section = _check_report(tmp_path / "run", summary)
    assert set(report[LOG_KEY]["events"]["by_kind"]) == {"world-start", "start", "end"}
    assert "the run ended after 120 ticks" in " ".join(" ".join(section).split())
    wide = [ln for ln in _events_section(report_text(report, width=300)) if ln]
    assert len(wide) == 1 + len(report[LOG_KEY]["events"]["list"]), "one line each when wide"
    res = CliRunner().invoke(cli, ["inspect", "--json", str(tmp_path / "run")])
    assert json.loads(res.output)["wall_time_s"] == summary["wall_time_s"]


@pytest.mark.net
def test_a_killed_recorder_leaves_its_loss_in_the_log(tmp_path):
    summary = run_swarm(tmp_path / "run", *SHORT, "--kill", "recorder@60",
                        "--restart", "recorder@70")
    assert summary["iterations"] == 120
    report, section = _check_report(tmp_path / "run", summary)
    kinds = report[LOG_KEY]["events"]["by_kind"]
    assert kinds.get("recorder-lost") == 1 and kinds.get("recorder-back") == 1
    lost = next(e for e in report[LOG_KEY]["events"]["list"] if e["kind"] == "recorder-lost")
    assert 60 <= lost["t"] <= 70 and "the recorder was gone" in lost["text"]
    # the clock asks for the kill; the launcher restarts it once it has been down a moment,
    # and logs both, in order, once the recorder is back
    _check_fault_events(report, summary, "recorder", sources=("launcher", "launcher"))


def _check_fault_events(report: dict, summary: dict, target: str,
                        sources: tuple[str, str]) -> None:
    """The kill and the restart of `target` are `fault` events of `sources`, at the ticks
    the summary gives, though the recorder could log neither when it was put."""
    faults = [e for e in report[LOG_KEY]["events"]["list"] if e["kind"] == "fault"]
    injected = summary["faults"]["injected"]
    assert [(r["action"], r["target"]) for r in injected] == [("kill", target),
                                                               ("restart", target)]
    assert [(e["reason"], e["t"]) for e in faults] == [(r["action"], r["tick"])
                                                       for r in injected], faults
    assert [e["source"] for e in faults] == list(sources), faults
    assert all(f" {target} at tick" in e["text"] for e in faults), faults


@pytest.mark.net
def test_a_killed_router_leaves_its_kill_and_restart_in_the_log(tmp_path):
    # the world's clock carries both out, at their ticks, and logs them itself
    summary = run_swarm(tmp_path / "run", *SHORT, "--kill", "router@30", "--restart",
                        "router@40")
    report, _ = _check_report(tmp_path / "run", summary)
    _check_fault_events(report, summary, "router", sources=("world", "world"))


@pytest.mark.net
def test_ctrl_c_reads_as_an_interrupted_run_not_a_lost_world(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(swarm_cmd("run", "--robots", "3", "--iterations", "100000",
                                      "--realtime", "0.5", "--out", str(out), "--quiet"),
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 90  # ends a hung test only
        while not (out / "run.mcap").exists() or (out / "run.mcap").stat().st_size < 200_000:
            assert time.monotonic() < deadline and proc.poll() is None, "the run does not tick"
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    events = inspect_run(out)[LOG_KEY]["events"]["list"]
    assert not [e for e in events if e["kind"] == "world-lost"], events
    stopped = [e for e in events if e["kind"] == "stopped"]
    assert [e["source"] for e in stopped if e["source"] == "world"] == ["world"]
    assert all("interrupted" in e["text"] for e in stopped if e["source"] != "world")
    text = " ".join(report_text(inspect_run(out), width=100).split())
    assert "the world stopped (interrupted) after" in text

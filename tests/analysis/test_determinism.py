"""`swarm check determinism`: the comparison on made-up summaries (unit), and the real
command at small scale (two `swarm run`s, the second beside two CPU hogs)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from swarm.analysis.determinism import check_args, compare, first_difference
from swarm.runlog.summary import Event, table, timeouts
from tests.conftest import ROOT, swarm_cmd


def _summary(digests: dict[str, str], explored: float = 0.5, timeouts: int = 0) -> dict:
    return {"run_id": "x", "wall_time_s": 1.0, "iterations": 10,
            "robots": {k: {"map_digest": d, "explored_fraction": explored}
                       for k, d in digests.items()},
            "faults": {"timeouts": timeouts, "clock_stalls": [[1, 0.6]]}}


@pytest.mark.unit
def test_the_first_difference_is_a_map_digest_before_any_figure() -> None:
    a = _summary({"0": "aa", "1": "bb"}, explored=0.5)
    b = _summary({"0": "aa", "1": "bc"}, explored=0.6)
    out = compare(a, b)
    assert not out.same and out.difference == "map_digest.1: 'bb' against 'bc'"
    assert "not deterministic" in out.text()


@pytest.mark.unit
def test_wall_times_do_not_count_and_timeouts_are_reported() -> None:
    a = _summary({"0": "aa"})
    b = _summary({"0": "aa"})
    b["wall_time_s"], b["run_id"], b["faults"]["clock_stalls"] = 9.0, "y", []
    assert compare(a, b).same
    b["faults"]["timeouts"] = 2
    out = compare(a, b)
    assert out.difference == "faults.timeouts: 0 against 2"
    assert out.timeouts == (0, 2) and "a patience decided" in out.text()


@pytest.mark.unit
def test_first_difference_walks_lists_and_missing_keys() -> None:
    assert first_difference({"a": [1, 2]}, {"a": [1, 2]}) is None
    assert first_difference({"a": [1, 2]}, {"a": [1, 3]}) == "a[1]: 2 against 3"
    assert first_difference({"a": [1]}, {"a": [1, 2]}) == "a: 1 items against 2"
    assert first_difference({"a": 1}, {}) == "a: only in the first run"


@pytest.mark.unit
def test_flags_the_check_sets_are_refused() -> None:
    for flag in ("--out", "--out=x", "--quiet", "--overwrite"):
        with pytest.raises(ValueError, match=flag.split("=")[0]):
            check_args(["--robots", "3", flag])
    check_args(["--robots", "3", "--seed", "2"])


@pytest.mark.unit
def test_timeouts_count_the_patiences_that_decided_and_nothing_else() -> None:
    evs = [Event(t=3, kind="share-timeout", robot=1, source="robot/1", reason="", text="x"),
           Event(t=4, kind="late", robot=2, source="world", reason="", text="y"),
           Event(t=5, kind="recorder-lost", robot=-1, source="world", reason="",
                 text="the recorder is gone at tick 5"),
           Event(t=6, kind="death", robot=2, source="world", reason="", text="z")]
    assert timeouts(evs) == 2
    gave_up = Event(t=7, kind="recorder-lost", robot=-1, source="world", reason="timeout",
                    text="no recorder after 30 s; the run goes on unlogged")
    assert timeouts([*evs, gave_up]) == 3


@pytest.mark.net
def test_swarm_check_determinism_at_small_scale(tmp_path: Path) -> None:
    proc = subprocess.run(swarm_cmd("check", "determinism", "--dir", str(tmp_path),
                                    "--world", "empty", "--robots", "4", "--iterations", "120",
                                    "--seed", "2"),
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    assert proc.stdout.startswith("deterministic: the same 4 map digests"), proc.stdout
    alone = json.loads((tmp_path / "alone" / "summary.json").read_text())
    loaded = json.loads((tmp_path / "loaded" / "summary.json").read_text())
    assert [r["map_digest"] for r in alone["robots"].values()] == \
        [r["map_digest"] for r in loaded["robots"].values()]
    assert "not deterministic" not in table(alone)
    alone["faults"]["timeouts"] = 3  # what `swarm run` and `swarm inspect` print then
    assert "not deterministic: 3 timeouts" in table(alone)
    refused = subprocess.run(swarm_cmd("check", "determinism", "--robots", "2", "--out", "x"),
                             cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "--out" in refused.stderr
    bad = subprocess.run(swarm_cmd("check", "determinism", "--dir", str(tmp_path / "bad"),
                                   "--robots", "0"),
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--robots" in bad.stderr, bad.stderr  # swarm run's message

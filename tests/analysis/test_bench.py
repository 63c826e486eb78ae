"""`swarm bench` (swarm/analysis/bench/): the core timings, one tiny system run, the targets."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from swarm.analysis import bench
from swarm.cli import cli


@pytest.mark.net  # the round trip runs an echo process over zenoh
def test_core_bench_times_every_step():
    core = bench.core_bench(repeat=2, prep_iterations=120)
    assert len(core["items"]) == 17  # 11 steps, and encode and decode of 3 messages
    for name, v in core["items"].items():
        assert v["reps"] == 2, name
        assert 0 < v["median_us"] <= v["p90_us"] + 1e-9, name
    assert core["map"]["tiles"] > 0 and core["map"]["cells"] == core["map"]["tiles"] * 32 * 32
    assert core["derived"]["agent_tick_us"] > 0
    tr = core["transport"]
    assert tr["n"] == 100 and tr["size"] == 1024
    assert 0 < tr["median_us"] <= tr["p99_us"] <= tr["max_us"] and tr["cpu_us"] > 0
    text = bench.core_table(core)
    assert "laser update" in text and "merge_tiles" in text and "robot-ticks/s" in text
    assert "zenoh round trip to another process (1024 B, 100 times" in text


@pytest.mark.unit
def test_targets_judge_the_right_rows():
    def row(n, ticks=300, **kw):
        base = {"robots": n, "ticks": ticks, "ticks_per_s": None, "cpu_ratio": None,
                "share_kbit_s_per_robot": None, "agent_peak_rss_mb": None,
                "recorder_cpu_ms_per_tick": None, "harness": None}
        return base | kw

    rows = [row(1, agent_peak_rss_mb=60.0, cpu_ratio=9.0),
            row(5, cpu_ratio=1.79, agent_peak_rss_mb=80.0, share_kbit_s_per_robot=900.0),
            row(20, cpu_ratio=1.6, ticks_per_s=30.0, share_kbit_s_per_robot=240.0,
                recorder_cpu_ms_per_tick=10.0, agent_peak_rss_mb=99.0)]
    tgts = {t["key"]: t for t in bench.targets(rows)}
    assert [k for k, t in tgts.items() if t["verdict"] is not None] == [
        "cpu_ratio_5", "cpu_ratio_20", "recorder_cpu_20", "share_kbit_s_20"]
    assert tgts["cpu_ratio_5"]["verdict"] == "met" and tgts["cpu_ratio_5"]["value"] == 1.79
    assert tgts["cpu_ratio_20"]["verdict"] == "not met"  # 1.6 against 1.5
    assert tgts["recorder_cpu_20"]["verdict"] == "met"  # 10.0 ms: at most 10
    assert tgts["share_kbit_s_20"]["verdict"] == "met"
    # the 100-robot targets: not run, then judged on that row's figures
    assert {tgts[k]["where"] for k in ("harness_cpu_100", "ticks_per_s_100",
                                       "agent_rss_100")} == {"not run"}
    big = row(100, ticks_per_s=1.5, agent_peak_rss_mb=100.0, harness={"cpu_s": 99.5})
    tgts = {t["key"]: t for t in bench.targets([*rows, big])}
    assert tgts["harness_cpu_100"]["verdict"] == "met"
    assert tgts["ticks_per_s_100"]["verdict"] == "not met"
    assert tgts["agent_rss_100"]["verdict"] == "not met"  # under 100 MB, not at it
    # the harness's target is for 300 ticks: another run length is not judged
    tgts = {t["key"]: t for t in bench.targets([row(100, ticks=200, harness={"cpu_s": 50.0})])}
    assert tgts["harness_cpu_100"]["verdict"] is None
    assert tgts["harness_cpu_100"]["where"] == "needs 300 ticks, ran 200"
    text = bench.targets_table(bench.targets([row(3)]))
    assert "n/a" in text and "not run" in text and "250 kbit/s" in text
    assert "cpu_ratio (recorder counted) <= 1.8 at 5 robots" in text


@pytest.mark.unit
def test_judge_on_both_sides_of_a_limit():
    assert bench.judge(1.49, "<=", 1.5) == "met" and bench.judge(1.51, "<=", 1.5) == "not met"
    assert bench.judge(99.9, "<", 100) == "met" and bench.judge(100.0, "<", 100) == "not met"
    assert bench.judge(2.0, ">=", 2) == "met" and bench.judge(1.99, ">=", 2) == "not met"
    assert bench.judge(None, "<=", 1.5) is None


@pytest.mark.unit
def test_cpu_ratio_of_recorded_figures():
    # a 5-robot, 1000-tick `swarm bench` (docs/benchmarks.md): CPU per tick [ms] of each
    # process of the system run, and the harness's CPU [s] over its 1000 ticks
    r = bench.cpu_ratio(5, agent_ms=4.488787, world_ms=5.344296, recorder_ms=6.326326,
                        router_ms=0.322217, harness_cpu_s=14.142107, harness_ticks=1000)
    assert r["system_cpu_ms_per_tick"] == pytest.approx(34.436775, abs=1e-5)
    assert r["harness_cpu_ms_per_tick"] == pytest.approx(14.142107)
    assert round(r["cpu_ratio"], 3) == 2.435
    assert round(r["cpu_ratio_no_recorder"], 3) == 1.988
    missing = bench.cpu_ratio(5, 4.49, 5.34, None, 0.32, 14.14, 1000)
    assert missing["cpu_ratio"] is None and missing["harness_cpu_ms_per_tick"] == 14.14
    assert bench.cpu_ratio(5, 4.49, 5.34, 6.33, 0.32, None, 0)["cpu_ratio"] is None


@pytest.mark.net
@pytest.mark.timeout(120)
def test_system_run_measures_a_real_run(tmp_path, capsys):
    out = tmp_path / "figures.json"
    # 160 ticks: the merge ticks of the schedule (100 and 151) are among them
    code = bench.main(core=False, system=True, robots=(2,), iterations=160, out=tmp_path / "runs",
                      json_path=out, progress=False, timeout=90)
    assert code == 0
    result = json.loads(out.read_text())
    (r,) = result["system"]
    assert r["exit_code"] == 0 and r["ticks"] == 160
    assert r["ticks_per_s"] > 0 and r["s_per_1000_ticks"] > 0
    assert 20 < r["agent_peak_rss_mb"] < 2000 and r["world_peak_rss_mb"] > 20
    assert r["agent_cpu_ms_per_tick"] > 0 and r["cores_busy"] > 0
    # the harness ran the same settings: the same shares, and a ratio of the two runs' CPU
    h = r["harness"]
    assert h["ticks"] == 160 and h["cpu_s"] > 0 and h["bytes_sent"] == r["bytes_sent"]
    assert r["cpu_ratio"] == pytest.approx(r["system_cpu_ms_per_tick"]
                                           / r["harness_cpu_ms_per_tick"])
    assert r["cpu_ratio"] > 1
    # the share bit rate per robot, in simulated time at the bench's own dt, as in the summary
    summary = json.loads((tmp_path / "runs" / "robots-2" / "summary.json").read_text())
    assert r["dt"] == summary["config"]["dt"] == 0.1
    assert r["share_kbit_s_per_robot"] == pytest.approx(8 * r["bytes_sent"] / 2 / 16 / 1e3)
    assert summary["team"]["share_kbit_s_per_robot"] == pytest.approx(
        r["share_kbit_s_per_robot"])
    assert sum(v["share_kbit_s"] for v in summary["robots"].values()) == pytest.approx(
        2 * r["share_kbit_s_per_robot"])
    # the time split is a number when the processes report it, else None ("n/a")
    for key in ("world_step_ms_per_tick", "world_wait_ms_per_tick", "agent_work_ms_per_tick",
                "agent_wait_ms_per_tick"):
        assert r[key] is None or r[key] >= 0
    # the harness's merge ticks: their CPU is part of its CPU
    assert h["world"] == r["world"] == "rooms1"
    assert [t for t, _ in h["merge_tick_cpu_s"]] == [100, 151] and h["merge_ticks"] == 2
    assert 0 < h["merge_cpu_s"] <= h["cpu_s"]
    assert h["merge_cpu_share"] == pytest.approx(h["merge_cpu_s"] / h["cpu_s"])
    assert r["agent_peak_rss_mb_median"] <= r["agent_peak_rss_mb"]
    # every target is listed; none is judged on 2 robots, and the row says which are its own
    assert len(result["targets"]) == len(bench.TARGETS)
    assert {t["verdict"] for t in result["targets"]} == {None} and r["verdicts"] == {}
    printed = capsys.readouterr().out
    assert "ticks/s" in printed and "verdict" in printed
    # the story table's row is the measured figures
    (line,) = [ln for ln in printed.splitlines() if ln.startswith("2 ") and "rooms1" in ln]
    assert line.split() == [
        "2", "rooms1", "160", f"{r['ticks_per_s']:.2f}", f"{r['harness_cpu_ms_per_tick']:.2f}",
        f"{h['cpu_s']:.1f}", f"{100 * h['merge_cpu_share']:.0f}", "%", f"({h['merge_ticks']}",
        "ticks)", f"{r['cpu_ratio']:.2f}", f"{r['cpu_ratio_no_recorder']:.2f}",
        f"{r['recorder_cpu_ms_per_tick']:.2f}", f"{r['agent_peak_rss_mb_median']:.0f}", "/",
        f"{r['agent_peak_rss_mb']:.0f}"]
    # targets at 2 robots on either side of what was measured: one met, one not
    ratio = r["cpu_ratio"]
    table = (bench.Target("above", 2, "cpu_ratio", "<=", ratio + 0.01, "", "ratio"),
             bench.Target("below", 2, "cpu_ratio", "<=", ratio - 0.01, "", "ratio"))
    judged = bench.targets(result["system"], table)
    assert [t["verdict"] for t in judged] == ["met", "not met"]
    assert [t["value"] for t in judged] == [ratio, ratio]
    text = bench.targets_table(judged)
    assert text.count("not met") == 1 and f"{ratio:.2f}" in text


@pytest.mark.unit
def test_cli_refuses_bad_robot_counts():
    res = CliRunner().invoke(cli, ["bench", "--system", "--robots", "3,x"])
    assert res.exit_code == 2 and "--robots" in res.output

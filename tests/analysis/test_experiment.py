"""`swarm experiment`: suites of real runs, their statistics, the report beside the paper.

The net tests run every suite at a small scale (2 trials of 60 iterations, few robots),
sharing one cache of runs, so each distinct run happens once in the module; the statistics
are recomputed with scipy from trials.csv. The unit tests drive the runner with a fake run
function (retry, failure, resume) and check the plan and the paper's numbers.
"""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from swarm.analysis import experiment as ex
from swarm.analysis.paper import load_paper
from swarm.core.settings import Settings
from tests.conftest import ROOT, swarm_cmd

SMALL = ex.Scale(trials=2, iterations=60, robot_counts=(1, 2), radii=(4.0, 40.0),
                 radius_robots=2, map_robots=2, fig11_robots=2)
# integration starts at tick 100 by default: start it early so 60 ticks see some
EARLY = ["itbegin_threshold=20", "it_interval=10"]


# -- the plan and the paper's numbers (unit) --------------------------------------------------

@pytest.mark.unit
def test_plan_seeds_are_reproducible_and_paired():
    base = ex.base_settings(60)
    trials = ex.plan("integration", SMALL, base)
    assert trials == ex.plan("integration", SMALL, base)
    assert len(trials) == SMALL.trials * len(SMALL.robot_counts) * 2 * 2
    by_index: dict[int, set[int]] = {}
    for t in trials:
        by_index.setdefault(t.index, set()).add(t.settings.seed)
        assert t.settings.world == "rooms1" and t.settings.iterations == 60
    assert all(len(seeds) == 1 for seeds in by_index.values()), "one seed per trial number"
    assert len({next(iter(s)) for s in by_index.values()}) == SMALL.trials
    other = ex.plan("integration", SMALL, base.replace(seed=7))
    assert {t.settings.seed for t in other}.isdisjoint({t.settings.seed for t in trials})
    assert ex.trial_seed(0, 3) == ex.trial_seed(0, 3) != ex.trial_seed(0, 4)


@pytest.mark.unit
def test_plan_of_every_suite():
    base = ex.base_settings(60)
    strategy = ex.plan("strategy", SMALL, base)
    assert {(t.settings.world, t.settings.robots, t.settings.integration) for t in strategy} == \
        {("rooms2", 3, True)}
    assert {t.settings.strategy for t in strategy} == {"ias-ss", "uniform", "frontier"}
    watch = ex.plan("surveillance", SMALL, base)
    assert {(t.settings.world, t.settings.robots, t.settings.strategy) for t in watch} == \
        {("rooms1", 3, st) for st in ("ias-ss", "uniform", "frontier")}
    radius = ex.plan("radius", SMALL, base)
    assert sorted({t.settings.radius for t in radius}) == [4.0, 40.0]
    assert {t.settings.world for t in radius} == {"empty"}
    maps = ex.plan("maps", SMALL, base)
    assert len(maps) == 6 and {t.index for t in maps} == {0}
    everything = ex.plan("all", SMALL, base)
    assert len(everything) == len(strategy) + len(radius) + len(maps) + len(
        ex.plan("integration", SMALL, base))
    assert ex.plan("strategy", SMALL, base, world="rooms1")[0].settings.world == "rooms1"
    paper = ex.plan("integration", ex.Scale(), base)
    assert sorted({t.settings.robots for t in paper}) == [1, 2, 3, 4, 5]
    assert len(paper) == 10 * 5 * 2 * 2


@pytest.mark.unit
def test_suite_keys_cannot_be_set():
    with pytest.raises(ex.ExperimentError, match="--world"):
        ex.base_settings(60, ["world=rooms2"])
    with pytest.raises(ex.ExperimentError, match="robots"):
        ex.base_settings(60, ["robots=4"])
    with pytest.raises(ex.ExperimentError, match="no_such"):
        ex.base_settings(60, ["no_such=1"])
    assert ex.base_settings(60, ["delta=0.05"]).delta == 0.05
    with pytest.raises(ex.ExperimentError, match="unknown suite"):
        ex.plan("tables", SMALL, ex.base_settings(60))


@pytest.mark.unit
def test_paper_tables_are_complete_and_consistent():
    tables = load_paper()["tables"]
    assert sorted(tables, key=int) == [str(n) for n in range(2, 10)]
    assert tables["2"]["rows"]["ias-ss"] == {"mean": 0.96, "sd": 0.05}
    assert tables["2"]["rows"]["uniform"] == {"mean": 0.66, "sd": 0.19}
    assert tables["2"]["test"]["t"] == 4.58
    for num in ("3", "4", "6", "7"):
        rows = tables[num]["rows"]
        assert sorted(rows) == ["1", "2", "3", "4", "5"]
        assert all(len(cells) == int(n) for n, cells in rows.items())
    assert sorted(tables["9"]["rows"], key=float) == ["4", "8", "16", "24", "32", "40"]
    # the averages of Tables 5 and 8 are the means of Tables 3/4 and 6/7 (a check of the
    # transcription; the paper rounds loosely, hence the tolerance)
    for avg, yes, no in (("5", "3", "4"), ("8", "6", "7")):
        for n, row in tables[avg]["rows"].items():
            for label, source in (("yes", yes), ("no", no)):
                per_robot = np.mean([c[0] for c in tables[source]["rows"][n]])
                assert abs(row[label]["mean"] - per_robot) <= 0.03, (avg, n, label)
        assert tables[avg]["rows"]["1"]["t"] is None


# -- the runner with a fake run function (unit) ---------------------------------------------

def fake_summary(settings: Settings, run_id: str, value: float) -> dict:
    robots = {str(k): {"explored_fraction": value, "explored_mapped_fraction": value / 3 + k / 10,
                       "visited_fraction": value / 2, "mapped_area_fraction": 0.5,
                       "map_accuracy": 1.0, "integrations": 1, "bytes_sent": 10,
                       "stood_still": 2 * k} for k in range(settings.robots)}
    return {"run_id": run_id, "config": settings.to_dict(), "iterations": settings.iterations,
            "wall_time_s": 0.1, "robots": robots,
            "team": {"explored_fraction": value, "explored_mapped_fraction": value / 3,
                     "exploration_time": None, "surveillance_interval": 5},
            "curves": {k: [[10, value / 2], [20, value]] for k in robots}}


class FakeRuns:
    """A stand-in for `launcher.run`: counts calls, fails the ones `fail` picks."""

    def __init__(self, fail=lambda settings, call: False):
        self.calls: list[Settings] = []
        self.launches: list = []
        self.fail = fail

    def __call__(self, settings, launch):
        self.calls.append(settings)
        self.launches.append(launch)
        launch.out.mkdir(parents=True, exist_ok=True)
        (launch.out / "checkpoints").mkdir(exist_ok=True)
        if self.fail(settings, len([c for c in self.calls if c == settings])):
            return 1, None
        value = 0.3 + 0.4 * (settings.strategy == "ias-ss") + (settings.seed % 97) / 1000
        summary = fake_summary(settings, launch.run_id, value)
        (launch.out / "summary.json").write_text(json.dumps(summary))
        (launch.out / "team_curve.json").write_text(json.dumps([[10, value / 2], [20, value]]))
        return 0, summary


@pytest.mark.unit
def test_failed_trial_is_retried_once_then_reported_never_dropped(tmp_path):
    def fail(s, call):  # every uniform run fails its first attempt; trial 1's fails twice
        return s.strategy == "uniform" and (call == 1 or s.seed == ex.trial_seed(0, 1))

    runs = FakeRuns(fail)
    result = ex.run_experiment("strategy", scale=ex.Scale(trials=3, iterations=20),
                               out=tmp_path, run_fn=runs, progress=False, echo=lambda _: None)
    assert len(runs.calls) == 3 + 3 + 3 * 2  # IAS-SS, frontier once each, uniform twice
    rows = ex.read_csv(tmp_path / "trials.csv")
    assert len(rows) == 9, "every trial has a row"
    bad = [r for r in rows if r["status"] != "ok"]
    assert [(r["strategy"], r["trial"]) for r in bad] == [("uniform", 1)]
    assert bad[0]["attempts"] == 2 and "exit code 1" in bad[0]["error"]
    assert len(result.failed) == 1
    assert all(r["attempts"] == 2 for r in rows if r["strategy"] == "uniform")
    assert result.stats["strategy"]["table2"]["uniform"]["n"] == 2
    assert result.stats["strategy"]["table2"]["uniform"]["failed"] == 1
    report = result.report.read_text()
    assert "1 trial failed twice" in report and "uniform trial 1" in report
    kept = sorted(p.name for p in (tmp_path / "runs").iterdir() if ".failed-" in p.name)
    assert len(kept) == 4 and bad[0]["run_dir"].endswith(".failed-2"), "failed attempts kept"
    finished = [p for p in (tmp_path / "runs").iterdir() if ".failed-" not in p.name]
    assert len(finished) == 8 and not any((p / "checkpoints").exists() for p in finished)

    # resume: the finished runs are reused, only the failed one is tried again
    messages: list[str] = []
    again = ex.run_experiment("strategy", scale=ex.Scale(trials=3, iterations=20),
                              out=tmp_path, run_fn=FakeRuns(), progress=False,
                              echo=messages.append)
    assert again.reused == 8 and again.ran == 1 and not again.failed
    assert any("reusing 8 of 9 runs" in m for m in messages)
    assert "8 reused" in again.report.read_text()


@pytest.mark.unit
def test_surveillance_report_says_where_ias_ss_wins_and_loses(tmp_path):
    class Watch(FakeRuns):
        """IAS-SS explores 0.4 more; frontier's SI is 10 ticks shorter, its robots fall
        back to IAS-SS at tick 12; SE is never reached."""

        def __call__(self, settings, launch):
            code, summary = super().__call__(settings, launch)
            summary["team"]["surveillance_interval"] = 15 - 10 * (settings.strategy == "frontier")
            if settings.strategy == "frontier":
                for r in summary["robots"].values():
                    r["strategy"] = {"plans": 3, "fallback_ticks": 8, "fallback_at": 12}
            (launch.out / "summary.json").write_text(json.dumps(summary))
            return code, summary

    result = ex.run_experiment("surveillance", scale=ex.Scale(trials=3, iterations=20),
                               out=tmp_path, run_fn=Watch(), progress=False,
                               echo=lambda _: None)
    assert not result.failed and len(result.rows) == 9
    report = result.report.read_text()
    section = report.split("## Surveillance: SE and SI")[1]
    against = next(line for line in section.splitlines() if line.startswith("- Against frontier"))
    assert "IAS-SS wins on team explored fraction (union) at the end" in against
    assert "loses on SI (p = " in against and "neither is better on SE" in against
    against = next(line for line in section.splitlines() if line.startswith("- Against uniform"))
    assert "loses on no figure" in against and "neither is better on SE; SI" in against
    assert "9 of 9 frontier robots ran out of frontiers, on average at tick 12" in section
    assert "frontier's fallback: 40 %" in section
    assert "Not the suite's default scale (3 trials of 5000 iterations)" in report
    assert "## Claims" not in report


@pytest.mark.unit
def test_a_lone_robot_runs_once_for_both_integration_conditions(tmp_path):
    scale = ex.Scale(trials=2, iterations=20, robot_counts=(1, 2))
    trials = ex.plan("integration", scale, Settings())
    ones = [t for t in trials if t.settings.robots == 1]
    twos = [t for t in trials if t.settings.robots == 2]
    assert {t.settings.integration for t in ones} == {True, False}
    assert len({t.key for t in ones}) == 2 * 2  # per trial and strategy: one run
    assert len({t.key for t in twos}) == 2 * 2 * 2
    assert all(not t.run.integration for t in ones)
    runs = FakeRuns()
    result = ex.run_experiment("integration", scale=scale, out=tmp_path, run_fn=runs,
                               progress=False, echo=lambda _: None)
    assert len(runs.calls) == 4 + 8 and not result.failed
    rows = ex.read_csv(tmp_path / "trials.csv")
    assert len(rows) == len(trials) and all(r["status"] == "ok" for r in rows)
    assert {r["integration"] for r in rows if r["robots"] == 1} == {True, False}


@pytest.mark.unit
@pytest.mark.parametrize("views", ["none", "light", "full"])
def test_trials_run_without_checkpoints_and_views_as_asked(tmp_path, views):
    runs = FakeRuns()
    ex.run_experiment("strategy", scale=ex.Scale(trials=1, iterations=20), out=tmp_path,
                      run_fn=runs, progress=False, echo=lambda _: None, views=views)
    assert runs.launches and all(not la.checkpoints and la.views == views and la.timeout
                                 and not la.draw_maps for la in runs.launches)
    # without views the snapshots between keyframes carry the trace only (the figures read
    # nothing else); with views, or when --set says otherwise, every layer
    want = "all" if views != "none" else "trace"
    assert {s.snapshot_layers for s in runs.calls} == {want}
    again = FakeRuns()
    ex.run_experiment("strategy", scale=ex.Scale(trials=1, iterations=20),
                      out=tmp_path / "set", run_fn=again, progress=False, echo=lambda _: None,
                      views=views, overrides=["snapshot-layers=all"])
    assert {s.snapshot_layers for s in again.calls} == {"all"}


@pytest.mark.unit
def test_changed_settings_are_not_reused(tmp_path):
    scale = ex.Scale(trials=1, iterations=20)
    ex.run_experiment("strategy", scale=scale, out=tmp_path, run_fn=FakeRuns(),
                      progress=False, echo=lambda _: None)
    runs = FakeRuns()
    ex.run_experiment("strategy", scale=scale, overrides=["delta=0.05"], out=tmp_path,
                      run_fn=runs, progress=False, echo=lambda _: None)
    assert len(runs.calls) == 3 and all(s.delta == 0.05 for s in runs.calls)


@pytest.mark.unit
def test_the_explored_measure_picks_the_tables_column_and_shares_the_runs(tmp_path):
    """trials.csv has both measures whatever `explored_measure` says; it picks the one the
    tables read, the report says which, and both measures share one run."""
    scale = ex.Scale(trials=2, iterations=20)
    visited = ex.plan("strategy", scale, ex.base_settings(20))
    assert [t.key for t in visited] == [t.key for t in ex.plan(
        "strategy", scale, ex.base_settings(20, ["explored_measure=mapped"]))]
    runs = FakeRuns()
    result = ex.run_experiment("strategy", scale=scale, overrides=["explored_measure=mapped"],
                               out=tmp_path, run_fn=runs, progress=False, echo=lambda _: None)
    assert {s.explored_measure for s in runs.calls} == {"visited"}  # the run's default
    rows = ex.read_csv(tmp_path / "trials.csv")
    for r in rows:
        assert r["explored_measure"] == "mapped"
        assert r["robot_mean_explored"] == pytest.approx(r["r0_explored"])  # its meaning
        assert r["robot_mean_explored_mapped"] == pytest.approx(
            np.mean([r[f"r{k}_explored_mapped"] for k in range(3)]))
        assert r["team_explored_mapped"] == pytest.approx(r["team_explored"] / 3)
        assert [r[f"r{k}_stood_still"] for k in range(3)] == [0, 2, 4]
    assert ("Explored, in every table compared with the paper's: `mapped`, the sectors a "
            "robot's occupancy map represents (at least 0.5 of their true free cells known)"
            in result.report.read_text())
    ias = [r for r in rows if r["strategy"] == "ias-ss"]
    t2 = result.stats["strategy"]["table2"]
    assert result.stats["explored_measure"] == "mapped"
    assert t2["ias-ss"]["mean"] == pytest.approx(np.mean([r["robot_mean_explored_mapped"]
                                                          for r in ias]))
    assert t2["ias-ss"]["robots"][2]["mean"] == pytest.approx(
        np.mean([r["r2_explored_mapped"] for r in ias]))
    again = ex.analyse([{**r, "explored_measure": "visited"} for r in rows])
    assert again["explored_measure"] == "visited"
    assert again["strategy"]["table2"]["ias-ss"]["mean"] == pytest.approx(
        np.mean([r["robot_mean_explored"] for r in ias]))


@pytest.mark.unit
def test_parallel_jobs_run_every_trial_once(tmp_path):
    runs = FakeRuns()
    result = ex.run_experiment("radius", scale=ex.Scale(trials=2, iterations=20, radii=(4, 8, 16),
                                                        radius_robots=2),
                               out=tmp_path, jobs=3, run_fn=runs, progress=False,
                               echo=lambda _: None)
    assert len(runs.calls) == 6 == len({ex.settings_key(s) for s in runs.calls})
    assert result.ran == 6 and not result.failed


# -- real suites (net) ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def suites(tmp_path_factory):
    """suite -> ExperimentResult at the small scale; every suite's directory shares one
    cache of runs (OUT/runs is a link to it), so a run needed by two suites happens once."""
    root = tmp_path_factory.mktemp("experiment")
    cache = root / "runs-cache"
    cache.mkdir()
    done: dict[str, ex.ExperimentResult] = {}
    messages: dict[str, list[str]] = {}

    def get(suite: str) -> tuple[ex.ExperimentResult, list[str]]:
        if suite not in done:
            out = root / suite
            out.mkdir()
            (out / "runs").symlink_to(cache)
            messages[suite] = []
            done[suite] = ex.run_experiment(suite, scale=SMALL, overrides=EARLY, out=out,
                                            jobs=2, progress=False,
                                            echo=messages[suite].append)
        return done[suite], messages[suite]

    return get


def recompute_robot_mean(row: dict) -> float:
    return float(np.mean([row[f"r{k}_explored"] for k in range(row["robots"])]))


def images_exist(report: Path) -> list[str]:
    text = report.read_text()
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    for link in links:
        assert not link.startswith("/"), f"absolute image path {link}"
        assert (report.parent / link).is_file(), link
    return links


@pytest.mark.net
@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # scipy on near-equal samples
def test_strategy_suite(suites):
    result, _ = suites("strategy")
    assert not result.failed and result.ran == 6
    rows = ex.read_csv(result.out / "trials.csv")
    assert len(rows) == 6 and all(r["status"] == "ok" and r["iterations"] == 60 for r in rows)
    for r in rows:
        summary = json.loads((result.out / r["run_dir"] / "summary.json").read_text())
        assert summary["config"]["seed"] == r["seed"]
        assert r["robot_mean_explored"] == pytest.approx(recompute_robot_mean(r))
    ias = [recompute_robot_mean(r) for r in rows if r["strategy"] == "ias-ss"]
    uni = [recompute_robot_mean(r) for r in rows if r["strategy"] == "uniform"]
    t2 = json.loads((result.out / "stats.json").read_text())["stats"]["strategy"]["table2"]
    assert t2["ias-ss"]["mean"] == pytest.approx(np.mean(ias))
    assert t2["uniform"]["sd"] == pytest.approx(np.std(uni, ddof=1))
    want = stats.ttest_ind(ias, uni, equal_var=False)
    if np.isfinite(want.statistic):
        assert t2["test"]["t"] == pytest.approx(want.statistic)
        assert t2["test"]["p"] == pytest.approx(want.pvalue)
        assert t2["test"]["p_one"] == pytest.approx(
            stats.ttest_ind(ias, uni, equal_var=False, alternative="greater").pvalue)
    report = result.report.read_text()
    assert "## Table 2" in report and "## Claims" in report
    assert "IAS-SS explores more than uniform (Table 2): **" in report
    section = report.split("## Table 2")[1].split("\n## ")[0]
    assert "| IAS-SS | " + f"{t2['ias-ss']['mean']:.2f}" + " | " in section
    assert "| 0.96 | 0.05 |" in section and "| 0.66 | 0.19 |" in section  # the paper's
    assert "t = 4.58" in section
    links = images_exist(result.report)
    assert {"fig9_uniform.png", "fig10_ias-ss.png"} <= set(links)
    curves = json.loads((result.out / "stats.json").read_text())["stats"]["strategy"]["curves"]
    for st in ("ias-ss", "uniform"):
        assert curves[st]["n"] == 2 and set(curves[st]["lines"]) == {
            "robot 0", "robot 1", "robot 2", "team"}
        assert curves[st]["ticks"][-1] >= 50
        team, r0 = curves[st]["lines"]["team"]["mean"], curves[st]["lines"]["robot 0"]["mean"]
        assert all(t >= r - 1e-9 for t, r in zip(team, r0, strict=True)), "union >= one robot"
    assert "Not the paper's scale" in report
    # frontier on the same seeds: its row, the comparison, what its robots counted
    assert "| frontier | " in section and "curves_frontier.png" in links
    assert "- Against frontier on the same 2 seeds" in section
    assert all(r["fallback_robots"] is not None and 0 <= r["half_explored"] <= 1
               for r in rows if r["strategy"] == "frontier")
    for r in rows:
        if r["strategy"] == "frontier":
            summary = json.loads((result.out / r["run_dir"] / "summary.json").read_text())
            assert all(rob["strategy"]["plans"] >= 1 for rob in summary["robots"].values())


@pytest.mark.net
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_integration_suite(suites):
    result, _ = suites("integration")
    assert not result.failed
    rows = ex.read_csv(result.out / "trials.csv")
    assert len(rows) == 16
    st = json.loads((result.out / "stats.json").read_text())["stats"]["integration"]
    for strategy in ("ias-ss", "uniform"):
        # with one robot there is nobody to merge with: the same seed gives the same run
        one = {(r["integration"], r["trial"]): r["r0_explored"] for r in rows
               if r["strategy"] == strategy and r["robots"] == 1}
        assert one[(True, 0)] == one[(False, 0)] and one[(True, 1)] == one[(False, 1)]
        two = {(r["integration"], r["trial"]): recompute_robot_mean(r) for r in rows
               if r["strategy"] == strategy and r["robots"] == 2}
        yes, no = [two[(True, i)] for i in (0, 1)], [two[(False, i)] for i in (0, 1)]
        side = st["averages"][strategy]["2"]
        assert side["yes"]["mean"] == pytest.approx(np.mean(yes))
        assert side["no"]["sd"] == pytest.approx(np.std(no, ddof=1))
        want = stats.ttest_rel(yes, no)
        if np.isfinite(want.statistic) and yes != no:
            assert side["test"]["t"] == pytest.approx(want.statistic)
            assert side["test"]["p"] == pytest.approx(want.pvalue)
        cell = st["per_robot"][strategy]["yes"]["2"][1]
        r1 = [r["r1_explored"] for r in rows if r["strategy"] == strategy and r["robots"] == 2
              and r["integration"]]
        assert cell["mean"] == pytest.approx(np.mean(r1))
        x = [r["robots"] for r in rows if r["strategy"] == strategy and r["integration"]]
        y = [recompute_robot_mean(r) for r in rows if r["strategy"] == strategy
             and r["integration"]]
        tr = st["trend"][strategy]["yes"]
        assert tr["slope"] == pytest.approx(stats.linregress(x, y).slope)
    assert sum(r["r0_integrations"] for r in rows if r["integration"] and r["robots"] == 2) > 0
    assert all(r["r0_integrations"] == 0 for r in rows if not r["integration"])
    report = result.report.read_text()
    for num in ("3", "4", "5", "6", "7", "8"):
        assert f"### Table {num}:" in report, num
    table3 = report.split("### Table 3:")[1].split("### Table 4:")[0]
    assert "| 1 (paper) | 0.20 ± 0.05 | - |" in table3
    assert "| 2 (paper) | 0.24 ± 0.07 | 0.24 ± 0.07 |" in table3
    cell = st["per_robot"]["uniform"]["yes"]["2"][0]
    assert f"| 2 (ours) | {cell['mean']:.2f} ± {cell['sd']:.2f} |" in table3
    table8 = report.split("### Table 8:")[1]
    assert "| 0.62 | 0.09 |" in table8 and "7.94" in table8  # the paper's average and t
    for claim in ("under IAS-SS (Table 8): **", "with integration on (Tables 3 and 6): **"):
        assert claim in report
    assert "integration_coverage.png" in images_exist(result.report)


@pytest.mark.net
def test_radius_suite(suites):
    result, _ = suites("radius")
    assert not result.failed
    rows = ex.read_csv(result.out / "trials.csv")
    assert sorted({r["radius"] for r in rows}) == [4.0, 40.0] and len(rows) == 4
    st = json.loads((result.out / "stats.json").read_text())["stats"]["radius"]
    for rad in ("4", "40"):
        vals = [recompute_robot_mean(r) for r in rows if f"{r['radius']:g}" == rad]
        assert st[rad]["average"]["mean"] == pytest.approx(np.mean(vals))
    # everyone within 40 m of everyone in a 30 m x 20 m world: at least as many merges
    assert st["40"]["integrations"]["mean"] >= st["4"]["integrations"]["mean"]
    # both explored measures, from the summary of each run
    for r in rows:
        summary = json.loads((result.out / r["run_dir"] / "summary.json").read_text())
        assert r["team_explored_mapped"] == summary["team"]["explored_mapped_fraction"]
        for k in range(r["robots"]):
            fig = summary["robots"][str(k)]
            assert r[f"r{k}_explored_mapped"] == fig["explored_mapped_fraction"]
            assert r[f"r{k}_explored"] == fig["explored_fraction"]
            assert fig["explored_mapped_fraction"] > 0 and fig["explored_fraction"] > 0
            assert r[f"r{k}_stood_still"] == fig["stood_still"] == 0
    report = result.report.read_text()
    assert "## Table 9" in report
    assert "| 4 m (paper) | 0.92 ± 0.11 | 0.91 ± 0.11 |" in report
    assert "radius_coverage.png" in images_exist(result.report)


@pytest.mark.net
def test_maps_suite(suites):
    result, _ = suites("maps")
    assert not result.failed
    from swarm.runlog.reader import open_run

    logs = sorted((result.out / "runs").glob("*/run.mcap"))
    assert logs, "every trial keeps its log"
    for path in logs:  # trials log the wire channels, which is all the figures read
        assert all(t.startswith("/zenoh/") for t in open_run(path).topics()), path
    links = images_exist(result.report)
    assert {"fig5_maps.png", "fig7_trajectories_pheromone.png", "fig8_integrated_pheromone.png",
            "fig11_map_trajectory.png"} <= set(links)
    rows = ex.read_csv(result.out / "trials.csv")
    pairs = {r["condition"]: r for r in rows}
    for fig in ("fig5", "fig7-8", "fig11"):
        a, b = pairs[f"{fig}/local"], pairs[f"{fig}/integrated"]
        assert a["seed"] == b["seed"] and not a["integration"] and b["integration"]


@pytest.mark.net
def test_all_reuses_every_run_and_reports_every_table(suites):
    for name in ex.SUITES:
        suites(name)
    result, messages = suites("all")
    assert result.ran == 0 and result.reused > 0 and not result.failed
    assert any("reusing" in m for m in messages)
    report = result.report.read_text()
    for head in ("## Table 2", "### Table 3:", "### Table 4:", "### Table 5:", "### Table 6:",
                 "### Table 7:", "### Table 8:", "## Table 9", "## Figures 5, 7, 8 and 11",
                 "### Figures 9 and 10", "## Run", "## Why our figures may differ"):
        assert head in report, head
    assert report.count("**HOLDS**") + report.count("**DOES NOT HOLD**") + report.count(
        "**UNDECIDED**") >= 4
    assert f"{result.reused} reused" in report
    images_exist(result.report)


@pytest.mark.net
def test_cli_reuses_runs_and_writes_the_report(suites, tmp_path):
    result, _ = suites("radius")
    out = tmp_path / "cli"
    out.mkdir()
    (out / "runs").symlink_to((result.out / "runs").resolve())
    args = ["experiment", "radius", "--trials", "2", "--iterations", "60", "--radii", "4,40",
            "--radius-robots", "2", "--quiet", "--out", str(out)]
    for o in EARLY:
        args += ["--set", o]
    proc = subprocess.run(swarm_cmd(*args), capture_output=True, text=True, timeout=120,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "reusing 4 of 4 runs" in proc.stdout
    assert (out / "report.md").is_file() and (out / "trials.csv").is_file()
    bad = subprocess.run(swarm_cmd("experiment", "strategy", "--set", "robots=2", "--out",
                                   str(tmp_path / "x")), capture_output=True, text=True,
                         timeout=60, cwd=ROOT)
    assert bad.returncode == 2 and "robots" in bad.stderr

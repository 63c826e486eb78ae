"""`swarm experiment calibrate --plan`: a plan read and checked, run as it says, refused a
choice when it changed mid-run, the held-out check, every plan listed; and a suite resumed
from a trials.csv whose runs are gone."""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
from pathlib import Path

import pytest

from swarm.analysis.experiment import read_csv
from swarm.analysis.experiment import suite as ex
from swarm.analysis.experiment.calplan import load_plan
from swarm.analysis.experiment.plan import ExperimentError, Scale
from swarm.analysis.experiment.planned import run_plan
from swarm.core.world import load_world
from tests.analysis.test_calibrate import RESULTS
from tests.analysis.test_experiment import FakeRuns

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
PLAN = ROOT / "docs" / "results" / "calibrate" / "plan.toml"

SMALL = """name = "small"
trials = 2
iterations = 20
score = "tables"
rule = "claims-hold"
claims = ["strategy"]
printed = ["steering=jump", "turn_profile=jump"]
held_out = ["office-a"]
held_out_trials = 3

[[reading]]
name = "defaults"

[[reading]]
name = "dt=0.5"
set = { dt = 0.5 }

[[family]]
name = "Figure 4a"
suite = "integration"
worlds = ["rooms1", "rooms1-bare"]
"""


def test_the_committed_plan_covers_the_sources_readings_and_holds_out_two_worlds():
    plan = load_plan(PLAN)
    assert plan.trials == 10 and plan.rule == "claims-hold" and plan.score == "tables"
    sets = {s for r in plan.readings for s in r.sets}
    assert {"dt=0.5", "dt=5.4", "contact=stop"} <= sets
    worlds = {w for r in plan.readings for _, w in r.worlds}
    assert {"rooms1-bare", "rooms2-bare", "rooms2-left", "empty-spread", "rooms1-eight"} <= worlds
    assert {r.family for r in plan.readings} >= {"Figure 4a", "Figure 4b"}
    assert len(plan.held_out) >= 2 and not set(plan.held_out) & worlds, "held out: never scored"
    for w in plan.held_out:
        load_world(w)


@pytest.mark.parametrize("line, field", [
    ('score = "best"', "score"), ('rule = "any"', "rule"), ("trials = 2.5", "trials"),
    ('claims = ["nonsense"]', "claims"), ('held_out = ["nowhere"]', "nowhere"),
    ('colour = "red"', "colour"),
])
def test_a_bad_plan_is_refused_naming_the_field(tmp_path, line, field):
    key = line.split(" ")[0]
    text = "\n".join(x for x in SMALL.splitlines() if not x.startswith(f"{key} ="))
    path = tmp_path / "plan.toml"
    path.write_text(line + "\n" + text)
    with pytest.raises(ExperimentError, match=field):
        load_plan(path)


def test_a_bad_setting_names_its_reading(tmp_path):
    path = tmp_path / "plan.toml"
    path.write_text(SMALL.replace("dt = 0.5", "dt = -1"))
    with pytest.raises(ExperimentError, match="reading 2"):
        load_plan(path)


@pytest.fixture(scope="module")
def recorded():
    from swarm.analysis.experiment import analyse

    rows = read_csv(RESULTS)
    return analyse(rows), rows


def _fake_suites(recorded, calls):
    stats, rows = recorded

    def run(reading, trials, where):
        calls.append((reading.name, dict(reading.worlds), trials))
        out = copy.deepcopy(stats)
        if "dt=0.5" in reading.sets:  # nearer the paper on Table 2, the claim still holds
            for k in ("ias-ss", "uniform"):
                out["strategy"]["table2"][k]["mean"] += 0.2
        return out, rows

    return run


def test_a_plan_runs_its_readings_chooses_by_its_rule_and_lists_itself(tmp_path, recorded):
    path = tmp_path / "plan.toml"
    path.write_text(SMALL)
    calls: list = []
    held = []

    def held_out(reading, world, trials, where):
        held.append((reading.name, world, trials))
        return {i: 0.5 + 0.01 * i for i in range(trials)}  # the same for both: not less

    result = run_plan(load_plan(path), out=tmp_path / "out", run_suites=_fake_suites(
        recorded, calls), held_out=held_out, echo=lambda _: None)
    assert [c[0] for c in calls] == ["defaults", "dt=0.5", "Figure 4a: rooms1",
                                     "Figure 4a: rooms1-bare"]
    assert calls[3][1] == {"integration": "rooms1-bare"} and calls[0][2] == 2
    assert result["chosen"] == "dt=0.5" and result["choice_written"]
    assert held == [("dt=0.5", "office-a", 3), ("printed", "office-a", 3)]
    report = (tmp_path / "out" / "report.md").read_text()
    assert "Plan `small`" in report and "NOT committed" in report  # tmp_path is not in git
    assert "## Layout families" in report and "## Held-out worlds" in report
    plans = json.loads((tmp_path / "out" / "plans.json").read_text())
    assert [p["name"] for p in plans] == ["small"]
    # a changed rule is a new plan: both are listed
    path.write_text(SMALL.replace('name = "small"', 'name = "small-2"')
                    .replace("claims-hold", "effects-point"))
    run_plan(load_plan(path), out=tmp_path / "out", run_suites=_fake_suites(recorded, []),
             held_out=held_out, echo=lambda _: None)
    plans = json.loads((tmp_path / "out" / "plans.json").read_text())
    assert [(p["name"], p["rule"]) for p in plans] == [("small", "claims-hold"),
                                                      ("small-2", "effects-point")]
    assert "`small`" in (tmp_path / "out" / "report.md").read_text()


def test_a_candidate_that_explores_less_on_a_held_out_world_is_not_chosen(tmp_path, recorded):
    path = tmp_path / "plan.toml"
    path.write_text(SMALL)

    def held_out(reading, world, trials, where):
        less = 0.2 if reading.name == "dt=0.5" else 0.0
        return {i: 0.5 + 0.01 * i - less for i in range(trials)}

    result = run_plan(load_plan(path), out=tmp_path / "out", run_suites=_fake_suites(
        recorded, []), held_out=held_out, echo=lambda _: None)
    assert result["excluded_by_held_out"] == ["dt=0.5"] and result["chosen"] == "defaults"
    assert result["held_out"][0]["worlds"]["office-a"]["less"] is True


def test_a_tables_plan_says_reading_by_reading_what_keeps_it_from_the_target(tmp_path,
                                                                            recorded):
    path = tmp_path / "plan.toml"
    path.write_text(SMALL)
    result = run_plan(load_plan(path), out=tmp_path / "out", run_suites=_fake_suites(
        recorded, []), held_out=lambda *a: {0: 0.5, 1: 0.6, 2: 0.7}, echo=lambda _: None)
    report = (tmp_path / "out" / "report.md").read_text()
    section = report.split("### The target")[1].split("\n## ")[0]
    for name, r in result["readings"].items():
        gaps = {t: v["gap"] for t, v in r["per_table"].items()}
        mean = sum(gaps.values()) / len(gaps)
        row = next(x for x in section.splitlines() if x.startswith(f"| `{name}`"))
        assert f"| {mean:.3f} |" in row
        worst = max(gaps, key=lambda t: gaps[t])
        need = 0.06 * 8 - (sum(gaps.values()) - gaps[worst])
        if mean > 0.06 and need >= 0:
            assert f"only if Table {worst} came to {need:.3f}" in row
        assert ("reaches it" in row) == (mean <= 0.06)
        for t, g in gaps.items():
            assert (f"{t} ({g:.3f})" in row.split("|")[3]) == (g > 0.06)


def test_a_plan_changed_during_the_run_gets_no_choice(tmp_path, recorded):
    path = tmp_path / "plan.toml"
    path.write_text(SMALL)
    plan = load_plan(path)
    inner = _fake_suites(recorded, [])

    def editing(reading, trials, where):
        path.write_text(SMALL.replace("claims-hold", "effects-point"))
        return inner(reading, trials, where)

    with pytest.raises(ExperimentError, match="changed after the run began"):
        run_plan(plan, out=tmp_path / "out", run_suites=editing,
                 held_out=lambda *a: {0: 0.5, 1: 0.6, 2: 0.7}, echo=lambda _: None)
    saved = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert saved["choice_written"] is False
    assert "No choice written" in (tmp_path / "out" / "report.md").read_text()


def test_a_committed_plan_is_named_by_its_commit(tmp_path):
    git = shutil.which("git")
    if git is None:
        pytest.skip("git is not installed")
    env = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@example.org",
           "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@example.org", "HOME": str(tmp_path)}
    path = tmp_path / "plan.toml"
    path.write_text(SMALL)
    for args in (["init", "-q"], ["add", "plan.toml"], ["commit", "-qm", "plan"]):
        subprocess.run([git, *args], cwd=tmp_path, check=True, env=env)
    sha = subprocess.run([git, "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert load_plan(path).commit == sha
    path.write_text(SMALL + "\n# edited\n")
    assert load_plan(path).commit is None, "an uncommitted edit is not the committed plan"


def test_a_suite_resumes_from_a_trials_csv_whose_runs_are_gone(tmp_path):
    scale = Scale(trials=2, iterations=20)
    first = FakeRuns()
    ex.run_experiment("strategy", scale=scale, out=tmp_path, run_fn=first, progress=False,
                      echo=lambda _: None)
    assert len(first.calls) == 6
    shutil.rmtree(tmp_path / "runs")  # as committed: trials.csv without its runs
    done = read_csv(tmp_path / "trials.csv")
    again = FakeRuns()
    res = ex.run_experiment("strategy", scale=Scale(trials=3, iterations=20), out=tmp_path,
                            run_fn=again, progress=False, echo=lambda _: None, done=done)
    assert len(again.calls) == 3 and {s.seed for s in again.calls} <= {
        r["seed"] for r in res.rows if r["trial"] == 2}, "only the new trial runs"
    rows = read_csv(tmp_path / "trials.csv")
    assert len(rows) == 9 and all(r["reused"] for r in rows if r["trial"] < 2)
    old = {(r["strategy"], r["trial"]): r["robot_mean_explored"] for r in done}
    assert all(r["robot_mean_explored"] == old[(r["strategy"], r["trial"])]
               for r in rows if r["trial"] < 2)


def test_a_resumed_lone_robot_keeps_each_trials_integration_column(tmp_path):
    # one robot with and without integration is one run: its reused row must still say
    # which condition it stands for, or the resumed tables lose their one-robot cells
    scale = Scale(trials=2, iterations=20, robot_counts=(1, 2))
    ex.run_experiment("integration", scale=scale, out=tmp_path, run_fn=FakeRuns(),
                      progress=False, echo=lambda _: None)
    first = read_csv(tmp_path / "trials.csv")
    shutil.rmtree(tmp_path / "runs")
    again = FakeRuns()
    ex.run_experiment("integration", scale=scale, out=tmp_path, run_fn=again, progress=False,
                      echo=lambda _: None, done=first)
    assert again.calls == [], "every trial is taken from the earlier trials.csv"
    rows = read_csv(tmp_path / "trials.csv")
    key = ("condition", "trial", "integration", "robot_mean_explored")
    assert [tuple(r[k] for k in key) for r in rows] == [tuple(r[k] for k in key)
                                                        for r in first]
    lone = [r for r in rows if r["robots"] == 1]
    assert {r["integration"] for r in lone} == {True, False}
    stats = json.loads((tmp_path / "stats.json").read_text())["stats"]
    assert stats == json.loads(json.dumps(ex.analyse(first))), "the same tables as the first call"


def test_a_reading_takes_a_suite_it_shares_from_another_readings_trials_csv(tmp_path,
                                                                          monkeypatch):
    # readings that change one suite's world run the others as the defaults do: those
    # trials come from the defaults' committed trials.csv, not from runs made again
    from swarm.analysis.experiment import calibrate as cal

    runs = FakeRuns()
    real = cal.run_experiment
    monkeypatch.setattr(cal, "run_experiment",
                        lambda *a, **k: real(*a, **k, run_fn=runs))
    suites = cal._suite_runner(20, 1, False, lambda _: None)
    suites(cal.Reading("defaults", ()), 1, tmp_path / "defaults")
    assert {s.world for s in runs.calls} == {"rooms2", "rooms1", "empty"}
    shutil.rmtree(tmp_path / "runs")  # as committed: the trials.csv files without runs
    runs.calls.clear()
    stats, rows = suites(cal.Reading("bare", (), (("strategy", "rooms2-bare"),)), 1,
                         tmp_path / "bare")
    assert runs.calls and {s.world for s in runs.calls} == {"rooms2-bare"}
    ours = {(r["suite"], r["condition"], r["trial"]): r["robot_mean_explored"] for r in rows
            if r["suite"] != "strategy"}
    theirs = {(r["suite"], r["condition"], r["trial"]): r["robot_mean_explored"]
              for suite in ("integration", "radius")
              for r in read_csv(tmp_path / "defaults" / suite / "trials.csv")}
    assert ours == theirs


def test_cli_refuses_a_bad_plan_with_exit_2_naming_the_field(tmp_path):
    from click.testing import CliRunner

    from swarm.cli.main import cli

    path = tmp_path / "plan.toml"
    path.write_text(SMALL.replace('rule = "claims-hold"', 'rule = "whatever"'))
    res = CliRunner().invoke(cli, ["experiment", "calibrate", "--plan", str(path), "--out",
                                   str(tmp_path / "out")])
    assert res.exit_code == 2 and "field 'rule'" in res.output
    res = CliRunner().invoke(cli, ["experiment", "strategy", "--plan", str(path)])
    assert res.exit_code == 2 and "--plan is calibrate's" in res.output


def test_a_plans_report_gives_trial_bootstrap_errors_saturation_and_the_earlier_rule(
        tmp_path, recorded):
    from swarm.analysis.experiment.calibrate import add_trial_records
    from swarm.analysis.report.record import gap_record

    path = tmp_path / "cal" / "plan.toml"
    path.parent.mkdir()
    path.write_text(SMALL)
    out = tmp_path / "cal" / "out"
    for slug in ("defaults", "dt=0.5", "Figure4a_rooms1", "Figure4a_rooms1-bare"):
        (out / slug / "all").mkdir(parents=True)
        shutil.copy(RESULTS, out / slug / "all" / "trials.csv")
    # the unplanned calibration beside OUT, whose pick the plan's defaults hold
    shutil.copy(ROOT / "docs" / "results" / "calibrate" / "calibration.json",
                tmp_path / "cal" / "calibration.json")
    result = run_plan(load_plan(path), out=out, run_suites=_fake_suites(recorded, []),
                      held_out=lambda *a: {0: 0.5, 1: 0.6, 2: 0.7}, echo=lambda _: None)
    want = gap_record(read_csv(RESULTS))["figures"]
    got = result["readings"]["defaults"]["bootstrap"]
    assert got["cells"]["se"] == want["cells"]["se"] and got["tables"] == want["tables"]
    report = (out / "report.md").read_text()
    row = next(x for x in report.splitlines() if x.startswith("| defaults |"))
    assert f"± {want['cells']['se']:.3f}" in row and f"± {want['tables']['se']:.3f}" in row
    assert "bootstrap draws of whole trials" in report
    assert "With the bootstrap's errors in the tie, the rule picks" in report
    # every reading here has the same radius suite: one row, saturated from 24 m on
    table9 = report.split("## Table 9: merges and identical runs by radius")[1]
    assert "| 72.0 (10/10) | 72.0 (10/10) | 72.0 (10/10) | 34 of 60 |" in table9
    assert "`defaults`, `dt=0.5`" in table9
    # the defaults' own history: the rule that changed, and what it lost
    assert "commit dcfc792 replaced `claims-hold`" in report
    assert "Table 8 (integration ias-ss) and Tables 3 and 6 (growth)" in report
    rebuilt = add_trial_records(out, json.loads((out / "calibration.json").read_text()))
    assert rebuilt["readings"]["dt=0.5"]["saturation"] == result["readings"]["dt=0.5"][
        "saturation"]
    assert "Where Table 9's decay holds here" not in report  # it holds nowhere here
    # a decay that holds where 24-40 m are one run is called a step, not the paper's fall
    from swarm.analysis.report.calibration_report import write_calibration_report

    rebuilt["readings"]["dt=0.5"]["claims"]["radius decay"] = True
    text = write_calibration_report(out, rebuilt).read_text()
    assert "Where Table 9's decay holds here (`dt=0.5`), the radii from 24 m on are one run" \
        in text

"""`swarm experiment calibrate`: cells, gaps, claims, the choice of one reading, the stages."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from swarm.analysis.experiment import analyse, read_csv
from swarm.analysis.experiment import calibrate as cal
from swarm.analysis.experiment.plan import ExperimentError
from swarm.analysis.paper import load_paper
from swarm.analysis.report import calibration as cb

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results" / "all" / "trials.csv"


@pytest.fixture(scope="module")
def recorded():
    rows = [r for r in read_csv(RESULTS) if r["suite"] in cal.SUITES]
    return analyse(rows), rows


def test_cells_cover_every_table_of_the_paper(recorded):
    stats, _ = recorded
    cs = cb.cells(stats, load_paper())
    per = {t: sum(1 for c in cs if c.table == t) for t in cb.TABLES}
    # Table 2: two strategies; 3, 4, 6, 7: 1+2+3+4+5 robots; 5, 8: 1 + 4 x (with, without);
    # 9: six radii x five robots
    assert per == {"2": 2, "3": 15, "4": 15, "5": 9, "6": 15, "7": 15, "8": 9, "9": 30}


def test_gap_is_the_mean_absolute_difference_with_its_standard_error(recorded):
    stats, rows = recorded
    s = cb.score(stats, rows, load_paper())
    t2 = stats["strategy"]["table2"]
    expect = (abs(t2["ias-ss"]["mean"] - 0.96) + abs(t2["uniform"]["mean"] - 0.66)) / 2
    assert s.per_table["2"][0] == pytest.approx(expect)
    se = (t2["ias-ss"]["sd"] ** 2 / t2["ias-ss"]["n"] + t2["uniform"]["sd"] ** 2
          / t2["uniform"]["n"]) ** 0.5 / 2
    assert s.per_table["2"][1] == pytest.approx(se)
    assert 0 < s.gap < 1 and 0 < s.se < s.gap
    assert s.cells == 110


def test_claims_of_the_recorded_results(recorded):
    stats, rows = recorded
    claims = cb.claims(stats, rows)
    # docs/results/all: every claim holds but the decay beyond 24 m
    assert claims == {"strategy": True, "integration ias-ss": True,
                      "integration uniform": True, "growth": True, "radius decay": False}


def _radius_rows(means: dict[float, list[float]]) -> list[dict]:
    return [{"suite": "radius", "status": "ok", "radius": r, "robot_mean_explored": v}
            for r, vs in means.items() for v in vs]


def test_radius_decay_needs_an_early_peak_and_a_significant_fall():
    ok, _ = cb.radius_decay(_radius_rows({8.0: [0.9, 0.92, 0.91], 16.0: [0.97, 0.98, 0.99],
                                          40.0: [0.8, 0.82, 0.79]}))
    assert ok is True
    late, text = cb.radius_decay(_radius_rows({8.0: [0.9, 0.91], 40.0: [0.95, 0.96]}))
    assert late is False and "40 m" in text
    flat, _ = cb.radius_decay(_radius_rows({16.0: [0.9, 0.7, 0.95], 40.0: [0.85, 0.95, 0.7]}))
    assert flat is False


def test_radius_decay_reads_the_explored_measure_of_the_rows():
    """Rows compared as mapped sectors (`explored_measure=mapped`) decay or not by their
    `explored_mapped` column."""
    visited = _radius_rows({16.0: [0.6, 0.61, 0.62], 40.0: [0.7, 0.71, 0.72]})
    mapped = {16.0: [0.97, 0.98, 0.99], 40.0: [0.8, 0.82, 0.79]}
    rows = [{**r, "robots": 0, "explored_measure": "mapped",
             "robot_mean_explored_mapped": mapped[r["radius"]][i % 3]}
            for i, r in enumerate(visited)]
    assert cb.radius_decay(visited)[0] is False
    assert cb.radius_decay(rows)[0] is True


def _score(gap: float, se: float, **claims: bool) -> cb.Score:
    c = dict.fromkeys(cb.CLAIMS, True) | {k.replace("_", " "): v for k, v in claims.items()}
    return cb.Score(gap, se, {t: (gap, se) for t in cb.TABLES}, c, 100)


def test_choose_keeps_today_within_two_standard_errors():
    scores = {"today": _score(0.10, 0.01), "a": _score(0.08, 0.01)}
    assert cb.choose(scores, {"today": 0, "a": 1}, "today")[0] == "today"
    scores["a"] = _score(0.05, 0.01)
    assert cb.choose(scores, {"today": 0, "a": 1}, "today")[0] == "a"


def test_the_screen_leaves_out_the_choices_that_are_the_defaults():
    from swarm.core.settings import Settings

    printed = Settings(steering="jump", turn_profile="jump")
    names = [r.name for r in cal.single_choices(printed)]
    assert names == [r.name for r in map(cal.reading_of, cal.SINGLE_CHOICES)
                     if r.sets != ("steering=jump", "turn_profile=jump")]
    assert len(cal.single_choices()) == len(cal.SINGLE_CHOICES) - 1
    moved = Settings(steering="rate", turn_profile="arc", dt=0.15)
    names = [r.name for r in cal.single_choices(moved)]
    assert "steering=jump,turn_profile=jump" in names
    assert "steering=rate,turn_profile=arc" not in names and "dt=0.15" not in names


def test_a_claim_short_of_significance_is_kept_when_its_effect_points_the_papers_way():
    base = _score(0.20, 0.01)
    weak = _score(0.05, 0.01, growth=False)
    turned = _score(0.04, 0.01, growth=False)
    weak.directions.update(dict.fromkeys(cb.CLAIMS, True))
    turned.directions.update(dict.fromkeys(cb.CLAIMS, True) | {"growth": False})
    scores = {"today": base, "weak": weak, "turned": turned}
    assert cb.choose(scores, {"today": 0, "weak": 1, "turned": 1}, "today")[0] == "weak"


def test_directions_of_the_recorded_results(recorded):
    stats, rows = recorded
    d = cb.directions(stats, rows)
    # the four claims of docs/results/all hold, so their effects point the paper's way
    assert all(d[c] for c in ("strategy", "integration ias-ss", "integration uniform",
                              "growth"))
    stats = copy.deepcopy(stats)
    it = stats["integration"]["averages"]["uniform"]["3"]
    it["yes"]["mean"], it["no"]["mean"] = it["no"]["mean"], it["yes"]["mean"]
    assert cb.directions(stats, rows)["integration uniform"] is False


def test_choose_prefers_fewer_changes_among_equals_and_never_loses_a_claim():
    scores = {"today": _score(0.20, 0.01), "one": _score(0.09, 0.01),
              "three": _score(0.08, 0.01), "best": _score(0.01, 0.005, growth=False)}
    pick, why = cb.choose(scores, {"today": 0, "one": 1, "three": 3, "best": 2}, "today")
    assert pick == "one" and "fewer changes" in why


def test_readings_from_text_and_toml(tmp_path):
    rs = cal.parse_readings("dt=0.15; steering=rate, turn_profile=arc")
    assert [r.sets for r in rs] == [("dt=0.15",), ("steering=rate", "turn_profile=arc")]
    assert rs[1].name == "steering=rate,turn_profile=arc"
    f = tmp_path / "r.toml"
    f.write_text('[[reading]]\nname = "B"\nset = { read_point = "margin", read_margin = 0.6 }\n'
                 '[[reading]]\nset = { dt = 0.25 }\n')
    rs = cal.parse_readings(str(f))
    assert [(r.name, r.sets) for r in rs] == [
        ("B", ("read_margin=0.6", "read_point=margin")), ("dt=0.25", ("dt=0.25",))]
    for bad, word in (("dt=fast", "dt"), ("nosuch=1", "nosuch"), ("dt=0.1,dt=0.2", "twice")):
        with pytest.raises(ExperimentError, match=word):
            cal.parse_readings(bad)


def test_combinations_are_greedy_unions_one_value_per_setting():
    ranked = [cal.reading_of(s) for s in (["dt=0.15"], ["read_point=margin"], ["dt=0.25"],
                                          ["choice=argmax"])]
    combos = cal.combinations(ranked, 5)
    assert [c.sets for c in combos] == [("dt=0.15", "read_point=margin"),
                                        ("choice=argmax", "dt=0.15", "read_point=margin")]


def test_calibrate_screens_then_runs_the_best_and_writes_the_report(tmp_path, recorded):
    stats, rows = recorded
    calls: list[tuple[str, int]] = []

    def lifted(node, by):
        if isinstance(node, dict):
            return {k: (v + by if k == "mean" and isinstance(v, float) else lifted(v, by))
                    for k, v in node.items()}
        return [lifted(v, by) for v in node] if isinstance(node, list) else node

    def fake(reading, trials, where):
        calls.append((reading.name, trials))
        # every mean 0.3 below the recorded one, so below the paper's: dt=0.15 and argmax
        # each close part of the gap
        by = 0.05 * ("dt=0.15" in reading.sets) + 0.03 * ("choice=argmax" in reading.sets)
        return lifted(copy.deepcopy(stats), by - 0.3), rows

    result = cal.calibrate(out=tmp_path, trials=4, screen_trials=2, run_suites=fake,
                           echo=lambda _: None)
    screen = [n for n, t in calls if t == 2]
    final = [n for n, t in calls if t == 4]
    assert screen[0] == "today" and len(screen) == 1 + len(cal.single_choices())
    assert final == ["today", "dt=0.15", "choice=argmax,dt=0.15"]
    assert result["chosen"] == "choice=argmax,dt=0.15"
    saved = json.loads((tmp_path / "calibration.json").read_text())
    assert saved["chosen"] == result["chosen"] and set(saved["screen"]) == set(screen)
    report = (tmp_path / "report.md").read_text()
    assert "## Chosen reading: `choice=argmax,dt=0.15`" in report
    assert "closer on Tables 2" in report
    assert "`today` is the defaults of the call: `choice=draw`, `dt=0.1`" in report
    assert (tmp_path / "gaps.png").stat().st_size > 10_000
    # a fresh calibration without a plan says so, and claims no rule change of its own
    assert "No plan was committed before this calibration ran: its rule is" in report
    assert "dcfc792" not in report


def test_cli_refuses_bad_readings_and_set(tmp_path):
    from swarm.cli import cli

    r = CliRunner().invoke(cli, ["experiment", "calibrate", "--readings", "gamma=lots",
                                 "--out", str(tmp_path)])
    assert r.exit_code == 2 and "gamma" in r.output
    r = CliRunner().invoke(cli, ["experiment", "calibrate", "--set", "dt=0.2",
                                 "--out", str(tmp_path)])
    assert r.exit_code == 2 and "--readings" in r.output
    r = CliRunner().invoke(cli, ["experiment", "strategy", "--readings", "dt=0.2",
                                 "--out", str(tmp_path)])
    assert r.exit_code == 2 and "calibrate" in r.output


def test_the_suite_runner_shares_one_run_cache_across_readings(tmp_path, monkeypatch):
    """Every reading's suite directories keep their runs in OUT/runs, so a reading that
    changes only what the tables read (`explored_measure`) reruns nothing."""
    import types

    from swarm.analysis.experiment.table import write_csv

    seen: list[Path] = []

    def fake(suite, *, out, **_):
        seen.append(out)
        assert (out / "runs").is_symlink() and (out / "runs").resolve() == \
            (tmp_path / "runs").resolve()
        write_csv([], out / "trials.csv")
        return types.SimpleNamespace(failed=[], stats={suite: {}})

    monkeypatch.setattr(cal, "run_experiment", fake)
    run = cal._suite_runner(20, 1, False, lambda _: None)
    for r in (cal.BASELINE, cal.reading_of(["explored_measure=mapped"])):
        stats, rows = run(r, 1, tmp_path / r.slug)
        assert set(stats) == set(cal.SUITES) and rows == []
    assert len(seen) == 2 * len(cal.SUITES)
    run(cal.BASELINE, 2, tmp_path / cal.BASELINE.slug)  # again: the links are kept

"""The committed record: the gaps and their trial-bootstrap errors, recomputed from
docs/results/all/trials.csv with a few lines of this test's own, are the ones in the report
and the README."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest

from swarm.analysis.paper import load_paper

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[2]
ALL = ROOT / "docs" / "results" / "all"


def _cells(path: Path = ALL / "trials.csv") -> list[tuple[str, float, dict[int, float]]]:
    """(table, paper mean, {trial: our value}) for every cell of Tables 2-9."""
    t = load_paper()["tables"]  # the paper's printed numbers only
    rows = [r for r in csv.DictReader(open(path)) if r["status"] == "ok"]

    def vals(col: str, **m: str) -> dict[int, float]:
        return {int(r["trial"]): float(r[col]) for r in rows
                if all(r[k] == v for k, v in m.items())}

    out = [("2", t["2"]["rows"][s]["mean"], vals("robot_mean_explored", suite="strategy",
                                                  strategy=s)) for s in ("ias-ss", "uniform")]
    for num, st, on in (("3", "uniform", "True"), ("4", "uniform", "False"),
                        ("6", "ias-ss", "True"), ("7", "ias-ss", "False")):
        for n in range(1, 6):
            for k, p in enumerate(t[num]["rows"][str(n)]):
                out.append((num, p[0], vals(f"r{k}_explored", suite="integration", strategy=st,
                                            robots=str(n), integration=on)))
    for num, st in (("5", "uniform"), ("8", "ias-ss")):
        for n in range(1, 6):
            for side, on in (("yes", "True"), ("no", "False")):
                if n > 1 or side == "yes":
                    out.append((num, t[num]["rows"][str(n)][side]["mean"],
                                vals("robot_mean_explored", suite="integration", strategy=st,
                                     robots=str(n), integration=on)))
    for rad in ("4", "8", "16", "24", "32", "40"):
        for k, p in enumerate(t["9"]["rows"][rad]):
            out.append(("9", p[0], vals(f"r{k}_explored", suite="radius", radius=f"{rad}.0")))
    return out


def _figures(values: np.ndarray, paper: np.ndarray, tables: np.ndarray) -> dict[str, np.ndarray]:
    gaps = np.abs(values - paper)
    per = {k: gaps[..., tables == k].mean(axis=-1) for k in "23456789"}
    return {**per, "all": gaps.mean(axis=-1), "but2": gaps[..., tables != "2"].mean(axis=-1),
            "tables": np.mean(list(per.values()), axis=0)}


def test_gaps_and_bootstrap_errors_are_the_reports_and_readmes() -> None:
    cells = _cells()
    assert len(cells) == 110
    v = np.array([[c[2][i] for i in range(10)] for c in cells])
    paper = np.array([c[1] for c in cells])
    tables = np.array([c[0] for c in cells])
    point = _figures(v.mean(axis=1), paper, tables)
    idx = np.random.default_rng(20260).integers(0, 10, size=(4000, 10))
    boot = _figures(v[:, idx].mean(axis=2).T, paper, tables)
    se = {k: float(np.std(b, ddof=1)) for k, b in boot.items()}
    report = (ALL / "report.md").read_text()
    readme = _readme_gaps()
    for k in "23456789":
        assert f"| Table {k} | " in report and f"{point[k]:.3f} ± {se[k]:.4f}" in report
        assert readme[f"Table {k}"] == f"{point[k]:.3f}", f"Table {k}'s gap in the README"
    for k, label, head in (("all", "all cells", "all 110 cells"),
                           ("but2", "all cells but Table 2", "all cells but Table 2"),
                           ("tables", "mean of the 8 tables' gaps", "mean of the 8 tables")):
        text = f"{point[k]:.3f} ± {se[k]:.4f}"
        assert f"| {label} |" in report and text in report, label
        assert readme[head] == text, label
    # the independent-cells error the bootstrap replaces is smaller: cells of a trial co-vary
    assert se["all"] > 0.004 and point["tables"] > point["all"] > point["but2"]


def _gap_texts(path: Path, trials: list[int]) -> dict[str, str]:
    """Each gap figure of a trials.csv over some of its trials, as `gap ± SE`."""
    cells = _cells(path)
    v = np.array([[c[2][i] for i in trials] for c in cells])
    paper = np.array([c[1] for c in cells])
    tables = np.array([c[0] for c in cells])
    point = _figures(v.mean(axis=1), paper, tables)
    n = len(trials)
    boot = _figures(v[:, np.random.default_rng(20260).integers(0, n, size=(4000, n))]
                    .mean(axis=2).T, paper, tables)
    return {k: f"{point[k]:.3f} ± {float(np.std(b, ddof=1)):.4f}" for k, b in boot.items()}


def test_the_papers_own_exchange_is_shown_beside_the_defaults_on_the_same_seeds() -> None:
    other = ROOT / "docs" / "results" / "paper-exchange" / "trials.csv"
    trials = sorted({int(r["trial"]) for r in csv.DictReader(open(other))})
    assert trials == [0, 1, 2, 3]
    ours, same, theirs = (_gap_texts(ALL / "trials.csv", list(range(10))),
                          _gap_texts(ALL / "trials.csv", trials), _gap_texts(other, trials))
    section = (ALL / "report.md").read_text().split("## Beside it: paper-exchange")[1]
    section = section.split("\n## ")[0]
    for k, label in [*((k, f"Table {k}") for k in "23456789"), ("all", "all cells"),
                     ("but2", "all cells but Table 2"), ("tables", "mean of the tables' gaps")]:
        assert f"| {label} | {ours[k]} | {same[k]} | {theirs[k]} |" in section, label
    # the exchange changes only what merges pheromone: uniform and no-integration tables agree
    for k in "3457":
        assert same[k] == theirs[k]


def _readme_gaps() -> dict[str, str]:
    """The README's gap table: its column heads against the one row of figures."""
    lines = (ROOT / "README.md").read_text().splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("| Table 2 | Table 3 |"))
    head, sep, row = (lines[at + j].strip().strip("|").split("|") for j in range(3))
    assert set("".join(sep)) <= set("- ") and len(head) == len(row)
    return {h.strip(): v.strip() for h, v in zip(head, row, strict=True)}


def _sections(report: str) -> dict[str, str]:
    """Each `Table K:` section of the report, heading to the next heading."""
    out: dict[str, str] = {}
    for part in re.split(r"^#+ ", report, flags=re.M):
        m = re.match(r"Table (\d):", part)
        if m:
            out[m.group(1)] = part
    return out


def test_report_gives_each_tables_signed_mean_beside_its_gap() -> None:
    cells = _cells()
    sections = _sections((ALL / "report.md").read_text())
    for k in "23456789":
        d = np.array([np.mean(list(c[2].values())) - c[1] for c in cells if c[0] == k])
        said = re.findall(r"Over these (\d+) cells, [^;]*; ours - paper is ([-+]\d\.\d{3}) on "
                          r"average and \|ours - paper\| (\d\.\d{3})", sections[k])
        assert said == [(str(len(d)), f"{d.mean():+.3f}", f"{np.abs(d).mean():.3f}")], k


def test_table9_called_not_reproduced_with_its_saturation() -> None:
    report = (ALL / "report.md").read_text()
    assert "Table 9 is **not reproduced**" in report and "**partly**" not in report
    rows = [r for r in csv.DictReader(open(ALL / "trials.csv")) if r["suite"] == "radius"]
    figs = {(r["trial"], r["radius"]): tuple(v for k, v in sorted(r.items())
                                             if k[:1] == "r" and k[1:2].isdigit())
            for r in rows}
    for rad in ("24.0", "32.0", "40.0"):
        same = sum(1 for t in map(str, range(10))
                   if any(figs[(t, rad)] == figs[(t, o)] for o in ("24.0", "32.0", "40.0")
                          if o != rad))
        assert f"| {float(rad):g} m | 72.00 | 72 | {same} of 10 |" in report


def test_report_only_rebuilds_the_committed_report_from_its_trials(tmp_path, monkeypatch):
    from click.testing import CliRunner

    from swarm.cli.main import cli

    (tmp_path / "all").mkdir()
    (tmp_path / "paper-exchange").mkdir()  # the reading the report shows beside its own
    for name in ("trials.csv", "stats.json", "report.md"):
        (tmp_path / "all" / name).write_bytes((ALL / name).read_bytes())
    (tmp_path / "paper-exchange" / "trials.csv").write_bytes(
        (ALL.parent / "paper-exchange" / "trials.csv").read_bytes())
    monkeypatch.chdir(tmp_path / "all")
    res = CliRunner().invoke(cli, ["experiment", "all", "--report-only", "--out", "."])
    assert res.exit_code == 0, res.output
    ours = (tmp_path / "all" / "report.md").read_text().splitlines()
    theirs = (ALL / "report.md").read_text().splitlines()
    differ = [(a, b) for a, b in zip(ours, theirs, strict=True) if a != b]
    # only the command line names another --out
    assert len(differ) == 1 and differ[0][1].startswith("- command: ")


def test_report_only_needs_an_earlier_call(tmp_path):
    from click.testing import CliRunner

    from swarm.cli.main import cli

    res = CliRunner().invoke(cli, ["experiment", "all", "--report-only", "--out",
                                   str(tmp_path)])
    assert res.exit_code == 2 and "trials.csv and stats.json" in res.output


CAL = ROOT / "docs" / "results" / "calibrate" / "sources-1"


def _mean(path: Path, col: str = "robot_mean_explored", **match: str) -> float:
    vals = [float(r[col]) for r in csv.DictReader(open(path)) if r["status"] == "ok"
            and all(r[k] == v for k, v in match.items())]
    return sum(vals) / len(vals)


def test_the_readmes_calibration_figures_follow_from_the_committed_trials() -> None:
    readme = " ".join((ROOT / "README.md").read_text().split())
    t2 = load_paper()["tables"]["2"]["rows"]
    for world, reading in (("rooms2-left", "rooms2leftstarts"), ("rooms2-bare", "emptyrooms")):
        f = CAL / reading / "strategy" / "trials.csv"
        gap = sum(abs(_mean(f, strategy=s) - t2[s]["mean"]) for s in ("ias-ss", "uniform")) / 2
        assert f"`{world}` {gap:.3f}" in readme, world
    held = [f"{_mean(CAL / 'held-out' / r / w / 'trials.csv', strategy='ias-ss'):.2f}"
            for r in ("defaults", "printed") for w in ("office-a", "office-b")]
    assert (f"the defaults explore {held[0]} and {held[1]} against the printed heading "
            f"jump's {held[2]} and {held[3]}") in readme
    spread = CAL / "Table9spread" / "radius" / "trials.csv"
    at = {rad: _mean(spread, radius=f"{rad}.0") for rad in (16, 24, 32, 40)}
    assert at[24] == at[32] == at[40], "from 24 m on, the same runs"
    assert f"peaks at 16 m ({at[16]:.2f}) and is {at[24]:.2f} from 24 m on" in readme
    other = ROOT / "docs" / "results" / "paper-exchange" / "trials.csv"
    theirs = _gap_texts(other, [0, 1, 2, 3])["tables"].split(" ")[0]
    same = _gap_texts(ALL / "trials.csv", [0, 1, 2, 3])["tables"].split(" ")[0]
    assert f"tables' gaps is {theirs} against the defaults' {same} on the same seeds" in readme

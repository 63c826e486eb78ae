"""The calibration's report.md and its figure: the gap per table against each reading."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.report.calibration import CLAIMS, TABLES
from swarm.analysis.report.claims import markdown_table, plural
from swarm.analysis.report.plots import new_figure

GAP_TARGET = 0.05  # mean absolute gap to the paper over every cell that counts as a match


def _g(g: float | None, se: float | None = None) -> str:
    if g is None:
        return "-"
    return f"{g:.3f}" + ("" if se is None else f" ± {se:.3f}")


def plot_gaps(readings: dict[str, Any], path: Path) -> Path:
    """Grouped bars: per table (and over every cell) the gap of each reading, ± 1 SE."""
    names = list(readings)
    groups = [*TABLES, "all"]
    fig = new_figure(max(8.0, 1.1 * len(groups) + 0.25 * len(names) * len(groups) / 2), 4.8)
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(names))
    x = np.arange(len(groups))
    for i, n in enumerate(names):
        r = readings[n]
        g = [r["per_table"][t]["gap"] for t in TABLES] + [r["gap"]]
        s = [r["per_table"][t]["se"] for t in TABLES] + [r["se"]]
        ax.bar(x + (i - (len(names) - 1) / 2) * width,
               [np.nan if v is None else v for v in g], width,
               yerr=[0.0 if v is None else v for v in s], capsize=2, label=n)
    ax.axhline(GAP_TARGET, color="black", linestyle=":", linewidth=1,
               label=f"target {GAP_TARGET:g}")
    ax.set_xticks(x, [f"Table {t}" for t in TABLES] + ["all cells"], fontsize=8)
    ax.set_ylabel("mean |ours - paper|")
    ax.set_title("gap to the paper per table, by reading (± 1 standard error)")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    return path


def _rows(readings: dict[str, Any]) -> list[list[str]]:
    rows = []
    for n, r in readings.items():
        rows.append([n, ", ".join(f"`{s}`" for s in r["sets"]) or "(defaults)",
                     str(r["trials"]), _g(r["gap"], r["se"]),
                     *[_g(r["per_table"][t]["gap"]) for t in TABLES],
                     f"{r['held']} of {len(CLAIMS)}"])
    return rows


def _claims_rows(readings: dict[str, Any]) -> list[list[str]]:
    mark = {True: "holds", False: "fails", None: "undecided"}

    def cell(r: dict[str, Any], c: str) -> str:
        if r["claims"][c] is False and (r.get("directions") or {}).get(c):
            return "right way, p >= 0.05"
        return mark[r["claims"][c]]

    return [[n, *[cell(r, c) for c in CLAIMS]] for n, r in readings.items()]


def _tradeoffs(readings: dict[str, Any], baseline: str) -> list[str]:
    """For each reading, the tables it brings closer to the paper than today and those it
    takes farther, by more than two standard errors of the difference."""
    base = readings[baseline]["per_table"]
    lines = []
    for n, r in readings.items():
        if n == baseline:
            continue
        closer, farther = [], []
        for t in TABLES:
            a, b = r["per_table"][t], base[t]
            if a["gap"] is None or b["gap"] is None:
                continue
            d = a["gap"] - b["gap"]
            noise = 2 * float(np.hypot(a["se"] or 0.0, b["se"] or 0.0))
            if d < -noise:
                closer.append(f"{t} ({d:+.3f})")
            elif d > noise:
                farther.append(f"{t} ({d:+.3f})")
        lines.append(f"- `{n}`: closer on Tables {', '.join(closer) or 'none'}; farther on "
                     f"Tables {', '.join(farther) or 'none'}.")
    return lines


def write_calibration_report(out: Path, result: dict[str, Any]) -> Path:
    readings = result["readings"]
    chosen = readings[result["chosen"]]
    plot_gaps(readings, out / "gaps.png")
    head = ["reading", "settings", "trials", "gap ± SE (all cells)",
            *[f"T{t}" for t in TABLES], "claims held"]
    lines = ["# swarm-map: calibration of the paper's open readings", "",
             f"Each reading is one set of settings applied to every suite (Tables 2-9: the "
             f"strategy, integration and radius suites, {result['iterations']} iterations). "
             "The gap is the mean of |ours - paper| over the cells of the tables, with its "
             "standard error (our means' standard errors; the paper's figures taken as "
             "exact). The explored measure of every cell is the suites' `explored` column. "
             f"The claims are the report's four and Table 9's decay (best radius at most "
             "24 m, the largest radius lower at one-sided p < 0.05).", "",
             *([f"`{result['baseline']}` is the defaults of the call: "
                + ", ".join(f"`{k}={v}`" for k, v in result["defaults"].items()) + ".", ""]
               if result.get("defaults") else []),
             f"## Chosen reading: `{result['chosen']}`", "",
             f"Settings: {', '.join(f'`{s}`' for s in chosen['sets']) or 'today’s defaults'}. "
             f"Gap {_g(chosen['gap'], chosen['se'])} over {chosen['cells']} cells; "
             f"{chosen['held']} of {len(CLAIMS)} claims hold. Chosen as {result['why']}.", ""]
    reached = [n for n, r in readings.items() if r["gap"] is not None and r["gap"] <= GAP_TARGET]
    if reached:
        lines += [f"Readings within the target gap of {GAP_TARGET:g}: "
                  + ", ".join(f"`{n}`" for n in reached) + ".", ""]
    else:
        best = min((n for n in readings if readings[n]["gap"] is not None),
                   key=lambda n: readings[n]["gap"])
        worst = max(TABLES, key=lambda t: readings[best]["per_table"][t]["gap"] or 0.0)
        lines += [f"No reading reaches the target gap of {GAP_TARGET:g}. The closest is "
                  f"`{best}` ({_g(readings[best]['gap'], readings[best]['se'])}); its "
                  f"largest table gap is Table {worst} "
                  f"({_g(readings[best]['per_table'][worst]['gap'])}).", ""]
    lines += ["![gap per table](gaps.png)", "", "## Readings", ""]
    lines += markdown_table(head, _rows(readings))
    lines += ["", "## Claims per reading", ""]
    lines += ["\"Right way, p >= 0.05\": the effect points the paper's way, but its test "
              f"misses p < 0.05 at {plural(result['trials'], 'trial')}. A reading does not lose a claim "
              "for that, only when the effect turns; `swarm experiment all` at the paper's "
              "scale tests the claims of the reading chosen.", ""]
    lines += markdown_table(["reading", *CLAIMS], _claims_rows(readings))
    lines += ["", "## The trade-off against today's defaults", ""]
    lines += _tradeoffs(readings, result["baseline"]) or ["- only today's defaults were run."]
    if result["screen"]:
        lines += ["", f"## First stage: one choice at a time ({plural(result['screen_trials'], 'trial')})", "",
                  "The second stage above runs today's defaults, the best single choice and "
                  "the greedy unions of the choices that narrowed the gap here.", ""]
        lines += markdown_table(head, _rows(result["screen"]))
    lines += ["", "## Run", "",
              f"- Trials per reading in the final stage: {result['trials']}; "
              f"{result['jobs']} runs at a time; the whole call took {result['wall_s']:.0f} s "
              f"on {result.get('machine', 'this machine')}.",
              *([f"- {result['runs']} distinct runs, whose own wall times, whether run in "
                 f"this call or reused from an earlier one, sum to {result['runs_wall_s']:.0f} s: "
                 f"{result['runs_wall_s'] / result['jobs'] / 60:.0f} min at {result['jobs']} "
                 "at a time before the time between runs, for a call that runs them all."] if result.get("runs") else []),
              "- A standard error needs two trials: with one, none is given, and any "
              "difference counts.",
              "- Every run of a reading is kept in its folder here: the same call resumes, "
              "and a reading run again with more trials runs only the new ones.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path

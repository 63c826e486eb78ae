"""The faults suite's part of report.md and its figures: coverage and retention per
condition, the paired tests, and the coverage curves with the fault ticks marked."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.report.claims import fmt_mean_sd, fmt_num, fmt_p, fmt_t, markdown_table, plural
from swarm.analysis.report.plots import new_figure
from swarm.analysis.statistics import ALPHA


def _test(cell: dict[str, Any] | None) -> list[str]:
    if cell is None:
        return ["-", "-", "-"]
    if cell.get("identical"):
        return ["0.000", "-", "- (identical)"]
    if cell.get("constant"):
        return [f"{cell['diff']:+.3f}", "-", "- (the same in every pair)"]
    return [f"{cell['diff']:+.3f}" if cell.get("diff") is not None else "-", fmt_t(cell["t"]),
            fmt_p(cell["p"])]


def _when(c: dict[str, Any]) -> str:
    if not c["faults"]:
        return "no fault"
    text = f"{c['kills']} killed at tick {c['kill_at']}"
    return text + (f", restarted at {c['restart_at']}" if c["restart_at"] is not None else "")


def section_faults(st: dict[str, Any], meta: dict[str, Any], out: Path) -> list[str]:
    """The faults section: tables, the finding on integration and the plots."""
    conds = st["conditions"]
    order = st["order"]
    sc = meta["scale"]
    world = meta.get("world") or "rooms1"
    lines = ["## Faults: how coverage degrades when robots die", "",
             f"{world}, IAS-SS with integration, {sc['iterations']} iterations, "
             f"{plural(sc['trials'], 'trial')} per condition with the same seeds in every condition. "
             "The killed robots are drawn from each trial's seed (`swarm run --faults`), so "
             "one killed robot is one of the two that a two-robot kill takes. Faults are "
             "events of the clock: a robot dies after its cmd for the tick before, its last "
             "checkpoint on disk, and a restarted one resumes from that checkpoint at its "
             "tick; the same seed and plan give the same figures on any machine.", "",
             "Team coverage is the union of every robot's final map (a dead robot's last "
             "map counts); survivors' coverage that of the robots never killed. Retention: "
             "the share of the sectors a killed robot had walked that some survivor's map "
             "holds at the end; of it, the share no survivor ever walked (kept only by "
             "merging maps: what integration saved). Recovered: the share a restarted robot's "
             "own map holds again at the end. Mean ± sd over trials; a trial's retention is "
             "the mean over its killed robots.", ""]
    rows = []
    for cond in order:
        c = conds[cond]
        rows.append([cond, _when(c), str(c["n"]), fmt_mean_sd(c["team_explored"]),
                     fmt_mean_sd(c["team_explored_survivors"]), fmt_mean_sd(c["retention"]),
                     *(fmt_mean_sd(c[k]) for k in ("retention_merged", "recovered",
                                                   "lost_sectors")),
                     str(c["failed_restarts"]), str(c["failed"])])
    lines += markdown_table(["condition", "faults", "n", "team coverage", "survivors' coverage",
                     "retention", "only by merging", "recovered", "sectors lost",
                     "restarts failed", "trials failed"], rows)
    lines += ["", f"Paired t-tests over the same seeds (difference = condition minus the "
              f"other, two-sided p; significant below {ALPHA}):", ""]
    rows = []
    for cond in order:
        c = conds[cond]
        if "vs_none" in c:
            rows.append([cond, f"{c['robots']}/none",
                         *_test(c["vs_none"]["team_explored"]),
                         *_test(c["vs_none"]["team_explored_survivors"])])
        if "vs_kill" in c:
            rows.append([cond, c["vs_kill"]["condition"],
                         *_test(c["vs_kill"]["team_explored"]),
                         *_test(c["vs_kill"]["team_explored_survivors"])])
    lines += markdown_table(["condition", "against", "team: diff", "t", "p", "survivors: diff", "t",
                     "p"], rows) if rows else ["No faulty condition has a no-fault pair."]
    lines += ["", "### Where integration saves a dead robot's work", ""]
    for cond in order:
        c = conds[cond]
        if not c["faults"] or c["retention"]["mean"] is None:
            continue
        lines.append(f"- {cond}: survivors hold {fmt_mean_sd(c['retention'])} of the sectors "
                     f"a killed robot had walked, {fmt_mean_sd(c['retention_merged'])} of them "
                     f"only because they had merged its map; {fmt_mean_sd(c['lost_sectors'])} "
                     "sectors per trial only the dead robots had."
                     + (f" The restarted robots got back {fmt_mean_sd(c['recovered'])} of theirs."
                        if c["recovered"]["mean"] is not None else ""))
    lines.append("")
    try:
        lines += [f"![coverage with faults]({plot_fault_curves(st, out / 'faults_coverage.png').name})",
                  "", "Coverage against iteration, mean (± 1 sd as a band for up to five "
                  "conditions a panel); dashed lines: kills, dotted: "
                  "restarts. The survivors are the robots never killed, from the start, so "
                  "their curves part from the no-fault one before the kill too.", ""]
        if len({c["kill_at"] for c in conds.values() if c["faults"]}) > 1:
            path = plot_retention(st, out / "faults_retention.png")
            lines += [f"![retention against the tick of death]({path.name})", "",
                      "Retention against the tick of death, mean ± 1 sd.", ""]
    except Exception as exc:  # a picture must not cost the report
        lines += [f"Could not draw the plots: {type(exc).__name__}: {exc}", ""]
    return lines


def plot_fault_curves(st: dict[str, Any], path: Path) -> Path:
    """Team and survivors' coverage curves per condition, a row of two panels per robot
    count, with the conditions' kill and restart ticks as vertical lines."""
    conds, curves = st["conditions"], st.get("curves", {})
    counts = sorted({c["robots"] for c in conds.values()})
    from matplotlib import colormaps

    fig = new_figure(12, 4.2 * len(counts))
    palette = colormaps["tab10" if len(conds) <= 10 else "tab20"]
    for row, n in enumerate(counts):
        names = [cond for cond in st["order"] if conds[cond]["robots"] == n]
        bands = len(names) <= 5  # more bands than that hide one another
        for col, (line, title) in enumerate((("team", "team (every robot's map)"),
                                             ("survivors", "survivors' maps"))):
            ax = fig.add_subplot(len(counts), 2, 2 * row + col + 1)
            for i, cond in enumerate(names):
                cv, c = curves.get(cond, {}), conds[cond]
                color = "black" if not c["faults"] else palette(i % palette.N)
                if not cv.get("ticks"):
                    continue
                t = np.asarray(cv["ticks"])
                m, s = np.asarray(cv[line]["mean"]), np.asarray(cv[line]["sd"])
                ax.plot(t, m, color=color, linewidth=2.0 if not c["faults"] else 1.3,
                        label=cond)
                if bands:
                    ax.fill_between(t, m - s, m + s, color=color, alpha=0.12)
                if c["kill_at"] is not None:
                    ax.axvline(c["kill_at"], color=color, linestyle="--", linewidth=0.9)
                if c["restart_at"] is not None:
                    ax.axvline(c["restart_at"], color=color, linestyle=":", linewidth=0.9)
            ax.set_ylim(0, 1.02)
            ax.set_xlabel("iteration")
            ax.set_ylabel("explored fraction of sectors")
            ax.set_title(f"{n} robots: {title}")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_retention(st: dict[str, Any], path: Path) -> Path:
    """Retention against the tick of death: one line per robot count, kill count and
    restart (or none), mean ± 1 sd over trials."""
    groups: dict[tuple[int, int, bool], list[tuple[int, dict[str, Any]]]] = {}
    for c in st["conditions"].values():
        if c["faults"]:
            key = (c["robots"], c["kills"], c["restart_at"] is not None)
            groups.setdefault(key, []).append((c["kill_at"], c["retention"]))
    fig = new_figure(7, 4.4)
    ax = fig.add_subplot(1, 1, 1)
    for (n, k, restart), points in sorted(groups.items()):
        points.sort(key=lambda p: p[0])
        x = [p[0] for p in points]
        m = [np.nan if p[1]["mean"] is None else p[1]["mean"] for p in points]
        s = [p[1]["sd"] or 0.0 for p in points]
        ax.errorbar(x, m, yerr=s, marker="s" if restart else "o", capsize=3,
                    linestyle=":" if restart else "-",
                    label=f"{n} robots, {k} killed" + (", restarted" if restart else ""))
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("tick of death")
    ax.set_ylabel("retention (share of its sectors survivors hold)")
    ax.set_title("Retention against the tick of death")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    return path


def fault_claims(st: dict[str, Any]) -> list[str]:
    """One line per faulty condition: does the team lose coverage, what does it keep?"""
    out = []
    for cond in st["order"]:
        c = st["conditions"][cond]
        test = c.get("vs_none", {}).get("team_explored")
        if test is None:
            continue
        p, d = test.get("p"), test.get("diff")
        if test.get("identical"):
            word = "no difference at all"
        elif test.get("constant") and d is not None:
            word = f"{'lower' if d < 0 else 'higher'} by {abs(d):.3f} in every trial"
        elif p is None or d is None:
            word = "not testable"
        else:
            word = (f"{'lower' if d < 0 else 'higher'} by {abs(d):.3f} "
                    f"({'significant' if p < ALPHA else 'not significant'}, p = {fmt_p(p)})")
        out.append(f"- {cond}: team coverage against no fault: {word}; retention "
                   f"{fmt_num(c['retention']['mean'])}.")
    return out

"""`report.md` of `swarm experiment`: each suite's section, from the statistics of
`swarm.analysis.experiment.stats.analyse` (computed from trials.csv alone) and the paper's tables.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.paper import load_paper, radius_averages
from swarm.analysis.report.claims import (
    NAMES,
    PER_ROBOT_TABLES,
    UNDECIDED_TEXT,
    claim_growth,
    claim_integration,
    claim_strategy,
    compare,
    fmt_mean_sd,
    fmt_num,
    fmt_p,
    fmt_t,
    markdown_table,
    plural,
    robots_label,
    verdict,
)
from swarm.analysis.report.faults import fault_claims, section_faults
from swarm.analysis.report.plots import plot_curves, plot_integration, plot_maps, plot_radius
from swarm.analysis.report.record import (
    BESIDE,
    beside_lines,
    gap_record,
    saturation_lines,
    section_record,
)
from swarm.analysis.report.strategies import section_surveillance, section_versus
from swarm.analysis.statistics import ALPHA


def _reach(meta: dict[str, Any]) -> str:
    """How far our robots drive in a run, against the paper's speed (its only figure)."""
    s = meta.get("settings", {})
    step = s.get("speed", 0.5) * s.get("dt", 0.1)
    setup = load_paper()["setup"]
    return (f"a robot here drives {step:.2f} m per iteration (speed {s.get('speed', 0.5):g} "
            f"m/s x dt {s.get('dt', 0.1):g} s), at most {step * meta['scale']['iterations']:.0f} m "
            f"in {meta['scale']['iterations']} iterations; the paper gives "
            f"{setup['speed']:g} {setup['speed_unit']} and says its 1000 iterations took "
            "about 90 minutes, 5.4 s each; whether that is simulated time (2.7 m per "
            "iteration at its speed) or the wall time of its simulator it does not say")


# Where a world of ours departs from the paper's text (empty rooms; Figure 4b's robots start
# "in the left area"): the comments of swarm/worlds/*.toml say the same.
DEPARTS = {
    "rooms1": "rooms1 has walls inside rooms (a wall in room C, a partition in F)",
    "rooms2": "rooms2 has walls inside rooms (an L-shaped wall in room B1, a partition in B3) "
              "and starts its robots in room T1",
    "rooms2-left": "rooms2-left has walls inside rooms (an L-shaped wall in room B1, a "
                   "partition in B3)",
}
TEXT_ROOMS2 = ("rooms2-left follows the text's starts (the left area) and rooms2-bare its "
               "starts and empty rooms; a calibration scores them (docs/results/calibrate)")


def _why(gap_lower: bool, meta: dict[str, Any], world: str | None = None) -> str:
    """A possible cause of a gap (spelt out once, under 'Why ...'); no run here tests it."""
    see = " (see 'Why our figures may differ')."
    if not gap_lower:
        return "Where ours are higher, a possible cause is our idealised world: noise off, " \
               "exact rendezvous" + see
    cause = "A possible cause of the lower figures is the path length: " + _reach(meta).split(";")[0]
    if world and world.startswith("rooms2") and world in DEPARTS:
        cause += (f"; another is the layout: {DEPARTS[world]}, where the text has empty rooms "
                  "and robots that start \"in the left area\" in Figures 7-8")
    return cause + see


def _lower(pairs: Sequence[tuple[str, float | None, float | None]]) -> bool:
    d = [o - p for _, o, p in pairs if o is not None and p is not None]
    return bool(d) and float(np.mean(d)) < 0


def _section_strategy(st: dict[str, Any], paper: dict[str, Any], meta: dict[str, Any],
                      out: Path, world: str | None = None) -> list[str]:
    t2, pt = st["table2"], paper["tables"]["2"]
    lines = ["## Table 2: IAS-SS against the uniform strategy",
             f"{pt['world']}, {pt['robots']} robots, integration on. Value of a trial: the mean "
             "over its robots of the explored fraction at the last iteration; mean and sd over "
             "trials.", ""]
    rows = []
    for key in ("ias-ss", "uniform", "frontier"):
        c = t2.get(key)
        if c is None or (key == "frontier" and not c["n"] and not c["failed"]):
            continue
        paper_row = pt["rows"].get(key, {"mean": None, "sd": None})
        rows.append([NAMES[key], fmt_num(c["mean"]), fmt_num(c["sd"]), str(c["n"]),
                     fmt_num(paper_row["mean"]), fmt_num(paper_row["sd"]),
                     " / ".join(fmt_mean_sd(r) for r in c["robots"]), fmt_mean_sd(c["team"]),
                     str(c["failed"])])
    lines += markdown_table(["strategy", "ours mean", "ours sd", "trials", "paper mean", "paper sd",
                     "ours per robot", "ours team (union)", "failed"], rows)
    test = t2["test"]
    p = pt["test"]
    lines += ["", f"Unpaired t-test with unequal variances (Welch, `scipy.stats.ttest_ind("
              f"equal_var=False)`): t = {fmt_t(test['t'])}, df = {fmt_num(test['df'])}, two-sided "
              f"p = {fmt_p(test['p'])}, one-sided p (IAS-SS > uniform) = {fmt_p(test['p_one'])}. "
              f"Paper: t = {p['t']}, df = {p['df']}, t_tabled = {p['t_tabled']} (one-sided, "
              f"p = {p['alpha']}).", ""]
    ok, _ = claim_strategy(st)
    pairs = [(NAMES[k], t2[k]["mean"], pt["rows"][k]["mean"]) for k in ("ias-ss", "uniform")]
    lines.append(f"The claim that IAS-SS explores more than uniform: {verdict(ok)} here. "
                 + compare(pairs) + " " + _why(_lower(pairs), meta, world))
    if "versus" in st:
        lines += ["", *section_versus(st["versus"])]
    curves = st.get("curves")
    if curves:
        lines += ["", "### Figures 9 and 10: exploration against iteration", ""]
        for fig, key in (("9", "uniform"), ("10", "ias-ss"), ("", "frontier")):
            name = f"fig{fig}_{key}.png" if fig else f"curves_{key}.png"
            if key in curves and curves[key]["n"]:
                plot_curves(curves, key, out / name)
                lines.append(f"![{'Figure ' + fig if fig else 'Beside them'}: {NAMES[key]}]"
                             f"({name})")
        lines += ["", "One line per robot and the team (union of the robots' maps), mean with "
                  "a band of one standard deviation over trials."]
    return lines + [""]


def _section_integration(it: dict[str, Any], paper: dict[str, Any], meta: dict[str, Any],
                         out: Path) -> list[str]:
    counts = it["counts"]
    lines = ["## Tables 3, 4, 6 and 7: explored fraction per robot",
             "rooms1, robots start in the top-left room. Each count has a row of ours "
             "(mean ± sd over trials) and a row of the paper's.", ""]
    width = max(counts)
    for num, st, side in PER_ROBOT_TABLES:
        pt = paper["tables"][num]
        lines += [f"### Table {num}: {pt['title']}", ""]
        rows, pairs = [], []
        for n in counts:
            ours = it["per_robot"][st][side][str(n)]
            theirs = pt["rows"].get(str(n))
            rows.append([f"{n} (ours)", *[fmt_mean_sd(c) for c in ours], *["-"] * (width - n)])
            if theirs:
                rows.append([f"{n} (paper)", *[fmt_mean_sd(c) for c in theirs],
                             *["-"] * (width - n)])
                pairs += [(f"{robots_label(n)}, R{k + 1}", ours[k]["mean"], theirs[k][0])
                          for k in range(n)]
        lines += markdown_table(["robots", *[f"R{k + 1}" for k in range(width)]], rows)
        lines += ["", compare(pairs) + " " + _why(_lower(pairs), meta), ""]
    lines += ["## Tables 5 and 8: with against without integration", "",
              "Average: mean over trials of the robots' mean; sd (robots): the mean of the "
              "per-robot sds, as the paper's averages are built (its Tables 5 and 8 average "
              "Tables 3/4 and 6/7); sd (trials): sd of the trial values, what the test sees. "
              "Paired t-test (`scipy.stats.ttest_rel`) over trials with the same seed.", ""]
    for num, st in (("5", "uniform"), ("8", "ias-ss")):
        pt = paper["tables"][num]
        lines += [f"### Table {num}: {pt['title']}", ""]
        rows, pairs = [], []
        for n in counts:
            side = it["averages"][st][str(n)]
            test = side["test"]
            pr = pt["rows"].get(str(n))
            for label in ("yes", "no"):
                c = side[label]
                first = label == "yes"
                rows.append([str(n) if first else "", label, fmt_num(c["mean"]),
                             fmt_num(c["sd_robots"]), fmt_num(c["sd"]), str(c["n"]),
                             fmt_num(pr[label]["mean"]) if pr else "-",
                             fmt_num(pr[label]["sd"]) if pr else "-",
                             (("identical runs" if test.get("identical") else fmt_t(test["t"]))
                              if first else ""),
                             str(test["df"]) if first and test["df"] is not None else "",
                             fmt_p(test["p"]) if first else "",
                             fmt_p(test["p_one"]) if first else "",
                             (fmt_num(pr["t"]) if pr else "-") if first else ""])
                if pr and not (n == 1 and label == "no"):  # a lone robot: one run, one cell
                    pairs.append((f"{robots_label(n)}, integration {label}", c["mean"],
                                  pr[label]["mean"]))
        lines += markdown_table(["robots", "integration", "ours mean", "ours sd (robots)",
                         "ours sd (trials)", "trials", "paper mean", "paper sd", "ours t",
                         "df", "p two-sided", "p one-sided", "paper t"], rows)
        ok, text = claim_integration(it, st)
        lines += ["", f"Integration raises coverage for every robot count >= 2 under "
                  f"{NAMES[st]}: {verdict(ok)}. {text} " + compare(pairs), ""]
        if pt.get("notes"):
            lines += [f"Paper's numbers: {pt['notes']}", ""]
    plot_integration(it, paper, out / "integration_coverage.png")
    ok, text = claim_growth(it)
    no = {st: it["trend"][st]["no"] for st in ("ias-ss", "uniform")}
    flat = "; ".join(f"{NAMES[st]} slope {fmt_num(t['slope'])} per robot, two-sided "
                     f"p = {fmt_p(t['p'])}" for st, t in no.items() if t["slope"] is not None)
    lines += ["![coverage by robot count](integration_coverage.png)", "",
              f"Coverage grows with the number of robots with integration on: {verdict(ok)}. "
              f"{text} Without integration (the paper: coverage does not depend on the count): "
              f"{flat or 'too few points'}.", ""]
    return lines


def _section_radius(rad: dict[str, Any], paper: dict[str, Any], meta: dict[str, Any],
                    out: Path, trials: Sequence[dict[str, Any]]) -> list[str]:
    pt = paper["tables"]["9"]
    radii = sorted(rad, key=float)
    width = max(len(rad[r]["robots"]) for r in radii)
    rows, pairs = [], []
    # ticks stood still for merges: a column only where merges cost time (`merge_cost_*`)
    still = any((rad[r].get("stood_still", {}).get("mean") or 0) > 0 for r in radii)
    for r in radii:
        c = rad[r]
        rows.append([f"{r} m (ours)", *[fmt_mean_sd(x) for x in c["robots"]],
                     fmt_mean_sd(c["average"]), fmt_num(c["integrations"]["mean"]),
                     *([fmt_num(c["stood_still"]["mean"])] if still else []), str(c["failed"])])
        theirs = pt["rows"].get(r)
        if theirs:
            rows.append([f"{r} m (paper)", *[fmt_mean_sd(x) for x in theirs],
                         fmt_num(float(np.mean([x[0] for x in theirs]))), "",
                         *([""] if still else []), ""])
            pairs += [(f"{r} m R{k + 1}", c["robots"][k]["mean"], theirs[k][0])
                      for k in range(min(len(theirs), len(c["robots"])))]
    plot_radius(rad, paper, out / "radius_coverage.png")
    means = {r: rad[r]["average"]["mean"] for r in radii if rad[r]["average"]["mean"] is not None}
    best = max(means, key=lambda r: means[r]) if means else None
    ties = [r for r in radii if best and means.get(r) == means[best]]
    shape = ((f"Our highest average is {fmt_num(means[best])}, at "
              + (f"{', '.join(ties)} m alike" if len(ties) > 1 else f"{best} m") + "; "
              + _paper_radius_shape()) if best else "")
    lines = ["## Table 9: communication radius", f"{pt['world']}, {width} robots, IAS-SS, "
             "integration on.", ""]
    lines += markdown_table(["radius", *[f"R{k + 1}" for k in range(width)], "average",
                     "integrations per robot", *(["ticks stood still per robot"] if still
                                                 else []), "failed"], rows)
    lines += ["", "![coverage by radius](radius_coverage.png)", "",
              shape + " " + compare(pairs) + " " + _why(_lower(pairs), meta), "",
              *saturation_lines(trials)]
    return lines


def _paper_radius_shape() -> str:
    """Where Table 9's average peaks and how it falls beyond its peak."""
    avg = radius_averages()
    peak = max(avg, key=lambda r: avg[r])
    last = max(avg)
    return (f"the paper peaks at {peak:g} m ({avg[peak]:.2f}) and falls slowly beyond it, to "
            f"{avg[last]:.2f} at {last:g} m, which it puts down to more integrations slowing "
            "exploration.")


def explored_text(measure: str, meta: dict[str, Any]) -> str:
    """Which explored fraction the tables below compare with the paper's
    (`explored_measure`); trials.csv has both."""
    threshold = meta.get("settings", {}).get("mapped_threshold", 0.5)
    what = {"visited": "the sectors a robot's trace layer covers (where it drove, and where "
                       "the robots whose maps it merged drove)",
            "mapped": f"the sectors a robot's occupancy map represents (at least "
                      f"{threshold:g} of their true free cells known)"}
    told = " and ".join(f"`{m}`, {what.get(m, m)}" for m in measure.split())
    return (f"Explored, in every table compared with the paper's: {told} "
            "(`explored_measure`; trials.csv gives both, `explored` and `explored_mapped`).")


def _zygote_text(state: str) -> str:
    """How the call started its trials' processes (`swarm experiment --zygote`)."""
    if state == "on the workers":
        return ("forked by each cluster worker from its own zygote (`--zygote`), each in its "
                "own session with its own log and Zenoh session")
    if state == "used":
        return ("forked from one zygote that had loaded their modules (`--zygote`), each in "
                "its own session with its own log and Zenoh session")
    if state == "off":
        return "each a fresh interpreter (`--no-zygote`)"
    if state == "not needed":
        return "none started (every run was reused)"
    return f"each a fresh interpreter ({state})"


def write_report(out: Path, stats: dict[str, Any], rows: Sequence[dict[str, Any]],
                 meta: dict[str, Any],
                 beside: Mapping[str, Sequence[dict[str, Any]]] | None = None) -> Path:
    """OUT/report.md and its PNGs from the statistics and the run's facts; `beside`: the
    trials of other readings (record.BESIDE's) whose gaps the report shows beside ours."""
    paper = load_paper()
    lines = [f"# swarm-map experiments: {meta['suite']}", ""]
    paper_suites = any(k in stats for k in ("strategy", "integration", "radius", "maps"))
    if not meta["paper_scale"]:
        sc = meta["scale"]
        scale = "the paper's scale" if paper_suites else "the suite's default scale"
        full = meta["full_scale"]
        lines += [f"> Not {scale} ({full[0]} trials of {full[1]} iterations): "
                  f"{plural(sc['trials'], 'trial')} of {sc['iterations']} iterations. Verdicts "
                  "are about these numbers only.", ""]
    if "explored_measure" in stats:
        lines += [explored_text(stats["explored_measure"], meta), ""]
    if paper_suites:
        t2 = paper["tables"]["2"]["test"]
        lines += ["## Claims", "",
                  f"A claim holds when our mean is higher and the one-sided p < {ALPHA} (the "
                  "paper's tests compare t_cal with the one-sided t_tabled = "
                  f"{t2['t_tabled']} at p = {t2['alpha']}); two-sided p-values are given too. "
                  f"{UNDECIDED_TEXT}", ""]
    if "strategy" in stats:
        ok, text = claim_strategy(stats["strategy"])
        lines.append(f"- IAS-SS explores more than uniform (Table 2): {verdict(ok)}. {text}")
    if "integration" in stats:
        it = stats["integration"]
        ok, text = claim_integration(it, "ias-ss")
        lines.append(f"- Integration raises coverage for every robot count >= 2 under IAS-SS "
                     f"(Table 8): {verdict(ok)}. {text}")
        ok, text = claim_growth(it)
        lines.append(f"- Coverage grows with the number of robots with integration on "
                     f"(Tables 3 and 6): {verdict(ok)}. {text}")
        ok, text = claim_integration(it, "uniform")
        lines.append(f"- Also checked: integration raises coverage under uniform (Table 5): "
                     f"{verdict(ok)}. {text}")
    if paper_suites and not any(k in stats for k in ("strategy", "integration")):
        lines.append("- No claim is tested by this suite.")
    if paper_suites:
        ours = gap_record(rows)  # its bootstrap serves both sections
        lines += ["", *section_record(ours)]
        for name, other in (beside or {}).items():
            lines += beside_lines(rows, ours, other, name, BESIDE[name])
    if "faults" in stats:
        lines += [*([""] if paper_suites else []), "## Faults at a glance", "",
                  f"Paired against no fault on the same seeds (significant below {ALPHA}):",
                  "", *fault_claims(stats["faults"])]
    lines += ["", "## Run", "", f"- command: `{meta['command']}`"
              + (f" (--out relative to the directory it ran in); this report was rebuilt "
                 f"from its trials.csv by `{meta['rebuilt']}`, without runs" if meta.get(
                     "rebuilt") else " (--out relative to the directory it ran in)"),
              f"- started {meta['started']} on {meta['machine']}",
              f"- {plural(meta['trials'], 'trial')}, {plural(meta['distinct_runs'], 'distinct run')}: "
              f"{meta['ran']} run now, {meta['reused']} reused from an earlier call with the "
              f"same settings, {len(meta['failed'])} failed after a retry, "
              f"{len(meta['retried'])} needed a retry"
              + (" (a lone robot merges nothing: with one robot, integration on and off are "
                 "one run)" if "integration" in meta.get("suites", []) else ""),
              f"- time: runs {meta['run_phase_s']:.0f} s wall with {meta['jobs']} at a time "
              + (f"on the Dask cluster `{meta['cluster']}` " if meta.get("cluster") else "")
              + f"(the runs of this call: sum {meta['run_wall_sum_s']:.0f} s, mean "
              f"{fmt_num(meta['run_wall_mean_s'])} s per run; every run of the suite when it ran: "
              f"sum {meta['all_runs_wall_sum_s']:.0f} s); whole call {meta['total_s']:.0f} s "
              "up to this report",
              *([f"- processes: {_zygote_text(meta['zygote'])}"] if "zygote" in meta else []),
              f"- base seed {meta['base_seed']}, trial i seeded from (base seed, i); "
              f"settings changed by --set: {', '.join(meta['overrides']) or 'none'}", ""]
    if "strategy" in stats:
        worlds = sorted({r["world"] for r in rows if r["suite"] == "strategy" and r.get("world")})
        lines += _section_strategy(stats["strategy"], paper, meta, out,
                                   worlds[0] if len(worlds) == 1 else None)
    if "integration" in stats:
        lines += _section_integration(stats["integration"], paper, meta, out)
    if "radius" in stats:
        lines += _section_radius(stats["radius"], paper, meta, out, rows)
    if "maps" in stats:
        lines += ["## Figures 5, 7, 8 and 11: maps", "",
                  "'Local' is the same-seed run with --no-integration, 'integrated' the run "
                  "with integration; maps are drawn in each robot's own frame (+ marks its "
                  "start).", ""]
        if meta.get("map_figures") is not None:  # rebuilt without runs: the figures drawn then
            made = [tuple(m) for m in meta["map_figures"]]
        else:
            try:
                made = plot_maps(out, stats["maps"])
            except Exception as exc:  # a picture must not cost the report
                made = []
                lines += [f"Could not draw the maps: {type(exc).__name__}: {exc}", ""]
            meta["map_figures"] = [list(m) for m in made]
        for name, caption in made:
            lines += [f"![{caption}]({name})", "", caption + ".", ""]
        w78 = {r["world"] for r in rows if r["suite"] == "maps"
               and str(r["condition"]).startswith("fig7-8") and r.get("world") in DEPARTS}
        if w78:
            lines += [f"Figures 7 and 8 here contradict the paper's text, whose robots start "
                      f"\"in the left area\" of Figure 4b among empty rooms: "
                      f"{'; '.join(DEPARTS[w] for w in sorted(w78))}. Of our worlds, "
                      f"{TEXT_ROOMS2}.", ""]
        missing = {"fig5", "fig7-8", "fig11"} - {c.split("/")[0] for c, v in
                                                 stats["maps"].items() if v["status"] == "ok"}
        if missing:
            lines += [f"Not drawn (a run failed): {', '.join(sorted(missing))}.", ""]
    if "faults" in stats:
        lines += section_faults(stats["faults"], meta, out)
    if "surveillance" in stats:
        lines += section_surveillance(stats["surveillance"], meta)
    bad = [r for r in rows if r["status"] != "ok"]
    lines += ["## Failed and retried trials", ""]
    if bad:
        lines += [f"{plural(len(bad), 'trial')} failed twice and count in no statistic (n in the "
                  "tables says how many remained):", ""]
        lines += [f"- {r['suite']} {r['condition']} trial {r['trial']} (seed {r['seed']}): "
                  f"{r['error']} - logs in `{r['run_dir']}`" for r in bad]
    else:
        lines.append("None failed." + (f" Retried once and then fine: "
                                       f"{', '.join(meta['retried'])}." if meta["retried"]
                                       else ""))
    lines += ["", *(_differences(meta, paper, sorted({str(r.get("world")) for r in rows}))
                     if paper_suites else []), "## Files", "",
              "- `trials.csv`: one row per trial with its settings and figures (`run_dir` "
              "holds its run.mcap and summary.json, "
              + ("relative to the directory the command ran in, or absolute when --out lay "
                 "outside it" if meta.get("run_dir_from") == "cwd" else
                 "relative to the --out of the call that ran it")
              + "; `swarm replay RUN_DIR --render DIR` draws its maps)"
              + ("; the runs themselves are not kept here" if meta.get("rebuilt") else ""),
              "- `stats.json`: every number of this report", "- `*.png`: the plots above", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def _differences(meta: dict[str, Any], paper: dict[str, Any],
                 worlds: Sequence[str] = ()) -> list[str]:
    return ["## Why our figures may differ from the paper's", "",
           "- The world: our own 2-D simulation (disc robots, an ideal laser of "
           "181 beams) against Player/Stage's Pioneer 2DX with a SICK LMS 200. The paper's "
           "Figure 4 is not in its text: what the text fixes is 30 m x 20 m, 24 sectors, rooms "
           "that are empty and defined by many walls, and the start areas (top left in Figure "
           "4a's runs, the left area in 4b's); the room layouts and doorways are our reading"
           + ("; and these runs' worlds contradict the text where "
              + "; ".join(DEPARTS[w] for w in worlds if w in DEPARTS)
              + ". Of our worlds, rooms1-bare follows the text's empty rooms, "
              + TEXT_ROOMS2 if any(w in DEPARTS for w in worlds) else "")
           + ". The comments of swarm/worlds/*.toml say which is which.",
           f"- The path length: {_reach(meta)}. Lower coverage is what a shorter path "
           "gives.",
           "- Idealised sensing: sensor and odometry noise are off by default (`noise`), and "
           "a rendezvous measures the relative pose exactly; both can make our maps and "
           "merges better than the paper's.",
           "- The paper does not give the deposit strength delta, and its 5.4 s per iteration "
           "is not said to be simulated time; delta and dt are settings here with documented "
           "defaults, one reading for every suite.",
           "- The measure: a robot's explored fraction counts the sectors holding a cell of "
           "its trace layer (cells under a robot's disc, its own or merged from others), "
           "placed in the world with its true start pose; the paper counts sectors "
           "'represented by the map of each robot', visited or received.",
           "- The statistics: one value per trial (the mean of its robots); Welch's df is "
           f"not the paper's {paper['tables']['2']['test']['df']}; the paper's Tables 5 and 8 "
           "average per-robot deviations; its t column is partly damaged in the source (see the "
           "notes under Tables 5 and 8).",
           ""]

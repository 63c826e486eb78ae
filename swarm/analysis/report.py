"""The report of `swarm experiment`: our figures beside the paper's, tests, claims, plots.

`write_report` turns the statistics of `swarm.analysis.experiment.stats.analyse` (computed from
trials.csv) into OUT/report.md with the plots as PNGs beside it. Every verdict and every
"why ours differ" sentence is generated from the numbers; the paper's numbers come from
`swarm/data/paper_tables.json` (transcribed from its Tables 2-9).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

ALPHA = 0.05  # significance level of every claim (the paper's)
NAMES = {"ias-ss": "IAS-SS", "uniform": "uniform"}
PER_ROBOT_TABLES = (("3", "uniform", "yes"), ("4", "uniform", "no"), ("6", "ias-ss", "yes"),
                    ("7", "ias-ss", "no"))


def load_paper() -> dict[str, Any]:
    """The paper's Tables 2-9 (`tables` keyed by table number)."""
    return json.loads(resources.files("swarm").joinpath("data/paper_tables.json").read_text())


# -- formatting ----------------------------------------------------------------------------

def f2(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def fp(p: float | None) -> str:
    """A p-value: three significant digits, `<1e-6` below that."""
    if p is None:
        return "-"
    return "<1e-6" if p < 1e-6 else f"{p:.3g}"


def ft(t: float | None) -> str:
    """A t statistic: two decimals, or three significant digits when huge."""
    if t is None:
        return "-"
    return f"{t:.3g}" if abs(t) >= 1000 else f"{t:.2f}"


def robots_label(n: int | str) -> str:
    return f"{n} robot" + ("" if int(n) == 1 else "s")


def ms(cell: dict[str, Any] | Sequence[float] | None) -> str:
    """`mean ± sd` of a stats cell or a paper pair."""
    if cell is None:
        return "-"
    m, s = (cell["mean"], cell["sd"]) if isinstance(cell, dict) else cell
    return "-" if m is None else f"{m:.2f} ± {f2(s)}"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def verdict(ok: bool | None) -> str:
    return {True: "**HOLDS**", False: "**DOES NOT HOLD**", None: "**UNDECIDED**"}[ok]


def compare(pairs: Sequence[tuple[str, float | None, float | None]]) -> str:
    """One sentence on how our means sit against the paper's: (label, ours, paper)."""
    both = [(lab, o, p) for lab, o, p in pairs if o is not None and p is not None]
    if not both:
        return "No cell has both our figure and the paper's."
    d = np.array([o - p for _, o, p in both])
    lab, o, p = both[int(np.argmax(np.abs(d)))]
    lower = int((d < 0).sum())
    side = ("lower than" if lower > len(d) / 2 else "higher than" if lower < len(d) / 2
            else "split around")
    return (f"Our means are {side} the paper's ({lower} of {len(d)} cells lower), by "
            f"{np.abs(d).mean():.2f} on average; the largest gap is {lab}: {o:.2f} against "
            f"{p:.2f}.")


# -- claims -----------------------------------------------------------------------------------

def claim_strategy(st: dict[str, Any]) -> tuple[bool | None, str]:
    t2 = st["table2"]
    test = t2["test"]
    a, b = t2["ias-ss"], t2["uniform"]
    if test["p_one"] is None:
        return None, (f"too few trials for a test (IAS-SS n = {a['n']}, uniform n = {b['n']})")
    ok = a["mean"] > b["mean"] and test["p_one"] < ALPHA
    return ok, (f"IAS-SS {ms(a)} against uniform {ms(b)} (n = {a['n']}, {b['n']}); Welch "
                f"t = {ft(test['t'])}, df = {test['df']:.1f}, one-sided p = {fp(test['p_one'])} "
                f"(two-sided {fp(test['p'])}). Paper: 0.96 ± 0.05 against 0.66 ± 0.19, "
                f"t = 4.58.")


def claim_integration(it: dict[str, Any], strategy: str) -> tuple[bool | None, str]:
    parts, oks = [], []
    for n in it["counts"]:
        if n < 2:
            continue
        side = it["averages"][strategy][str(n)]
        test = side["test"]
        if test["p_one"] is None:
            oks.append(None)
            parts.append(f"{robots_label(n)}: {f2(side['yes']['mean'])} with, "
                         f"{f2(side['no']['mean'])} without (no test: n = {test['n']})")
            continue
        ok = side["yes"]["mean"] > side["no"]["mean"] and test["p_one"] < ALPHA
        oks.append(ok)
        parts.append(f"{robots_label(n)}: {f2(side['yes']['mean'])} with, {f2(side['no']['mean'])} "
                     f"without, paired t = {ft(test['t'])}, one-sided p = {fp(test['p_one'])}"
                     + ("" if ok else " (fails)"))
    if not oks:
        return None, "no robot count >= 2 was run"
    result = False if False in oks else None if None in oks else True
    return result, "; ".join(parts) + "."


def claim_growth(it: dict[str, Any]) -> tuple[bool | None, str]:
    parts, oks = [], []
    for st in ("ias-ss", "uniform"):
        tr = it["trend"][st]["yes"]
        means = tr["means"]
        seq = ", ".join(f"{n}: {f2(m)}" for n, m in means.items())
        falls = [f"{a} -> {b}" for a, b in zip(list(means), list(means)[1:], strict=False)
                 if means[a] is not None and means[b] is not None and means[b] < means[a]]
        if tr["p_one"] is None:
            oks.append(None)
            parts.append(f"{NAMES[st]}: means by robot count {seq}; too few points for a trend")
            continue
        ok = tr["slope"] > 0 and tr["p_one"] < ALPHA
        oks.append(ok)
        parts.append(f"{NAMES[st]}: means by robot count {seq}; slope {tr['slope']:+.3f} per "
                     f"robot, one-sided p = {fp(tr['p_one'])}"
                     + (f"; falls at {', '.join(falls)}" if falls else "; rises at every step"))
    result = False if False in oks else None if None in oks else True
    return result, "; ".join(parts) + "."


# -- plots ------------------------------------------------------------------------------------

def _figure(w: float, h: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def plot_curves(curves: dict[str, Any], strategy: str, path: Path) -> Path:
    """Figures 9-10: explored fraction against iteration, mean and a band of one sd."""
    c = curves[strategy]
    fig = _figure(8, 4.8)
    ax = fig.add_subplot(1, 1, 1)
    t = np.asarray(c["ticks"])
    for name, line in c["lines"].items():
        m, s = np.asarray(line["mean"]), np.asarray(line["sd"])
        team = name == "team"
        (ln,) = ax.plot(t, m, linewidth=2.2 if team else 1.2, color="black" if team else None,
                        linestyle="--" if team else "-", label=name + (" (union)" if team else ""))
        ax.fill_between(t, m - s, m + s, color=ln.get_color(), alpha=0.15)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("iteration")
    ax.set_ylabel("explored fraction of sectors")
    ax.set_title(f"{NAMES[strategy]}: exploration, mean ± 1 sd over {c['n']} trials")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_integration(it: dict[str, Any], paper: dict[str, Any], path: Path) -> Path:
    """Tables 5 and 8 as a picture: robot-average coverage against the number of robots."""
    fig = _figure(11, 4.4)
    counts = it["counts"]
    for i, (st, table) in enumerate((("uniform", "5"), ("ias-ss", "8"))):
        ax = fig.add_subplot(1, 2, i + 1)
        for label, color in (("yes", "tab:blue"), ("no", "tab:orange")):
            cells = [it["averages"][st][str(n)][label] for n in counts]
            m = [np.nan if c["mean"] is None else c["mean"] for c in cells]
            s = [0.0 if c["sd"] is None else c["sd"] for c in cells]
            ax.errorbar(counts, m, yerr=s, color=color, marker="o", capsize=3,
                        label=f"ours, integration {label}")
            pr = paper["tables"][table]["rows"]
            pc = [n for n in counts if str(n) in pr]
            ax.plot(pc, [pr[str(n)][label]["mean"] for n in pc], color=color, marker="x",
                    linestyle=":", label=f"paper, integration {label}")
        ax.set_xticks(counts)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("robots")
        ax.set_ylabel("explored fraction (mean of robots)")
        ax.set_title(f"{NAMES[st]} (Table {table})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_radius(rad: dict[str, Any], paper: dict[str, Any], path: Path) -> Path:
    """Table 9 as a picture: robot-average coverage against the communication radius."""
    fig = _figure(7, 4.4)
    ax = fig.add_subplot(1, 1, 1)
    radii = sorted(rad, key=float)
    x = [float(r) for r in radii]
    m = [np.nan if rad[r]["average"]["mean"] is None else rad[r]["average"]["mean"]
         for r in radii]
    s = [rad[r]["average"]["sd"] or 0.0 for r in radii]
    ax.errorbar(x, m, yerr=s, marker="o", capsize=3, label="ours (mean of robots ± sd)")
    pr = paper["tables"]["9"]["rows"]
    px = [r for r in radii if r in pr]
    ax.plot([float(r) for r in px], [np.mean([c[0] for c in pr[r]]) for r in px], "x:",
            color="tab:red", label="paper")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("communication radius R_C [m]")
    ax.set_ylabel("explored fraction")
    ax.set_title("IAS-SS with integration, by radius (Table 9)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    return path


def _trajectory_panel(ax, data, k: int, frame_of: Any = None, title: str = "") -> None:
    """Robot k's true path in red over the walls (in W, or in a robot frame via frame_of)."""
    from matplotlib.collections import LineCollection

    pts = np.asarray(data.trajectories.get(k, []), dtype=float).reshape(-1, 2)
    if frame_of is None:
        ax.add_collection(LineCollection(data.world.all_walls.reshape(-1, 2, 2),
                                         colors="black", linewidths=1.5))
        ax.set_xlim(-0.5, data.world.width + 0.5)
        ax.set_ylim(-0.5, data.world.height + 0.5)
        ax.set_aspect("equal")
    else:
        pts = frame_of.inverse().apply(pts) if len(pts) else pts
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], color="red", linewidth=0.8)
        ax.plot(pts[0, 0], pts[0, 1], "s", color="red", markersize=4)
    if title:
        ax.set_title(title, fontsize=9)
    ax.tick_params(labelsize=7)


def _load_run(out: Path, run_dir: str):
    from swarm.runlog.reader import open_run
    from swarm.runlog.summary import load

    return load(open_run(out / run_dir), curves=False)


def plot_maps(out: Path, maps: dict[str, Any]) -> list[tuple[str, str]]:
    """Figures 5, 7, 8 and 11 from the maps suite's runs; [(file, caption)]."""
    from swarm.runlog.render import _map_panel

    made: list[tuple[str, str]] = []

    def runs(fig: str):
        a, b = maps.get(f"{fig}/local"), maps.get(f"{fig}/integrated")
        if not a or not b or a["status"] != "ok" or b["status"] != "ok":
            return None
        return _load_run(out, a["run_dir"]), _load_run(out, b["run_dir"])

    pair = runs("fig5")
    if pair:
        local, integ = pair
        robots = sorted(integ.maps)
        fig = _figure(10, 3.6 * len(robots))
        cell = integ.settings.cell_size
        for i, k in enumerate(robots):
            for j, (d, what) in enumerate(((local, "local"), (integ, "integrated"))):
                occ, corner = d.maps[k].layers()["occupancy"]
                _map_panel(fig.add_subplot(len(robots), 2, 2 * i + j + 1), occ, corner, cell,
                           "occupancy", f"robot {k}: {what} map")
        fig.tight_layout()
        fig.savefig(out / "fig5_maps.png")
        made.append(("fig5_maps.png", f"Figure 5 ({integ.world.name}, {integ.ticks} "
                     "iterations): per robot, local map (run without integration, same seed) "
                     "beside integrated map; grey unknown, black free, white occupied"))
    pair = runs("fig7-8")
    if pair:
        local, integ = pair
        robots = sorted(local.maps)
        cell = local.settings.cell_size
        fig = _figure(10, 3.6 * len(robots))
        for i, k in enumerate(robots):
            _trajectory_panel(fig.add_subplot(len(robots), 2, 2 * i + 1), local, k,
                              title=f"robot {k}: trajectory (W)")
            ph, corner = local.maps[k].layers()["pheromone"]
            _map_panel(fig.add_subplot(len(robots), 2, 2 * i + 2), ph, corner, cell,
                       "pheromone", f"robot {k}: local pheromone map")
        fig.tight_layout()
        fig.savefig(out / "fig7_trajectories_pheromone.png")
        made.append(("fig7_trajectories_pheromone.png", f"Figure 7 ({local.world.name}, "
                     f"{local.ticks} iterations, run without integration): per robot, its "
                     "trajectory beside its local pheromone map (red high, blue none)"))
        robots = sorted(integ.maps)
        fig = _figure(4.2 * len(robots), 4.2)
        for i, k in enumerate(robots):
            ph, corner = integ.maps[k].layers()["pheromone"]
            _map_panel(fig.add_subplot(1, len(robots), i + 1), ph, corner, cell, "pheromone",
                       f"robot {k}: integrated pheromone map")
        fig.tight_layout()
        fig.savefig(out / "fig8_integrated_pheromone.png")
        made.append(("fig8_integrated_pheromone.png", f"Figure 8 ({integ.world.name}, same "
                     "seed with integration): each robot's integrated pheromone map"))
    pair = runs("fig11")
    if pair:
        local, integ = pair
        gain = {k: _gain(integ, k) for k in integ.maps}
        k = max(sorted(gain), key=lambda r: gain[r])
        cell = integ.settings.cell_size
        fig = _figure(15, 4.6)
        occ, corner = local.maps[k].layers()["occupancy"]
        _map_panel(fig.add_subplot(1, 3, 1), occ, corner, cell, "occupancy",
                   f"robot {k}: local map")
        ax = fig.add_subplot(1, 3, 2)
        occ, corner = integ.maps[k].layers()["occupancy"]
        _map_panel(ax, occ, corner, cell, "occupancy", f"robot {k}: integrated map, own path")
        _trajectory_panel(ax, integ, k, frame_of=integ.starts.get(k))
        _trajectory_panel(fig.add_subplot(1, 3, 3), integ, k, title=f"robot {k}: trajectory (W)")
        fig.tight_layout()
        fig.savefig(out / "fig11_map_trajectory.png")
        made.append(("fig11_map_trajectory.png", f"Figure 11 ({integ.world.name}, "
                     f"{integ.settings.robots} robots with integration): robot {k}, whose map "
                     f"gained most from the others ({gain[k]} sectors beyond the "
                     "ones it visited), beside its local map of the same-seed run without "
                     "integration"))
    return made


def _gain(data, k: int) -> int:
    """Sectors in robot k's map that it never visited itself."""
    from swarm.core import metrics

    trace, corner = data.maps[k].layers()["trace"]
    start = data.starts.get(k)
    if start is None:
        return 0
    have = metrics.explored_sectors(trace, corner, data.settings.cell_size, start, data.world)
    own = data.own_sectors.get(k, np.zeros_like(have))
    return int((have & ~own).sum())


# -- the markdown -------------------------------------------------------------------------------

def _reach(meta: dict[str, Any]) -> str:
    s = meta.get("settings", {})
    step = s.get("speed", 0.5) * s.get("dt", 0.1)
    return (f"a robot here drives {step:.2f} m per iteration (speed {s.get('speed', 0.5):g} "
            f"m/s x dt {s.get('dt', 0.1):g} s), at most {step * meta['scale']['iterations']:.0f} m "
            f"in {meta['scale']['iterations']} iterations; the paper gives 0.5 m/s but not the "
            "length of an iteration, so how far its robots got is unknown")


def _why(gap_lower: bool, meta: dict[str, Any]) -> str:
    """A pointer to the likeliest cause of a gap (spelt out once, under 'Why ...')."""
    if gap_lower:
        return ("The likeliest cause is the path length: " + _reach(meta).split(";")[0]
                + " (see 'Why our figures may differ').")
    return ("Higher figures can come from our idealised world: noise off, exact rendezvous "
            "(see 'Why our figures may differ').")


def _lower(pairs: Sequence[tuple[str, float | None, float | None]]) -> bool:
    d = [o - p for _, o, p in pairs if o is not None and p is not None]
    return bool(d) and float(np.mean(d)) < 0


def _section_strategy(st: dict[str, Any], paper: dict[str, Any], meta: dict[str, Any],
                      out: Path) -> list[str]:
    t2, pt = st["table2"], paper["tables"]["2"]
    lines = ["## Table 2: IAS-SS against the uniform strategy",
             f"{pt['world']}, {pt['robots']} robots, integration on. Value of a trial: the mean "
             "over its robots of the explored fraction at the last iteration; mean and sd over "
             "trials.", ""]
    rows = []
    for key in ("ias-ss", "uniform"):
        c = t2[key]
        rows.append([NAMES[key], f2(c["mean"]), f2(c["sd"]), str(c["n"]),
                     f2(pt["rows"][key]["mean"]), f2(pt["rows"][key]["sd"]),
                     " / ".join(ms(r) for r in c["robots"]), ms(c["team"]),
                     str(c["failed"])])
    lines += _table(["strategy", "ours mean", "ours sd", "trials", "paper mean", "paper sd",
                     "ours per robot", "ours team (union)", "failed"], rows)
    test = t2["test"]
    p = pt["test"]
    lines += ["", f"Unpaired t-test with unequal variances (Welch, `scipy.stats.ttest_ind("
              f"equal_var=False)`): t = {ft(test['t'])}, df = {f2(test['df'])}, two-sided "
              f"p = {fp(test['p'])}, one-sided p (IAS-SS > uniform) = {fp(test['p_one'])}. "
              f"Paper: t = {p['t']}, df = {p['df']}, t_tabled = {p['t_tabled']} (one-sided, "
              f"p = {p['alpha']}).", ""]
    ok, _ = claim_strategy(st)
    pairs = [(NAMES[k], t2[k]["mean"], pt["rows"][k]["mean"]) for k in ("ias-ss", "uniform")]
    lines.append(f"The claim that IAS-SS explores more than uniform {verdict(ok)} here. "
                 + compare(pairs) + " " + _why(_lower(pairs), meta))
    curves = st.get("curves")
    if curves:
        lines += ["", "### Figures 9 and 10: exploration against iteration", ""]
        for fig, key in (("9", "uniform"), ("10", "ias-ss")):
            name = f"fig{fig}_{key}.png"
            if curves[key]["n"]:
                plot_curves(curves, key, out / name)
                lines.append(f"![Figure {fig}: {NAMES[key]}]({name})")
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
            rows.append([f"{n} (ours)", *[ms(c) for c in ours], *["-"] * (width - n)])
            if theirs:
                rows.append([f"{n} (paper)", *[ms(c) for c in theirs], *["-"] * (width - n)])
                pairs += [(f"{robots_label(n)}, R{k + 1}", ours[k]["mean"], theirs[k][0])
                          for k in range(n)]
        lines += _table(["robots", *[f"R{k + 1}" for k in range(width)]], rows)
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
                rows.append([str(n) if first else "", label, f2(c["mean"]), f2(c["sd_robots"]),
                             f2(c["sd"]), str(c["n"]),
                             f2(pr[label]["mean"]) if pr else "-",
                             f2(pr[label]["sd"]) if pr else "-",
                             (("identical runs" if test.get("identical") else ft(test["t"]))
                              if first else ""),
                             str(test["df"]) if first and test["df"] is not None else "",
                             fp(test["p"]) if first else "", fp(test["p_one"]) if first else "",
                             (f2(pr["t"]) if pr else "-") if first else ""])
                if pr:
                    pairs.append((f"{robots_label(n)}, integration {label}", c["mean"],
                                  pr[label]["mean"]))
        lines += _table(["robots", "integration", "ours mean", "ours sd (robots)",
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
    flat = "; ".join(f"{NAMES[st]} slope {f2(t['slope'])} per robot, two-sided p = {fp(t['p'])}"
                     for st, t in no.items() if t["slope"] is not None)
    lines += ["![coverage by robot count](integration_coverage.png)", "",
              f"Coverage grows with the number of robots with integration on: {verdict(ok)}. "
              f"{text} Without integration (the paper: coverage does not depend on the count): "
              f"{flat or 'too few points'}.", ""]
    return lines


def _section_radius(rad: dict[str, Any], paper: dict[str, Any], meta: dict[str, Any],
                    out: Path) -> list[str]:
    pt = paper["tables"]["9"]
    radii = sorted(rad, key=float)
    width = max(len(rad[r]["robots"]) for r in radii)
    rows, pairs = [], []
    for r in radii:
        c = rad[r]
        rows.append([f"{r} m (ours)", *[ms(x) for x in c["robots"]], ms(c["average"]),
                     f2(c["integrations"]["mean"]), str(c["failed"])])
        theirs = pt["rows"].get(r)
        if theirs:
            rows.append([f"{r} m (paper)", *[ms(x) for x in theirs],
                         f2(float(np.mean([x[0] for x in theirs]))), "", ""])
            pairs += [(f"{r} m R{k + 1}", c["robots"][k]["mean"], theirs[k][0])
                      for k in range(min(len(theirs), len(c["robots"])))]
    plot_radius(rad, paper, out / "radius_coverage.png")
    means = {r: rad[r]["average"]["mean"] for r in radii if rad[r]["average"]["mean"] is not None}
    best = max(means, key=lambda r: means[r]) if means else None
    shape = (f"Our best radius is {best} m ({f2(means[best])}); the paper peaks at 16 m (0.99) "
             "and decays slowly beyond 24 m, which it puts down to more integrations slowing "
             "exploration." if best else "")
    lines = ["## Table 9: communication radius", f"{pt['world']}, {width} robots, IAS-SS, "
             "integration on.", ""]
    lines += _table(["radius", *[f"R{k + 1}" for k in range(width)], "average",
                     "integrations per robot", "failed"], rows)
    lines += ["", "![coverage by radius](radius_coverage.png)", "",
              shape + " " + compare(pairs) + " " + _why(_lower(pairs), meta), ""]
    return lines


def _zygote_text(state: str) -> str:
    """How the call started its trials' processes (`swarm experiment --zygote`)."""
    if state == "used":
        return ("forked from one zygote that had loaded their modules (`--zygote`), each in "
                "its own session with its own log and Zenoh session")
    if state == "off":
        return "each a fresh interpreter (`--no-zygote`)"
    if state == "not needed":
        return "none started (every run was reused)"
    return f"each a fresh interpreter ({state})"


def write_report(out: Path, stats: dict[str, Any], rows: Sequence[dict[str, Any]],
                 meta: dict[str, Any]) -> Path:
    """OUT/report.md and its PNGs from the statistics and the run's facts."""
    paper = load_paper()
    lines = [f"# swarm-map experiments: {meta['suite']}", ""]
    if not meta["paper_scale"]:
        sc = meta["scale"]
        lines += [f"> Not the paper's scale (10 trials of 1000 iterations): {sc['trials']} "
                  f"trials of {sc['iterations']} iterations. Verdicts are about these numbers "
                  "only.", ""]
    lines += ["## Claims", "",
              f"A claim holds when our mean is higher and the one-sided p < {ALPHA} (the "
              "paper's tests compare t_cal with the one-sided t_tabled = 1.83 at p = 0.05); "
              "two-sided p-values are given too.", ""]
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
    if not any(k in stats for k in ("strategy", "integration")):
        lines.append("- No claim is tested by this suite.")
    lines += ["", "## Run", "", f"- command: `{meta['command']}`",
              f"- started {meta['started']} on {meta['machine']}",
              f"- {meta['trials']} trials, {meta['distinct_runs']} distinct runs: "
              f"{meta['ran']} run now, {meta['reused']} reused from an earlier call with the "
              f"same settings, {len(meta['failed'])} failed after a retry, "
              f"{len(meta['retried'])} needed a retry"
              + (" (a lone robot merges nothing: with one robot, integration on and off are "
                 "one run)" if "integration" in meta.get("suites", []) else ""),
              f"- time: runs {meta['run_phase_s']:.0f} s wall with {meta['jobs']} at a time "
              f"(the runs of this call: sum {meta['run_wall_sum_s']:.0f} s, mean "
              f"{f2(meta['run_wall_mean_s'])} s per run; every run of the suite when it ran: "
              f"sum {meta['all_runs_wall_sum_s']:.0f} s); whole call {meta['total_s']:.0f} s "
              "up to this report",
              *([f"- processes: {_zygote_text(meta['zygote'])}"] if "zygote" in meta else []),
              f"- base seed {meta['base_seed']}, trial i seeded from (base seed, i); "
              f"settings changed by --set: {', '.join(meta['overrides']) or 'none'}", ""]
    if "strategy" in stats:
        lines += _section_strategy(stats["strategy"], paper, meta, out)
    if "integration" in stats:
        lines += _section_integration(stats["integration"], paper, meta, out)
    if "radius" in stats:
        lines += _section_radius(stats["radius"], paper, meta, out)
    if "maps" in stats:
        lines += ["## Figures 5, 7, 8 and 11: maps", "",
                  "'Local' is the same-seed run with --no-integration, 'integrated' the run "
                  "with integration; maps are drawn in each robot's own frame (+ marks its "
                  "start).", ""]
        try:
            made = plot_maps(out, stats["maps"])
        except Exception as exc:  # a picture must not cost the report
            made = []
            lines += [f"Could not draw the maps: {type(exc).__name__}: {exc}", ""]
        for name, caption in made:
            lines += [f"![{caption}]({name})", "", caption + ".", ""]
        missing = {"fig5", "fig7-8", "fig11"} - {c.split("/")[0] for c, v in
                                                 stats["maps"].items() if v["status"] == "ok"}
        if missing:
            lines += [f"Not drawn (a run failed): {', '.join(sorted(missing))}.", ""]
    bad = [r for r in rows if r["status"] != "ok"]
    lines += ["## Failed and retried trials", ""]
    if bad:
        lines += [f"{len(bad)} trials failed twice and count in no statistic (n in the "
                  "tables says how many remained):", ""]
        lines += [f"- {r['suite']} {r['condition']} trial {r['trial']} (seed {r['seed']}): "
                  f"{r['error']} - logs in `{r['run_dir']}`" for r in bad]
    else:
        lines.append("None failed." + (f" Retried once and then fine: "
                                       f"{', '.join(meta['retried'])}." if meta["retried"]
                                       else ""))
    lines += ["", "## Why our figures may differ from the paper's", "",
              "- The world: our own 2-D simulation (disc robots, an ideal laser of "
              "181 beams, walls drawn after the paper's Figure 4) against Player/Stage's "
              "Pioneer 2DX with a SICK LMS 200.",
              f"- The path length: {_reach(meta)}. Lower coverage is what a shorter path "
              "gives.",
              "- Idealised sensing: sensor and odometry noise are off by default (`noise`), and "
              "a rendezvous measures the relative pose exactly; both can make our maps and "
              "merges better than the paper's.",
              "- The paper gives neither the deposit strength delta nor the length of an "
              "iteration; both are settings here with documented defaults, not tuned per suite.",
              "- The measure: a robot's explored fraction counts the sectors holding a cell of "
              "its trace layer (cells under a robot's disc, its own or merged from others), "
              "placed in the world with its true start pose; the paper counts sectors "
              "'represented by the map of each robot', visited or received.",
              "- The statistics: one value per trial (the mean of its robots); Welch's df is "
              "not the paper's 9; the paper's Tables 5 and 8 average per-robot deviations; its "
              "t column is partly damaged in the source (see the notes under Tables 5 and 8).",
              "", "## Files", "",
              "- `trials.csv`: one row per trial with its settings and figures "
              "(`run_dir` holds its run.mcap and summary.json; `swarm replay RUN_DIR --render "
              "DIR` draws its maps)",
              "- `stats.json`: every number of this report", "- `*.png`: the plots above", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path

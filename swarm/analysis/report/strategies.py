"""The report's comparison of IAS-SS with uniform and frontier exploration: a table per
suite, where IAS-SS wins and where it loses (paired tests on the same seeds, computed from
the trials), and what the frontier strategy did once it ran out of frontiers."""

from __future__ import annotations

from typing import Any

from swarm.analysis.report.claims import NAMES, fmt_mean_sd, fmt_p, markdown_table, plural
from swarm.analysis.statistics import ALPHA


def _cell(c: dict[str, Any]) -> str:
    """mean ± sd, with two decimals for fractions and none for ticks."""
    if c["mean"] is None:
        return "-"
    if abs(c["mean"]) > 2:
        return (f"{c['mean']:.0f} (one trial, no sd)" if c["sd"] is None else
                f"{c['mean']:.0f} ± {c['sd']:.0f}")
    return fmt_mean_sd(c)


def _se_cell(c: dict[str, Any]) -> str:
    """SE, saying so when no trial visited every sector (the figure is then the run length)."""
    if c["n"] and not c["se_reached"]:
        return f"not reached in any trial (>= {c['exploration_time']['mean']:.0f})"
    return _cell(c["exploration_time"])


def versus_table(v: dict[str, Any]) -> list[str]:
    """Each figure's mean ± sd per strategy, and IAS-SS's paired difference to each other."""
    present = v["strategies"]
    others = [st for st in present if st != "ias-ss"]
    head = ["figure", *[NAMES[st] for st in present],
            *[f"IAS-SS - {NAMES[o]} (p)" for o in others if "ias-ss" in present]]
    rows = []
    for col, label, higher in v["figures"]:
        row = [f"{label} ({'higher' if higher else 'lower'} is better)"]
        row += [_se_cell(v["cells"][st]) if col == "exploration_time" else
                _cell(v["cells"][st][col]) for st in present]
        if "ias-ss" in present:
            for o in others:
                t = v["tests"][o][col]
                d = t["diff"]
                row.append("-" if d is None else
                           (f"{d:+.0f}" if abs(d) > 2 else f"{d:+.3f}") + f" ({fmt_p(t['p'])})")
        rows.append(row)
    return markdown_table(head, rows)


def wins_and_losses(v: dict[str, Any], other: str) -> str:
    """Where IAS-SS is better than `other`, where worse, where neither (p >= ALPHA)."""
    if "ias-ss" not in v["strategies"] or other not in v["tests"]:
        return f"IAS-SS and {NAMES[other]} were not both run."
    wins, losses, ties = [], [], []
    for col, label, _ in v["figures"]:
        t = v["tests"][other][col]
        text = label.split(",")[0]
        why = f"p = {fmt_p(t['p'])}" if t["p"] is not None else "the same gap in every trial"
        if t["better"] == "ias-ss":
            wins.append(f"{text} ({why})")
        elif t["better"] == other:
            losses.append(f"{text} ({why})")
        else:
            ties.append(text)
    n = v["cells"]["ias-ss"]["n"]
    parts = [f"- Against {NAMES[other]} on the same {n} seeds (paired t-test, significant "
             f"below two-sided p = {ALPHA}), IAS-SS wins on "
             + ("; ".join(wins) if wins else "no figure"),
             "loses on " + ("; ".join(losses) if losses else "no figure")]
    if ties:
        parts.append("and neither is better on " + "; ".join(ties))
    return ", ".join(parts) + "."


def fallback_text(v: dict[str, Any]) -> str:
    """What the frontier robots did once no frontier was left."""
    c = v["cells"].get("frontier")
    if c is None or not c["n"]:
        return ""
    fb = c["fallback"]
    if not fb["robots"]:
        return (f"No frontier robot ran out of frontiers ({fb['of']} robots over {c['n']} "
                "trials): frontier steered by its plans all along.")
    share = fb["share"]["mean"]
    return (f"{fb['robots']} of {fb['of']} frontier robots ran out of frontiers, on average "
            f"at tick {fb['at']['mean']:.0f}, and steered by IAS-SS from then on "
            f"(frontier's fallback: {100 * (share or 0):.0f} % of its robot-ticks on average).")


def se_note(v: dict[str, Any]) -> str:
    parts = [f"{NAMES[st]} {c['se_reached']} of {c['n']}" for st, c in v["cells"].items()]
    return ("SE, trials in which every sector was visited: " + ", ".join(parts)
            + "; a trial that never got there counts the run's length (a lower bound).")


def comparison(v: dict[str, Any]) -> list[str]:
    """The table, the wins and losses of IAS-SS, the fallback and the SE note."""
    lines = versus_table(v)
    lines += [""] + [wins_and_losses(v, o) for o in ("frontier", "uniform")
                     if o in v["tests"]]
    return lines + ["", fallback_text(v), "", se_note(v), ""]


def section_versus(v: dict[str, Any]) -> list[str]:
    """The strategy suite's comparison of IAS-SS with uniform and frontier."""
    lines = ["### IAS-SS against uniform and frontier exploration", "",
             "Frontier: nearest reachable frontier on each robot's own (merged) occupancy grid "
             "(Yamauchi 1997), IAS-SS once none is left. Mean ± sd over trials.", ""]
    return lines + comparison(v)


def section_surveillance(v: dict[str, Any], meta: dict[str, Any]) -> list[str]:
    """The surveillance suite's section: SE and SI of the three strategies."""
    sc = meta["scale"]
    world = meta.get("world") or "rooms1"
    lines = ["## Surveillance: SE and SI over a long run", "",
             f"{world}, {sc.get('surveillance_robots', 3)} robots with integration, "
             f"{sc['iterations']} iterations, {plural(sc['trials'], 'trial')} per strategy on the same "
             "seeds. SE: the tick by which every sector has been visited by some robot; SI: "
             "the longest interval between two consecutive visits of any sector, the start "
             "and the end of the run counting as visits (the paper's criteria, Section 5). "
             "Mean ± sd over trials.", ""]
    return lines + comparison(v)

"""Our figures beside the paper's (`swarm.analysis.paper`), the claims tested at the
paper's significance level, and the formatting every section of the report shares."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from swarm.analysis.paper import load_paper
from swarm.analysis.statistics import ALPHA

NAMES = {"ias-ss": "IAS-SS", "uniform": "uniform", "frontier": "frontier"}


PER_ROBOT_TABLES = (("3", "uniform", "yes"), ("4", "uniform", "no"), ("6", "ias-ss", "yes"),
                    ("7", "ias-ss", "no"))


def fmt_num(x: float | None) -> str:
    """A number with two decimals (means, deviations, slopes), `-` when missing."""
    return "-" if x is None else f"{x:.2f}"


def fmt_p(p: float | None) -> str:
    """A p-value: three significant digits, `<1e-6` below that."""
    if p is None:
        return "-"
    return "<1e-6" if p < 1e-6 else f"{p:.3g}"


def fmt_t(t: float | None) -> str:
    """A t statistic: two decimals, or three significant digits when huge."""
    if t is None:
        return "-"
    return f"{t:.3g}" if abs(t) >= 1000 else f"{t:.2f}"


def plural(n: int | str, word: str) -> str:
    """`1 trial`, `3 trials`."""
    return f"{n} {word}" + ("" if int(n) == 1 else "s")


def robots_label(n: int | str) -> str:
    """`1 robot`, `3 robots`."""
    return plural(n, "robot")


def fmt_mean_sd(cell: dict[str, Any] | Sequence[float] | None) -> str:
    """`mean ± sd` of a stats cell or a paper pair."""
    if cell is None:
        return "-"
    m, s = (cell["mean"], cell["sd"]) if isinstance(cell, dict) else cell
    if m is None:
        return "-"
    return f"{m:.2f} (one trial, no sd)" if s is None else f"{m:.2f} ± {s:.2f}"


def markdown_table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """The lines of a Markdown table with these column heads and rows."""
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


UNDECIDED_TEXT = ("UNDECIDED: too few finished trials for the claim's test (it needs two per "
                  "side), so the claim is neither held nor refuted by these runs.")


def verdict(ok: bool | None) -> str:
    """A claim's verdict in bold: it holds, does not, or too few trials to say."""
    return {True: "**HOLDS**", False: "**DOES NOT HOLD**",
            None: "**UNDECIDED** (too few trials for its test)"}[ok]


def compare(pairs: Sequence[tuple[str, float | None, float | None]]) -> str:
    """One sentence on how our means sit against the paper's: (label, ours, paper). It gives
    the signed mean beside the mean |ours - paper|, which alone hides gaps that cancel."""
    both = [(lab, o, p) for lab, o, p in pairs if o is not None and p is not None]
    if not both:
        return "No cell has both our figure and the paper's."
    d = np.array([o - p for _, o, p in both])
    lab, o, p = both[int(np.argmax(np.abs(d)))]
    lower, higher = int((d < 0).sum()), int((d > 0).sum())
    equal = len(d) - lower - higher
    return (f"Over these {plural(len(d), 'cell')}, our means are lower than the paper's in "
            f"{lower} and higher in {higher}" + (f" (equal in {equal})" if equal else "")
            + f"; ours - paper is {d.mean():+.3f} on average and |ours - paper| "
            f"{np.abs(d).mean():.3f} (the gap of 'How far from the paper'); the largest gap "
            f"is {lab}: {o:.2f} against {p:.2f}.")


def claim_strategy(st: dict[str, Any]) -> tuple[bool | None, str]:
    """Table 2's claim, IAS-SS explores more than uniform: the verdict and its figures."""
    t2 = st["table2"]
    test = t2["test"]
    a, b = t2["ias-ss"], t2["uniform"]
    if test["p_one"] is None:
        return None, (f"too few trials for a test (IAS-SS n = {a['n']}, uniform n = {b['n']})")
    ok = a["mean"] > b["mean"] and test["p_one"] < ALPHA
    pt = load_paper()["tables"]["2"]
    rows = pt["rows"]
    return ok, (f"IAS-SS {fmt_mean_sd(a)} against uniform {fmt_mean_sd(b)} "
                f"(n = {a['n']}, {b['n']}); Welch t = {fmt_t(test['t'])}, "
                f"df = {test['df']:.1f}, one-sided p = {fmt_p(test['p_one'])} "
                f"(two-sided {fmt_p(test['p'])}). Paper: {fmt_mean_sd(rows['ias-ss'])} against "
                f"{fmt_mean_sd(rows['uniform'])}, t = {pt['test']['t']}.")


def claim_integration(it: dict[str, Any], strategy: str) -> tuple[bool | None, str]:
    parts: list[str] = []
    oks: list[bool | None] = []
    for n in it["counts"]:
        if n < 2:
            continue
        side = it["averages"][strategy][str(n)]
        test = side["test"]
        if test["p_one"] is None:
            oks.append(None)
            parts.append(f"{robots_label(n)}: {fmt_num(side['yes']['mean'])} with, "
                         f"{fmt_num(side['no']['mean'])} without (no test: n = {test['n']})")
            continue
        ok = side["yes"]["mean"] > side["no"]["mean"] and test["p_one"] < ALPHA
        oks.append(ok)
        parts.append(f"{robots_label(n)}: {fmt_num(side['yes']['mean'])} with, "
                     f"{fmt_num(side['no']['mean'])} without, paired t = {fmt_t(test['t'])}, "
                     f"one-sided p = {fmt_p(test['p_one'])}"
                     + ("" if ok else " (fails)"))
    if not oks:
        return None, "no robot count >= 2 was run"
    result = False if False in oks else None if None in oks else True
    return result, "; ".join(parts) + "."


def claim_growth(it: dict[str, Any]) -> tuple[bool | None, str]:
    parts: list[str] = []
    oks: list[bool | None] = []
    for st in ("ias-ss", "uniform"):
        tr = it["trend"][st]["yes"]
        means = tr["means"]
        seq = ", ".join(f"{n}: {fmt_num(m)}" for n, m in means.items())
        falls = [f"{a} -> {b}" for a, b in zip(list(means), list(means)[1:], strict=False)
                 if means[a] is not None and means[b] is not None and means[b] < means[a]]
        if tr["p_one"] is None:
            oks.append(None)
            parts.append(f"{NAMES[st]}: means by robot count {seq}; too few points for a trend")
            continue
        ok = tr["slope"] > 0 and tr["p_one"] < ALPHA
        oks.append(ok)
        parts.append(f"{NAMES[st]}: means by robot count {seq}; slope {tr['slope']:+.3f} per "
                     f"robot, one-sided p = {fmt_p(tr['p_one'])}"
                     + (f"; falls at {', '.join(falls)}" if falls else "; rises at every step"))
    result = False if False in oks else None if None in oks else True
    return result, "; ".join(parts) + "."

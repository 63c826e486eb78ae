"""The paper's numbers, our figures beside them, and the claims tested at the paper's significance level."""

from __future__ import annotations

import json
from collections.abc import Sequence
from importlib import resources
from typing import Any

import numpy as np

ALPHA = 0.05  # significance level of every claim (the paper's)


NAMES = {"ias-ss": "IAS-SS", "uniform": "uniform", "frontier": "frontier"}


PER_ROBOT_TABLES = (("3", "uniform", "yes"), ("4", "uniform", "no"), ("6", "ias-ss", "yes"),
                    ("7", "ias-ss", "no"))


def load_paper() -> dict[str, Any]:
    """The paper's Tables 2-9 (`tables` keyed by table number)."""
    return json.loads(resources.files("swarm").joinpath("data/paper_tables.json").read_text())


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
    parts: list[str] = []
    oks: list[bool | None] = []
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
    parts: list[str] = []
    oks: list[bool | None] = []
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

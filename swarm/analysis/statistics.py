"""The statistics primitives of every table: mean and sd, Welch's and the paired t-test,
a trend's slope, and the trial rows they count (finished, failed, in the measure a row
names). Pure functions of the trial rows, so a table can be re-checked from trials.csv."""

from __future__ import annotations

import functools
import math
import warnings
from collections.abc import Callable, Iterable, Sequence
from typing import Any

import numpy as np

from swarm.analysis.paper import ALPHA

__all__ = ["ALPHA", "PAPER_SUITES", "as_measured", "failed_count", "mean_sd", "measures",
           "ok_rows", "paired", "trend", "welch"]


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def mean_sd(values: Iterable[float | None]) -> dict[str, Any]:
    """n, mean and sample standard deviation (ddof 1; None below two values)."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    return {"n": int(len(v)), "mean": _num(float(v.mean())) if len(v) else None,
            "sd": _num(float(v.std(ddof=1))) if len(v) > 1 else None}


def _quiet(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run a test without scipy's warnings about near-constant samples (the figures say it)."""
    @functools.wraps(fn)
    def wrapped(*args: Any, **kw: Any) -> Any:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return fn(*args, **kw)

    return wrapped


@_quiet
def welch(a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    """Unpaired t-test with unequal variances (Welch), a against b: t, df, two-sided p
    and the one-sided p of 'a > b' (the paper's test: t_cal against the one-sided t table)."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return {"t": None, "df": None, "p": None, "p_one": None, "n": [len(a), len(b)]}
    two = stats.ttest_ind(a, b, equal_var=False)
    one = stats.ttest_ind(a, b, equal_var=False, alternative="greater")
    return {"t": _num(two.statistic), "df": _num(getattr(two, "df", float("nan"))),
            "p": _num(two.pvalue), "p_one": _num(one.pvalue), "n": [len(a), len(b)]}


@_quiet
def paired(a: Sequence[float], b: Sequence[float]) -> dict[str, Any]:
    """Paired t-test of a against b (same seeds): t, df, two-sided p, one-sided p of a > b."""
    from scipy import stats

    n = len(a)
    if n < 2 or np.all(np.asarray(a) == np.asarray(b)):
        return {"t": None, "df": n - 1 if n else None, "p": None, "p_one": None, "n": n,
                "identical": bool(n and np.all(np.asarray(a) == np.asarray(b)))}
    two = stats.ttest_rel(a, b)
    one = stats.ttest_rel(a, b, alternative="greater")
    return {"t": _num(two.statistic), "df": n - 1, "p": _num(two.pvalue),
            "p_one": _num(one.pvalue), "n": n, "identical": False}


@_quiet
def trend(x: Sequence[float], y: Sequence[float]) -> dict[str, Any]:
    """Least-squares slope of y on x with the one-sided p of a positive slope."""
    from scipy import stats

    if len(set(x)) < 2 or len(x) < 3:
        return {"slope": None, "p": None, "p_one": None, "r": None, "n": len(x)}
    two = stats.linregress(x, y)
    one = stats.linregress(x, y, alternative="greater")
    return {"slope": _num(two.slope), "p": _num(two.pvalue), "p_one": _num(one.pvalue),
            "r": _num(two.rvalue), "n": len(x)}


def ok_rows(rows: Iterable[dict[str, Any]], **match: Any) -> list[dict[str, Any]]:
    """The rows of finished trials whose columns hold the values of `match`."""
    return [r for r in rows if r["status"] == "ok"
            and all(r[k] == v for k, v in match.items())]


def failed_count(rows: Iterable[dict[str, Any]], **match: Any) -> int:
    """How many trials whose columns hold the values of `match` failed."""
    return sum(1 for r in rows if r["status"] != "ok"
               and all(r[k] == v for k, v in match.items()))


PAPER_SUITES = ("strategy", "integration", "radius")  # the suites of the paper's tables


def as_measured(row: dict[str, Any]) -> dict[str, Any]:
    """A paper suite's row with its `explored` columns holding the measure its
    `explored_measure` names: `mapped` reads the `explored_mapped` ones in their place."""
    if row.get("explored_measure") != "mapped" or row["suite"] not in PAPER_SUITES:
        return row
    out = dict(row)
    for name in ("team_explored", "robot_mean_explored",
                 *(f"r{k}_explored" for k in range(int(row["robots"])))):
        out[name] = row.get(f"{name}_mapped")
    return out


def measures(rows: Iterable[dict[str, Any]]) -> list[str]:
    """The explored measures the paper suites' rows were compared with (normally one)."""
    return sorted({r.get("explored_measure") or "visited" for r in rows
                   if r["suite"] in PAPER_SUITES})

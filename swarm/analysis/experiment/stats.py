"""Every table's statistics from the trial rows alone, so they can be re-checked from the CSV."""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.experiment.execute import Outcome
from swarm.analysis.experiment.plan import COMPARED, STRATEGIES, Trial
from swarm.core.keys import Topics


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def mean_sd(values: Iterable[float | None]) -> dict[str, Any]:
    """n, mean and sample standard deviation (ddof 1; None below two values)."""
    v = np.asarray([x for x in values if x is not None], dtype=float)
    return {"n": int(len(v)), "mean": _num(float(v.mean())) if len(v) else None,
            "sd": _num(float(v.std(ddof=1))) if len(v) > 1 else None}


def _quiet(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run a test without scipy's warnings about near-constant samples (the figures say it)."""
    import functools
    import warnings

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


def _ok(rows: Iterable[dict[str, Any]], **match: Any) -> list[dict[str, Any]]:
    return [r for r in rows if r["status"] == "ok"
            and all(r[k] == v for k, v in match.items())]


def _per_robot(rows: Sequence[dict[str, Any]], robots: int) -> list[dict[str, Any]]:
    return [mean_sd(r[f"r{k}_explored"] for r in rows) for k in range(robots)]


def _failed(rows: Iterable[dict[str, Any]], **match: Any) -> int:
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


def analyse(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Every table's statistics from the trial rows alone (as read back from trials.csv).

    The unit of a test is a trial: its robots' mean explored fraction at the end, in the
    measure its `explored_measure` column names (`as_measured`).
    """
    out: dict[str, Any] = {}
    by_suite: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by_suite.setdefault(r["suite"], []).append(as_measured(r))
    if any(name in by_suite for name in PAPER_SUITES):
        out["explored_measure"] = " ".join(measures(rows))
    if "strategy" in by_suite:
        rs = by_suite["strategy"]
        t2: dict[str, Any] = {}
        for st in COMPARED:
            ok = _ok(rs, strategy=st)
            robots = max((r["robots"] for r in ok), default=0)
            t2[st] = {**mean_sd(r["robot_mean_explored"] for r in ok),
                      "robots": _per_robot(ok, robots),
                      "team": mean_sd(r["team_explored"] for r in ok),
                      "failed": _failed(rs, strategy=st)}
        t2["test"] = welch([r["robot_mean_explored"] for r in _ok(rs, strategy="ias-ss")],
                           [r["robot_mean_explored"] for r in _ok(rs, strategy="uniform")])
        from swarm.analysis.experiment.versus import EXPLORATION, versus

        out["strategy"] = {"table2": t2, "versus": versus(rs, EXPLORATION)}
    if "surveillance" in by_suite:
        from swarm.analysis.experiment.versus import SURVEILLANCE, versus

        out["surveillance"] = versus(by_suite["surveillance"], SURVEILLANCE)
    if "integration" in by_suite:
        out["integration"] = _integration(by_suite["integration"])
    if "radius" in by_suite:
        rs = by_suite["radius"]
        radii = sorted({r["radius"] for r in rs})
        out["radius"] = {f"{rad:g}": {
            "robots": _per_robot(_ok(rs, radius=rad), max(r["robots"] for r in rs)),
            "average": mean_sd(r["robot_mean_explored"] for r in _ok(rs, radius=rad)),
            "team": mean_sd(r["team_explored"] for r in _ok(rs, radius=rad)),
            "integrations": mean_sd(
                float(np.mean([r[f"r{k}_integrations"] for k in range(r["robots"])]))
                for r in _ok(rs, radius=rad)),
            # ticks stood still for merges (`merge_cost_*`), per robot
            "stood_still": mean_sd(
                float(np.mean([r.get(f"r{k}_stood_still") or 0 for k in range(r["robots"])]))
                for r in _ok(rs, radius=rad)),
            "failed": _failed(rs, radius=rad)} for rad in radii}
    if "maps" in by_suite:
        out["maps"] = {r["condition"]: {"status": r["status"], "run_dir": r["run_dir"]}
                       for r in by_suite["maps"]}
    if "faults" in by_suite:
        from swarm.analysis.experiment.faults import fault_stats

        out["faults"] = fault_stats(by_suite["faults"])
    return out


def _integration(rs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Tables 3, 4, 6, 7 (per robot), 5 and 8 (averages, paired t-tests) and the trend of
    coverage with the number of robots."""
    counts = sorted({r["robots"] for r in rs})
    per_robot: dict[str, Any] = {}
    averages: dict[str, Any] = {}
    trends: dict[str, Any] = {}
    for st in STRATEGIES:
        per_robot[st] = {"yes": {}, "no": {}}
        averages[st] = {}
        trends[st] = {}
        for n in counts:
            side: dict[str, Any] = {}
            for label, on in (("yes", True), ("no", False)):
                ok = _ok(rs, strategy=st, robots=n, integration=on)
                cells = _per_robot(ok, n)
                per_robot[st][label][str(n)] = cells
                sds = [c["sd"] for c in cells if c["sd"] is not None]
                side[label] = {**mean_sd(r["robot_mean_explored"] for r in ok),
                               "sd_robots": float(np.mean(sds)) if sds else None,
                               "failed": _failed(rs, strategy=st, robots=n, integration=on)}
            yes = {r["trial"]: r["robot_mean_explored"]
                   for r in _ok(rs, strategy=st, robots=n, integration=True)}
            no = {r["trial"]: r["robot_mean_explored"]
                  for r in _ok(rs, strategy=st, robots=n, integration=False)}
            both = sorted(set(yes) & set(no))
            side["test"] = paired([yes[i] for i in both], [no[i] for i in both])
            averages[st][str(n)] = side
        for label, on in (("yes", True), ("no", False)):
            ok = _ok(rs, strategy=st, integration=on)
            trends[st][label] = {**trend([r["robots"] for r in ok],
                                         [r["robot_mean_explored"] for r in ok]),
                                 "means": {str(n): averages[st][str(n)][label]["mean"]
                                           for n in counts}}
    return {"counts": counts, "per_robot": per_robot, "averages": averages,
            "trend": trends}


def explored_by_snapshot(run_dir: Path) -> Iterator[tuple[int, dict[int, np.ndarray], int]]:
    """(tick, {robot: its explored sectors}, sector count) after each map snapshot of a run's
    log, from the snapshots and the true start poses alone."""
    from swarm.core import metrics
    from swarm.core.geometry import Pose2D
    from swarm.core.messages import MapSnapshot, Truth
    from swarm.core.snapshot import TileMap, decode_tiles
    from swarm.runlog.reader import open_run
    from swarm.runlog.summary import run_header

    log = open_run(run_dir)
    _, s, world = run_header(log)
    starts: dict[int, Pose2D] = {}
    maps: dict[int, TileMap] = {}
    sectors: dict[int, np.ndarray] = {}
    # the start poses first: a snapshot of tick 0 may be logged before the truth of tick 0
    for _topic, _ns, payload in log.iter_raw(topics=[Topics.WORLD_TRUTH]):
        for k, x, y, th in Truth.decode(payload).starts:
            starts.setdefault(k, Pose2D(x, y, th))
        if len(starts) == s.robots:
            break
    topics = [Topics.robot_map(k) for k in range(s.robots)]
    for topic, _ns, payload in log.iter_raw(topics=topics):
        msg = MapSnapshot.decode(payload, sender=int(topic.split("/")[3]))
        tm = maps.setdefault(msg.robot, TileMap(s.tile_cells, s.cell_size, s.rho))
        tm.apply(decode_tiles(msg.tiles, s.tile_cells, s.max_message_bytes), msg.keyframe,
                 msg.map_time)
        if msg.robot in starts:
            trace, corner = tm.dense("trace")
            sectors[msg.robot] = metrics.explored_sectors(trace, corner, s.cell_size,
                                                          starts[msg.robot], world)
            yield msg.t, sectors, world.n_sectors


def team_curve(run_dir: Path) -> list[tuple[int, float]]:
    """[(tick, team explored fraction)] from a run's log: the union of the robots' explored
    sectors at each map snapshot (cached in the run directory as team_curve.json)."""
    cache = run_dir / "team_curve.json"
    if cache.exists():
        return [(int(t), float(f)) for t, f in json.loads(cache.read_text())]
    points: dict[int, float] = {}
    for t, sectors, _ in explored_by_snapshot(run_dir):
        points[t] = float(np.mean(np.logical_or.reduce(list(sectors.values()))))
    curve = sorted(points.items())
    cache.write_text(json.dumps(curve))
    return curve


def curve_stats(trials: Sequence[Trial], outcomes: dict[str, Outcome],
                suite: str = "strategy") -> dict[str, Any]:
    """Per strategy: mean and sd over trials of each robot's and the team's explored
    fraction at every logged tick that all trials have."""
    out: dict[str, Any] = {}
    for st in COMPARED:
        lines_of_trials: list[dict[str, dict[int, float]]] = []
        robots = 0
        for t in trials:
            o = outcomes[t.key]
            if t.suite != suite or t.settings.strategy != st or o.status != "ok":
                continue
            assert o.summary is not None
            robots = t.settings.robots
            lines = {f"robot {k}": {int(a): float(b) for a, b in
                                    o.summary.get("curves", {}).get(str(k), [])}
                     for k in range(robots)}
            lines["team"] = dict(team_curve(o.run_dir))
            lines_of_trials.append(lines)
        if not lines_of_trials:
            out[st] = {"n": 0, "ticks": [], "lines": {}}
            continue
        common = set.intersection(*(set(line) for lt in lines_of_trials
                                    for line in lt.values()))
        ticks = sorted(common)
        stats_of: dict[str, Any] = {}
        for name in [*(f"robot {k}" for k in range(robots)), "team"]:
            v = np.array([[lt[name][t] for t in ticks] for lt in lines_of_trials])
            stats_of[name] = {"mean": v.mean(axis=0).round(5).tolist(),
                              "sd": (v.std(axis=0, ddof=1).round(5).tolist()
                                     if len(v) > 1 else [0.0] * len(ticks))}
        out[st] = {"n": len(lines_of_trials), "ticks": ticks, "lines": stats_of}
    return out

"""A calibration plan (`swarm experiment calibrate --plan FILE`): the readings, the worlds,
the trials, the score, the claims and the choice rule, in a TOML file committed before the
run it describes. The run hashes the file at its start and writes no choice if the file
differs at its end; the report names the commit the plan was read from.
"""

from __future__ import annotations

import hashlib
import subprocess
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.analysis.experiment.plan import ExperimentError
from swarm.core.settings import Settings, SettingsError
from swarm.core.world import WorldError, load_world

SCORES = ("cells", "tables")  # the gap over every cell, or the mean of the tables' gaps
SUITES = ("strategy", "integration", "radius")
CLAIMS = ("strategy", "integration ias-ss", "integration uniform", "growth", "radius decay")
RULES = ("claims-hold", "effects-point")


@dataclass(frozen=True)
class PlannedReading:
    name: str
    sets: tuple[str, ...]
    worlds: tuple[tuple[str, str], ...]  # (suite, world) in place of the paper's
    family: str = ""  # a layout family's name: scored for its range, never chosen


@dataclass(frozen=True)
class Plan:
    name: str
    path: Path
    sha256: str
    commit: str | None  # the last commit of the file, None if it is not committed as is
    trials: int
    iterations: int
    score: str
    rule: str
    claims: tuple[str, ...]
    printed: tuple[str, ...]  # the printed reading the held-out worlds compare against
    held_out: tuple[str, ...]
    held_out_trials: int
    readings: tuple[PlannedReading, ...]

    def unchanged(self) -> bool:
        """The file is still the one read at the start."""
        return file_hash(self.path) == self.sha256


def file_hash(path: Path) -> str:
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        return ""


def plan_commit(path: Path) -> str | None:
    """The last commit of `path` if the file is committed as it is now, else None."""
    where = Path(path).resolve().parent
    try:
        dirty = subprocess.run(["git", "status", "--porcelain", "--", str(Path(path).resolve())],
                               cwd=where, capture_output=True, text=True, timeout=30)
        head = subprocess.run(["git", "log", "-1", "--format=%H", "--",
                               str(Path(path).resolve())], cwd=where, capture_output=True,
                              text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    if dirty.returncode or head.returncode or dirty.stdout.strip() or not head.stdout.strip():
        return None
    return head.stdout.strip()


def head_commit(path: Path) -> str | None:
    """The commit checked out where `path` lies (the code a run ran), None outside git."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(path).resolve().parent,
                              capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip() or None if head.returncode == 0 else None


def _field(data: dict[str, Any], key: str, kind: type, where: str, default: Any = None) -> Any:
    value = data.get(key, default)
    if value is None or not isinstance(value, kind) or isinstance(value, bool) != (kind is bool):
        raise ExperimentError(f"--plan: {where}: field '{key}' must be a {kind.__name__}")
    return value


def _world(name: str, where: str) -> str:
    try:
        load_world(name)
    except WorldError as exc:
        raise ExperimentError(f"--plan: {where}: {exc}") from None
    return name


def _sets(sets: dict[str, Any] | list[str], where: str) -> tuple[str, ...]:
    """`key=value` pairs, sorted, checked against the settings."""
    pairs = tuple(sorted(f"{k}={_text(v)}" for k, v in sets.items()) if isinstance(sets, dict)
                  else sorted(str(x) for x in sets))
    try:
        Settings().with_overrides(list(pairs))
    except SettingsError as exc:
        raise ExperimentError(f"--plan: {where}: {exc}") from None
    return pairs


def load_plan(path: Path) -> Plan:
    """Read and check a plan (ExperimentError naming the field at fault)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ExperimentError(f"--plan: cannot read {path}: {exc}") from None
    w = str(path)
    known = {"name", "trials", "iterations", "score", "rule", "claims", "printed",
             "held_out", "held_out_trials", "reading", "family"}
    extra = sorted(set(data) - known)
    if extra:
        raise ExperimentError(f"--plan: {w}: unknown field '{extra[0]}' (allowed: "
                              f"{', '.join(sorted(known))})")
    score = _field(data, "score", str, w)
    rule = _field(data, "rule", str, w)
    if score not in SCORES:
        raise ExperimentError(f"--plan: {w}: field 'score' must be one of {', '.join(SCORES)}")
    if rule not in RULES:
        raise ExperimentError(f"--plan: {w}: field 'rule' must be one of {', '.join(RULES)}")
    claims = tuple(_field(data, "claims", list, w))
    bad = [c for c in claims if c not in CLAIMS]
    if bad:
        raise ExperimentError(f"--plan: {w}: field 'claims': {bad[0]!r} is not one of "
                              f"{', '.join(CLAIMS)}")
    readings: list[PlannedReading] = []
    for i, e in enumerate(_field(data, "reading", list, w)):
        where = f"{w}, reading {i + 1}"
        sets = _field(e, "set", dict, where, {})
        worlds = _field(e, "worlds", dict, where, {})
        readings.append(_reading(_field(e, "name", str, where), _sets(sets, where), worlds,
                                 where))
    for i, fam in enumerate(data.get("family", [])):
        where = f"{w}, family {i + 1}"
        name, suite = _field(fam, "name", str, where), _field(fam, "suite", str, where)
        for world in _field(fam, "worlds", list, where):
            readings.append(_reading(f"{name}: {world}", (), {suite: world}, where,
                                     family=name))
    names = [r.name for r in readings]
    if len(set(names)) != len(names):
        raise ExperimentError(f"--plan: {w}: two readings have the same name")
    if not any(not r.sets and not r.worlds for r in readings):
        raise ExperimentError(f"--plan: {w}: no reading is the defaults (a reading with no "
                              "'set' and no 'worlds')")
    printed = _sets(list(_field(data, "printed", list, w, [])), f"{w}, field 'printed'")
    return Plan(name=_field(data, "name", str, w), path=path, sha256=file_hash(path),
                commit=plan_commit(path), trials=_field(data, "trials", int, w),
                iterations=_field(data, "iterations", int, w), score=score, rule=rule,
                claims=claims, printed=printed,
                held_out=tuple(_world(x, w) for x in _field(data, "held_out", list, w, [])),
                held_out_trials=_field(data, "held_out_trials", int, w, 10),
                readings=tuple(readings))


def _reading(name: str, sets: tuple[str, ...], worlds: dict[str, Any], where: str,
             family: str = "") -> PlannedReading:
    for suite, world in worlds.items():
        if suite not in SUITES:
            raise ExperimentError(f"--plan: {where}: field 'worlds': {suite!r} is not one of "
                                  f"{', '.join(SUITES)}")
        _world(str(world), where)
    return PlannedReading(name, sets, tuple(sorted((k, str(v)) for k, v in worlds.items())),
                          family)


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return f"{v:g}" if isinstance(v, float) else str(v)

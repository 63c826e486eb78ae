"""A suite as a plan of trials: the settings of each, the seed of trial i derived from (base seed, i).

Every condition of trial i shares its seed, so with and without integration pair up for the
paired t-test, and a run with the very same settings is shared between suites.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from swarm.core.faults import parse_fault_plan, plan_tick
from swarm.core.seeding import EXPERIMENT_STREAM, seed_sequence
from swarm.core.settings import Settings, SettingsError
from swarm.core.world import WorldError, load_world

SUITES = ("strategy", "integration", "radius", "maps")  # `all`: the paper's experiments
# beside `all`, not in it: how the swarm degrades under faults; how the strategies keep
# watch over a long run (SE and SI)
EXTRA_SUITES = ("faults", "surveillance")


STRATEGIES = ("ias-ss", "uniform")  # the paper's
COMPARED = ("ias-ss", "uniform", "frontier")  # the strategy and surveillance suites'
SURVEILLANCE_SCALE = (3, 5000)  # the surveillance suite's default trials and iterations


# what a suite sets itself; --set must not (use --world and --iterations for those two)
FIXED_KEYS = ("world", "robots", "strategy", "integration", "iterations")


FIGURE_RUNS = (  # (figure set, default world, robot count field of Scale)
    ("fig5", "rooms1", "map_robots"),
    ("fig7-8", "rooms2", "map_robots"),
    ("fig11", "rooms1", "fig11_robots"),
)


class ExperimentError(ValueError):
    """A bad suite, scale or setting; the message says which."""


@dataclass(frozen=True)
class Scale:
    """How big a suite is: the paper's scale by default; tests shrink the lists."""

    trials: int = 10
    iterations: int = 1000
    robot_counts: tuple[int, ...] = (1, 2, 3, 4, 5)  # integration suite (Tables 3-8)
    radii: tuple[float, ...] = (4.0, 8.0, 16.0, 24.0, 32.0, 40.0)  # [m] radius suite (Table 9)
    radius_robots: int = 5  # radius suite
    map_robots: int = 3  # Figures 5, 7, 8
    fig11_robots: int = 5  # Figure 11
    fault_robots: tuple[int, ...] = (5,)  # faults suite: robot counts
    kills: tuple[int, ...] = (1, 2)  # faults suite: robots killed (beside none)
    kill_at: tuple[str, ...] = ("50%",)  # faults suite: ticks or percentages of the run
    restart_at: str = "70%"  # faults suite: the kill conditions again with a restart ("": none)
    surveillance_robots: int = 3  # surveillance suite
    strategies: tuple[str, ...] = COMPARED  # strategy and surveillance suites


@dataclass(frozen=True)
class Trial:
    """One trial of a suite: a condition, a trial number and the settings of its run."""

    suite: str
    condition: str
    index: int
    settings: Settings
    faults: str = ""  # a seeded fault plan (`swarm run --faults`), its robots drawn from the seed

    @property
    def run(self) -> Settings:
        """The settings of this trial's run (`run_settings`)."""
        return run_settings(self.settings)

    @property
    def key(self) -> str:
        """What the run is: its settings and its fault plan (none: the settings alone, so a
        no-fault trial shares its run with any suite's of the same settings)."""
        key = settings_key(self.run)
        if self.faults:
            key += "-" + hashlib.sha256(self.faults.encode()).hexdigest()[:8]
        return key

    @property
    def name(self) -> str:
        """Run directory name: readable settings, then the hash of all of them."""
        s = self.run
        plan = ""
        if self.faults:
            plan = "-f" + "".join(c for c in self.faults.replace("%", "p").replace(",", "-")
                                  .replace(":", "").replace("@", "at") if c.isalnum() or c == "-")
        return (f"{Path(s.world).stem}-n{s.robots}-{s.strategy}-"
                f"{'int' if s.integration else 'local'}-R{s.radius:g}-s{s.seed}{plan}-{self.key}")


def run_settings(s: Settings) -> Settings:
    """The settings a trial's run needs. A lone robot has nobody to merge with, so it never
    reads `integration`: with one robot, integration on and off are one run. A run's
    summary gives both explored measures, so `explored_measure`, which the tables read, is
    not the run's: either measure shares one run."""
    if s.robots == 1:
        s = s.replace(integration=False)
    measure = Settings.__dataclass_fields__["explored_measure"].default
    return s if s.explored_measure == measure else s.replace(explored_measure=measure)


def settings_key(s: Settings) -> str:
    """12 hex digits naming a run's settings exactly (equal settings, equal key)."""
    text = json.dumps(s.to_dict(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def trial_seed(base: int, index: int) -> int:
    """Seed of trial `index` of a suite: a child of the base seed's experiment stream."""
    return int(seed_sequence(base, EXPERIMENT_STREAM, index).generate_state(1)[0])


def override_key(pair: str) -> str:
    """The setting a --set KEY=VALUE names (`snapshot-layers` is `snapshot_layers`)."""
    return pair.split("=", 1)[0].strip().replace("-", "_")


def base_settings(iterations: int, overrides: Sequence[str] = ()) -> Settings:
    """The settings every trial starts from: defaults, then --set (never a suite's keys)."""
    for pair in overrides:
        key = override_key(pair)
        if key in FIXED_KEYS:
            hint = {"world": "--world", "iterations": "--iterations"}.get(key)
            raise ExperimentError(f"--set {key}: the suites set it themselves"
                                  + (f"; use {hint}" if hint else ""))
    try:
        return Settings().replace(iterations=iterations).with_overrides(list(overrides))
    except SettingsError as exc:
        raise ExperimentError(str(exc)) from None


def suites_of(suite: str) -> tuple[str, ...]:
    if suite == "all":
        return SUITES
    if suite not in SUITES + EXTRA_SUITES:
        raise ExperimentError(f"unknown suite {suite!r}: one of "
                              f"{', '.join(SUITES + EXTRA_SUITES)}, all")
    return (suite,)


def plan(suite: str, scale: Scale, base: Settings, world: str | None = None) -> list[Trial]:
    """Every trial of a suite (`all`: of every suite), trial-major so that a partial suite
    stays balanced across conditions."""
    if scale.trials < 1 or scale.iterations < 1:
        raise ExperimentError("trials and iterations must be at least 1")
    if world is not None:
        try:
            load_world(world)
        except WorldError as exc:
            raise ExperimentError(str(exc)) from None
    trials: list[Trial] = []
    for name in suites_of(suite):
        conditions = (fault_conditions(scale, world) if name == "faults" else
                      [(cond, changes, "") for cond, changes in _conditions(name, scale, world)])
        count = 1 if name == "maps" else scale.trials
        for i in range(count):
            seed = trial_seed(base.seed, i)
            for cond, changes, faults in conditions:
                try:
                    s = base.replace(seed=seed, **changes)
                except SettingsError as exc:
                    raise ExperimentError(f"{name} suite, {cond}: {exc}") from None
                if faults:
                    check_plan(faults, s, cond)
                trials.append(Trial(name, cond, i, s, faults))
    return trials


def fault_conditions(scale: Scale, world: str | None) -> list[tuple[str, dict, str]]:
    """(label, settings it changes, fault plan) of the faults suite: per robot count, no
    fault, then K robots killed at each kill tick, then the same with a restart (where it
    comes after the kill). Labels: `5/none`, `5/kill2@50%`, `5/kill2@50%+r70%`."""
    out = []
    for n in scale.fault_robots:
        changes = {"world": world or "rooms1", "robots": n, "strategy": "ias-ss",
                   "integration": True}
        out.append((f"{n}/none", changes, ""))
        for restart in ("", scale.restart_at) if scale.restart_at else ("",):
            for at in scale.kill_at:
                for k in scale.kills:
                    if restart and not _tick(restart, scale) > _tick(at, scale):
                        continue
                    plan = f"kill:{k}@{at}" + (f",restart@{restart}" if restart else "")
                    label = f"{n}/kill{k}@{at}" + (f"+r{restart}" if restart else "")
                    out.append((label, changes, plan))
    return out


def _tick(when: str, scale: Scale) -> int:
    """A plan's tick or percentage as a tick of the suite's runs (ExperimentError if bad)."""
    try:
        return plan_tick(when, scale.iterations, when)
    except ValueError as exc:
        raise ExperimentError(str(exc).replace("--faults", "faults suite:")) from None


def check_plan(faults: str, s: Settings, cond: str) -> None:
    try:
        parse_fault_plan(faults, s.robots, s.iterations, s.seed)
    except ValueError as exc:
        raise ExperimentError(f"faults suite, {cond}: {exc}") from None


def _conditions(suite: str, scale: Scale, world: str | None) -> list[tuple[str, dict]]:
    """(condition label, settings it changes) of one suite."""
    if suite == "strategy":
        return [(st, {"world": world or "rooms2", "robots": 3, "strategy": st,
                      "integration": True}) for st in scale.strategies]
    if suite == "surveillance":
        return [(st, {"world": world or "rooms1", "robots": scale.surveillance_robots,
                      "strategy": st, "integration": True}) for st in scale.strategies]
    if suite == "integration":
        return [(f"{st}/{n}/{'yes' if on else 'no'}",
                 {"world": world or "rooms1", "robots": n, "strategy": st, "integration": on})
                for st in ("uniform", "ias-ss") for n in scale.robot_counts
                for on in (True, False)]
    if suite == "radius":
        return [(f"R={r:g}", {"world": world or "empty", "robots": scale.radius_robots,
                              "strategy": "ias-ss", "integration": True, "radius": float(r)})
                for r in scale.radii]
    return [(f"{fig}/{'integrated' if on else 'local'}",
             {"world": world or w, "robots": getattr(scale, attr), "strategy": "ias-ss",
              "integration": on})
            for fig, w, attr in FIGURE_RUNS for on in (True, False)]

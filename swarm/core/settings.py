"""Every tunable of a run: one frozen dataclass, the paper's Table 1 values as defaults.

A setting has a name, a type, a default, a unit and a one-line meaning; `swarm settings`
prints them, `--set key=value` overrides them, and the run's MCAP stores them as JSON.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from typing import Any


class SettingsError(ValueError):
    """A setting has a bad name or value; the message names the setting."""


def _s(default: Any, unit: str, doc: str, choices: tuple[str, ...] | None = None) -> Any:
    meta: dict[str, Any] = {"unit": unit, "doc": doc}
    if choices:
        meta["choices"] = choices
    return field(default=default, metadata=meta)


MAX_ROBOTS = 256  # robots of one run: each its own process, its own id in the keys and on the wire
STRATEGIES = ("ias-ss", "uniform", "frontier")  # built in; beside them, package.module:Class
_PLUGIN_FORM = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*$")


def strategy_problem(name: str) -> str | None:
    """Why `name` names no strategy (None: built in, or of the form package.module:Class;
    whether such a class imports is checked where the run starts)."""
    if name in STRATEGIES or _PLUGIN_FORM.match(name):
        return None
    return f"{name!r} is not one of {', '.join(STRATEGIES)} nor of the form package.module:Class"

@dataclass(frozen=True)
class Settings:
    """All settings of a run (paper Table 1 unless said otherwise)."""

    # --- the run ---------------------------------------------------------------
    world: str = _s("rooms1", "", "world name (built-in) or path to a world TOML file")
    robots: int = _s(3, "", "number of robots N")
    iterations: int = _s(1000, "ticks", "number of iterations (Table 1: 1000)")
    seed: int = _s(0, "", "run seed: root of the numpy SeedSequence of every process")
    strategy: str = _s("ias-ss", "", "steering strategy: ias-ss, uniform, frontier (nearest "
                       "reachable frontier) or package.module:Class (docs/design.md, "
                       "strategies)")
    integration: bool = _s(True, "", "merge maps with robots met within the radio radius")
    fusion: str = _s(
        "average",
        "",
        "cell fusion rule: 'average' (the paper: mean of the two occupancy probabilities) or "
        "'max' (the more certain of the two: merging the same evidence twice counts it once)",
        ("average", "max"),
    )
    # --- motion ----------------------------------------------------------------
    dt: float = _s(0.1, "s", "simulated seconds per iteration (the paper: 'each iteration "
                   "spends 5.4 seconds', a simulation's 90 minutes over 1000 iterations, not "
                   "said to be simulated time; 0.1 s is Player/Stage's default step, the "
                   "public IAS-SS code iterates every 0.5 s)")
    speed: float = _s(0.5, "m/s", "forward speed (Table 1: 0.5)")
    robot_radius: float = _s(0.22, "m", "robot disc radius (Pioneer 2DX is 0.44 m x 0.38 m)")
    # --- IAS-SS (Table 1, equations 1-6) -----------------------------------------
    sense_radius: float = _s(8.0, "m", "R_D: pheromone sensing and deposit radius (8.00)")
    intervals: int = _s(360, "", "S: number of angle intervals over [-90, +90] deg (360)")
    u_fraction: float = _s(0.30, "", "size of subset U as a fraction of S (30 %)")
    v_fraction: float = _s(0.10, "", "size of subset V as a fraction of S (10 %)")
    gamma: float = _s(0.5, "", "steering smoothing gamma in theta(t)=theta(t-1)+gamma*A* (0.5)")
    sigma_factor: float = _s(0.4, "", "sigma = sigma_factor * R_D, deposit dispersion (0.4)")
    delta: float = _s(0.02, "", "deposit strength delta in (0, 1) (not given by the paper)")
    rho: float = _s(1e-4, "1/tick", "evaporation rate rho (1e-4)")
    tau0: float = _s(0.5, "", "pheromone of a never-touched cell, tau(0) (0.5)")
    obstacle_tau: float = _s(1.0, "", "pheromone set at laser hits so that walls repel")
    share_epsilon: float = _s(0.02, "", "a pheromone tile is shared again once its cells "
                              "changed by this much in tau (dead band of the deltas)")
    share_epsilon_logodds: float = _s(0.5, "logodds", "an occupancy tile is shared again "
                                      "once its cells changed by this much in log-odds")
    arc_samples: int = _s(3, "", "points averaged along each interval's arc")
    # --- readings the paper leaves open; the other source is a public Player/Stage
    # reimplementation of IAS-SS (2016, with its own parameters), not the paper's code ---
    read_point: str = _s(
        "hit", "",
        "where an interval is read when the laser hits nearer than R_D (the paper leaves it "
        "open): 'hit' (at the hit), 'margin' (read_margin short of the hit), 'rd' (at R_D, "
        "through walls)", ("hit", "margin", "rd"))
    read_margin: float = _s(0.3, "m", "read_point=margin: how far short of the hit (the "
                            "paper leaves it open)")
    steering: str = _s(
        "rate", "",
        "how A* turns the robot: 'jump' (heading += gamma A* per iteration, equation 2 as "
        "printed) or 'rate' (gamma A* is a yaw rate [rad/s], heading += gamma A* dt, as in "
        "the public IAS-SS code; the default, the closest reading to the paper's tables in "
        "docs/results/calibrate)", ("jump", "rate"))
    turn_profile: str = _s(
        "arc", "",
        "how the world applies a commanded turn (the paper leaves it open): 'jump' (at the "
        "start of the iteration) or 'arc' (spread evenly over the physics substeps, the "
        "default with steering=rate)", ("jump", "arc"))
    contact: str = _s(
        "slide", "", "what a robot does on touching a wall or a robot: 'slide' (along it) or "
        "'stop' (no more translation for the rest of that iteration, as Stage stalls a robot)",
        ("slide", "stop"))
    reflex_distance: float = _s(0.0, "m", "wall reflex: a laser range in the front cone "
                                "below this turns the robot away instead of the pheromone "
                                "(0: off, the paper; the public IAS-SS code uses 1 m)")
    reflex_cone: float = _s(30.0, "deg", "wall reflex: half-width of the front cone (the "
                            "paper has no reflex)")
    reflex_rate: float = _s(90.0, "deg/s", "wall reflex: yaw rate of the turn away (the "
                            "paper has no reflex)")
    choice: str = _s("draw", "", "how A* is taken from P(s): 'draw' (the paper's random "
                     "variable) or 'argmax' (the most probable interval, as in the public "
                     "IAS-SS code)", ("draw", "argmax"))
    explored_measure: str = _s(
        "visited", "",
        "which explored fraction the experiment tables compare with the paper's (the paper "
        "leaves it open; the summary and trials.csv always give both): 'visited' (sectors "
        "the robot's trace layer covers) or 'mapped' (sectors its occupancy map represents, "
        "see mapped_threshold)", ("visited", "mapped"))
    mapped_threshold: float = _s(0.5, "", "explored_measure=mapped: a sector counts once "
                                 "this share of its true free cells is known in the map")
    merge_cost_ticks: int = _s(0, "ticks", "the time a merge costs: ticks the robot stands "
                               "still per peer map it integrates (0: none; the paper puts "
                               "Table 9's decay down to the time integrations take)")
    merge_cost_kbit_s: float = _s(0.0, "kbit/s", "the time receiving costs: the robot stands "
                                  "still while the shares it received arrive at this radio "
                                  "bit rate, rounded up to whole ticks (0: off)")
    pheromone_fusion: str = _s(
        "mean",
        "",
        "how a merge fuses a cell of pheromone both robots know: 'mean' (the paper's average, "
        "which dilutes a robot's fresh trail with a peer's older one and leaves two robots "
        "that merged each other with the same map), 'max' (the stronger: no dilution, the "
        "same map still) or 'own' (this robot's: no dilution, and each keeps its own map "
        "where both knew); a cell only the peer knows is the peer's in all three",
        ("mean", "max", "own"),
    )
    # --- integration (Algorithm 1) ---------------------------------------------
    radius: float = _s(8.0, "m", "R_C: communication radius (8.00)")
    itbegin_threshold: int = _s(100, "ticks", "first iteration at which merging may start (100)")
    it_interval: int = _s(50, "ticks", "merge a pair again only after more than this (50)")
    pheromone_share_step: int = _s(
        4, "cells",
        "shares carry the pheromone layer in blocks of this many cells a side, each the "
        "mean of its known cells, read back by the receiver as that value on the block's "
        "known cells (the deposits are Gaussians of sigma = 0.4 R_D; 1: cell by cell, as the paper's "
        "exchange)")
    exchange: str = _s(
        "radio", "",
        "how a robot's shares of one tick go out: 'radio' (one broadcast to every peer due, "
        "a tile several of them get alike carried once) or 'paper' (one share per peer); "
        "each peer decodes the same tiles either way", ("radio", "paper"))
    # --- maps --------------------------------------------------------------------
    cell_size: float = _s(0.1, "m", "map cell edge")
    tile_cells: int = _s(32, "cells", "tile edge in cells (maps grow tile by tile)")
    l_occ: float = _s(0.85, "logodds", "inverse sensor model: log-odds added at a hit")
    l_free: float = _s(-0.4, "logodds", "inverse sensor model: log-odds added along a beam")
    l_max: float = _s(4.0, "logodds", "log-odds clamp, |l| <= l_max")
    # --- sensors -----------------------------------------------------------------
    laser_beams: int = _s(181, "", "laser beams over the field of view (SICK LMS200: 181)")
    laser_fov: float = _s(180.0, "deg", "laser field of view")
    laser_range: float = _s(8.0, "m", "laser maximum range")
    noise: bool = _s(False, "", "turn sensor and odometry noise on")
    odom_noise: float = _s(0.01, "", "odometry noise: std of drift per metre / per radian")
    range_noise: float = _s(0.02, "m", "laser and rendezvous range noise std")
    bearing_noise: float = _s(0.01, "rad", "rendezvous bearing noise std")
    # --- runtime -------------------------------------------------------------------
    log_every: int = _s(10, "ticks", "map snapshots to the log every this many ticks")
    snapshot_layers: str = _s(
        "all", "",
        "layers of the map snapshots between keyframes: 'all', or 'trace' (what the summary's "
        "per-tick curves read; keyframes, every 10th snapshot and the last, carry every "
        "layer, so the final maps and figures are the same)", ("all", "trace"))
    checkpoint_every: int = _s(50, "ticks", "agent checkpoints every this many ticks (the world's: every tick)")
    share_timeout: float = _s(30.0, "s", "longest wait for an announced share (a dead "
                              "sender is not waited for: this only bounds a stuck one; "
                              "never more than tick_timeout / 2)")
    tick_timeout: float = _s(30.0, "s", "longest silence of a robot the world waits out: "
                             "no cmd, and no word that a tick of many merges is under way, "
                             "for this long and it stands still that tick (a dead or frozen "
                             "robot is dropped when its liveliness lease ends)")
    resync_after: float = _s(5.0, "s", "a robot with no progress for this long skips to the "
                             "newest tick the world sent it")
    max_message_bytes: int = _s(16 * 1024 * 1024, "B", "largest accepted message, decompressed")
    realtime: float = _s(0.0, "x", "pace the clock at this many times real time (0: as fast)")

    # ---------------------------------------------------------------------------
    def __post_init__(self) -> None:
        self.validate()

    @property
    def sigma(self) -> float:
        """Deposit dispersion sigma [m]."""
        return self.sigma_factor * self.sense_radius

    def validate(self) -> None:
        """Raise SettingsError naming the first bad setting."""
        pos = {
            "robots": (1 <= self.robots <= MAX_ROBOTS, f"1 <= robots <= {MAX_ROBOTS}"),
            "iterations": (self.iterations >= 1, "iterations >= 1"),
            # at most 1000 s: a sweep of the laser every 0.1 s fits a sense (`MAX_SWEEP`)
            "dt": (0 < self.dt <= 1000, "0 < dt <= 1000"),
            "speed": (self.speed >= 0, "speed >= 0"),
            "robot_radius": (self.robot_radius > 0, "robot_radius > 0"),
            "sense_radius": (self.sense_radius > 0, "sense_radius > 0"),
            "intervals": (self.intervals >= 2, "intervals >= 2"),
            "u_fraction": (0 < self.u_fraction <= 1, "0 < u_fraction <= 1"),
            "v_fraction": (0 <= self.v_fraction < 1 and self.u_fraction + self.v_fraction <= 1, "0 <= v_fraction < 1 and u_fraction + v_fraction <= 1"),
            "gamma": (0 <= self.gamma <= 1, "0 <= gamma <= 1"),
            "sigma_factor": (self.sigma_factor > 0, "sigma_factor > 0"),
            "delta": (0 < self.delta < 1, "0 < delta < 1"),
            "rho": (0 <= self.rho < 1, "0 <= rho < 1"),
            "tau0": (0 <= self.tau0 <= 1, "0 <= tau0 <= 1"),
            "obstacle_tau": (0 <= self.obstacle_tau <= 1, "0 <= obstacle_tau <= 1"),
            "arc_samples": (self.arc_samples >= 1, "arc_samples >= 1"),
            "read_margin": (self.read_margin >= 0, "read_margin >= 0"),
            "reflex_distance": (self.reflex_distance >= 0, "reflex_distance >= 0"),
            "reflex_cone": (0 < self.reflex_cone <= 90, "0 < reflex_cone <= 90"),
            "reflex_rate": (self.reflex_rate >= 0, "reflex_rate >= 0"),
            "mapped_threshold": (0 < self.mapped_threshold <= 1, "0 < mapped_threshold <= 1"),
            "merge_cost_ticks": (self.merge_cost_ticks >= 0, "merge_cost_ticks >= 0"),
            "merge_cost_kbit_s": (self.merge_cost_kbit_s >= 0, "merge_cost_kbit_s >= 0"),
            "share_epsilon": (0 <= self.share_epsilon <= 1, "0 <= share_epsilon <= 1"),
            "share_epsilon_logodds": (self.share_epsilon_logodds >= 0, "share_epsilon_logodds >= 0"),
            "radius": (self.radius >= 0, "radius >= 0"),
            "itbegin_threshold": (self.itbegin_threshold >= 0, "itbegin_threshold >= 0"),
            "it_interval": (self.it_interval >= 0, "it_interval >= 0"),
            "cell_size": (self.cell_size > 0, "cell_size > 0"),
            "tile_cells": (self.tile_cells >= 4, "tile_cells >= 4"),
            "pheromone_share_step": (self.pheromone_share_step >= 1, "pheromone_share_step >= 1"),
            "l_occ": (self.l_occ > 0, "l_occ > 0"),
            "l_free": (self.l_free < 0, "l_free < 0"),
            "l_max": (self.l_max > 0, "l_max > 0"),
            "laser_beams": (self.laser_beams >= 2, "laser_beams >= 2"),
            "laser_fov": (0 < self.laser_fov <= 360, "0 < laser_fov <= 360"),
            "laser_range": (self.laser_range > 0, "laser_range > 0"),
            "odom_noise": (self.odom_noise >= 0, "odom_noise >= 0"),
            "range_noise": (self.range_noise >= 0, "range_noise >= 0"),
            "bearing_noise": (self.bearing_noise >= 0, "bearing_noise >= 0"),
            "log_every": (self.log_every >= 1, "log_every >= 1"),
            "checkpoint_every": (self.checkpoint_every >= 1, "checkpoint_every >= 1"),
            "share_timeout": (self.share_timeout > 0, "share_timeout > 0"),
            "tick_timeout": (self.tick_timeout > 0, "tick_timeout > 0"),
            "resync_after": (self.resync_after > 0, "resync_after > 0"),
            "max_message_bytes": (self.max_message_bytes >= 1024, "max_message_bytes >= 1024"),
            "realtime": (self.realtime >= 0, "realtime >= 0"),
            "seed": (self.seed >= 0, "seed >= 0"),
        }
        for name, (ok, bounds) in pos.items():
            value = getattr(self, name)
            if isinstance(value, float) and not math.isfinite(value):
                raise SettingsError(f"setting '{name}': {value!r} is not a finite number")
            if not ok:
                raise SettingsError(f"setting '{name}': value {value!r} is out of range; "
                                    f"it needs {bounds}")
        if self.tile_cells % self.pheromone_share_step:
            raise SettingsError(f"setting 'pheromone_share_step': {self.pheromone_share_step} "
                                f"does not divide tile_cells ({self.tile_cells}); set both so "
                                "that it does (1 always does)")
        why = strategy_problem(self.strategy)
        if why is not None:
            raise SettingsError(f"setting 'strategy': {why}")
        for f in dataclasses.fields(self):
            choices = f.metadata.get("choices")
            if choices and getattr(self, f.name) not in choices:
                raise SettingsError(
                    f"setting '{f.name}': {getattr(self, f.name)!r} is not one of {', '.join(choices)}"
                )

    # ---------------------------------------------------------------------------
    def replace(self, **changes: Any) -> Settings:
        """A copy with some settings changed (validated)."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise SettingsError(unknown_setting(sorted(unknown)[0]))
        return dataclasses.replace(self, **changes)

    def with_overrides(self, pairs: list[str] | tuple[str, ...]) -> Settings:
        """Apply `key=value` strings, converting each value to the setting's type."""
        changes: dict[str, Any] = {}
        types = {f.name: type(f.default) for f in dataclasses.fields(self)}
        for pair in pairs:
            if "=" not in pair:
                raise SettingsError(f"--set expects KEY=VALUE, got {pair!r}")
            key, raw = pair.split("=", 1)
            key = key.strip().replace("-", "_")
            if key not in types:
                raise SettingsError(unknown_setting(key))
            changes[key] = parse_value(key, types[key], raw.strip())
        return self.replace(**changes)

    def to_dict(self) -> dict[str, Any]:
        """Every setting by name, as JSON and a checkpoint store them."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Settings:
        """Build from a dict (e.g. the `run` metadata of a log); unknown keys are an error."""
        if not isinstance(data, dict):
            raise SettingsError("settings must be a mapping")
        names = {f.name: f for f in dataclasses.fields(cls)}
        out: dict[str, Any] = {}
        for key, value in data.items():
            if key not in names:
                raise SettingsError(unknown_setting(key))
            out[key] = coerce_value(key, type(names[key].default), value)
        return cls(**out)


def unknown_setting(key: str) -> str:
    """The message for a setting that does not exist, with the nearest names."""
    import difflib

    near = difflib.get_close_matches(key, [f.name for f in dataclasses.fields(Settings)], n=2)
    return f"unknown setting '{key}'" + (
        f" (did you mean {' or '.join(repr(n) for n in near)}?)" if near else "")


def coerce_value(key: str, kind: type, value: Any) -> Any:
    """Check a decoded value against a setting's type (ints accepted for floats)."""
    if kind is bool:
        if not isinstance(value, bool):
            raise SettingsError(f"setting '{key}': expected true/false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise SettingsError(f"setting '{key}': expected an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SettingsError(f"setting '{key}': expected a number, got {value!r}")
        return float(value)
    if not isinstance(value, str):
        raise SettingsError(f"setting '{key}': expected text, got {value!r}")
    return value


def parse_value(key: str, kind: type, raw: str) -> Any:
    """Parse a command-line string into a setting's type."""
    try:
        if kind is bool:
            low = raw.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ValueError(raw)
        if kind is int:
            return int(raw)
        if kind is float:
            return float(raw)
    except ValueError:
        raise SettingsError(
            f"setting '{key}': cannot read {raw!r} as {kind.__name__}"
        ) from None
    return raw


def describe() -> list[tuple[str, str, str, str]]:
    """(name, default, unit, meaning) for every setting, in declaration order."""
    rows = []
    for f in dataclasses.fields(Settings):
        doc = f.metadata.get("doc", "")
        if f.metadata.get("choices"):
            doc += f" [{'|'.join(f.metadata['choices'])}]"
        rows.append((f.name, repr(f.default), f.metadata.get("unit", ""), doc))
    return rows

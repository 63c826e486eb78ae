"""Tick numbers of an agent on a ROS 2 robot's time (`robot_agent.ros2_robot`).

Tick t is robot time `epoch + (t - shift) * dt`. The time is the robot's /clock where it
publishes one (epoch 0), else this machine's clock (epoch: the UTC midnight before the
agent's first tick, so that robots whose clocks agree also agree on tick numbers). The
shift is 0 unless the time the ticks count changed under ticks already run: when a /clock
first appears after ticks ran on this machine's clock, or a resumed agent finds the other
kind of time than its checkpoint's. The ticks then shift so that the robot's time maps to
no tick before the next one due: tick numbers never go backwards, and `clock_tick` still
gives the /clock's own tick, which ends a run on a simulator's time.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

DAY_NS = 86_400 * 1_000_000_000
BASES = ("clock", "wall")
_NAMES = {"clock": "the robot's /clock", "wall": "this machine's clock"}


@dataclass
class Ticks:
    """The map between tick numbers and a robot's time, and its changes."""

    dt_ns: int
    base: str | None = None  # "clock" (its /clock) or "wall" (this machine's); None: not yet
    epoch_ns: int = 0
    shift: int = 0

    def __post_init__(self) -> None:
        if self.dt_ns <= 0:
            raise ValueError(f"dt_ns {self.dt_ns}: must be > 0")
        if self.base is not None and self.base not in BASES:
            raise ValueError(f"base {self.base!r}: must be one of {BASES}")

    def tick(self, robot_ns: int) -> int:
        """The tick that robot time `robot_ns` falls in."""
        return (robot_ns - self.epoch_ns) // self.dt_ns + self.shift

    def stamp(self, tick: int) -> int:
        """Where tick `tick` starts on the robot's time (the stamp of its cmd_vel)."""
        return self.epoch_ns + (tick - self.shift) * self.dt_ns

    def clock_tick(self, tick: int) -> int | None:
        """Tick `tick` counted on the robot's /clock from 0, or None off a /clock."""
        return tick - self.shift if self.base == "clock" else None

    def adopt(self, base: str, robot_ns: int, next_tick: int | None) -> str | None:
        """Count ticks on `base` from now on, robot time being `robot_ns`; shift them so
        that now is no tick before `next_tick` (None: no tick due yet). A sentence that
        says what changed when ticks had run on another time, else None."""
        if base not in BASES:
            raise ValueError(f"base {base!r}: must be one of {BASES}")
        if base == self.base:
            return None
        old = self.base
        self.base = base
        self.epoch_ns = 0 if base == "clock" else robot_ns // DAY_NS * DAY_NS
        self.shift = 0
        raw = self.tick(robot_ns)
        if next_tick is not None and raw < next_tick:
            self.shift = next_tick - raw
        if old is None or next_tick is None:
            return None
        return (f"its ticks now count {_NAMES[base]}, not {_NAMES[old]}: shifted by "
                f"{self.shift}, they go on from tick {next_tick}")

    def state(self) -> dict:
        return asdict(self)

    @classmethod
    def from_state(cls, state: dict) -> Ticks:
        base = state["base"]
        return cls(int(state["dt_ns"]), None if base is None else str(base),
                   int(state["epoch_ns"]), int(state["shift"]))

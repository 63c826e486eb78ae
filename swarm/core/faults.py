"""Planned faults of a run: `--kill/--restart/--freeze NAME@T`.

A fault on an agent (`robot-K`) is an event of the lock-step clock (DESIGN section 7);
one on the world, recorder or router is carried out when the launcher sees its tick.
"""

from __future__ import annotations

from dataclasses import dataclass

FAULT_ACTIONS = ("kill", "restart", "freeze")
PROCESS_TARGETS = ("world", "recorder", "router")


@dataclass(frozen=True)
class Fault:
    """A planned fault: `kill robot-2@300`, `restart world@610`, `freeze robot-3@200:260`."""

    action: str  # kill, restart, freeze, thaw
    target: str  # robot-K, world, recorder, router
    tick: int
    order: int = 0  # tie-break among faults of one tick (the order they were given)

    @property
    def robot(self) -> int:
        return int(self.target[6:]) if self.target.startswith("robot-") else -1

    def describe(self) -> str:
        return {"kill": "SIGKILL", "restart": "restart", "freeze": "SIGSTOP",
                "thaw": "SIGCONT"}[self.action] + f" {self.target}"


def parse_faults(specs: dict[str, list[str]], robots: int) -> list[Fault]:
    """Faults from `--kill/--restart/--freeze NAME@T`; ValueError names the bad one."""
    out: list[Fault] = []
    n = 0
    for action in FAULT_ACTIONS:
        for spec in specs.get(action, []):
            n += 1
            target, sep, when = spec.partition("@")
            ok_target = target in PROCESS_TARGETS or (
                target.startswith("robot-") and target[6:].isdigit()
                and int(target[6:]) < robots)
            if not sep or not ok_target:
                raise ValueError(f"--{action} {spec!r}: expected NAME@TICK with NAME one of "
                                 f"world, recorder, router, robot-0..robot-{robots - 1}")
            try:
                if action == "freeze":
                    a, b = (int(x) for x in when.split(":"))
                    if not 0 <= a < b:
                        raise ValueError
                    out += [Fault("freeze", target, a, n), Fault("thaw", target, b, n)]
                else:
                    tick = int(when)
                    if tick < 0:
                        raise ValueError
                    out.append(Fault(action, target, tick, n))
            except ValueError:
                form = "T1:T2 with 0 <= T1 < T2" if action == "freeze" else "a tick >= 0"
                raise ValueError(f"--{action} {spec!r}: expected {form} after '@'") from None
    return out

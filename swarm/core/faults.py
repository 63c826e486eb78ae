"""Planned faults of a run: `--kill/--restart/--freeze NAME@T` and seeded `--faults` plans.

A fault is an event of the lock-step clock (DESIGN section 7), but for the restart of the
world or the recorder: the launcher carries it out once the process has been down a moment.
"""

from __future__ import annotations

from dataclasses import dataclass

from swarm.core.seeding import fault_rng

FAULT_ACTIONS = ("kill", "restart", "freeze")
PROCESS_TARGETS = ("world", "recorder", "router")
# order of the seeded plan's clauses: after every --kill/--restart/--freeze of the same tick
PLAN_ORDER = 1000


@dataclass(frozen=True)
class Fault:
    """A planned fault: `kill robot-2@300`, `restart world@610`, `freeze robot-3@200:260`."""

    action: str  # kill, restart, freeze, thaw
    target: str  # robot-K, world, recorder, router
    tick: int
    order: int = 0  # tie-break among faults of one tick (the order they were given)

    @property
    def robot(self) -> int:
        """The robot id of a `robot-K` target; -1 for the world, recorder or router."""
        return int(self.target[6:]) if self.target.startswith("robot-") else -1

    def describe(self) -> str:
        """The step as the launcher carries it out, e.g. `SIGKILL robot-2`."""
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


def plan_tick(text: str, iterations: int, clause: str) -> int:
    """T of a `--faults` clause: a tick in 1..iterations-1 or a percentage of the run
    (`50%` of 1000 iterations = tick 500)."""
    try:
        if text.endswith("%"):
            p = float(text[:-1])
            if not 0 < p < 100:
                raise ValueError
            t = int(iterations * p / 100)
        else:
            t = int(text)
    except ValueError:
        t = -1
    if not 1 <= t < iterations:
        raise ValueError(f"--faults {clause!r}: {text!r} is not a tick in 1..{iterations - 1} "
                         f"or a percentage of the {iterations} iterations that lands on one")
    return t


def parse_fault_plan(spec: str, robots: int, iterations: int, seed: int) -> list[Fault]:
    """A seeded plan, comma-separated clauses: `kill:K@T` (K robots drawn from the seed die
    at T), `restart@T2` (the previous kill clause's robots come back at T2 > T),
    `freeze:K@T1:T2`. The robots come from one permutation (`seeding.fault_rng`) taken in
    clause order: the same seed picks the same robots, no two clauses pick the same one,
    and `kill:1` picks the first robot of `kill:2`. ValueError names the bad clause."""
    clauses = [c.strip() for c in spec.split(",")]
    if not any(clauses):
        raise ValueError("--faults: an empty plan; expected clauses like kill:2@50%")
    order = [int(k) for k in fault_rng(seed).permutation(robots)]
    taken = 0
    last: list[int] = []  # the robots of the last kill clause
    last_tick = -1
    out: list[Fault] = []
    for n, clause in enumerate(clauses, start=PLAN_ORDER + 1):
        head, sep, when = clause.partition("@")
        action, colon, count = head.partition(":")
        if not sep or action not in FAULT_ACTIONS:
            raise ValueError(f"--faults {clause!r}: expected kill:K@T, restart@T or "
                             "freeze:K@T1:T2")
        if action == "restart":
            if colon or not last:
                raise ValueError(f"--faults {clause!r}: restart@T restarts the robots of the "
                                 "kill:K@T clause right before it")
            t = plan_tick(when, iterations, clause)
            if t <= last_tick:
                raise ValueError(f"--faults {clause!r}: the restart must come after the kill "
                                 f"at tick {last_tick}")
            out += [Fault("restart", f"robot-{k}", t, n) for k in last]
            last = []
            continue
        if not count.isdigit() or not 1 <= int(count) <= robots - taken:
            raise ValueError(f"--faults {clause!r}: K must be 1..{robots - taken} (the robots "
                             "no earlier clause picked)")
        picked = sorted(order[taken:taken + int(count)])
        taken += int(count)
        if action == "kill":
            last, last_tick = picked, plan_tick(when, iterations, clause)
            out += [Fault("kill", f"robot-{k}", last_tick, n) for k in picked]
        else:
            a, bar, b = when.partition(":")
            if not bar:
                raise ValueError(f"--faults {clause!r}: expected freeze:K@T1:T2")
            t1, t2 = plan_tick(a, iterations, clause), plan_tick(b, iterations, clause)
            if not t1 < t2:
                raise ValueError(f"--faults {clause!r}: T1 must come before T2")
            last = []
            out += [f for k in picked for f in (Fault("freeze", f"robot-{k}", t1, n),
                                                Fault("thaw", f"robot-{k}", t2, n))]
    return out


def flag_of(fault: Fault, faults: list[Fault]) -> str:
    """How the user wrote `fault`: `--kill robot-1@500`, `--freeze robot-0@20:30`, or the
    `--faults` plan that drew it."""
    if fault.order > PLAN_ORDER:
        return "--faults"
    if fault.action in ("freeze", "thaw"):
        a, b = (f.tick for f in faults if f.order == fault.order
                and f.action in ("freeze", "thaw"))
        return f"--freeze {fault.target}@{a}:{b}"
    return f"--{fault.action} {fault.target}@{fault.tick}"


def check_faults(faults: list[Fault], iterations: int) -> None:
    """Refuse a plan that cannot happen as written; ValueError names the flag.

    Every tick lies in the run (1..iterations-1); the world (its thaw would never come)
    and the router are never frozen; per process, a kill finds it running and a
    restart comes after its kill. A restart of a process the plan never kills is a
    restart while it runs (SIGKILL and start again at once), and is kept."""
    for f in faults:
        if not 1 <= f.tick < iterations:
            raise ValueError(f"{flag_of(f, faults)}: tick {f.tick} is outside the run; "
                             f"--iterations {iterations} runs ticks 0..{iterations - 1}, "
                             f"so a fault takes a tick in 1..{iterations - 1}")
    for f in faults:
        if f.action == "freeze" and f.target in ("world", "router"):
            why = ("the clock stands, so no tick comes to thaw it at"
                   if f.target == "world" else "it keeps its links open unanswered until "
                   "Zenoh's lease declares it gone, which the clock does not hold for")
            raise ValueError(f"{flag_of(f, faults)}: while the {f.target} is frozen {why}; "
                             "freeze a robot-K or the recorder, or --kill and --restart "
                             f"the {f.target}")
    for target in sorted({f.target for f in faults}):
        mine = sorted((f for f in faults if f.target == target and f.action in
                       ("kill", "restart")), key=lambda f: (f.tick, f.action != "kill"))
        if not any(f.action == "kill" for f in mine):
            continue
        killed: Fault | None = None
        for f in mine:
            if f.action == "kill" and killed is not None:
                raise ValueError(f"{flag_of(f, faults)}: {target} is already killed at tick "
                                 f"{killed.tick} with no restart between")
            if f.action == "restart" and killed is None:
                raise ValueError(f"{flag_of(f, faults)}: {target} is not down at tick "
                                 f"{f.tick}; a restart comes after its kill (a --kill "
                                 f"{target} at an earlier tick)")
            if f.action == "restart" and killed is not None and f.tick == killed.tick:
                raise ValueError(f"{flag_of(f, faults)}: the restart must come after the kill "
                                 f"at tick {killed.tick}")
            killed = f if f.action == "kill" else None

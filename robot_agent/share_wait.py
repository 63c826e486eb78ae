"""How long an agent waits for the shares its tick's plan names (docs/design.md, the tick).

A sender whose token lives is waited for while it says it is at work or waiting on the
tick (its `Busy`, heard by `Heartbeat`) and while shares come in. After a silence of the
patience the agent does not guess: it asks the world (`world/progress`) whether the
sender's cmd for the tick is in (then its share was put before it, and a live link
delivers it) or the world still waits for it. Only a sender the world no longer waits for
(late, halted, gone) is given up, so that the decision is the world's, which counts it.
A live sender's share that never comes although its cmd is in (refused on arrival, over
`max_message_bytes`) ends the wait after `CEILING` patiences.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from swarm.core.messages import Progress

CEILING = 20  # patiences of waiting, in all, for a share the world says is on its way


class ShareWait:
    """One tick's wait for its announced shares."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.began: float | None = None  # when the tick began waiting
        self.asked = 0.0  # when the world was last asked
        self.given_up: set[int] = set()  # senders this tick no longer waits for
        self.why = ""  # what made it give up, for the event

    def missing(self, want: Iterable[int], have: Iterable[int],
                alive: Callable[[set[int]], set[int]]) -> set[int]:
        """The senders still waited for: not in (`have`), alive, not given up. `alive`
        picks the live ones of a set of senders, and is asked only about those not in."""
        out = set(want).difference(have, self.given_up)
        return alive(out) if out else out

    def settle(self, t: int, missing: set[int], *, now: float, patience: float,
               heard_at: Callable[[int], float], last_share: float,
               ask: Callable[[], Progress | None]) -> tuple[set[int], set[int]]:
        """(senders to wait for now, senders just given up) for tick t."""
        self.began = now if self.began is None else self.began
        # within the patience nothing is asked of the senders' heartbeats
        if now < max(self.began, last_share) + patience or any(
                heard_at(j) + patience > now for j in missing):
            return missing, set()
        if now > self.began + CEILING * patience:
            self.why = f"after {CEILING * patience:.0f} s, though the world had their cmds"
            return set(), self._give_up(missing)
        if now - self.asked < min(1.0, patience):
            return missing, set()
        self.asked = now
        p = ask()
        if p is None or p.t < t:
            return missing, set()  # no answer yet, or the world not at t yet: ask again
        owed = set(p.done) | set(p.waiting) if p.t == t else set()
        self.why = "and the world no longer waits for them"
        gone = self._give_up(missing - owed)
        return missing - gone, gone

    def _give_up(self, senders: set[int]) -> set[int]:
        self.given_up |= senders
        return senders

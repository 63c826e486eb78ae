"""The share wait's rule, without a network: who is still waited for after a silence, and
who the world's word lets go (robot_agent/share_wait.py)."""

from __future__ import annotations

import pytest

from robot_agent.share_wait import CEILING, ShareWait
from swarm.core.messages import Progress

pytestmark = pytest.mark.unit

P = 1.0  # patience [s]


def settle(wait: ShareWait, missing: set[int], now: float, *, heard: dict[int, float] | None = None,
           answer: Progress | None = None, t: int = 7) -> tuple[set[int], set[int], int]:
    asked = []

    def ask() -> Progress | None:
        asked.append(now)
        return answer

    left, gone = wait.settle(t, missing, now=now, patience=P,
                             heard_at=lambda j: (heard or {}).get(j, 0.0), last_share=0.0,
                             ask=ask)
    return left, gone, len(asked)


def test_within_the_patience_nobody_asks_and_everyone_is_waited_for():
    wait = ShareWait()
    assert settle(wait, {1, 2}, 100.0) == ({1, 2}, set(), 0)  # the wait begins
    assert settle(wait, {1, 2}, 100.5) == ({1, 2}, set(), 0)


def test_a_sender_at_work_is_waited_for_without_asking():
    wait = ShareWait()
    settle(wait, {1}, 100.0)
    assert settle(wait, {1}, 105.0, heard={1: 104.5}) == ({1}, set(), 0)


@pytest.mark.parametrize("answer", [Progress(t=7, done=(1,)), Progress(t=7, waiting=(1,))])
def test_a_silent_sender_the_world_still_counts_on_is_waited_for(answer):
    wait = ShareWait()
    settle(wait, {1}, 100.0)
    assert settle(wait, {1}, 102.0, answer=answer) == ({1}, set(), 1)
    assert settle(wait, {1}, 102.5, answer=answer) == ({1}, set(), 0)  # asked at most 1/s


def test_only_the_senders_the_world_gave_up_are_given_up():
    wait = ShareWait()
    settle(wait, {1, 2, 3}, 100.0)
    left, gone, asked = settle(wait, {1, 2, 3}, 102.0,
                               answer=Progress(t=7, done=(1,), waiting=(2,)))
    assert (left, gone, asked) == ({1, 2}, {3}, 1)
    assert wait.missing([1, 2, 3], (), lambda js: js) == {1, 2}


def test_no_answer_or_an_earlier_tick_keeps_waiting_a_later_tick_gives_up():
    wait = ShareWait()
    settle(wait, {1}, 100.0)
    assert settle(wait, {1}, 102.0, answer=None) == ({1}, set(), 1)
    assert settle(wait, {1}, 103.0, answer=Progress(t=6, waiting=(1,))) == ({1}, set(), 1)
    assert settle(wait, {1}, 104.0, answer=Progress(t=8)) == (set(), {1}, 1)


def test_a_share_that_never_comes_from_a_counted_sender_ends_at_the_ceiling():
    wait = ShareWait()
    settle(wait, {1}, 100.0)
    assert settle(wait, {1}, 100.0 + CEILING * P - 0.5, answer=Progress(t=7, done=(1,)))[1] == set()
    assert settle(wait, {1}, 100.0 + CEILING * P + 0.5)[:2] == (set(), {1})
    wait.reset()
    assert wait.given_up == set() and wait.began is None


def test_missing_asks_the_presence_only_about_the_senders_not_in():
    wait = ShareWait()
    wait.given_up = {4}
    asked: list[set[int]] = []

    def alive(senders: set[int]) -> set[int]:
        asked.append(set(senders))
        return senders - {3}  # robot 3's token is gone

    assert wait.missing((1, 2, 3, 4, 5), [1, 5], alive) == {2}
    assert asked == [{2, 3}]  # not the senders in (1, 5) nor the one given up (4)
    asked.clear()
    assert wait.missing((1, 2), [1, 2], alive) == set()
    assert asked == []  # all in: no look at the presence at all

"""`comparable`: what two same-seed runs must agree on."""

from __future__ import annotations

import pytest

from swarm.runlog.summary import comparable

pytestmark = pytest.mark.unit


def test_comparable_ignores_where_and_when_but_not_what():
    a = {"run_id": "a", "wall_time_s": 3.0, "config": {"realtime": 0.0, "seed": 1},
         "faults": {"injected": [1], "clock_stalls": [2], "events": []}, "team": {"x": 1}}
    b = {"run_id": "b", "wall_time_s": 9.0, "config": {"realtime": 2.0, "seed": 1},
         "faults": {"injected": [], "clock_stalls": [], "events": []}, "team": {"x": 1}}
    assert comparable(a) == comparable(b)
    c = {**b, "config": {"realtime": 2.0, "seed": 2}}
    assert comparable(a) != comparable(c)
    d = {**b, "team": {"x": 2}}
    assert comparable(a) != comparable(d)

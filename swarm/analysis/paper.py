"""The paper's numbers (Tables 2-9, its significance level and scale), read from
`swarm/data/paper_tables.json`, their one home: the statistics, the experiment and the
report all take them from here."""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any


@cache
def _paper_text() -> str:
    return resources.files("swarm").joinpath("data/paper_tables.json").read_text()


def load_paper() -> dict[str, Any]:
    """The paper's tables (`tables` keyed by table number), its scale and setup; a fresh
    copy on every call, so a caller may change it."""
    return json.loads(_paper_text())


def paper_scale() -> tuple[int, int]:
    """(trials per setting, iterations per run) of the paper's tables."""
    scale = load_paper()["scale"]
    return int(scale["trials"]), int(scale["iterations"])


def radius_averages() -> dict[float, float]:
    """Table 9 as radius [m] -> the mean of its robots' explored fractions."""
    rows = load_paper()["tables"]["9"]["rows"]
    return {float(r): sum(c[0] for c in cells) / len(cells) for r, cells in rows.items()}


ALPHA: float = float(load_paper()["tables"]["2"]["test"]["alpha"])  # every claim's level

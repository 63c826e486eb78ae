"""The strategy names a run may give and the objects they resolve to (docs/design.md,
strategies): the built-in `ias-ss`, `uniform` and `frontier`, or `package.module:Class`,
a researcher's own class imported and built with no arguments.

Kept apart from the interface (`swarm.core.strategy`) so that a strategy module such as
`swarm.core.frontier` can build on the interface while the registry imports it.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from swarm.core.frontier import FrontierStrategy
from swarm.core.settings import strategy_problem
from swarm.core.strategy import IasSteering, Strategy, StrategyError, UniformSteering

__all__ = ["BUILT_IN", "StrategyError", "load_strategy"]

# every name of settings.STRATEGIES (the names a setting accepts) and its strategy's factory
BUILT_IN: dict[str, Callable[[], Strategy]] = {
    "ias-ss": IasSteering,
    "uniform": UniformSteering,
    "frontier": FrontierStrategy,
}


def load_strategy(name: str) -> Strategy:
    """A fresh strategy object for the name (StrategyError: not built in, not importable,
    or not a class whose instances have `choose`)."""
    built_in = BUILT_IN.get(name)
    if built_in is not None:
        return built_in()
    why = strategy_problem(name)
    if why is not None:
        raise StrategyError(why)
    module_name, _, attr = name.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # an ImportError, or whatever the module's own code raised
        raise StrategyError(f"cannot import module {module_name!r} ({type(exc).__name__}: "
                            f"{exc}); put it on PYTHONPATH or pip-install it, for every "
                            "agent's host") from None
    cls = getattr(module, attr, None)
    if not isinstance(cls, type):
        raise StrategyError(f"module {module_name!r} has no class {attr!r}")
    try:
        obj = cls()
    except Exception as exc:
        raise StrategyError(f"{name}() failed: {type(exc).__name__}: {exc}") from None
    if not callable(getattr(obj, "choose", None)):
        raise StrategyError(f"{name} has no method choose(view, rng)")
    return obj

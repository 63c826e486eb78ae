"""`--views light|full|none`, `--no-views` and `--view-every`: what a log's Foxglove views
hold (`swarm.runlog.view_modes`), the same flags on every command that writes a log."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import click
from click.core import ParameterSource

from swarm.cli.common import SwarmError
from swarm.runlog.view_modes import VIEW_MODES

VIEWS_HELP = ("The log's Foxglove topics (/tf, grids, scans, /scene, /log): light (τ as "
              "uint8, a robot's grids at its keyframes, lz4 chunks: the lighter recorder), "
              "full (every snapshot's grids, float32 τ, zstd chunks) or none (the wire "
              "channels only, all that the summary, replay and experiments read; `swarm "
              "log views` adds the topics later).")
EVERY_HELP = ("Ticks between a robot's grids in the views, at least log_every [light: its "
              "keyframe interval, 10 x log_every; full: every snapshot].")


def views_options(default: str, *, every: bool = True, help_text: str = VIEWS_HELP
                  ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """`--views` (default `default`), `--no-views` (meaning `--views none`) and, with
    `every`, `--view-every`; the command gets `views` (the mode) and `view_every`."""
    def decorate(f: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(f)
        def command(*args: Any, **kwargs: Any) -> Any:
            if kwargs.pop("no_views"):
                source = click.get_current_context().get_parameter_source("views")
                if source is ParameterSource.COMMANDLINE and kwargs["views"] != "none":
                    raise SwarmError(f"--no-views means --views none, not --views "
                                     f"{kwargs['views']}: give one of them")
                kwargs["views"] = "none"
            if kwargs.get("view_every") is not None and kwargs["views"] == "none":
                raise SwarmError("--view-every: there are no views to space with --views none")
            return f(*args, **kwargs)

        if every:
            command = click.option("--view-every", type=click.IntRange(1), default=None,
                                   metavar="TICKS", help=EVERY_HELP)(command)
        command = click.option("--no-views", is_flag=True,
                               help="The same as --views none.")(command)
        return click.option("--views", type=click.Choice(VIEW_MODES), default=default,
                            show_default=True, help=help_text)(command)
    return decorate


def check_view_every(view_every: int | None, log_every: int) -> None:
    """Refuse `--view-every` below the run's `log_every` (grids come with snapshots)."""
    if view_every is not None and view_every < log_every:
        raise SwarmError(f"--view-every {view_every}: the grids come with the map snapshots, "
                         f"every log_every = {log_every} ticks; give at least {log_every}")

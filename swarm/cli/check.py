"""`swarm check determinism`: does a run reproduce bit for bit under load."""

from __future__ import annotations

import tempfile
from pathlib import Path

import click

from swarm.cli.common import SwarmError, cli


@cli.group()
def check() -> None:
    """Checks of a run's promises."""


@check.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
@click.option("--hogs", type=click.IntRange(0), default=2, show_default=True,
              help="CPU-bound busy loops beside the second run.")
@click.option("--dir", "where", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Keep the two runs in DIR/alone and DIR/loaded [a temporary directory].")
@click.argument("run_args", nargs=-1, type=click.UNPROCESSED)
def determinism(hogs: int, where: Path | None, run_args: tuple[str, ...]) -> None:
    """Run `swarm run RUN_ARGS` twice, alone and beside CPU hogs, and compare them.

    Every robot's map digest and every comparable figure of the summaries must be equal;
    the first difference is printed and the exit code is 1. Example:
    `swarm check determinism --world empty --robots 20 --iterations 160 --seed 2`.
    """
    from swarm.analysis.determinism import check_determinism

    try:
        if where is not None:
            outcome = check_determinism(list(run_args), where, hogs)
        else:
            with tempfile.TemporaryDirectory(prefix="swarm-check-") as tmp:
                outcome = check_determinism(list(run_args), Path(tmp), hogs)
    except ValueError as exc:
        raise SwarmError(str(exc)) from exc
    except RuntimeError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(outcome.text())
    if not outcome.same:
        raise SystemExit(1)

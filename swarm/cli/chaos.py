"""`swarm chaos`: kill and restart random agents of a running deployment."""

from __future__ import annotations

from pathlib import Path

import click

from swarm.cli.common import cli, process_options, zenoh_conf


@cli.command()
@process_options
@click.option("--kill-rate", type=click.FloatRange(0), default=0.5, show_default=True,
              help="Average SIGKILLs per second.")
@click.option("--seed", type=click.IntRange(0), default=0, show_default=True)
@click.option("--duration", type=click.FloatRange(0), default=60.0, show_default=True,
              help="Seconds of chaos (it also stops when the run ends).")
@click.option("--log-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Where the restarted agents' output goes.")
def chaos(mode, connect, run_id, zenoh_config, kill_rate, seed, duration, log_dir) -> None:
    """Kill and restart random agents of a running deployment (local PIDs it can see)."""
    from swarm.runtime.chaos import run_chaos

    if log_dir:
        log_dir.mkdir(parents=True, exist_ok=True)
    report = run_chaos(zenoh_conf("client", connect, zenoh_config), run_id, kill_rate=kill_rate,
                       seed=seed, duration=duration, log_dir=log_dir)
    click.echo(f"chaos: {len(report.kills)} kills, {len(report.restarts)} restarts; stopped by "
               f"{report.ended_by}")
    for when, robot in report.kills:
        click.echo(f"  {when:8.2f} s  killed robot-{robot}")

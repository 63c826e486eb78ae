"""`swarm fuzz`: hostile messages to every key of a running deployment."""

from __future__ import annotations

import click

from swarm.cli.common import cli, process_options, zenoh_conf
from swarm.core.settings import MAX_ROBOTS


@cli.command()
@process_options
@click.option("--robots", type=click.IntRange(1, MAX_ROBOTS), required=True,
              help="Robots of the run (which keys to hit).")
@click.option("--duration", type=click.FloatRange(0), default=20.0, show_default=True)
@click.option("--rate", type=click.FloatRange(1), default=200.0, show_default=True,
              help="Messages per second.")
@click.option("--seed", type=click.IntRange(0), default=0, show_default=True)
def fuzz(mode, connect, run_id, zenoh_config, robots, duration, rate, seed) -> None:
    """Publish hostile messages to every key of a running deployment.

    Random bytes, truncated msgpack, wrong types, missing and extra fields, NaN and
    infinity, huge arrays, zstd bombs, stale and future ticks, forged senders: every
    process must drop them, count them and go on.
    """
    from swarm.runtime.fuzz import run_fuzz

    sent = run_fuzz(zenoh_conf("client", connect, zenoh_config), run_id, robots,
                    duration=duration, seed=seed, rate=rate)
    click.echo(f"fuzz: {sum(sent.values())} messages: " +
               ", ".join(f"{k} {v}" for k, v in sorted(sent.items())))

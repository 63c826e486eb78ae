"""`swarm deploy`: a run on several machines from an inventory file, and the Zenoh profiles."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from swarm.cli.common import SwarmError, cli
from swarm.core.settings import MAX_ROBOTS


def profile_check(profile: str | None, certs: Path | None, zenoh_config: str | None,
                   robots: int) -> Path | None:
    """`swarm run --profile`: the options agree and the secure profile's files are there."""
    if profile is None:
        if certs is not None:
            raise SwarmError("--certs goes with --profile secure")
        return None
    if zenoh_config:
        raise SwarmError("give --profile or --zenoh-config, not both (a profile writes each "
                         "process's config itself)")
    if profile != "secure":
        return None
    from swarm.runtime.profiles import DeployError, check_certs, roles_of

    try:
        return check_certs(certs or Path("deploy/certs"), roles_of(robots))
    except DeployError as exc:
        raise SwarmError(str(exc)) from None


def _inventory(path: Path):
    from swarm.runtime.deploy.inventory import load_inventory
    from swarm.runtime.profiles import DeployError

    try:
        return load_inventory(path)
    except DeployError as exc:
        raise SwarmError(str(exc)) from None


def _deployment(hosts: Path, run_id: str | None, fresh: bool = False):
    from swarm.runtime.deploy.deployment import Deployment

    inv = _inventory(hosts)
    if run_id is not None:
        try:
            from swarm.core.keys import check_run_id
            check_run_id(run_id)
        except ValueError as exc:
            raise SwarmError(f"--run-id: {exc}") from None
    return Deployment(inv, run_id=run_id, echo=click.echo, fresh=fresh)


def _remote(what):
    """Run a deployment step; a failed host is exit 1, a bad inventory exit 2."""
    from swarm.runtime.deploy.deployment import RemoteError
    from swarm.runtime.profiles import DeployError

    try:
        return what()
    except DeployError as exc:
        raise SwarmError(str(exc)) from None
    except RemoteError as exc:
        raise click.ClickException(str(exc)) from None


@cli.group("deploy")
def deploy_group() -> None:
    """Run the swarm on several machines over SSH, from an inventory (deploy/hosts.example.toml).

    `up` copies each host its Zenoh configs (and certificates) and starts router, recorder,
    world and agents; `status` shows what runs where; `down` stops them and fetches the logs
    and the MCAP into OUT (the inventory's `out`, else runs/deploy-<run-id>).
    """


_HOSTS = click.argument("hosts", type=click.Path(exists=True, dir_okay=False, path_type=Path))


_RUN_ID = click.option("--run-id", default=None,
                       help="Run id [the inventory's, else the last `up` of it, else fresh].")


@deploy_group.command("up")
@_HOSTS
@_RUN_ID
@click.option("--wait", is_flag=True, help="Wait for the run to end, then bring it down.")
@click.option("--timeout", type=click.FloatRange(1), default=None,
              help="With --wait: give up waiting after this many seconds.")
def deploy_up(hosts, run_id, wait, timeout) -> None:
    """Start a run on the inventory's hosts."""
    d = _deployment(hosts, run_id, fresh=True)
    _remote(d.up)
    if wait:
        ended = _remote(lambda: d.wait(timeout))
        summary = _remote(d.down)
        _deploy_report(d, summary)
        sys.exit(0 if ended and summary is not None else 1)


@deploy_group.command("check")
@_HOSTS
def deploy_check(hosts) -> None:
    """Check an inventory without starting anything: every host resolves, answers SSH
    (BatchMode) and has swarm-map, the router's port is free, the certificates are valid
    (exit 0 when all pass, 1 when one fails, 2 for a bad inventory)."""
    from swarm.runtime.deploy.check import check_inventory

    inv = _inventory(hosts)
    click.echo(f"{hosts}: profile {inv.profile}, {len(inv.hosts)} hosts, "
               f"{inv.settings.robots} robots; nothing is started")
    found = check_inventory(inv)
    for f in found:
        click.echo(f.line())
    failed = sum(not f.ok for f in found)
    click.echo(f"{failed} of {len(found)} checks failed" if failed else "every check passed")
    sys.exit(1 if failed else 0)


@deploy_group.command("status")
@_HOSTS
@_RUN_ID
def deploy_status(hosts, run_id) -> None:
    """What runs where (exit 0 while the world runs, or a field run's agents do; else 1)."""
    from swarm.runtime.deploy.deployment import goes_on, status_table

    d = _deployment(hosts, run_id)
    st = _remote(d.statuses)
    if d.recorded:
        click.echo(f"run {d.run_id}")
    else:
        where = d.state_path if d.inv.out is not None or d.inv.run_id else \
            "runs/deploy-*/deploy.json"
        click.echo(f"no `swarm deploy up` of {hosts} is recorded here ({where}); each host "
                   "as SSH finds it:")
    click.echo(status_table(st, d.inv))
    sys.exit(0 if goes_on(st, d.inv) else 1)


@deploy_group.command("down")
@_HOSTS
@_RUN_ID
@click.option("--grace", type=click.FloatRange(0), default=20.0, show_default=True,
              help="Seconds each process gets to stop after SIGTERM before SIGKILL.")
def deploy_down(hosts, run_id, grace) -> None:
    """Stop the run's processes, fetch logs and the MCAP, write summary.json."""
    d = _deployment(hosts, run_id)
    _deploy_report(d, _remote(lambda: d.down(grace=grace)))


def _deploy_report(d, summary) -> None:
    from swarm.runlog.run_table import table

    if summary is None:
        raise click.ClickException(f"no log came back; see {d.out / 'logs'}/")
    click.echo(table(summary))
    click.echo(f"\nlog: {d.out / 'run.mcap'}\nsummary: {d.out / 'summary.json'}\n"
               f"logs: {d.out / 'logs'}/")


@deploy_group.command("profile")
@click.argument("profile", type=click.Choice(["local", "lan", "secure"]))
@click.argument("role")
@click.option("--certs", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="make-certs.sh output (secure) [deploy/certs].")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("."), show_default=True, help="Directory for ROLE.json5.")
@click.option("--robots", type=click.IntRange(1, MAX_ROBOTS), default=MAX_ROBOTS,
              show_default=True,
              help="Robots the router's access control has rules for.")
@click.option("--certs-at", default=None,
              help="The certificate directory's path on the host that will use the file.")
def deploy_profile(profile, role, certs, out_dir, robots, certs_at) -> None:
    """Write the Zenoh config of one ROLE (router, world, recorder, robot-K), e.g. for a
    robot that runs its agent as a systemd service."""
    from swarm.runtime.profiles import DeployError, render_profile

    try:
        path = render_profile(profile, role, (certs or Path("deploy/certs"))
                              if profile == "secure" else certs, out_dir=out_dir,
                              robots=robots, certs_at=certs_at)
    except DeployError as exc:
        raise SwarmError(str(exc)) from None
    click.echo(str(path))

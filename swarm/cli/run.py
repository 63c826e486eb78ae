"""`swarm run`, `swarm settings` and `swarm worlds`: the main job and what it is made of."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from swarm.cli import ros2_robot as ros2_commands
from swarm.cli.common import (
    SwarmError,
    cli,
    live_address,
    live_options,
    merged_settings,
    start_check,
    strategy_check,
    strategy_form,
    world_check,
)
from swarm.cli.deploy import profile_check
from swarm.cli.ros2_options import run_ros2_options
from swarm.cli.view_options import check_view_every, views_options
from swarm.core.settings import MAX_ROBOTS, Settings, describe
from swarm.runlog.run_table import legend

FAULT_FORMS = """\b
Seeded fault plans (--faults PLAN): comma-separated clauses; T is a tick or a percentage
of --iterations; the robots are drawn from --seed (the same seed picks the same robots, a
later clause never picks one an earlier clause picked, and kill:1 picks kill:2's first):
  kill:K@T               K random robots die at T          kill:2@500, kill:2@50%
  kill:K@T,restart@T2    ... and are restarted at T2       kill:1@50%,restart@70%
  freeze:K@T1:T2         K random robots frozen T1..T2     freeze:1@30%:40%
"""
FAULT_FORMS += "\n\b\n" + legend()  # and what the run table's columns mean


@cli.command(epilog=FAULT_FORMS)
@click.option("--world", default=None, help="Built-in world (empty, rooms1, rooms2), a TOML "
              "path or a map_server MAP.yaml (imported: docs/maps.md).")
@click.option("--robots", type=click.IntRange(1, MAX_ROBOTS), default=None,
              help=f"Number of robots, each its own process (1-{MAX_ROBOTS}) [3].")
@click.option("--iterations", type=click.IntRange(1), default=None, help="Ticks to run [1000].")
@click.option("--strategy", default=None, callback=lambda c, p, v: strategy_form(v),
              help="Steering strategy: ias-ss, uniform, frontier or package.module:Class "
                   "(importable by every agent; docs/design.md, strategies) [ias-ss].")
@click.option("--integration/--no-integration", default=None,
              help="Merge maps of robots that meet [on].")
@click.option("--radius", type=float, default=None, help="Communication radius R_C [m] [8].")
@click.option("--seed", type=click.IntRange(0), default=None, help="Run seed [0].")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output directory [runs/<run-id>].")
@click.option("--run-id", default=None, help="Run id (the Zenoh key prefix) [fresh].")
@click.option("--listen", default=None, help="Router endpoint for outside tools [a free port].")
@click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Zenoh JSON5 config for every process (deploy/*.json5); flags override it.")
@click.option("--profile", type=click.Choice(["local", "lan", "secure"]), default=None,
              help="Deploy profile: each process gets its role's config (docs/deploy.md).")
@click.option("--certs", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Certificates of the secure profile (deploy/make-certs.sh) [deploy/certs].")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Any setting (see `swarm settings`); repeatable.")
@click.option("--realtime", type=click.FloatRange(0), default=None,
              help="Pace the clock at X times real time (0: as fast as possible).")
@click.option("--timeout", type=click.FloatRange(1), default=None,
              help="Give up after this many wall seconds.")
@click.option("--quiet", is_flag=True,
              help="No progress bar and no table: one line saying where the run goes.")
@click.option("--kill", multiple=True, metavar="NAME@TICK",
              help="SIGKILL a process at a tick: robot-K, world, recorder or router.")
@click.option("--restart", multiple=True, metavar="NAME@TICK",
              help="Restart a process with the same identity (it resumes from its checkpoint): "
                   "after its --kill, or while it runs when none is planned. The clock stands "
                   "while the world is down: its restart lands at the kill's tick.")
@click.option("--freeze", multiple=True, metavar="NAME@T1:T2",
              help="SIGSTOP a process (robot-K or recorder) at tick T1 and SIGCONT it at T2.")
@click.option("--faults", "fault_plan", default=None, metavar="PLAN",
              help="A seeded fault plan, e.g. kill:2@50%,restart@70% (forms below); adds to "
                   "--kill/--restart/--freeze.")
@click.option("--overwrite", is_flag=True,
              help="Replace an earlier run in OUT (its log, summary, checkpoints, logs); "
                   "without it such an OUT is refused.")
@views_options("light")
@click.option("--checkpoints/--no-checkpoints", default=True, show_default=True,
              help="Write OUT/checkpoints, from which a restarted process resumes (the "
                   "world's every tick, each agent's every 50); --no-checkpoints saves the "
                   "agents CPU when nothing will be restarted.")
@live_options
@run_ros2_options
@ros2_commands.run_option
def run(world, robots, iterations, strategy, integration, radius, seed, out, run_id, listen,
        zenoh_config, profile, certs, overrides, realtime, timeout, quiet, kill, restart,
        freeze, fault_plan, overwrite, views, view_every, checkpoints, live, live_insecure,
        ros2, ros2_sim) -> None:
    """Run the whole system: router, recorder, world server and one agent per robot.

    Writes OUT/run.mcap (open it in Foxglove), OUT/summary.json, OUT/maps.png and prints
    a table of each robot's figures; with --live, Foxglove can watch it as it goes.
    Ctrl-C stops every process and keeps the log.

    Faults on agents (--kill/--restart/--freeze robot-K@..., --faults) are events of the
    clock: the world holds tick T until the fault has taken effect (after the agent's cmd
    for T-1, before its sense for T), so a seed and a plan give one outcome at any load.
    So are faults on the router (the run goes on over the peers' direct links while it is
    down), and the kills of the world and the recorder; their restarts come once the
    process has been down a second.

    \b
    Examples:
      swarm run --robots 4 --kill robot-2@150 --restart robot-2@250
      swarm run --robots 5 --iterations 1000 --faults kill:2@50%
      swarm run --robots 5 --seed 7 --faults kill:1@50%,restart@70%
      swarm run --robots 5 --faults freeze:1@300:360
    """
    from swarm.core.faults import check_faults, parse_fault_plan, parse_faults
    from swarm.runtime import launcher

    if ros2_sim and (ros2 is not None or kill or restart or freeze or fault_plan):
        raise SwarmError("--ros2-sim: its world publishes the robots' topics itself (no "
                         "--ros2) and has no agent faults (--kill/--restart/--freeze/--faults)")

    s = merged_settings(Settings(), overrides, world=world, robots=robots, iterations=iterations,
                  strategy=strategy, integration=integration, radius=radius, seed=seed,
                  realtime=realtime)
    world_named(s.world)
    start_check(s, world_check(s.world))
    strategy_check(s.strategy)
    check_view_every(view_every, s.log_every)
    rid = run_id or launcher.new_run_id(s)
    try:
        from swarm.core.keys import check_run_id
        check_run_id(rid)
    except ValueError as exc:
        raise SwarmError(f"--run-id: {exc}") from None
    try:
        faults = parse_faults({"kill": list(kill), "restart": list(restart),
                               "freeze": list(freeze)}, s.robots)
        if fault_plan is not None:
            faults += parse_fault_plan(fault_plan, s.robots, s.iterations, s.seed)
        check_faults(faults, s.iterations)
    except ValueError as exc:
        raise SwarmError(str(exc)) from None
    if any(f.action == "restart" for f in faults) and not checkpoints:
        raise SwarmError("--no-checkpoints: a restart resumes its process from the "
                         "checkpoint; drop --no-checkpoints or the restart")
    out = out or Path("runs") / rid
    if quiet:  # the one line a quiet run prints: where to look
        click.echo(f"swarm run: writing {out}/: run.mcap, summary.json, maps.png, logs/")
    certs = profile_check(profile, certs, zenoh_config, s.robots)
    # probed here: the recorder, a child process, would only say so in its log
    address = live_address(live, live_insecure, probe=True, tls=profile == "secure" or (
        zenoh_config is not None and _file_uses_tls(zenoh_config)))
    code, _ = launcher.run(s, launcher.Launch(out=out, run_id=rid, listen=listen,
                                              zenoh_config=zenoh_config, quiet=quiet,
                                              progress=not quiet, timeout=timeout,
                                              faults=faults, profile=profile, certs=certs,
                                              overwrite=overwrite, views=views,
                                              view_every=view_every,
                                              checkpoints=checkpoints,
                                              live=None if address is None else str(address),
                                              live_insecure=live_insecure, ros2=ros2,
                                              ros2_sim=ros2_sim))
    sys.exit(code)


def world_named(name: str) -> None:
    """Refuse `--world NAME` that is neither a built-in world nor a file, naming --world."""
    from swarm.core.world import builtin_worlds

    if name in builtin_worlds() or Path(name).is_file():
        return
    what = "no such file" if "/" in name or "." in name else "no built-in world of that name"
    raise SwarmError(f"--world {name}: {what} (built-in: {', '.join(builtin_worlds())}; "
                     "`swarm worlds` lists them)")


def _file_uses_tls(zenoh_config: str) -> bool:
    from swarm.runtime.transport.config import TransportError, uses_tls
    from swarm.runtime.transport.config import zenoh_config as make

    try:
        return uses_tls(make(config_file=zenoh_config))
    except TransportError as exc:
        raise SwarmError(f"--zenoh-config: {exc}") from None


@cli.command()
@click.argument("pattern", required=False)
def settings(pattern) -> None:
    """List every setting with its default, unit and meaning; PATTERN keeps those whose
    name or meaning contains it (case-insensitive), or whose name matches it as a glob
    (`swarm settings 'merge_*'`)."""
    rows = describe()
    if pattern:
        import fnmatch

        p = pattern.lower()
        glob = any(c in p for c in "*?[")
        rows = [r for r in rows if (fnmatch.fnmatchcase(r[0], p) if glob
                                    else p in r[0].lower() or p in r[3].lower())]
        if not rows:
            raise SwarmError(f"no setting matches {pattern!r}; `swarm settings` lists them all")
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    w2 = max(len(r[2]) for r in rows)
    for name, default, unit, doc in rows:
        click.echo(f"{name:<{w0}}  {default:<{w1}}  {unit:<{w2}}  {doc}")


@cli.group(invoke_without_command=True)
@click.pass_context
def worlds(ctx) -> None:
    """List the built-in worlds (`swarm worlds show NAME` draws one, `--toml` prints its file)."""
    if ctx.invoked_subcommand is None:
        from swarm.core.world import builtin_worlds, load_world

        for name in builtin_worlds():
            w = load_world(name)
            click.echo(f"{name:<8} {w.width:g} x {w.height:g} m, {w.sectors[0]} x {w.sectors[1]} "
                       f"sectors, {len(w.walls)} walls")


@worlds.command("show")
@click.argument("name")
@click.option("--png", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write a picture instead of printing text.")
@click.option("--toml", "as_toml", is_flag=True,
              help="Print the world's TOML file (to start a world of your own from it).")
def worlds_show(name, png, as_toml) -> None:
    """Print a world's layout as text, write it as a PNG, or print its TOML file."""
    from swarm.core.world import builtin_worlds, world_text
    from swarm.runlog.render import render_world

    if png and as_toml:
        raise SwarmError("give one of --png FILE and --toml, not both")
    w = world_check(name)
    if as_toml:
        from importlib import resources

        source = (resources.files("swarm").joinpath("worlds", f"{name}.toml")
                  if name in builtin_worlds() else Path(name))
        click.echo(source.read_text(encoding="utf-8"), nl=False)
    elif png:
        render_world(w, png)
        click.echo(f"wrote {png}")
    else:
        click.echo(world_text(w))

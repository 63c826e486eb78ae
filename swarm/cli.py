"""The `swarm` command line. Commands only parse options and call one function each."""

from __future__ import annotations

import json
import logging
import os
import sys
import time
from pathlib import Path

import click

from swarm.core.settings import Settings, SettingsError, describe

ENDPOINT_HELP = "Zenoh endpoint of the run's router, e.g. tcp/127.0.0.1:7447."


class SwarmError(click.ClickException):
    """A user error: printed as 'Error: ...', exit code 2."""

    exit_code = 2


def _settings(base: Settings, overrides: tuple[str, ...], **flags: object) -> Settings:
    try:
        s = base.replace(**{k: v for k, v in flags.items() if v is not None})
        return s.with_overrides(list(overrides))
    except SettingsError as exc:
        raise SwarmError(f"{exc}. See `swarm settings` for every setting.") from None


def _world_check(name: str):
    from swarm.core.world import WorldError, load_world

    try:
        return load_world(name)
    except WorldError as exc:
        raise SwarmError(str(exc)) from None


def _zconf(mode: str, connect: str | None, zenoh_config: str | None, listen: str | None = None,
           **kw):
    from swarm.runtime.transport.config import TransportError
    from swarm.runtime.transport.config import zenoh_config as make

    try:
        return make(mode=mode, connect=[connect] if connect else [],
                    listen=[listen] if listen else None, config_file=zenoh_config, **kw)
    except TransportError as exc:
        raise SwarmError(str(exc)) from None


def _logging(verbose: int) -> None:
    logging.basicConfig(level=logging.DEBUG if verbose > 1 else
                        logging.INFO if verbose else logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.option("-v", "--verbose", count=True, help="More log output (-vv for debug).")
@click.version_option(package_name="swarm-map")
def cli(verbose: int) -> None:
    """swarm-map: multi-robot exploration and map building with IAS-SS.

    Each robot is its own process talking over Zenoh; a world server simulates physics
    and sensors; a recorder logs everything to MCAP. Start with `swarm run`.
    """
    _logging(verbose)


# -- the main job ---------------------------------------------------------------------

@cli.command()
@click.option("--world", default=None, help="Built-in world (empty, rooms1, rooms2) or a TOML path.")
@click.option("--robots", type=click.IntRange(1, 64), default=None, help="Number of robots [3].")
@click.option("--iterations", type=click.IntRange(1), default=None, help="Ticks to run [1000].")
@click.option("--strategy", type=click.Choice(["ias-ss", "uniform"]), default=None,
              help="Steering strategy [ias-ss].")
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
              help="Deploy profile: each process gets its role's config (deploy/README.md).")
@click.option("--certs", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Certificates of the secure profile (deploy/make-certs.sh) [deploy/certs].")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Any setting (see `swarm settings`); repeatable.")
@click.option("--realtime", type=click.FloatRange(0), default=None,
              help="Pace the clock at X times real time (0: as fast as possible).")
@click.option("--timeout", type=click.FloatRange(1), default=None,
              help="Give up after this many wall seconds.")
@click.option("--quiet", is_flag=True, help="No progress bar and no table.")
@click.option("--kill", multiple=True, metavar="NAME@TICK",
              help="SIGKILL a process at a tick: robot-K, world, recorder or router.")
@click.option("--restart", multiple=True, metavar="NAME@TICK",
              help="Restart a process with the same identity (it resumes from its checkpoint).")
@click.option("--freeze", multiple=True, metavar="NAME@T1:T2",
              help="SIGSTOP a process at tick T1 and SIGCONT it at T2.")
@click.option("--overwrite", is_flag=True,
              help="Replace an earlier run in OUT (its log, summary, checkpoints, logs); "
                   "without it such an OUT is refused.")
@click.option("--views/--no-views", default=True, show_default=True,
              help="Log the Foxglove topics beside the wire channels; --no-views makes the "
                   "recorder lighter and the file smaller (`swarm log views` adds them later).")
@click.option("--checkpoints/--no-checkpoints", default=True, show_default=True,
              help="Write OUT/checkpoints, from which a restarted process resumes (the "
                   "world's every tick, each agent's every 50); --no-checkpoints saves an "
                   "agent about 9 % of its CPU when nothing will be restarted.")
def run(world, robots, iterations, strategy, integration, radius, seed, out, run_id, listen,
        zenoh_config, profile, certs, overrides, realtime, timeout, quiet, kill, restart,
        freeze, overwrite, views, checkpoints) -> None:
    """Run the whole system: router, recorder, world server and one agent per robot.

    Writes OUT/run.mcap (open it in Foxglove), OUT/summary.json, OUT/maps.png and prints
    a table of each robot's figures. Ctrl-C stops every process and keeps the log.
    """
    from swarm.runtime import launcher

    s = _settings(Settings(), overrides, world=world, robots=robots, iterations=iterations,
                  strategy=strategy, integration=integration, radius=radius, seed=seed,
                  realtime=realtime)
    _world_check(s.world)
    rid = run_id or launcher.new_run_id(s)
    try:
        from swarm.runtime.keys import check_run_id
        check_run_id(rid)
    except ValueError as exc:
        raise SwarmError(f"--run-id: {exc}") from None
    try:
        faults = launcher.parse_faults({"kill": list(kill), "restart": list(restart),
                                        "freeze": list(freeze)}, s.robots)
    except ValueError as exc:
        raise SwarmError(str(exc)) from None
    if restart and not checkpoints:
        raise SwarmError("--no-checkpoints: a --restart resumes its process from the "
                         "checkpoint; drop one of the two")
    out = out or Path("runs") / rid
    certs = _profile_check(profile, certs, zenoh_config, s.robots)
    code, _ = launcher.run(s, launcher.Launch(out=out, run_id=rid, listen=listen,
                                              zenoh_config=zenoh_config, quiet=quiet,
                                              progress=not quiet, timeout=timeout,
                                              faults=faults, profile=profile, certs=certs,
                                              overwrite=overwrite, views=views,
                                              checkpoints=checkpoints))
    sys.exit(code)


@cli.command()
def settings() -> None:
    """List every setting with its default, unit and meaning."""
    rows = describe()
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    w2 = max(len(r[2]) for r in rows)
    for name, default, unit, doc in rows:
        click.echo(f"{name:<{w0}}  {default:<{w1}}  {unit:<{w2}}  {doc}")


# -- the processes --------------------------------------------------------------------

@cli.command()
@click.option("--listen", default="tcp/127.0.0.1:7447", show_default=True,
              help="Endpoint to listen on.")
@click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False), default=None)
@click.option("--ready-file", type=click.Path(dir_okay=False), default=None,
              help="Write the listening endpoints here once open.")
def router(listen, zenoh_config, ready_file) -> None:
    """A Zenoh router (no zenohd needed): the rendezvous point of a run."""
    from swarm.runtime.router import run_router
    from swarm.runtime.transport.config import TransportError

    try:
        run_router([listen], config_file=zenoh_config, ready_file=ready_file)
    except TransportError as exc:
        raise SwarmError(str(exc)) from None


def _process_options(f):
    f = click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False),
                     default=None, help="Zenoh JSON5 config; flags override it.")(f)
    f = click.option("--run-id", required=True, help="Run id shared by every process.")(f)
    f = click.option("--connect", default="tcp/127.0.0.1:7447", show_default=True,
                     help=ENDPOINT_HELP)(f)
    f = click.option("--mode", type=click.Choice(["peer", "client"]), default="peer",
                     show_default=True, help="Zenoh mode (the secure profile uses client).")(f)
    return f


@cli.command()
@_process_options
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False),
              default=None, help="Settings as JSON (as written by `swarm run`).")
@click.option("--world", default=None, help="World name or TOML path.")
@click.option("--robots", type=click.IntRange(1, 64), default=None)
@click.option("--iterations", type=click.IntRange(1), default=None)
@click.option("--seed", type=click.IntRange(0), default=None)
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE")
@click.option("--checkpoint-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Write world checkpoints here and resume from them after a restart.")
@click.option("--join-timeout", type=float, default=60.0, show_default=True,
              help="Seconds to wait for every robot to join.")
@click.option("--wait-recorder", type=click.FloatRange(0), default=0.0, show_default=True,
              help="Seconds to wait for the run's recorder before tick 0, so that the log "
                   "has every tick (0: start without waiting; `swarm run` waits).")
def world(mode, connect, run_id, zenoh_config, config_file, world, robots, iterations, seed,
          overrides, checkpoint_dir, join_timeout, wait_recorder) -> None:
    """The world server: pymunk physics, sensing and the lock-step clock."""
    from world_server.server import serve

    base = Settings()
    if config_file:
        try:
            base = Settings.from_dict(json.loads(Path(config_file).read_text()))
        except (SettingsError, json.JSONDecodeError) as exc:
            raise SwarmError(f"{config_file}: {exc}") from None
    s = _settings(base, overrides, world=world, robots=robots, iterations=iterations, seed=seed)
    w = _world_check(s.world)
    ckpt = None
    if checkpoint_dir:
        checkpoint_dir.mkdir(parents=True, exist_ok=True)
        ckpt = checkpoint_dir / f"{run_id}-world.ckpt"
    sys.exit(serve(_zconf(mode, connect, zenoh_config), s, w, run_id, checkpoint=ckpt,
                   join_timeout=join_timeout, wait_recorder=wait_recorder))


@cli.command()
@_process_options
@click.option("--id", "robot", type=click.IntRange(0), required=True, help="Robot id K.")
@click.option("--checkpoint-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Write checkpoints here; a restarted agent resumes from its latest.")
@click.option("--join-timeout", type=float, default=60.0, show_default=True)
def agent(mode, connect, run_id, zenoh_config, robot, checkpoint_dir, join_timeout) -> None:
    """One robot agent: its own maps, IAS-SS steering, shares with robots in range."""
    # numpy.random imports `secrets`, so hashlib, whose OpenSSL backend maps libcrypto:
    # 3.3 MB resident in an agent that hashes nothing (measured in /proc/PID/smaps).
    # Without it hashlib uses CPython's built-in implementations.
    sys.modules.setdefault("_hashlib", None)  # type: ignore[assignment]
    from robot_agent.agent import JoinError, run_agent

    if checkpoint_dir:
        checkpoint_dir.mkdir(parents=True, exist_ok=True)
    try:
        sys.exit(run_agent(_zconf(mode, connect, zenoh_config), robot, run_id,
                           checkpoint_dir=checkpoint_dir, join_timeout=join_timeout))
    except JoinError as exc:
        raise click.ClickException(str(exc)) from None


@cli.command()
@_process_options
@click.option("--out", type=click.Path(path_type=Path), required=True,
              help="MCAP file or directory (a restarted recorder writes run.1.mcap, ...).")
@click.option("--ready-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Write this file once the recorder listens.")
@click.option("--nice", "niceness", type=click.IntRange(0, 19), default=0, show_default=True,
              help="Lower the recorder's CPU priority by this much (`swarm run` uses 10): on "
                   "a machine it shares with the robots it then takes the idle time and "
                   "catches up from its queue, instead of slowing the clock.")
@click.option("--views/--no-views", default=True, show_default=True,
              help="Also write the Foxglove topics (/tf, grids, scans, /scene, /log). "
                   "--no-views keeps the wire channels only, which is all that the summary, "
                   "replay and experiments read (5 robots: 50 MB instead of 126 MB, and 17 % "
                   "less CPU for the whole run); `swarm log views` adds the topics later.")
def record(mode, connect, run_id, zenoh_config, out, ready_file, niceness, views) -> None:
    """The recorder: every message of the run into one MCAP file."""
    from swarm.runtime.recorder import record as rec

    if niceness:
        os.nice(niceness)  # before Zenoh starts its threads, which inherit it

    sys.exit(rec(_zconf(mode, connect, zenoh_config), run_id, out, ready_file=ready_file,
                 views=views))


# -- worlds ---------------------------------------------------------------------------

@cli.group(invoke_without_command=True)
@click.pass_context
def worlds(ctx) -> None:
    """List the built-in worlds (`swarm worlds show NAME` draws one)."""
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
def worlds_show(name, png) -> None:
    """Print a world's layout as text, or write it as a PNG."""
    from swarm.core.world import world_text
    from swarm.runlog.render import render_world

    w = _world_check(name)
    if png:
        render_world(w, png)
        click.echo(f"wrote {png}")
    else:
        click.echo(world_text(w))


# -- benchmark ------------------------------------------------------------------------

@cli.command()
@click.option("--core", "core_only", is_flag=True, help="Only the core timings (in-process).")
@click.option("--system", "system_only", is_flag=True, help="Only the system runs.")
@click.option("--robots", default="1,3,5,10,20", show_default=True,
              help="Robot counts of the system runs, comma-separated.")
@click.option("--iterations", type=click.IntRange(1), default=1000, show_default=True,
              help="Ticks per system run.")
@click.option("--repeat", type=click.IntRange(1), default=200, show_default=True,
              help="Repetitions per core timing.")
@click.option("--seed", type=click.IntRange(0), default=0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Directory for the system runs [runs/bench-<time>].")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Write every figure to this JSON file.")
@click.option("--timeout", type=click.FloatRange(1), default=None,
              help="Give up a system run after this many wall seconds.")
@click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Zenoh JSON5 config for every process of the system runs.")
def bench(core_only, system_only, robots, iterations, repeat, seed, out, json_path,
          timeout, zenoh_config) -> None:
    """Time the core per robot-tick and the whole system per robot count, against targets.

    Without --core or --system, both. Prints tables; --json writes every figure.
    """
    from swarm.analysis import bench as benchmark

    try:
        counts = tuple(int(n) for n in robots.split(",") if n.strip())
    except ValueError:
        raise SwarmError(f"--robots: {robots!r} is not a comma-separated list of counts") from None
    if not counts or min(counts) < 1 or max(counts) > 64:
        raise SwarmError(f"--robots: counts must be 1..64, got {robots!r}")
    sys.exit(benchmark.main(core=core_only or not system_only,
                            system=system_only or not core_only, robots=counts,
                            iterations=iterations, repeat=repeat, seed=seed, out=out,
                            json_path=json_path, timeout=timeout,
                            zenoh_config=zenoh_config))


# -- logs: inspect, replay, recover ---------------------------------------------------

class BrokenLog(SwarmError):
    """A log that is not a complete MCAP file (exit code 2); the message says how to recover."""


def _run_log(path: Path):
    from swarm.runlog.reader import BrokenLogError, open_run

    try:
        return open_run(path)
    except BrokenLogError as exc:
        raise BrokenLog(str(exc)) from None
    except FileNotFoundError as exc:
        raise SwarmError(str(exc)) from None


def _reading(what):
    """Run `what()`, turning a log that breaks while being read into BrokenLog."""
    from swarm.runlog.reader import BrokenLogError

    try:
        return what()
    except BrokenLogError as exc:
        raise BrokenLog(str(exc)) from None


def _int_list(name: str, text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SwarmError(f"{name}: {text!r} is not a comma-separated list of integers") from None


@cli.command()
@click.argument("run", type=click.Path(exists=True, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="The whole report as JSON (the summary's "
              "figures at the top level, file details under `log`).")
def inspect(run, as_json) -> None:
    """What a logged run was: settings, world, topics, events and figures (RUN.mcap or RUNDIR)."""
    from swarm.runlog.inspection import inspect_log, report_json, report_text

    report = _reading(lambda: inspect_log(_run_log(run)))
    click.echo(report_json(report) if as_json else report_text(report))


@cli.command()
@click.argument("run", type=click.Path(exists=True, path_type=Path))
@click.option("--render", "render_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="Write PNGs of the world and of each robot's maps, and run.gif.")
@click.option("--at", "at", multiple=True, metavar="TICK[,TICK...]",
              help="Ticks to draw (repeatable) [the last tick].")
@click.option("--every", type=click.IntRange(1), default=None,
              help="Also draw every N-th tick; the GIF's frame step [log_every].")
@click.option("--robots", "robots", default=None, metavar="K,...",
              help="Robots whose maps to draw [all].")
@click.option("--no-gif", is_flag=True, help="Skip run.gif.")
@click.option("--republish", is_flag=True, help="Publish the recorded wire messages over Zenoh.")
@click.option("--speed", type=click.FloatRange(0), default=1.0, show_default=True,
              help="Times the recorded pace (0: as fast as possible).")
@click.option("--connect", default=None, help="Router endpoint [start a router].")
@click.option("--listen", default=None, help="Endpoint of the router started when no "
              "--connect is given [a free port].")
@click.option("--run-id", default=None, help="Run id to republish under [<old id>-replay-<hex>].")
@click.option("--wait-recorder", type=click.FloatRange(0), default=None, metavar="SECONDS",
              help="Wait up to this long for a recorder of the new run before publishing.")
@click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False), default=None)
@click.option("--check-agent", "check", type=click.IntRange(0), default=None, metavar="K",
              help="Run robot K's agent code on its recorded inputs; exit 1 on divergence.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
def replay(run, render_dir, at, every, robots, no_gif, republish, speed, connect, listen, run_id,
           wait_recorder, zenoh_config, check, quiet) -> None:
    """Replay a logged run: draw it (--render), publish it again (--republish) or re-run a
    robot's agent on its inputs and compare its outputs bit for bit (--check-agent K)."""
    modes = [m for m, on in (("--render", render_dir is not None), ("--republish", republish),
                             ("--check-agent", check is not None)) if on]
    if len(modes) != 1:
        raise SwarmError("give exactly one of --render DIR, --republish, --check-agent K"
                         + (f" (got {', '.join(modes)})" if modes else ""))
    log = _run_log(run)
    if render_dir is not None:
        from swarm.runlog.frames import render_replay

        ticks = [t for spec in at for t in (_int_list("--at", spec) or [])]
        try:
            rep = _reading(lambda: render_replay(log, render_dir, at=ticks, every=every,
                                                 robots=_int_list("--robots", robots),
                                                 gif=not no_gif, progress=not quiet))
        except ValueError as exc:
            raise SwarmError(str(exc)) from None
        click.echo(f"wrote {len(rep.pngs)} PNGs" + (f" and {rep.gif} ({rep.gif_frames} frames)"
                                                    if rep.gif else "") + f" to {render_dir}")
    elif republish:
        import secrets

        from swarm.runtime.keys import check_run_id
        from swarm.runtime.republish import republish_run
        from swarm.runtime.transport.config import TransportError

        base = str(log.metadata().get("run_id") or "run")[:40]
        rid = run_id or f"{base}-replay-{secrets.token_hex(3)}"
        try:
            check_run_id(rid)
            rep = _reading(lambda: republish_run(
                log, rid, connect=connect, listen=listen, zenoh_config=zenoh_config,
                speed=speed, wait_recorder=wait_recorder, progress=not quiet,
                announce=lambda text: click.echo(text)))
        except (ValueError, TransportError, TimeoutError, RuntimeError) as exc:
            raise SwarmError(str(exc)) from None
        click.echo(f"published {rep.messages} messages as run {rep.run_id} in {rep.wall_s:.1f} s"
                   + (" (interrupted)" if rep.stopped else ""))
        sys.exit(130 if rep.stopped else 0)
    else:
        from swarm.runlog.replay import ReplayError, check_agent

        try:
            result = _reading(lambda: check_agent(log, check))
        except ReplayError as exc:
            raise SwarmError(f"cannot check robot {check}: {exc}") from None
        click.echo(result.describe())
        sys.exit(0 if result.ok else 1)


@cli.group("log")
def log_group() -> None:
    """Repair MCAP logs, or add the Foxglove topics to a wire-only one."""


@log_group.command("recover")
@click.argument("broken", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Where to write the repaired file.")
def log_recover(broken, output) -> None:
    """Keep every complete message of a file whose writer was killed."""
    from swarm.runlog.inspection import recover_log

    try:
        click.echo(recover_log(broken, output))
    except ValueError as exc:
        raise SwarmError(str(exc)) from None


@log_group.command("views")
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Where to write the copy with the Foxglove topics.")
def log_views(source, output) -> None:
    """Copy a run logged with --no-views (RUN.mcap or its directory), adding the Foxglove
    topics (/tf, grids, scans, /scene, /log) from its wire channels, as the recorder writes
    them live. Experiment trials are logged that way: open one in Foxglove after this."""
    from swarm.runtime.recorder import derive_views

    _run_log(source)  # a clear error for a broken or missing log
    if output.exists():
        raise SwarmError(f"--output: {output} exists; choose another path or remove it")
    try:
        n = _reading(lambda: derive_views(source, output))
    except ValueError as exc:
        raise SwarmError(str(exc)) from None
    click.echo(f"{output}: {n} wire messages with their Foxglove topics")


# -- fault injection ------------------------------------------------------------------

@cli.command()
@_process_options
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
    report = run_chaos(_zconf("client", connect, zenoh_config), run_id, kill_rate=kill_rate,
                       seed=seed, duration=duration, log_dir=log_dir)
    click.echo(f"chaos: {len(report.kills)} kills, {len(report.restarts)} restarts; stopped by "
               f"{report.ended_by}")
    for when, robot in report.kills:
        click.echo(f"  {when:8.2f} s  killed robot-{robot}")


@cli.command()
@_process_options
@click.option("--robots", type=click.IntRange(1, 64), required=True,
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

    sent = run_fuzz(_zconf("client", connect, zenoh_config), run_id, robots,
                    duration=duration, seed=seed, rate=rate)
    click.echo(f"fuzz: {sum(sent.values())} messages: " +
               ", ".join(f"{k} {v}" for k, v in sorted(sent.items())))


# -- several machines -----------------------------------------------------------------

def _profile_check(profile: str | None, certs: Path | None, zenoh_config: str | None,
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
    from swarm.runtime.deploy import DeployError, load_inventory

    try:
        return load_inventory(path)
    except DeployError as exc:
        raise SwarmError(str(exc)) from None


def _deployment(hosts: Path, run_id: str | None, fresh: bool = False):
    from swarm.runtime.deploy import Deployment

    inv = _inventory(hosts)
    if run_id is not None:
        try:
            from swarm.runtime.keys import check_run_id
            check_run_id(run_id)
        except ValueError as exc:
            raise SwarmError(f"--run-id: {exc}") from None
    return Deployment(inv, run_id=run_id, echo=click.echo, fresh=fresh)


def _remote(what):
    """Run a deployment step; a failed host is exit 1, a bad inventory exit 2."""
    from swarm.runtime.deploy import DeployError, RemoteError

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


@deploy_group.command("status")
@_HOSTS
@_RUN_ID
def deploy_status(hosts, run_id) -> None:
    """What runs where (exit 0 while the world runs, 1 once it is gone)."""
    from swarm.runtime.deploy import status_table

    d = _deployment(hosts, run_id)
    st = _remote(d.statuses)
    click.echo(f"run {d.run_id}")
    click.echo(status_table(st, d.inv))
    sys.exit(0 if st.get("world", ("",))[0] == "running" else 1)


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
    from swarm.runlog.summary import table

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
@click.option("--robots", type=click.IntRange(1, 64), default=64, show_default=True,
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


# -- experiments: the paper's Tables 2-9 and Figures 5-11 ------------------------------

def _number_list(name: str, text: str | None, kind=int) -> tuple | None:
    if text is None:
        return None
    try:
        values = tuple(kind(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise SwarmError(f"{name}: {text!r} is not a comma-separated list of numbers") from None
    if not values or min(values) <= 0:
        raise SwarmError(f"{name}: expected positive numbers, got {text!r}")
    return values


@cli.command()
@click.argument("suite", type=click.Choice(["strategy", "integration", "radius", "maps", "all"]))
@click.option("--trials", type=click.IntRange(1), default=10, show_default=True,
              help="Trials per condition (the maps suite runs one).")
@click.option("--iterations", type=click.IntRange(1), default=1000, show_default=True,
              help="Ticks per run.")
@click.option("--jobs", type=click.IntRange(1), default=None,
              help="Runs at once (each is several processes) [the CPUs this process may use].")
@click.option("--world", default=None, help="Use this world in every suite [the paper's].")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE",
              help="Any setting for every run (`seed` is the suite's base seed); repeatable.")
@click.option("--out", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Output directory; finished runs in it are reused [runs/experiment-SUITE].")
@click.option("--timeout", type=click.FloatRange(1), default=None,
              help="Wall seconds before one run counts as failed [scaled to its size].")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option("--views/--no-views", default=False, show_default=True,
              help="Log each trial's Foxglove topics too; without, trials keep the wire "
                   "channels only (all the tables read, 2.5x smaller files; `swarm log views` "
                   "adds the topics to one trial's log).")
@click.option("--zygote/--no-zygote", default=True, show_default=True,
              help="Fork every trial's processes from one interpreter that has loaded "
                   "their modules, instead of starting a fresh interpreter for each: the "
                   "same runs and figures, 0.15-0.25 s less CPU per process (`all` starts "
                   "about 1800).")
@click.option("--robot-counts", default=None, hidden=True, help="integration suite counts")
@click.option("--radii", default=None, hidden=True, help="radius suite radii [m]")
@click.option("--radius-robots", type=click.IntRange(1, 64), default=None, hidden=True)
@click.option("--map-robots", type=click.IntRange(1, 64), default=None, hidden=True)
@click.option("--fig11-robots", type=click.IntRange(1, 64), default=None, hidden=True)
def experiment(suite, trials, iterations, jobs, world, overrides, out, timeout, quiet, views,
               zygote, robot_counts, radii, radius_robots, map_robots, fig11_robots) -> None:
    """Run the paper's experiments and write OUT/report.md beside the paper's numbers.

    SUITE: strategy (Table 2, Figures 9-10), integration (Tables 3-8), radius (Table 9),
    maps (Figures 5, 7, 8, 11) or all. Every trial is a real `swarm run`; trial i of every
    condition has the seed derived from (base seed, i). Writes OUT/trials.csv,
    OUT/stats.json and PNGs; exit code 1 if a trial failed twice.
    """
    from swarm.analysis import experiment as exp

    changes = {k: v for k, v in {
        "trials": trials, "iterations": iterations,
        "robot_counts": _number_list("--robot-counts", robot_counts),
        "radii": _number_list("--radii", radii, float), "radius_robots": radius_robots,
        "map_robots": map_robots, "fig11_robots": fig11_robots}.items() if v is not None}
    if jobs is None:
        jobs = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else \
            (os.cpu_count() or 1)
    try:
        result = exp.run_experiment(suite, scale=exp.Scale(**changes), world=world,
                                    overrides=list(overrides), out=out, jobs=jobs,
                                    timeout=timeout, progress=not quiet, echo=click.echo,
                                    views=views, zygote=zygote)
    except exp.ExperimentError as exc:
        raise SwarmError(str(exc)) from None
    except exp.Interrupted:
        click.echo("interrupted; finished runs are kept: the same command resumes", err=True)
        sys.exit(130)
    sys.exit(1 if result.failed else 0)


def main() -> None:
    # numpy's OpenBLAS starts a thread per core at import: 60 ms of CPU in each of a run's
    # processes, and a pool that would compete with them for the cores. Nothing here
    # multiplies matrices large enough to gain from it; a value the user set wins.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    profile_dir = os.environ.get("SWARM_PROFILE_DIR")
    if profile_dir:  # developers: a cProfile dump per process (`python -m pstats FILE`)
        import cProfile

        name = "-".join(a.lstrip("-") for a in sys.argv[1:4]).replace("/", "_")
        Path(profile_dir).mkdir(parents=True, exist_ok=True)
        # SWARM_PROFILE_CLOCK=cpu: the main thread's CPU time, which on a busy machine
        # is what a function costs (wall time there also counts waiting for a core)
        clock = time.thread_time if os.environ.get("SWARM_PROFILE_CLOCK") == "cpu" \
            else time.perf_counter
        profiler = cProfile.Profile(clock)
        try:
            profiler.runcall(cli, auto_envvar_prefix="SWARM", standalone_mode=False)
        finally:
            profiler.dump_stats(str(Path(profile_dir) / f"{name}-{os.getpid()}.prof"))
        return
    cli(auto_envvar_prefix="SWARM")

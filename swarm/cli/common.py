"""The `swarm` group and what its commands share: user errors, settings and Zenoh flags."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import TYPE_CHECKING

import click

from swarm.core.settings import Settings, SettingsError

if TYPE_CHECKING:
    from swarm.core.world import World

ENDPOINT_HELP = "Zenoh endpoint of the run's router, e.g. tcp/127.0.0.1:7447."


class SwarmError(click.ClickException):
    """A user error: printed as 'Error: ...', exit code 2."""

    exit_code = 2


def merged_settings(base: Settings, overrides: tuple[str, ...], **flags: object) -> Settings:
    try:
        s = base.replace(**{k: v for k, v in flags.items() if v is not None})
        return s.with_overrides(list(overrides))
    except SettingsError as exc:
        raise SwarmError(f"{exc}. See `swarm settings` for every setting.") from None


def settings_file(path: str | Path | None, flag: str = "--config") -> Settings:
    """The settings of a JSON file as `swarm run` writes them (defaults without one)."""
    if not path:
        return Settings()
    import json

    try:
        return Settings.from_dict(json.loads(Path(path).read_text()))
    except (SettingsError, json.JSONDecodeError) as exc:
        raise SwarmError(f"{flag} {path}: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SwarmError(f"{flag} {path}: cannot read it as JSON settings ({exc}); give the "
                         "config.json a run wrote") from None


def start_check(s: Settings, world: World) -> None:
    """Refuse, before any process starts, a robot count the world's start region cannot
    hold: the same seeded placement the world server makes."""
    from swarm.core.seeding import world_rng
    from swarm.core.world import StartPoseError, start_poses

    try:
        start_poses(world, s.robots, s.robot_radius, world_rng(s.seed))
    except StartPoseError as exc:
        raise SwarmError(f"--robots {s.robots}: {exc}") from None


def strategy_form(name: str | None) -> str | None:
    """--strategy's value, refused when it is not of a strategy name's form."""
    from swarm.core.settings import strategy_problem

    why = None if name is None else strategy_problem(name)
    if why is not None:
        raise click.BadParameter(why, param_hint="'--strategy'")
    return name


def strategy_check(name: str) -> None:
    """Refuse, before any process starts, a strategy whose class does not load here."""
    from swarm.core.strategy_registry import StrategyError, load_strategy

    try:
        load_strategy(name)
    except StrategyError as exc:
        raise SwarmError(f"--strategy {name}: {exc}") from None


def checked_map_world(path: str | Path, **options) -> tuple[str, World]:
    """`map_world` with its errors as exit 2: a map file's naming the file and field, an
    option's naming the flag."""
    from swarm.core.map_import import ImportError_
    from swarm.core.mapfile import MapFileError
    from swarm.runlog.mapfiles import map_world

    try:
        return map_world(path, **options)
    except MapFileError as exc:
        raise SwarmError(str(exc)) from None
    except ImportError_ as exc:
        if exc.field == "start" and options.get("start") is None:
            raise SwarmError(f"{path}: no free start region ({exc.reason}); give "
                             "--start X0,Y0,X1,Y1 to `swarm worlds import`") from None
        if exc.field in ("start", "sectors", "tolerance"):
            raise SwarmError(f"--{exc.field}: {exc.reason}") from None
        raise SwarmError(f"{path}: field '{exc.field}': {exc.reason}") from None


def world_check(name: str) -> World:
    from swarm.core.world import WorldError, load_world

    if name.endswith((".yaml", ".yml")):  # a map_server map, imported on the fly (docs/maps.md)
        return checked_map_world(name)[1]
    try:
        return load_world(name)
    except WorldError as exc:
        raise SwarmError(str(exc)) from None


def zenoh_conf(mode: str, connect: str | None, zenoh_config: str | None, listen: str | None = None,
               **kw):
    from swarm.runtime.transport.config import TransportError
    from swarm.runtime.transport.config import zenoh_config as make

    try:
        return make(mode=mode, connect=[connect] if connect else [],
                    listen=[listen] if listen else None, config_file=zenoh_config, **kw)
    except TransportError as exc:
        raise SwarmError(str(exc)) from None


def process_zenoh_conf(mode: str, connect: str | None, zenoh_config: str | None):
    """The config of a run's world, agent or recorder: as given, but a peer that dials a
    router on another host with no --zenoh-config takes the `lan` profile's listen
    endpoint (every interface), so that peers elsewhere can reach it, and says so."""
    from swarm.runtime.transport.config import TransportError, remote_listen

    listen = None
    if mode == "peer" and connect:
        try:
            listen = remote_listen([connect], zenoh_config)
        except TransportError as exc:
            raise SwarmError(str(exc)) from None
        if listen is not None:
            logging.getLogger("swarm.cli").warning(
                "--connect %s is another host and no --zenoh-config was given: using the lan "
                "profile (listening on %s, unencrypted); pass --zenoh-config for another",
                connect, listen)
    return zenoh_conf(mode, connect, zenoh_config, listen)


def setup_logging(verbose: int) -> None:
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
    setup_logging(verbose)


def process_options(f):
    f = click.option("--zenoh-config", type=click.Path(exists=True, dir_okay=False),
                     default=None, help="Zenoh JSON5 config; flags override it.")(f)
    f = click.option("--run-id", required=True, help="Run id shared by every process.")(f)
    f = click.option("--connect", default="tcp/127.0.0.1:7447", show_default=True,
                     help=ENDPOINT_HELP)(f)
    f = click.option("--mode", type=click.Choice(["peer", "client"]), default="peer",
                     show_default=True, help="Zenoh mode (the secure profile uses client).")(f)
    return f


def live_options(f):
    f = click.option("--live-insecure", is_flag=True,
                     help="Serve --live on a non-loopback host even though the Zenoh links "
                          "use TLS (the secure profile): the stream itself is unauthenticated "
                          "and unencrypted.")(f)
    f = click.option("--live", default=None, metavar="[HOST:]PORT",
                     help="Serve the run's Foxglove topics over the Foxglove WebSocket "
                          "protocol as it goes (host 127.0.0.1 unless given; port 0: a free "
                          "one); open the printed URL in Foxglove.")(f)
    return f


def live_address(text: str | None, insecure: bool, *, tls: bool, probe: bool = False):
    """The `--live` address, checked: exit 2 naming the flag when it is bad, or non-loopback
    beside TLS links without --live-insecure, or (`probe`) cannot be bound now; a warning
    for any other non-loopback host."""
    from swarm.runtime.live import LiveError, check_bindable, check_exposure, parse_address

    if text is None:
        if insecure:
            raise SwarmError("--live-insecure: it only applies together with --live")
        return None
    try:
        address = parse_address(text, "--live")
        warning = check_exposure(address, tls=tls, insecure=insecure, flag="--live")
        if probe:
            check_bindable(address)
    except LiveError as exc:
        raise SwarmError(f"--live: {exc}" if str(exc).startswith("cannot") else str(exc)) \
            from None
    if warning:
        logging.getLogger("swarm.cli").warning("%s", warning)
    return address


def int_list(name: str, text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SwarmError(f"{name}: {text!r} is not a comma-separated list of integers") from None


def number_list(name: str, text: str | None, kind=int, top: float | None = None) -> tuple | None:
    """A comma-separated list of positive numbers, each at most `top` when given."""
    if text is None:
        return None
    try:
        values = tuple(kind(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise SwarmError(f"{name}: {text!r} is not a comma-separated list of numbers") from None
    if not values or min(values) <= 0:
        raise SwarmError(f"{name}: expected positive numbers, got {text!r}")
    if top is not None and max(values) > top:
        raise SwarmError(f"{name}: at most {top:g}, got {text!r}")
    return values

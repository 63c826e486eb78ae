"""The router process: a Zenoh session in router mode that every process of a run connects to."""

from __future__ import annotations

import json
import logging
import os
import tempfile
from collections.abc import Sequence
from typing import Any

import zenoh

from swarm.runtime.transport.config import (
    TransportError,
    check_endpoints,
    open_error,
    resolve_port_zero,
    split_endpoint,
    split_host_port,
    zenoh_config,
)
from swarm.runtime.transport.session import StopFlag

log = logging.getLogger(__name__)


def _write_json_atomic(path: str, value: Any) -> None:
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".ready-")
    with os.fdopen(fd, "w") as f:
        json.dump(value, f)
    os.replace(tmp, path)


def run_router(
    listen: Sequence[str],
    *,
    config_file: str | None = None,
    stop: StopFlag | None = None,
    ready_file: str | None = None,
) -> None:
    """Run a Zenoh router on `listen` until `stop` is set (by default: SIGINT/SIGTERM).

    A port 0 is replaced by a port picked free just before opening (retried if another
    process grabs it first): zenoh 1.10 reports the bound port only through its admin space,
    which is off by default and would expose the router's state to every client.
    `ready_file`, when given, receives the JSON list of the endpoints listened on, written
    atomically once the router is open.
    """
    listen = check_endpoints("listen/endpoints", listen)
    if not listen:
        raise TransportError("listen/endpoints: a router needs at least one endpoint")
    own_stop = stop is None
    stop = stop if stop is not None else StopFlag()
    try:
        session, endpoints = _open_router(listen, config_file)
        try:
            log.info("router listening on %s", ", ".join(endpoints))
            if ready_file:
                _write_json_atomic(ready_file, endpoints)
            while not stop.wait(1.0):
                pass
        finally:
            session.close()
    finally:
        if own_stop:
            stop.restore()


def _open_router(listen: list[str], config_file: str | None) -> tuple[zenoh.Session, list[str]]:
    picks_port = any(split_host_port(split_endpoint(ep)[1])[1] == "0" for ep in listen)
    for attempt in range(5):
        endpoints = [resolve_port_zero(ep) for ep in listen]
        conf = zenoh_config(mode="router", listen=endpoints, config_file=config_file)
        try:
            return zenoh.open(conf), endpoints
        except zenoh.ZError as e:
            if picks_port and "in use" in str(e) and attempt < 4:
                continue
            raise open_error(conf, e) from e
    raise AssertionError("unreachable")

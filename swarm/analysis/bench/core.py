"""What each piece of a robot's per-iteration work costs, timed in-process on realistic maps
(those of a short in-process run), in microseconds, median and p90 over repetitions.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from swarm.analysis.bench.tables import figure_text, text_table
from swarm.core.settings import Settings


def time_us(fn: Callable[[Any], object], repeat: int, setup: Callable[[], Any] | None = None,
            warmup: int = 2) -> np.ndarray:
    """Wall time [us] of `fn(setup())` per call; `setup` runs untimed before each call."""
    out = np.empty(repeat)
    for i in range(warmup + repeat):
        arg = setup() if setup is not None else None
        t0 = time.perf_counter_ns()
        fn(arg)
        dt = (time.perf_counter_ns() - t0) / 1e3
        if i >= warmup:
            out[i - warmup] = dt
    return out


def _stats(samples: np.ndarray) -> dict[str, float]:
    return {"median_us": float(np.median(samples)), "p90_us": float(np.percentile(samples, 90)),
            "reps": int(samples.size)}


def _map_size(robot_map: Any, tile_cells: int) -> dict[str, int]:
    tiles = {name: robot_map.layer(name).tile_count() for name in
             ("occupancy", "pheromone", "trace")}
    return {"tiles": tiles["occupancy"], "cells": tiles["occupancy"] * tile_cells ** 2,
            "tiles_all_layers": sum(tiles.values())}


def core_bench(repeat: int = 200, prep_iterations: int = 300, seed: int = 0) -> dict[str, Any]:
    """Per robot, per iteration core work on the maps of a 2-robot in-process run."""
    from swarm.core.geometry import Pose2D
    from swarm.core.ias import choose_turn, sample_pheromone
    from swarm.core.integration import merge_tiles
    from swarm.core.share import full_map_bytes
    from swarm.core.snapshot import decode_tiles, encode_tiles, map_tiles
    from swarm.core.world import ray_cast
    from world_server.inprocess import InProcessRun

    s = Settings(robots=2, iterations=prep_iterations, seed=seed)
    t0 = time.perf_counter()
    run = InProcessRun.create(s).run()
    prep_s = time.perf_counter() - t0
    me, peer = run.brains[0], run.brains[1]
    sense = me.sense
    assert sense is not None
    pose = Pose2D(*sense.pose)
    ranges, angles = sense.ranges, me.angles
    tc = s.tile_cells
    items: dict[str, dict[str, float]] = {}

    def record(name: str, samples: np.ndarray) -> None:
        items[name] = _stats(samples)

    # the agent's per-tick work, on a copy so the reference map stays as it was
    m = copy.deepcopy(me.map)
    record("laser update (update_from_scan)", time_us(
        lambda _: m.occupancy.update_from_scan(pose, ranges, angles), repeat))
    record("trace mark", time_us(lambda _: m.trace.mark(pose), repeat))
    rng = np.random.default_rng(seed)
    record("pheromone sampling + turn", time_us(lambda _: choose_turn(
        sample_pheromone(m.pheromone, m.time, pose, ranges, angles, s), rng, s), repeat))
    tick = iter(range(m.time + 1, m.time + 10 ** 9))
    record("deposit", time_us(lambda _: m.pheromone.deposit(next(tick), pose, ranges, angles),
                              repeat))

    # evaporation: lazy is free per tick; the cost is the catch-up of a whole map
    pm = copy.deepcopy(me.map.pheromone)
    t_now = me.map.time
    full = (slice(None), slice(None))
    pm.stamp.match_layout(pm.grid)
    pm.materialize(*full, t_now)
    data0, stamp0 = pm.grid.data.copy(), pm.stamp.data.copy()

    def reset() -> None:
        np.copyto(pm.grid.data, data0)
        np.copyto(pm.stamp.data, stamp0)

    record("materialize full map, 100 ticks late", time_us(
        lambda _: pm.materialize(*full, t_now + 100), repeat, reset))
    record("evaporate_eager, one tick", time_us(
        lambda _: pm.evaporate_eager(t_now + 1), repeat, reset))

    # the world's laser for one robot
    sim = run.sim
    p = sim.true_pose(0)
    circles = np.array([[*sim.true_pose(j)[:2], s.robot_radius] for j in sim.robots if j != 0])
    origins = np.tile([p.x, p.y], (sim.angles.size, 1))
    beams = p.theta + sim.angles
    record(f"world ray_cast ({sim.angles.size} beams, {len(sim.walls)} walls)", time_us(
        lambda _: ray_cast(sim.walls, origins, beams, s.laser_range, circles), repeat))

    # merging a full peer map: encode at the peer, decode and merge here
    start = {k: sim.robots[k].start for k in (0, 1)}
    transform = start[0].inverse() * start[1]  # T(M_0 <- M_1)
    tiles, _ = map_tiles(peer.map)
    blob = encode_tiles(tiles)
    record("peer map encode (map_tiles + zstd)", time_us(
        lambda _: encode_tiles(map_tiles(peer.map)[0]), repeat))
    record("peer map decode (zstd + checks)", time_us(
        lambda _: decode_tiles(blob, tc, s.max_message_bytes), repeat))
    decoded = decode_tiles(blob, tc, s.max_message_bytes)
    record("merge_tiles (warp + fuse, 3 layers)", time_us(
        lambda mine: merge_tiles(mine, decoded, transform), repeat,
        lambda: copy.deepcopy(me.map)))
    record("full_map_bytes", time_us(lambda _: full_map_bytes(me.map, s), repeat))

    # the wire: encode and decode (with every check) of this tick's sense, and of a share
    # and a keyframe snapshot carrying the whole peer map
    from swarm.core.messages import MapSnapshot, Message, Share

    share = Share(t=sense.t, sender=1, to=0, pose=sense.pose, bearing=0.5,
                  map_time=peer.map.time, tiles=blob, tile_count=len(tiles),
                  full_bytes=len(blob), seq=3, base=2, want_full=False)
    snapshot = MapSnapshot(t=sense.t, robot=1, keyframe=True, pose=sense.pose,
                           map_time=peer.map.time, tiles=blob, tile_count=len(tiles))
    def wire_costs(what: str, msg: Message) -> None:
        data = msg.encode()
        record(f"{what} encode ({len(data):,} B)", time_us(lambda _: msg.encode(), repeat))
        record(f"{what} decode", time_us(lambda _: type(msg).decode(data), repeat))

    for what, msg in (("sense", sense), ("share", share), ("snapshot", snapshot)):
        wire_costs(what, msg)

    # what every message between two processes costs (a sense is about 1 kB)
    from swarm.analysis.roundtrip import roundtrip_benchmark

    transport = roundtrip_benchmark(max(repeat, 100), size=1024)

    med = {k: v["median_us"] for k, v in items.items()}
    laser, steer_us, dep, trace = (med["laser update (update_from_scan)"],
                                   med["pheromone sampling + turn"], med["deposit"],
                                   med["trace mark"])
    agent_tick = laser + trace + steer_us + dep
    merge = sum(med[k] for k in items if k.startswith(("peer map", "merge_tiles")))
    eager, lazy = med["evaporate_eager, one tick"], med["materialize full map, 100 ticks late"]
    return {
        "prep": {"robots": 2, "iterations": prep_iterations, "seed": seed,
                 "wall_s": round(prep_s, 3),
                 "us_per_robot_tick": 1e6 * prep_s / (2 * prep_iterations)},
        "map": _map_size(me.map, tc) | {"peer": _map_size(peer.map, tc),
                                        "peer_blob_bytes": len(blob),
                                        "full_map_bytes": full_map_bytes(me.map, s)},
        "items": items,
        "transport": transport,
        "derived": {
            "agent_tick_us": agent_tick,
            "agent_ticks_per_s_per_core": 1e6 / agent_tick if agent_tick else None,
            "merge_full_map_us": merge,
            "eager_100_ticks_over_lazy": 100 * eager / lazy if lazy else None,
        },
    }


def core_table(core: dict[str, Any]) -> str:
    m, d, p = core["map"], core["derived"], core["prep"]
    rows = [[name, figure_text(v["median_us"]), figure_text(v["p90_us"]), str(v["reps"])]
            for name, v in core["items"].items()]
    lines = [
        f"core, per robot and iteration (maps of robot 0 after a {p['robots']}-robot, "
        f"{p['iterations']}-tick in-process run: {m['tiles']} tiles = {m['cells']:,} cells "
        f"per layer; peer map {m['peer']['tiles']} tiles, {m['peer_blob_bytes'] / 1e3:.0f} kB "
        "compressed)",
        text_table(["step", "median us", "p90 us", "reps"], rows),
        "",
        f"agent core per tick (laser + trace + sampling/turn + deposit): "
        f"{d['agent_tick_us']:.0f} us = {figure_text(d['agent_ticks_per_s_per_core'], '.0f')} "
        "robot-ticks/s per core",
        f"full peer-map merge (encode + decode + merge): {d['merge_full_map_us'] / 1e3:.1f} ms "
        f"= {d['merge_full_map_us'] / d['agent_tick_us']:.1f} agent ticks",
        f"evaporation: 100 eager ticks cost {figure_text(d['eager_100_ticks_over_lazy'])} x one lazy "
        "catch-up of the whole map (lazy costs nothing outside the deposit window)",
        f"whole in-process run (physics, sensing, messages, no Zenoh): "
        f"{p['us_per_robot_tick']:.0f} us per robot-tick",
    ]
    tr = core.get("transport")
    if tr:
        lines.append(
            f"zenoh round trip to another process ({tr['size']} B, {tr['n']} times, no "
            f"router): median {tr['median_us']:.0f} us, p99 {tr['p99_us']:.0f} us; "
            f"{tr['cpu_us']:.0f} us of this process's CPU per round trip (a put and a "
            "message taken from its Mailbox)")
    return "\n".join(lines)

"""What the whole system sustains: `swarm run` for several robot counts, with wall time per 1000
ticks, ticks per second, share bytes against full-map bytes, and each process's peak RSS and
CPU read from /proc while it runs. A count the default world's start region cannot hold
runs on `empty`.

Beside each run the in-process harness (`world_server.inprocess`: the same brains, world and
messages, no Zenoh, no log) runs the same settings in this process: the method's own CPU per
tick, against which `cpu_ratio` sets the whole system's.

The world's and agents' timing counters give the time split when the processes report them
(world `end` event: `step_us`, `wait_us`; agent status: `timing.work_us`, `timing.wait_us`).
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm.analysis.bench.tables import figure_text
from swarm.analysis.bench.targets import BENCH_DT
from swarm.core.keys import Topics
from swarm.core.settings import Settings

MB = 1e6  # [bytes]
LARGE_WORLD = "empty"  # the world of a count the default world's start region cannot hold


def _child_pids(parent: int) -> set[int]:
    pids: set[int] = set()
    try:
        for task in os.listdir(f"/proc/{parent}/task"):
            with open(f"/proc/{parent}/task/{task}/children") as f:
                pids.update(int(x) for x in f.read().split())
    except OSError:
        pass
    return pids


def _role(pid: int) -> str | None:
    """'agent-K', 'world', 'record' or 'router' for a `python -m swarm CMD ...` child."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            args = f.read().decode(errors="replace").split("\0")
    except OSError:
        return None
    if "swarm" not in args[:3] or len(args) < 4:
        return None
    cmd = args[args.index("swarm") + 1]
    if cmd == "agent" and "--id" in args:
        return f"agent-{args[args.index('--id') + 1]}"
    return cmd


@dataclass
class ProcSample:
    role: str
    peak_rss_kb: int = 0  # VmHWM (anonymous + file-backed + shared memory)
    peak_anon_kb: int = 0  # the largest RssAnon polled: memory of this process alone
    cpu: list[tuple[float, float]] = field(default_factory=list)  # (monotonic [s], CPU [s])

    def cpu_at(self, t: float) -> float:
        """CPU time [s] (user + system) used by wall time t, interpolated between polls."""
        if not self.cpu:
            return 0.0
        ts, cs = zip(*self.cpu, strict=True)
        return float(np.interp(t, ts, cs, left=0.0))


@dataclass
class ProcSampler:
    """Polls /proc for this process's children: peak RSS (VmHWM) and CPU time of each."""

    interval: float = 0.1  # [s]
    procs: dict[int, ProcSample] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="bench-proc")
        self._tick = os.sysconf("SC_CLK_TCK")

    def _poll(self) -> None:
        for pid in _child_pids(os.getpid()):
            sample = self.procs.get(pid)
            if sample is None:
                role = _role(pid)
                if role is None:
                    continue
                sample = self.procs[pid] = ProcSample(role)
            try:
                with open(f"/proc/{pid}/status") as f:
                    for line in f:
                        if line.startswith("VmHWM:"):
                            sample.peak_rss_kb = max(sample.peak_rss_kb, int(line.split()[1]))
                        elif line.startswith("RssAnon:"):
                            sample.peak_anon_kb = max(sample.peak_anon_kb, int(line.split()[1]))
                with open(f"/proc/{pid}/stat") as f:
                    rest = f.read().rsplit(")", 1)[1].split()
                sample.cpu.append((time.monotonic(), (int(rest[11]) + int(rest[12])) / self._tick))
            except (OSError, IndexError, ValueError):
                continue  # it just exited

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._poll()
            self._stop.wait(self.interval)

    def __enter__(self) -> ProcSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def of(self, prefix: str) -> list[ProcSample]:
        return [p for p in self.procs.values() if p.role.startswith(prefix)]


class TickClock:
    """Wall-clock times at which a Zenoh client sees the world's `world/truth`, one per tick.

    The run's tick rate is measured here, outside the processes, so that it needs neither
    the recorder (which may miss the world's `start` event) nor new counters.
    """

    def __init__(self, endpoint: str, run_id: str, ready: Path,
                 config_file: str | None = None):
        self.endpoint = endpoint
        self.config_file = config_file
        self.run_id = run_id
        self.ready = ready
        self.first: tuple[int, float] | None = None  # (tick, monotonic [s])
        self.last: tuple[int, float] | None = None
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True, name="bench-ticks")

    def _on_sample(self, sample: Any) -> None:
        from swarm.core.messages import Truth

        try:
            t = Truth.decode(sample.payload.to_bytes()).t
        except Exception:  # never raise into zenoh
            return
        now = time.monotonic()
        if self.first is None:
            self.first = (t, now)
        if self.last is None or t > self.last[0]:
            self.last = (t, now)

    def _loop(self) -> None:
        from swarm.core.keys import Keys
        from swarm.runtime.transport.config import zenoh_config
        from swarm.runtime.transport.session import open_session

        while not self.ready.exists():  # the launcher's router is up once this exists
            if self._stop.wait(0.02):
                return
        try:
            conf = zenoh_config(mode="client", connect=[self.endpoint],
                                config_file=self.config_file)
            with open_session(conf) as z:
                sub = z.declare_subscriber(Keys(self.run_id).truth, self._on_sample)
                self._stop.wait()
                sub.undeclare()
        except Exception as exc:
            self.error = f"{type(exc).__name__}: {exc}"

    def rate(self) -> float | None:
        """Ticks per second between the first and the last truth seen."""
        if self.first is None or self.last is None or self.last[0] <= self.first[0]:
            return None
        return (self.last[0] - self.first[0]) / (self.last[1] - self.first[1])

    def __enter__(self) -> TickClock:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(10)


def _counter(d: dict[str, Any], name: str) -> float | None:
    v = d.get(f"timing.{name}", d.get(name))
    return None if v is None else float(v)


def _per_tick_ms(total_us: float | None, ticks: int) -> float | None:
    return None if total_us is None or not ticks else total_us / 1e3 / ticks


def _mean(values: list[float | None]) -> float | None:
    vals = [v for v in values if v is not None]
    return sum(vals) / len(vals) if vals and len(vals) == len(values) else None


def bench_world(robots: int, seed: int = 0) -> str:
    """The default world when its start region holds `robots` robots (the placement the
    world server makes with `seed`), else `LARGE_WORLD`."""
    from swarm.core.seeding import world_rng
    from swarm.core.world import StartPoseError, load_world, start_poses

    s = Settings(robots=robots, seed=seed)
    try:
        start_poses(load_world(s.world), robots, s.robot_radius, world_rng(seed))
    except StartPoseError:
        return LARGE_WORLD
    return s.world


def bench_settings(robots: int, iterations: int, seed: int = 0) -> Settings:
    """The settings of one bench run, system and harness alike."""
    return Settings(robots=robots, iterations=iterations, seed=seed, dt=BENCH_DT,
                    world=bench_world(robots, seed))


def harness_run(s: Settings, *, progress: bool = False) -> dict[str, Any]:
    """The in-process harness on `s`, in this process: CPU and wall time of its tick loop,
    and the CPU of the ticks in which some robot merged a peer's share (`merge_ticks`)."""
    from tqdm import tqdm

    from world_server.inprocess import InProcessRun

    run = InProcessRun.create(s)
    bar = tqdm(total=s.iterations, unit="tick", disable=not progress, file=sys.stderr,
               dynamic_ncols=True, leave=False, desc=f"harness {s.robots} robots")
    brains = list(run.brains.values())
    merged = 0  # integrations so far, over every robot
    merge_ticks: list[tuple[int, float]] = []  # (tick, CPU [s]) of each tick that merged
    c0, w0 = time.process_time(), time.perf_counter()
    for t in range(s.iterations):
        c = time.process_time()
        run.tick()
        cpu = time.process_time() - c
        now = sum(b.counters.integrations for b in brains)
        if now > merged:
            merge_ticks.append((t, cpu))
        merged = now
        if t % 50 == 49:
            bar.update(50)
    cpu_s, wall_s = time.process_time() - c0, time.perf_counter() - w0
    bar.close()
    merge_cpu = sum(c for _, c in merge_ticks)
    return {"ticks": s.iterations, "world": s.world, "cpu_s": cpu_s, "wall_s": wall_s,
            "cpu_ms_per_tick": 1e3 * cpu_s / s.iterations if s.iterations else None,
            "ticks_per_s": s.iterations / wall_s if wall_s else None,
            "bytes_sent": sum(b.counters.bytes_sent for b in brains),
            "merge_ticks": len(merge_ticks), "merge_cpu_s": merge_cpu,
            "merge_cpu_share": merge_cpu / cpu_s if cpu_s else None,
            "merge_tick_cpu_s": [[t, round(c, 4)] for t, c in merge_ticks]}


def cpu_ratio(robots: int, agent_ms: float | None, world_ms: float | None,
              recorder_ms: float | None, router_ms: float | None,
              harness_cpu_s: float | None, harness_ticks: int) -> dict[str, float | None]:
    """The system's CPU per tick (every agent, the world, the recorder, the router) over the
    harness's (its process's CPU over its tick loop) [ms]; None where a figure is missing."""
    harness = 1e3 * harness_cpu_s / harness_ticks if harness_cpu_s and harness_ticks else None
    out: dict[str, float | None] = {"system_cpu_ms_per_tick": None,
                                    "harness_cpu_ms_per_tick": harness, "cpu_ratio": None,
                                    "cpu_ratio_no_recorder": None}
    if agent_ms is None or world_ms is None or recorder_ms is None or router_ms is None:
        return out
    system = robots * agent_ms + world_ms + recorder_ms + router_ms
    out["system_cpu_ms_per_tick"] = system
    if harness:
        out["cpu_ratio"] = system / harness
        out["cpu_ratio_no_recorder"] = (system - recorder_ms) / harness
    return out


def log_figures(out: Path) -> tuple[dict[int, dict[str, Any]], list[Any], float | None]:
    """Each robot's last status counters, the events and the recorder's wall time, read
    from a run's log without rebuilding its maps (which at many robots takes minutes)."""
    from swarm.core.errors import MessageError
    from swarm.core.messages import Event, Status
    from swarm.runlog.reader import open_run

    log = open_run(out)
    topics = [t for t in log.topics() if t == Topics.WORLD_EVENTS
              or Topics.is_robot_channel(t, "status")]
    status: dict[int, dict[str, Any]] = {}
    events: list[Any] = []
    for topic, _ns, payload in log.iter_raw(topics=topics):
        try:
            if topic == Topics.WORLD_EVENTS:
                events.append(Event.decode(payload))
            else:
                st = Status.decode(payload, sender=Topics.sender_of(topic))
                status[st.robot] = dict(st.counters)
        except MessageError:
            continue
    try:
        wall = log.metadata("recorder").get("wall_time_s")
    except KeyError:
        wall = None
    return status, events, None if wall is None else float(wall)


def system_run(robots: int, iterations: int, out: Path, *, seed: int = 0,
               timeout: float | None = None, zenoh_config: str | None = None,
               progress: bool = False) -> dict[str, Any]:
    """One `swarm run` with /proc sampling; its figures (None where not measured)."""
    from swarm.runlog.summary import share_kbit_s
    from swarm.runtime import launcher
    from swarm.runtime.transport.config import free_tcp_endpoint

    s = bench_settings(robots, iterations, seed)
    rid = launcher.new_run_id(s)
    endpoint = free_tcp_endpoint()
    ready = out / "router.ready"
    ready.unlink(missing_ok=True)
    t0 = time.perf_counter()
    error = None
    with ProcSampler() as procs, TickClock(endpoint, rid, ready, zenoh_config) as clock:
        try:
            code, summary = launcher.run(s, launcher.Launch(
                out=out, run_id=rid, listen=endpoint, zenoh_config=zenoh_config, quiet=True,
                progress=progress, timeout=timeout, overwrite=True))  # bench owns its dirs
        except Exception as exc:  # one broken run must not cost the other rows
            code, summary, error = 1, None, f"{type(exc).__name__}: {exc}"
    total_s = time.perf_counter() - t0
    row: dict[str, Any] = {"robots": robots, "world": s.world, "iterations": iterations,
                           "exit_code": code,
                           "error": error, "out": str(out), "total_wall_s": round(total_s, 3)}
    ticks = int(summary["iterations"]) if summary else 0
    sent = full = 0
    world_json: dict[str, Any] = {}
    status: dict[int, dict[str, Any]] = {}
    rate = clock.rate()
    loop_s = ticks / rate if rate and ticks else None
    recorder_loop_s = None
    if summary is not None:
        for fig in summary["robots"].values():
            sent += fig["bytes_sent"]
            full += fig["full_map_bytes"]
        status, events, recorder_loop_s = log_figures(out)
        for ev in events:
            if ev.source == "world" and ev.kind in ("end", "stopped"):
                try:
                    world_json = json.loads(ev.text)
                except ValueError:
                    pass
    agents = procs.of("agent-")
    world = procs.of("world")
    # CPU over the ticks the clock saw: between the first and the last `world/truth`
    span = (clock.last[0] - clock.first[0]) if clock.first and clock.last else 0
    t0, t1 = (clock.first[1], clock.last[1]) if span and clock.first and clock.last else (0.0, 0.0)

    def cpu_ms(ps: list[ProcSample]) -> float | None:
        """CPU [ms] per tick of the processes `ps`, together, over the clock's span."""
        return 1e3 * sum(p.cpu_at(t1) - p.cpu_at(t0) for p in ps) / span if span else None

    agent_cpu = cpu_ms(agents)
    everything = cpu_ms(list(procs.procs.values()))
    row.update({
        "ticks": ticks,
        "loop_wall_s": loop_s,  # ticks over the rate at which `world/truth` arrived
        "recorder_loop_wall_s": recorder_loop_s,  # world start..end events, as recorded
        "world_loop_wall_s": (world_json["wall_us"] / 1e6 if "wall_us" in world_json
                              else None),
        "tick_clock_error": clock.error,
        "s_per_1000_ticks": 1000 * loop_s / ticks if loop_s and ticks else None,
        "ticks_per_s": ticks / loop_s if loop_s and ticks else None,
        "bytes_sent": sent, "full_map_bytes": full,
        "shares_pct": 100 * sent / full if full else None,
        "dt": s.dt,
        # bits sent in shares per robot over the simulated seconds [kbit/s]
        "share_kbit_s_per_robot": share_kbit_s(sent / robots, ticks, s.dt) if summary else None,
        "agent_peak_rss_mb": max((p.peak_rss_kb * 1024 / MB for p in agents), default=None),
        "agent_peak_rss_mb_mean": (sum(p.peak_rss_kb for p in agents) * 1024 / MB / len(agents)
                                   if agents else None),
        "agent_peak_rss_mb_median": (float(np.median([p.peak_rss_kb for p in agents])) * 1024
                                     / MB if agents else None),
        "agent_peak_anon_mb": max((p.peak_anon_kb * 1024 / MB for p in agents), default=None),
        "world_peak_rss_mb": max((p.peak_rss_kb * 1024 / MB for p in world), default=None),
        "agent_cpu_ms_per_tick": agent_cpu / len(agents) if agent_cpu and agents else None,
        "world_cpu_ms_per_tick": cpu_ms(world),
        "recorder_cpu_ms_per_tick": cpu_ms(procs.of("record")),
        "router_cpu_ms_per_tick": cpu_ms(procs.of("router")),
        "cores_busy": everything * rate / 1e3 if everything is not None and rate else None,
        "world_step_ms_per_tick": _per_tick_ms(world_json.get("step_us"), ticks),
        "world_wait_ms_per_tick": _per_tick_ms(world_json.get("wait_us"), ticks),
        "agent_work_ms_per_tick": _mean([_per_tick_ms(_counter(status.get(k, {}), "work_us"),
                                                      ticks) for k in range(robots)]),
        "agent_wait_ms_per_tick": _mean([_per_tick_ms(_counter(status.get(k, {}), "wait_us"),
                                                      ticks) for k in range(robots)]),
        # every timing the processes report, per tick [ms]
        "world_timing_ms_per_tick": {k[:-3]: _per_tick_ms(v, ticks) for k, v in
                                     world_json.items() if k.endswith("_us")},
        "agent_timing_ms_per_tick": {k.removesuffix("_us"): _mean([_per_tick_ms(_counter(status.get(r, {}), k),
                                                            ticks) for r in range(robots)])
                                     for k in sorted({n.removeprefix("timing.")
                                                      for st in status.values() for n in st
                                                      if n.endswith("_us")})},
    })
    return row


def system_bench(robot_counts: Sequence[int], iterations: int, out_root: Path, *,
                 seed: int = 0, timeout: float | None = None, zenoh_config: str | None = None,
                 progress: bool = True, harness: bool = True) -> list[dict[str, Any]]:
    """`system_run` for each robot count, then the harness on the same settings, with a
    progress bar over the runs."""
    from tqdm import tqdm

    rows = []
    bar = tqdm(list(robot_counts), unit="run", disable=not progress, file=sys.stderr,
               dynamic_ncols=True)
    for n in bar:
        bar.set_description(f"bench {n} robots x {iterations}: swarm run")
        row = system_run(n, iterations, out_root / f"robots-{n}", seed=seed,
                         timeout=timeout, zenoh_config=zenoh_config, progress=progress)
        rows.append(row)
        bar.set_postfix_str(f"{figure_text(row['ticks_per_s'])} ticks/s")
        if row["exit_code"] == 130:  # Ctrl-C: the launcher stopped that run; stop here
            break
        h = None
        if harness:
            bar.set_description(f"bench {n} robots x {iterations}: harness")
            h = harness_run(bench_settings(n, iterations, seed), progress=progress)
        row["harness"] = h
        row.update(cpu_ratio(n, row["agent_cpu_ms_per_tick"], row["world_cpu_ms_per_tick"],
                             row["recorder_cpu_ms_per_tick"], row["router_cpu_ms_per_tick"],
                             h["cpu_s"] if h else None, h["ticks"] if h else 0))
        bar.set_postfix_str(f"{figure_text(row['ticks_per_s'])} ticks/s, "
                            f"cpu_ratio {figure_text(row['cpu_ratio'], '.2f')}")
    bar.close()
    return rows

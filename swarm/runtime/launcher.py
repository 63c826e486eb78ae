"""`swarm run`: start router, recorder, world server and one agent per robot, as processes.

The children (`swarm.runtime.children`) are fresh interpreters, or with `Launch.zygote`
forks of a zygote that has opened no Zenoh session (which `swarm experiment` uses). The
launcher starts them in order, follows the world's clock until the run ends, carrying out
the run's planned faults (`swarm.runtime.fault_runner`) on the way, then stops them in
order: agents and world first, then the recorder (which finishes the MCAP), the router
last. Afterwards `summary.json`, `maps.png` and the table come from the MCAP
(`swarm.runtime.run_dir`).
"""

from __future__ import annotations

import importlib
import json
import os
import secrets
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# parse_faults and parse_fault_plan: what a caller builds `Launch.faults` with
from swarm.core.faults import Fault, parse_fault_plan, parse_faults  # noqa: F401
from swarm.core.keys import Keys, check_run_id
from swarm.core.settings import Settings
from swarm.runtime import ros2_launch

# CHILD_MAIN and CHILD_PRELOAD: what a caller that makes its own zygote for runs loads
from swarm.runtime.children import CHILD_MAIN, CHILD_PRELOAD, Children  # noqa: F401
from swarm.runtime.fault_runner import ROUTER_READY_S, FaultRunner, check_router_faults
from swarm.runtime.run_dir import clear_previous_run, clear_ready, previous_run, write_results

# `swarm run`'s exit code when the world server dies and no restart of it is planned
WORLD_DIED_EXIT = 3
# `swarm run`'s exit code when the run finished but a planned fault never took place
FAULT_MISSED_EXIT = 4


def new_run_id(settings: Settings) -> str:
    name = Path(settings.world).stem.replace(".", "-")[:20]
    return f"{name}-s{settings.seed}-{secrets.token_hex(3)}"


# The recorder is not on the lock-step's critical path: at a lower priority it uses the
# cores' idle time and catches up from its queue, instead of slowing the clock.
RECORDER_NICE = 10
RECORDER_START_S = 30  # [s] for the recorder to listen (the world holds tick 0 until then)


# Up to this many robots the agents are Zenoh peers in a full mesh (shares go robot to
# robot); beyond it each is a client of the router: a mesh of N peers is N^2/2 links,
# which at 100 robots costs every agent ~30 MB and leaves links unmade on a busy machine.
MESH_ROBOTS = 32


def join_timeout(robots: int) -> float:
    """[s] for every process of a run to join: the processes start one after another and
    share the machine's cores, so a large swarm needs longer than a small one."""
    return 60.0 + 1.0 * robots


@dataclass
class Launch:
    """Options of one `swarm run` beside the settings."""

    out: Path
    run_id: str
    listen: str | None = None
    zenoh_config: str | None = None
    quiet: bool = False
    progress: bool = True
    timeout: float | None = None  # [s] wall limit for the whole run
    env: dict[str, str] = field(default_factory=dict)
    extra_world_args: list[str] = field(default_factory=list)
    faults: list[Fault] = field(default_factory=list)
    profile: str | None = None  # deploy profile (local, lan, secure): a config per role
    certs: Path | None = None  # deploy/make-certs.sh output, for the secure profile
    overwrite: bool = False  # replace an earlier run found in `out`
    draw_maps: bool = True  # OUT/maps.png (costly to draw; experiments skip it)
    # the log's Foxglove topics, light, full or none (swarm.runlog.view_modes; experiments
    # log the wire channels only), and the ticks between a robot's grids [the views']
    views: str = "light"
    view_every: int | None = None
    # the world's (every tick) and agents' (every 50 ticks) checkpoints, from which a
    # restarted process resumes; a run with planned restarts always has them. Experiments
    # go without: they cost the agents CPU and are never read there
    checkpoints: bool = True
    live: str | None = None  # [HOST:]PORT the recorder serves the run on (swarm.runtime.live)
    live_insecure: bool = False  # serve a non-loopback host beside TLS links all the same
    ros2: list[str] | None = None  # `swarm ros2 bridge`'s flags, to start one (swarm.ros2)
    ros2_sim: str | None = None  # `--ros2-sim` sync or free: ROS 2 robots (swarm.runtime.ros2_launch)
    # a `swarm.runtime.zygote.Zygote` to fork the children from, instead of a fresh interpreter
    # each (`swarm experiment` shares one among its trials: less CPU per process); None:
    # `python -m swarm ...`, which `swarm bench` and `swarm chaos` expect
    zygote: Any = None


class Launcher:
    """Starts the processes of one run in order and follows its clock until it ends."""

    def __init__(self, settings: Settings, launch: Launch):
        self.settings = settings
        self.launch = launch
        self.out = launch.out
        self.logs = self.out / "logs"
        self.children = Children(self.logs, env=launch.env, zygote=launch.zygote)
        self.faults = FaultRunner(self.children, launch.faults, launch.run_id,
                                  quiet=launch.quiet)
        self.endpoint = launch.listen
        self.zconf: dict[str, str] = {}  # role -> its rendered config (--profile)
        self.checkpoints = launch.checkpoints or any(f.action == "restart"
                                                     for f in launch.faults)
        self.live_url: str | None = None  # where the recorder serves the run (--live)
        self.world_died: int | None = None  # ticks done when the world died for good

    def _common(self, role: str) -> list[str]:
        args = ["--connect", self.endpoint or "", "--run-id", self.launch.run_id]
        return args + self._zenoh_args(role)

    # -- deploy profiles (`swarm run --profile NAME`) -------------------------------------
    def _config_of(self, role: str) -> str | None:
        """The Zenoh config file of one child: its role's rendered profile, or --zenoh-config."""
        if not self.launch.profile:
            if self.launch.zenoh_config or self.settings.robots <= MESH_ROBOTS:
                return self.launch.zenoh_config
            from swarm.runtime.transport.config import routed_swarm_config

            path = self.out / "zenoh" / "routed.json5"
            if not path.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(routed_swarm_config(), indent=1))
            return str(path)
        from swarm.runtime.profiles import render_profile

        if role not in self.zconf:
            self.zconf[role] = str(render_profile(self.launch.profile, role, self.launch.certs,
                                                  out_dir=self.out / "zenoh",
                                                  robots=self.settings.robots))
        return self.zconf[role]

    def _zenoh_args(self, role: str) -> list[str]:
        from swarm.runtime.profiles import profile_mode

        conf = self._config_of(role)
        args = ["--zenoh-config", conf] if conf else []
        mode = profile_mode(self.launch.profile, role) if self.launch.profile else None
        if mode is None and role.startswith("robot-") and self.settings.robots > MESH_ROBOTS:
            mode = "client"
        return args + (["--mode", mode] if mode else [])

    def start(self) -> None:
        from swarm.runtime.transport.config import free_tcp_endpoint

        opts = self.launch
        self.out.mkdir(parents=True, exist_ok=True)
        if self.endpoint is None:
            self.endpoint = free_tcp_endpoint()
            if opts.profile == "secure":  # the secure router listens on TLS only
                self.endpoint = "tls/" + self.endpoint.removeprefix("tcp/")
        ready = self.out / "router.ready"
        ready.unlink(missing_ok=True)
        router_args = ["router", "--listen", self.endpoint, "--ready-file", str(ready)]
        router_args += self._zenoh_args("router")
        self.children.spawn("router", router_args)
        self.children.wait_ready("router", ready, ROUTER_READY_S)
        config = self.out / "config.json"
        config.write_text(json.dumps(self.settings.to_dict(), indent=1))
        rec_ready = self.out / "recorder.ready"
        rec_ready.unlink(missing_ok=True)
        self.children.spawn("recorder", [
            "record", *self._common("recorder"), "--out", str(self.out / "run.mcap"),
            "--ready-file", str(rec_ready), "--nice", str(RECORDER_NICE),
            "--views", opts.views,
            *([] if opts.view_every is None else ["--view-every", str(opts.view_every)]),
            *(["--live", opts.live] if opts.live else []),
            *(["--live-insecure"] if opts.live_insecure else [])])
        if opts.ros2 is not None:  # it only listens to the run, as the recorder does
            self.children.spawn("ros2-bridge",
                                ["ros2", "bridge", *self._common("recorder"), *opts.ros2])
        # the world and the agents start up meanwhile; the clock must not start before the
        # recorder listens, or the log lacks tick 0: the world waits for its token
        ckpt = ["--checkpoint-dir", str(self.out / "checkpoints")] if self.checkpoints else []
        join = ["--join-timeout", str(join_timeout(self.settings.robots))]
        plan: list[str] = []
        if self.faults.clock_faults:
            (self.out / "faults.json").write_text(json.dumps(self.faults.fault_plan(), indent=1))
            plan = ["--fault-plan", str(self.out / "faults.json")]
        self.children.spawn("world", ["world", *self._common("world"), "--config", str(config),
                                      *ckpt, *join, "--wait-recorder", str(RECORDER_START_S),
                                      *plan, *opts.extra_world_args,
                                      *ros2_launch.world_args(opts.ros2_sim)])
        for k in range(self.settings.robots):
            self.children.spawn(f"robot-{k}", ["agent", *self._common(f"robot-{k}"), "--id",
                                               str(k), *ckpt, *join,
                                               *ros2_launch.agent_args(opts.ros2_sim, k, config)])
        deadline = time.monotonic() + RECORDER_START_S
        while not rec_ready.exists():
            if self.children["recorder"].proc.poll() is not None:
                log = self.logs / "recorder.log"
                said = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
                raise RuntimeError("the recorder exited at start"
                                   + (f" ({said[-1].strip()})" if said else "") + f"; see {log}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the recorder did not start within {RECORDER_START_S} s; "
                                   f"see {self.logs / 'recorder.log'}")
            time.sleep(0.02)
        if opts.live:
            ready = json.loads(rec_ready.read_text())
            self.live_url = ready.get("live")
            print(f"swarm run: live at {self.live_url}: in Foxglove, open connection > "
                  f"Foxglove WebSocket, or open {ready.get('app_url')}", file=sys.stderr,
                  flush=True)
        (self.out / "processes.json").write_text(json.dumps(
            {"launcher": os.getpid(), "endpoint": self.endpoint,
             "children": self.children.pids()}, indent=1))

    # -- the run ------------------------------------------------------------------------
    def supervise(self, stop: Any) -> int:
        """Follow the world's ticks on `world/truth` (with a progress bar) until the world
        exits or `stop` is set, serving the clock's agent faults on `launcher/fault` and
        firing the world's, recorder's and router's planned faults on the way; returns
        the world's exit code (-1: it was still running)."""
        from tqdm import tqdm

        from swarm.core.messages import MessageError, Truth
        from swarm.runtime.transport.config import zenoh_config
        from swarm.runtime.transport.presence import declare_token
        from swarm.runtime.transport.session import open_session

        # a peer when the world must reach it with the router down (a router fault)
        conf = zenoh_config(mode="peer" if self.faults.peer else "client",
                            connect=[self.endpoint or ""],
                            config_file=self._config_of("recorder"), connect_timeout_ms=-1)
        import zenoh

        opts = self.launch
        bar = tqdm(total=self.settings.iterations, unit="tick", disable=not opts.progress,
                   dynamic_ncols=True, desc=f"run {opts.run_id}", file=sys.stderr)
        started = time.monotonic()
        keys = Keys(opts.run_id)
        with open_session(conf) as z:
            sub = z.declare_subscriber(keys.truth, zenoh.handlers.RingChannel(8))
            # the world's clock asks for its planned agent faults here (it waits for the
            # token before tick 0 when it has a plan)
            self.faults.follow(z)
            fault_q = z.declare_queryable(keys.launcher_fault, self.faults.on_fault)
            fault_token = declare_token(z, keys.prefix, Keys.LAUNCHER)
            done = 0
            try:
                while not stop.is_set():
                    if opts.timeout and time.monotonic() - started > opts.timeout:
                        raise TimeoutError(f"run did not finish within {opts.timeout} s")
                    world = self.children["world"].proc
                    if world.poll() is not None:
                        if world.returncode == 0:
                            break
                        if not self.faults.world_comes_back():
                            self.world_died = done  # and nothing will bring it back
                            break
                    self.faults.fire_due(done)
                    sample = sub.try_recv()
                    if sample is None:
                        time.sleep(0.02)
                        continue
                    try:
                        t = Truth.decode(sample.payload.to_bytes()).t + 1
                    except MessageError:
                        continue
                    if t > done:
                        bar.update(t - done)
                        done = t
                        self.faults.clock_moved(done)
                world = self.children["world"].proc
                if world.returncode == 0 and done < self.settings.iterations:
                    bar.update(self.settings.iterations - done)
            finally:
                self.faults.unfollow()
                fault_token.undeclare()
                fault_q.undeclare()
                sub.undeclare()
                bar.close()
        return world.returncode if world.returncode is not None else -1


def run(settings: Settings, launch: Launch) -> tuple[int, dict[str, Any] | None]:
    """Run one experiment end to end; returns (exit code, summary or None)."""
    from swarm.runtime.transport.session import StopFlag

    check_run_id(launch.run_id)
    try:
        check_router_faults(launch.faults, robots=settings.robots, profile=launch.profile,
                            mesh_robots=MESH_ROBOTS)
    except ValueError as exc:
        print(f"swarm run: {exc}", file=sys.stderr)
        return 2, None
    earlier = previous_run(launch.out)
    if earlier and not launch.overwrite:
        names = ", ".join(p.name for p in earlier[:4]) + (", ..." if len(earlier) > 4 else "")
        print(f"swarm run: --out {launch.out} holds an earlier run ({names}); pass "
              f"--overwrite to replace it, or choose another --out", file=sys.stderr)
        return 2, None
    clear_previous_run(launch.out)
    launcher = Launcher(settings, launch)
    stop = StopFlag()
    started = time.monotonic()
    code = 1
    try:
        launcher.start()
        # the summary's modules (scipy among them) load while the run goes, not
        # before its processes start; what `supervise` imports is loaded here first, so
        # the two threads never wait on each other's half-imported modules
        import tqdm  # noqa: F401

        preload = threading.Thread(target=importlib.import_module, args=("swarm.runlog.summary",),
                                   name="preload", daemon=True)
        preload.start()
        code = launcher.supervise(stop)
        if code == 0:
            launcher.children.wait(launcher.children.agents(), 20)
            # a recorder behind the clock (its queue is deep, and it runs at a lower
            # priority) gets as long as it keeps writing: it flushes every second
            launcher.children.wait_while_writing("recorder", launch.out, idle_s=20)
    except TimeoutError as exc:
        print(f"swarm run: {exc}; stopping", file=sys.stderr)
        code = 124
    finally:
        interrupted = stop.is_set()
        died = None if interrupted or launcher.world_died is None else world_death(launcher)
        if died:
            launcher.children.note("world", died)
        launcher.faults.router_settled()
        launcher.children.stop_all()
        stop.restore()
        clear_ready(launch.out)
    code, summary = write_results(launch.out, injected=launcher.faults.injected,
                                  wall=time.monotonic() - started, code=code,
                                  interrupted=interrupted, logs=launcher.logs,
                                  draw_maps=launch.draw_maps, quiet=launch.quiet)
    if died:
        held = "" if summary is None else f" (ticks 0..{summary['iterations'] - 1})"
        print(f"swarm run: {died} there.\n  Its log: {launcher.logs / 'world.log'}; the "
              f"run's log and summary hold what came before{held}.\n  A run cannot be "
              f"continued: run it again, with --restart world@T after the kill to bring the "
              f"world back from its checkpoint.", file=sys.stderr)
        return WORLD_DIED_EXIT, summary
    missed = [] if interrupted else launcher.faults.missed()
    if missed:
        from swarm.core.faults import flag_of

        flags = sorted({flag_of(f, launch.faults) for f in missed})
        print(f"swarm run: planned but never carried out: {', '.join(flags)} (the run ended "
              "first, or the step failed: see the events and logs/); the summary's "
              "faults.injected lists what was done", file=sys.stderr)
        return (code or FAULT_MISSED_EXIT), summary
    return code, summary


def world_death(launcher: Launcher) -> str:
    """What ended the world server, in words: a planned kill, a signal or an exit code."""
    import signal

    code = launcher.children["world"].proc.returncode
    tick = launcher.world_died
    last = next((r for r in reversed(launcher.faults.injected) if r["target"] == "world"),
                None)
    kill = last if last is not None and last["action"] == "kill" else None
    if kill is not None:
        how = f"was killed by SIGKILL at tick {kill['tick']} (--kill world@" \
              f"{kill.get('asked_tick', kill['tick'])})"
    elif code is not None and code < 0:
        how = f"was killed by {signal.Signals(-code).name} at tick {tick}"
    else:
        how = f"exited with code {code} at tick {tick}"
    return f"the world server {how} and no restart of it is planned, so the run stopped"

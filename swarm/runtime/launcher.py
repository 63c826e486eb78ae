"""`swarm run`: start router, recorder, world server and one agent per robot, as processes.

Every child is a fresh interpreter (`python -m swarm ...`), or with `Launch.zygote` a
fork of a zygote that has loaded the modules but opened no Zenoh session (`swarm.runtime.zygote`,
which `swarm experiment` uses), never a fork after Zenoh is open. Each is in its own
session, so a Ctrl-C reaches only the launcher, which then stops the children in order:
agents and world first, then the recorder (which finishes the MCAP), the router last.
Afterwards `summary.json`, `maps.png` and the table come from the MCAP.
"""

from __future__ import annotations

import importlib
import json
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

# parse_faults and parse_fault_plan: what a caller builds `Launch.faults` with
from swarm.core.faults import Fault, parse_fault_plan, parse_faults  # noqa: F401
from swarm.core.keys import check_run_id
from swarm.core.settings import Settings


def new_run_id(settings: Settings) -> str:
    name = Path(settings.world).stem.replace(".", "-")[:20]
    return f"{name}-s{settings.seed}-{secrets.token_hex(3)}"


# The recorder is not on the lock-step's critical path: at a lower priority it uses the
# cores' idle time and catches up from its queue, instead of slowing the clock.
RECORDER_NICE = 10
RECORDER_START_S = 30  # [s] for the recorder to listen (the world holds tick 0 until then)


# what every child runs (`python -m swarm ...`), and what a zygote loads before forking them
CHILD_MAIN = "swarm"
CHILD_PRELOAD = ("swarm.cli", "robot_agent.agent", "world_server.server", "swarm.runtime.recorder",
                 "swarm.runtime.router", "numpy.random", "importlib.readers")


# Up to this many robots the agents are Zenoh peers in a full mesh (shares go robot to
# robot); beyond it each is a client of the router: a mesh of N peers is N^2/2 links,
# which at 100 robots costs every agent ~30 MB and leaves links unmade on a busy machine.
MESH_ROBOTS = 32


def join_timeout(robots: int) -> float:
    """[s] for every process of a run to join: the processes start one after another and
    share the machine's cores, so a large swarm needs longer than a small one."""
    return 60.0 + 1.0 * robots


@dataclass
class Child:
    name: str
    proc: Any  # subprocess.Popen, or a swarm.runtime.zygote.ZygoteProcess
    log: IO[bytes]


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
    views: bool = True  # the log's Foxglove topics (experiments log the wire channels only)
    # the world's (every tick) and agents' (every 50 ticks) checkpoints, from which a
    # restarted process resumes; a run with planned restarts always has them. Experiments
    # go without: they cost the agents CPU and are never read there
    checkpoints: bool = True
    live: str | None = None  # [HOST:]PORT the recorder serves the run on (swarm.runtime.live)
    live_insecure: bool = False  # serve a non-loopback host beside TLS links all the same
    ros2: list[str] | None = None  # `swarm ros2 bridge`'s flags, to start one (swarm.ros2)
    # a `swarm.runtime.zygote.Zygote` to fork the children from, instead of a fresh interpreter
    # each (`swarm experiment` shares one among its trials: less CPU per process); None:
    # `python -m swarm ...`, which `swarm bench` and `swarm chaos` expect
    zygote: Any = None


RUN_FILES = ("summary.json", "maps.png", "processes.json", "config.json", "router.ready",
             "recorder.ready", "faults.json")
RUN_DIRS = ("checkpoints", "logs")


def previous_run(out: Path) -> list[Path]:
    """What an earlier run left in `out`: its log segments, summary, checkpoints, logs.

    A new run must not start on top of them: the recorder would write its log as the next
    segment of the old one, the summary would read both, and agents started with the
    same run id would resume from the old checkpoints."""
    from swarm.runlog.reader import segment_paths

    if not out.is_dir():
        return []
    found = segment_paths(out / "run.mcap") + [out / n for n in RUN_FILES]
    found += [out / n for n in RUN_DIRS]
    return [p for p in found if p.exists()]


def clear_previous_run(out: Path) -> None:
    import shutil

    for p in previous_run(out):
        if p.is_dir():
            shutil.rmtree(p)
        else:
            p.unlink()


class Launcher:
    """Spawns and supervises the processes of one run."""

    def __init__(self, settings: Settings, launch: Launch):
        self.s = settings
        self.o = launch
        self.children: dict[str, Child] = {}
        self.args: dict[str, list[str]] = {}  # how each child was started (for restarts)
        self.down_since: dict[str, float] = {}
        self.injected: list[dict[str, Any]] = []  # faults carried out (also on world/events)
        self.out = launch.out
        self.logs = self.out / "logs"
        self.endpoint = launch.listen
        self.zconf: dict[str, str] = {}  # role -> its rendered config (--profile)
        self.checkpoints = launch.checkpoints or any(f.action == "restart"
                                                     for f in launch.faults)
        # agent faults belong to the world's clock (it asks for them on `launcher/fault`);
        # world, recorder and router faults stay timed by the ticks the launcher sees
        self.clock_faults = [f for f in launch.faults if f.robot >= 0]
        self.timed_faults = [f for f in launch.faults if f.robot < 0]
        # what the clock may ask for on `launcher/fault` (a restart of a robot still up is
        # a kill first); any other request is refused, counted and logged
        self.clock_steps = {(f.action, f.robot, f.tick) for f in self.clock_faults} | {
            ("kill", f.robot, f.tick) for f in self.clock_faults if f.action == "restart"}
        self.refused_steps = 0
        self._events: Any = None  # the progress session, for the refusals' events
        self._inject_lock = threading.Lock()
        self.started = time.monotonic()
        self.live_url: str | None = None  # where the recorder serves the run (--live)

    # -- processes ----------------------------------------------------------------------
    def spawn(self, name: str, args: list[str]) -> Child:
        self.logs.mkdir(parents=True, exist_ok=True)
        self.args[name] = args
        log = open(self.logs / f"{name}.log", "ab")
        env = dict(os.environ)
        env.update(self.o.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        proc = None
        if self.o.zygote is not None and not self.o.zygote.lost:
            from swarm.runtime.zygote import ZygoteError

            try:
                proc = self.o.zygote.spawn(args, log=self.logs / f"{name}.log", env=env,
                                           name=name)
            except ZygoteError as exc:  # a dead zygote costs the run nothing but time
                log.write(f"swarm run: {exc}; {name} starts a fresh interpreter\n".encode())
                log.flush()
        if proc is None:
            proc = subprocess.Popen([sys.executable, "-m", CHILD_MAIN, *args], stdout=log,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env=env, start_new_session=True)
        child = Child(name, proc, log)
        self.children[name] = child
        return child

    def _common(self, role: str) -> list[str]:
        args = ["--connect", self.endpoint or "", "--run-id", self.o.run_id]
        return args + self._zenoh_args(role)

    # -- deploy profiles (`swarm run --profile NAME`) -------------------------------------
    def _config_of(self, role: str) -> str | None:
        """The Zenoh config file of one child: its role's rendered profile, or --zenoh-config."""
        if not self.o.profile:
            return self.o.zenoh_config
        from swarm.runtime.profiles import render_profile

        if role not in self.zconf:
            self.zconf[role] = str(render_profile(self.o.profile, role, self.o.certs,
                                                  out_dir=self.out / "zenoh",
                                                  robots=self.s.robots))
        return self.zconf[role]

    def _zenoh_args(self, role: str) -> list[str]:
        from swarm.runtime.profiles import profile_mode

        conf = self._config_of(role)
        args = ["--zenoh-config", conf] if conf else []
        mode = profile_mode(self.o.profile, role) if self.o.profile else None
        if mode is None and role.startswith("robot-") and self.s.robots > MESH_ROBOTS:
            mode = "client"
        return args + (["--mode", mode] if mode else [])

    def start(self) -> None:
        from swarm.runtime.transport.config import free_tcp_endpoint

        self.out.mkdir(parents=True, exist_ok=True)
        if self.endpoint is None:
            self.endpoint = free_tcp_endpoint()
            if self.o.profile == "secure":  # the secure router listens on TLS only
                self.endpoint = "tls/" + self.endpoint.removeprefix("tcp/")
        ready = self.out / "router.ready"
        ready.unlink(missing_ok=True)
        router_args = ["router", "--listen", self.endpoint, "--ready-file", str(ready)]
        router_args += self._zenoh_args("router")
        self.spawn("router", router_args)
        deadline = time.monotonic() + 20
        while not ready.exists():
            if self.children["router"].proc.poll() is not None:
                raise RuntimeError(f"the router exited at start; see {self.logs / 'router.log'}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the router did not start within 20 s; see "
                                   f"{self.logs / 'router.log'}")
            time.sleep(0.02)
        config = self.out / "config.json"
        config.write_text(json.dumps(self.s.to_dict(), indent=1))
        rec_ready = self.out / "recorder.ready"
        rec_ready.unlink(missing_ok=True)
        self.spawn("recorder", ["record", *self._common("recorder"), "--out",
                                str(self.out / "run.mcap"), "--ready-file", str(rec_ready),
                                "--nice", str(RECORDER_NICE),
                                *([] if self.o.views else ["--no-views"]),
                                *(["--live", self.o.live] if self.o.live else []),
                                *(["--live-insecure"] if self.o.live_insecure else [])])
        if self.o.ros2 is not None:  # it only listens to the run, as the recorder does
            self.spawn("ros2-bridge", ["ros2", "bridge", *self._common("recorder"), *self.o.ros2])
        # the world and the agents start up meanwhile; the clock must not start before the
        # recorder listens, or the log lacks tick 0: the world waits for its token
        ckpt = ["--checkpoint-dir", str(self.out / "checkpoints")] if self.checkpoints else []
        join = ["--join-timeout", str(join_timeout(self.s.robots))]
        plan: list[str] = []
        if self.clock_faults:
            (self.out / "faults.json").write_text(json.dumps(
                [{"action": f.action, "robot": f.robot, "tick": f.tick, "order": f.order}
                 for f in self.clock_faults], indent=1))
            plan = ["--fault-plan", str(self.out / "faults.json")]
        self.spawn("world", ["world", *self._common("world"), "--config", str(config), *ckpt,
                             *join, "--wait-recorder", str(RECORDER_START_S), *plan,
                             *self.o.extra_world_args])
        for k in range(self.s.robots):
            self.spawn(f"robot-{k}", ["agent", *self._common(f"robot-{k}"), "--id", str(k),
                                      *ckpt, *join])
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
        if self.o.live:
            ready = json.loads(rec_ready.read_text())
            self.live_url = ready.get("live")
            print(f"swarm run: live at {self.live_url}: in Foxglove, open connection > "
                  f"Foxglove WebSocket, or open {ready.get('app_url')}", file=sys.stderr,
                  flush=True)
        (self.out / "processes.json").write_text(json.dumps(
            {"launcher": os.getpid(), "endpoint": self.endpoint,
             "children": {n: c.proc.pid for n, c in self.children.items()}}, indent=1))

    def signal(self, name: str, sig: int) -> None:
        child = self.children.get(name)
        if child is not None and child.proc.poll() is None:
            try:
                child.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def wait(self, names: list[str], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        for n in names:
            child = self.children.get(n)
            if child is None:
                continue
            left = max(0.0, deadline - time.monotonic())
            try:
                child.proc.wait(left)
            except subprocess.TimeoutExpired:
                return False
        return True

    def wait_while_writing(self, name: str, out: Path, idle_s: float) -> bool:
        """Wait for child `name` to exit for as long as the run's log files keep growing;
        False once they have not grown for `idle_s` seconds."""
        from swarm.runlog.reader import segment_paths

        child = self.children.get(name)
        if child is None:
            return True
        size, since = -1, time.monotonic()
        while True:
            try:
                child.proc.wait(0.5)
                return True
            except subprocess.TimeoutExpired:
                pass
            now_size = sum(p.stat().st_size for p in segment_paths(out / "run.mcap")
                           if p.exists())
            if now_size != size:
                size, since = now_size, time.monotonic()
            elif time.monotonic() - since > idle_s:
                return False

    def stop_all(self) -> None:
        """Stop everything in order; whatever does not stop in time is killed."""
        agents = [n for n in self.children if n.startswith("robot-")]
        for n in self.children:
            self.signal(n, signal.SIGCONT)  # a frozen process cannot handle SIGINT
        for n in ["world", *agents]:
            self.signal(n, signal.SIGINT)
        self.wait(["world", *agents], 10)
        for n in ["world", *agents]:
            self.signal(n, signal.SIGKILL)
        self.signal("recorder", signal.SIGINT)
        if not self.wait(["recorder"], 15):
            self.signal("recorder", signal.SIGKILL)
        self.signal("ros2-bridge", signal.SIGINT)
        if not self.wait(["ros2-bridge"], 5):
            self.signal("ros2-bridge", signal.SIGKILL)
        self.signal("router", signal.SIGINT)
        if not self.wait(["router"], 5):
            self.signal("router", signal.SIGKILL)
        for child in self.children.values():
            try:
                child.proc.wait(5)
            except subprocess.TimeoutExpired:
                child.proc.kill()
                child.proc.wait()
            child.log.close()

    # -- the run ------------------------------------------------------------------------
    def progress(self, stop: Any) -> int:
        """Follow the world's ticks on `world/truth` with a progress bar until it ends,
        injecting the world's, recorder's and router's planned faults on the way (the
        agents' are the clock's: the world asks for them on `launcher/fault`)."""
        from tqdm import tqdm

        from swarm.core.messages import Event, MessageError, Truth
        from swarm.runtime.transport.config import zenoh_config
        from swarm.runtime.transport.presence import declare_token
        from swarm.runtime.transport.session import open_session, put

        conf = zenoh_config(mode="client", connect=[self.endpoint or ""],
                            config_file=self._config_of("recorder"), connect_timeout_ms=-1)
        import zenoh

        from swarm.core.keys import Keys

        bar = tqdm(total=self.s.iterations, unit="tick", disable=not self.o.progress,
                   dynamic_ncols=True, desc=f"run {self.o.run_id}", file=sys.stderr)
        started = time.monotonic()
        plan = sorted(self.timed_faults, key=lambda f: (f.tick, f.order))
        keys = Keys(self.o.run_id)
        with open_session(conf) as z:
            sub = z.declare_subscriber(f"swarm/{self.o.run_id}/world/truth",
                                       zenoh.handlers.RingChannel(8))
            # the world's clock asks for its planned agent faults here (it waits for the
            # token before tick 0 when it has a plan)
            self._events = z
            fault_q = z.declare_queryable(keys.launcher_fault, self._on_fault)
            fault_token = declare_token(z, keys.prefix, Keys.LAUNCHER)
            done = 0
            waiting_since: list[tuple[dict[str, Any], float, int]] = []

            def note(fault: Fault) -> None:
                text = f"launcher: {fault.describe()} at tick {done}"
                self.injected.append({"tick": done, "action": fault.action,
                                      "target": fault.target,
                                      "wall_s": round(time.monotonic() - started, 3)})
                try:
                    put(z, f"swarm/{self.o.run_id}/world/events",
                        Event(t=done, kind="fault", robot=fault.robot, source="launcher",
                              reason=fault.action, text=text).encode())
                except Exception:  # the router may be the one that is down
                    pass
                if not self.o.quiet:
                    tqdm.write(text, file=sys.stderr)

            try:
                while not stop.is_set():
                    if self.o.timeout and time.monotonic() - started > self.o.timeout:
                        raise TimeoutError(f"run did not finish within {self.o.timeout} s")
                    world = self.children["world"].proc
                    if world.poll() is not None:
                        if world.returncode == 0:
                            break
                        restart = next((f for f in plan if f.target == "world"
                                        and f.action == "restart"), None)
                        if restart is None:
                            break  # the world died and nothing will bring it back
                    # a dead world or router stops the clock: their restarts cannot wait
                    # for a tick, so they fire once the process has been down a moment
                    for fault in list(plan):
                        down = self.down_since.get(fault.target)
                        stalled = (fault.action == "restart" and fault.target in
                                   ("world", "router") and down is not None
                                   and time.monotonic() - down > 1.0)
                        if fault.tick <= done or stalled:
                            plan.remove(fault)
                            self.inject(fault)
                            note(fault)
                            waiting_since.append((self.injected[-1], time.monotonic(), done))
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
                        for item in list(waiting_since):  # the clock moves again
                            record, since, at = item
                            if done > at + 1:
                                record["clock_resumed_after_s"] = round(
                                    time.monotonic() - since, 3)
                                waiting_since.remove(item)
                world = self.children["world"].proc
                if world.returncode == 0 and done < self.s.iterations:
                    bar.update(self.s.iterations - done)
            finally:
                fault_token.undeclare()
                fault_q.undeclare()
                sub.undeclare()
                bar.close()
        return world.returncode if world.returncode is not None else -1

    def _on_fault(self, query: Any) -> None:
        """`launcher/fault` (zenoh's thread): the world's clock has reached a planned agent
        fault and holds it; carry the fault out on the process and reply once it has taken
        effect (killed: reaped; restarted: spawned; frozen: stopped; thawed: continued)."""
        from swarm.core.messages import Event, FaultStep, MessageError
        from swarm.runtime.transport.session import put

        try:
            msg = FaultStep.decode(query.payload.to_bytes() if query.payload else b"")
            if (msg.action, msg.robot, msg.t) not in self.clock_steps:
                raise MessageError("unplanned", f"{msg.action} of robot {msg.robot} at tick "
                                   f"{msg.t} is not in the run's fault plan")
            fault = Fault(msg.action, f"robot-{msg.robot}", msg.t)
            began = time.monotonic()
            self.inject(fault)
            self.injected.append({"tick": msg.t, "action": msg.action, "target": fault.target,
                                  "wall_s": round(began - self.started, 3), "clock": True,
                                  "took_s": round(time.monotonic() - began, 3)})
            if not self.o.quiet:
                from tqdm import tqdm

                tqdm.write(f"launcher: {fault.describe()} at tick {msg.t} (clock held)",
                           file=sys.stderr)
            query.reply(query.key_expr, FaultStep(t=msg.t, robot=msg.robot, action=msg.action,
                                                  ok=True).encode())
        except MessageError as err:
            self.refused_steps += 1
            print(f"launcher: refused a request on launcher/fault: {err}", file=sys.stderr)
            try:
                query.reply_err(f"fault refused: {err}".encode())
                put(self._events, f"swarm/{self.o.run_id}/world/events",
                    Event(t=0, kind="rejected", robot=-1, source="launcher",
                          reason=err.reason, text=f"launcher refused {err.detail}").encode())
            except Exception:
                pass
        except Exception as exc:  # never raise out of a callback: the world hears it failed
            try:
                query.reply(query.key_expr, FaultStep(
                    t=0, robot=0, action="kill", ok=False,
                    detail=f"{type(exc).__name__}: {exc}"[:4000]).encode())
            except Exception:
                pass

    def inject(self, fault: Fault) -> None:
        """Carry out one planned fault on a child process."""
        with self._inject_lock:
            self._inject(fault)

    def _inject(self, fault: Fault) -> None:
        child = self.children.get(fault.target)
        if fault.action == "kill":
            self.signal(fault.target, signal.SIGKILL)
            if child is not None:
                child.proc.wait()
            self.down_since[fault.target] = time.monotonic()
        elif fault.action == "restart":
            if child is not None and child.proc.poll() is None:
                self.signal(fault.target, signal.SIGKILL)
                child.proc.wait()
            if child is not None:
                child.log.close()
            self.spawn(fault.target, self.args[fault.target])
            self.down_since.pop(fault.target, None)
        elif fault.action == "freeze":
            self.signal(fault.target, signal.SIGSTOP)
            if child is not None:
                _wait_stopped(child.proc.pid, 5.0)
        elif fault.action == "thaw":
            self.signal(fault.target, signal.SIGCONT)


def _wait_stopped(pid: int, timeout: float) -> bool:
    """Wait until process `pid` is stopped (state T in /proc): a SIGSTOP has landed."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] in ("T", "t"):
                    return True
        except (OSError, IndexError):
            return False
        time.sleep(0.002)
    return False


def run(settings: Settings, launch: Launch) -> tuple[int, dict[str, Any] | None]:
    """Run one experiment end to end; returns (exit code, summary or None)."""
    from swarm.runtime.transport.session import StopFlag

    check_run_id(launch.run_id)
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
        # before its processes start; what `progress` imports is loaded here first, so
        # the two threads never wait on each other's half-imported modules
        import tqdm  # noqa: F401

        import swarm.core.messages  # noqa: F401

        preload = threading.Thread(target=importlib.import_module, args=("swarm.runlog.summary",),
                                   name="preload", daemon=True)
        preload.start()
        code = launcher.progress(stop)
        if code == 0:
            agents = [n for n in launcher.children if n.startswith("robot-")]
            launcher.wait(agents, 20)
            # a recorder behind the clock (its queue is deep, and it runs at a lower
            # priority) gets as long as it keeps writing: it flushes every second
            launcher.wait_while_writing("recorder", launch.out, idle_s=20)
    except TimeoutError as exc:
        print(f"swarm run: {exc}; stopping", file=sys.stderr)
        code = 124
    finally:
        interrupted = stop.is_set()
        launcher.stop_all()
        stop.restore()
    wall = time.monotonic() - started
    from swarm.runlog.summary import table

    mcap = launch.out / "run.mcap"
    from swarm.runtime.recorder import repair_segments
    for path, report in repair_segments(mcap):
        print(f"swarm run: the recorder did not finish {path.name}; kept {report.kept} "
              f"messages up to the break", file=sys.stderr)
    if not mcap.exists():
        print(f"swarm run: no log was written; see {launcher.logs}/", file=sys.stderr)
        return (code or 1), None
    from swarm.runlog.reader import open_run
    from swarm.runlog.summary import load, summarize_data

    data = load(open_run(launch.out))  # one pass over the log for the summary and maps.png
    summary = summarize_data(data)
    summary["wall_time_s"] = summary.get("wall_time_s") or round(wall, 3)
    summary["faults"]["injected"] = launcher.injected
    (launch.out / "summary.json").write_text(json.dumps(summary, indent=1, sort_keys=True))
    try:
        if launch.draw_maps:
            from swarm.runlog.render import render_run
            render_run(launch.out, launch.out / "maps.png", data=data)
    except Exception as exc:  # a picture must never cost the run its summary
        print(f"swarm run: could not draw maps.png: {exc}", file=sys.stderr)
    if not launch.quiet:
        print(table(summary))
        print(f"\nlog: {mcap}\nsummary: {launch.out / 'summary.json'}\n"
              f"maps: {launch.out / 'maps.png'}")
    if interrupted:
        print(f"swarm run: interrupted at tick {summary['iterations']}; the log is complete "
              "up to there", file=sys.stderr)
        return 130, summary
    return code, summary

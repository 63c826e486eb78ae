"""The zygote (`swarm.runtime.zygote`): real forked processes, their exits, sessions, logs and
environment, and the launcher's fallback to fresh interpreters."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from swarm.core.settings import Settings
from swarm.runtime import launcher as launcher_mod
from swarm.runtime.children import CHILD_MAIN, CHILD_PRELOAD, Children
from swarm.runtime.launcher import Launch
from swarm.runtime.transport.config import free_tcp_endpoint
from swarm.runtime.zygote import LazyZygote, Zygote, ZygoteError


@pytest.fixture(scope="module")
def zygote():
    z = Zygote(CHILD_MAIN, CHILD_PRELOAD)
    yield z
    z.close()


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env.update(extra)
    return env


def _router(zygote: Zygote, tmp_path: Path, name: str = "router"):
    ready = tmp_path / f"{name}.ready"
    proc = zygote.spawn(["router", "--listen", free_tcp_endpoint(), "--ready-file", str(ready)],
                        log=tmp_path / f"{name}.log", env=_env())
    deadline = time.monotonic() + 20
    while not ready.exists():
        assert proc.poll() is None, (tmp_path / f"{name}.log").read_text()
        assert time.monotonic() < deadline, "the forked router never listened"
        time.sleep(0.02)
    return proc


@pytest.mark.proc
def test_a_child_runs_the_swarm_command_line_into_its_own_log(zygote, tmp_path):
    log = tmp_path / "settings.log"
    proc = zygote.spawn(["settings"], log=log, env=_env())
    assert proc.wait(30) == 0
    text = log.read_text()
    assert "radius" in text and "delta" in text  # `swarm settings` lists every setting


@pytest.mark.proc
def test_exit_codes_are_the_commands_own(zygote, tmp_path):
    log = tmp_path / "bad.log"
    proc = zygote.spawn(["run", "--robots", "0"], log=log, env=_env())
    assert proc.wait(30) == 2  # a bad flag: click's usage error
    assert "--robots" in log.read_text()


@pytest.mark.proc
def test_the_environment_is_the_requests(zygote, tmp_path):
    # SWARM_PROFILE_DIR makes `swarm` write a cProfile dump named by its arguments
    prof = tmp_path / "prof"
    proc = zygote.spawn(["settings"], log=tmp_path / "p.log", env=_env(SWARM_PROFILE_DIR=str(prof)))
    assert proc.wait(30) == 0
    assert [p.name for p in prof.iterdir()] == [f"settings-{proc.pid}.prof"]
    proc = zygote.spawn(["settings"], log=tmp_path / "q.log",
                        env={k: v for k, v in _env().items() if k != "SWARM_PROFILE_DIR"})
    assert proc.wait(30) == 0 and len(list(prof.iterdir())) == 1


@pytest.mark.net
def test_a_child_is_in_its_own_session_and_dies_by_signal(zygote, tmp_path):
    proc = _router(zygote, tmp_path)
    try:
        assert os.getsid(proc.pid) == proc.pid  # a Ctrl-C at the terminal never reaches it
        assert os.getsid(proc.pid) != os.getsid(0)
        with open(f"/proc/{proc.pid}/stat") as f:
            ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        assert ppid == zygote.proc.pid
        with open(f"/proc/{proc.pid}/comm") as f:  # its name in ps and top
            assert f.read().strip() == "swarm-router"
        with pytest.raises(subprocess.TimeoutExpired):
            proc.wait(0.3)
        assert proc.poll() is None
    finally:
        proc.kill()
    assert proc.wait(10) == -signal.SIGKILL
    assert proc.poll() == -signal.SIGKILL
    proc.send_signal(signal.SIGKILL)  # no-op once it has exited (its pid may be reused)


@pytest.mark.net
def test_a_router_forked_twice_serves_sigint_like_a_fresh_one(zygote, tmp_path):
    a, b = _router(zygote, tmp_path, "a"), _router(zygote, tmp_path, "b")
    assert a.pid != b.pid
    for p in (a, b):
        p.send_signal(signal.SIGINT)
    assert a.wait(10) == 0 and b.wait(10) == 0


@pytest.mark.proc
def test_bad_preloads_and_threads_are_refused(tmp_path):
    with pytest.raises(ZygoteError, match="no_such_module"):
        Zygote(CHILD_MAIN, ("no_such_module",))
    # a module that starts a thread at import: a fork would copy whatever lock it holds
    (tmp_path / "starts_a_thread.py").write_text(
        "import threading, time\nthreading.Thread(target=time.sleep, args=(60,), "
        "daemon=True).start()\n")
    with pytest.raises(ZygoteError, match="2 threads"):
        Zygote(CHILD_MAIN, ("starts_a_thread",), env=_env(PYTHONPATH=str(tmp_path)))


@pytest.mark.net
def test_children_outlive_a_closed_zygote_and_their_exit_is_still_seen(tmp_path):
    z = Zygote(CHILD_MAIN, CHILD_PRELOAD)
    proc = _router(z, tmp_path)
    z.close()
    assert z.proc.poll() is not None and z.lost
    assert proc.poll() is None  # still running, now nobody's child
    with pytest.raises(ZygoteError):
        z.spawn(["settings"], log=tmp_path / "x.log", env=_env())
    os.kill(proc.pid, signal.SIGKILL)
    assert proc.wait(10) == 255  # gone; its status went to whoever reaped it


@pytest.mark.proc
def test_lazy_zygote_starts_on_first_spawn_and_a_failed_one_is_lost(tmp_path):
    lazy = LazyZygote(CHILD_MAIN, CHILD_PRELOAD)
    assert lazy.zygote is None and not lazy.lost
    try:
        assert lazy.spawn(["settings"], log=tmp_path / "s.log", env=_env()).wait(30) == 0
        assert lazy.zygote is not None
    finally:
        lazy.close()
    broken = LazyZygote(CHILD_MAIN, ("no_such_module",))
    with pytest.raises(ZygoteError, match="could not start"):
        broken.spawn(["settings"], log=tmp_path / "t.log", env=_env())
    assert broken.lost


@pytest.mark.proc
def test_the_launcher_falls_back_to_a_fresh_interpreter(tmp_path):
    broken = LazyZygote(CHILD_MAIN, ("no_such_module",))
    with pytest.raises(ZygoteError):
        broken.spawn(["settings"], log=tmp_path / "t.log", env=_env())
    children = Children(tmp_path / "logs", zygote=broken)
    child = children.spawn("settings", ["settings"])
    assert isinstance(child.proc, subprocess.Popen) and child.proc.wait(30) == 0
    child.log.close()


def _run(tmp_path: Path, name: str, zygote) -> dict:
    s = Settings(robots=2, iterations=60, seed=3)
    code, summary = launcher_mod.run(s, Launch(
        out=tmp_path / name, run_id=f"zy-{name}-{os.getpid()}", quiet=True, progress=False,
        draw_maps=False, views="none", checkpoints=False, zygote=zygote, timeout=120))
    assert code == 0 and summary is not None
    return summary


@pytest.mark.net
def test_a_run_through_the_zygote_is_the_same_run(tmp_path):
    """Same settings and seed: the same figures, tick for tick, with forked children as
    with fresh interpreters; the children are the zygote's, each in its own session."""
    with Zygote(CHILD_MAIN, CHILD_PRELOAD) as z:
        forked = _run(tmp_path, "forked", z)
        pids = json.loads((tmp_path / "forked" / "processes.json").read_text())["children"]
        assert set(pids) == {"router", "recorder", "world", "robot-0", "robot-1"}
    fresh = _run(tmp_path, "fresh", None)
    for key in ("robots", "team", "curves", "iterations", "rejected_messages"):
        assert forked[key] == fresh[key], key
    assert forked["iterations"] == 60
    for name in pids:  # every child exited cleanly (no traceback in its log)
        text = (tmp_path / "forked" / "logs" / f"{name}.log").read_text()
        assert "Traceback" not in text, (name, text)


@pytest.mark.unit
def test_exit_codes_follow_the_interpreters_rules(capsys):
    from swarm.runtime.zygote import _exit_code

    assert [_exit_code(c) for c in (None, 0, 2, 130, 256 + 3)] == [0, 0, 2, 130, 3]
    assert _exit_code("bad news") == 1
    assert "bad news" in capsys.readouterr().err


@pytest.mark.net
def test_an_agent_killed_and_restarted_through_the_zygote_resumes(tmp_path):
    """`swarm run --kill robot-1@170 --restart robot-1@190`, the children forked: the
    launcher's SIGKILL, wait and respawn work on them as on fresh interpreters."""
    from swarm.runtime.launcher import parse_faults

    s = Settings(world="rooms1", robots=3, iterations=260, seed=11, realtime=1.5)
    faults = parse_faults({"kill": ["robot-1@170"], "restart": ["robot-1@190"]}, 3)
    with Zygote(CHILD_MAIN, CHILD_PRELOAD) as z:
        code, summary = launcher_mod.run(s, Launch(
            out=tmp_path / "run", run_id=f"zy-fault-{os.getpid()}", quiet=True,
            progress=False, draw_maps=False, faults=faults, zygote=z, timeout=240))
        pids = json.loads((tmp_path / "run" / "processes.json").read_text())["children"]
    assert code == 0 and summary is not None
    assert summary["iterations"] == 260
    r1 = summary["robots"]["1"]
    assert r1["deaths"] == 1 and r1["restarts"] == 1 and r1["alive"]
    kinds = [e[1] for e in summary["faults"]["events"]]
    assert {"fault", "death", "restart"} <= set(kinds)
    assert sorted((tmp_path / "run" / "checkpoints").glob("*robot-1.ckpt.resumed-*"))
    assert set(pids) >= {"router", "recorder", "world", "robot-0", "robot-1", "robot-2"}
    # the restarted agent was forked too, not started fresh by the launcher's fallback
    assert "fresh interpreter" not in (tmp_path / "run" / "logs" / "robot-1.log").read_text()

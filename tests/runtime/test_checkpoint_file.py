"""An agent's checkpoint file: each save trades places with the spare, in place."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from swarm.runtime import atomic
from swarm.runtime.atomic import CheckpointFile, exchange


def _save(ckpt: CheckpointFile, data: bytes) -> None:
    with ckpt.open() as f:
        f.write(data)


@pytest.mark.unit
def test_each_save_reuses_the_file_of_the_save_before_the_last(tmp_path):
    ckpt = CheckpointFile(tmp_path / "r.ckpt")
    _save(ckpt, b"one" * 1000)
    assert ckpt.path.read_bytes() == b"one" * 1000
    first = os.stat(ckpt.path).st_ino
    _save(ckpt, b"two" * 1000)
    assert ckpt.path.read_bytes() == b"two" * 1000
    if atomic._RENAMEAT2 is None:
        pytest.skip("no renameat2 here: the fallback renames")
    assert ckpt.spare.read_bytes() == b"one" * 1000  # the spare holds the one before
    second = os.stat(ckpt.path).st_ino
    _save(ckpt, b"three")  # shorter than what the spare held
    assert ckpt.path.read_bytes() == b"three"
    # two files, taking turns: the third save went into the first save's file
    assert os.stat(ckpt.path).st_ino == first
    assert os.stat(ckpt.spare).st_ino == second


@pytest.mark.unit
def test_an_error_while_saving_leaves_the_last_checkpoint(tmp_path):
    ckpt = CheckpointFile(tmp_path / "r.ckpt")
    _save(ckpt, b"good")
    with pytest.raises(RuntimeError), ckpt.open() as f:
        f.write(b"half of it")
        raise RuntimeError("the pickler failed")
    assert ckpt.path.read_bytes() == b"good"
    assert not ckpt.spare.exists()
    _save(ckpt, b"next")
    assert ckpt.path.read_bytes() == b"next"


@pytest.mark.unit
def test_without_the_exchange_the_spare_is_renamed_over(tmp_path, monkeypatch):
    monkeypatch.setattr(atomic, "_RENAMEAT2", None)
    ckpt = CheckpointFile(tmp_path / "r.ckpt")
    for data in (b"a" * 50, b"b"):
        _save(ckpt, data)
        assert ckpt.path.read_bytes() == data
        assert not ckpt.spare.exists()


@pytest.mark.unit
def test_exchange_of_a_missing_file_changes_nothing(tmp_path):
    a = tmp_path / "a"
    a.write_bytes(b"A")
    assert not exchange(a, tmp_path / "b")
    assert a.read_bytes() == b"A" and not (tmp_path / "b").exists()


@pytest.mark.proc
def test_a_process_killed_while_saving_leaves_a_whole_checkpoint(tmp_path):
    path = tmp_path / "r.ckpt"
    code = ("import sys\nfrom swarm.runtime.atomic import CheckpointFile\n"
            "c = CheckpointFile(sys.argv[1])\ni = 0\n"
            "while True:\n    i += 1\n"
            "    with c.open() as f:\n"
            "        for _ in range(200):\n            f.write(str(i).encode() * 500)\n"
            "    if i == 20: print('go', flush=True)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"go"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    blob = path.read_bytes()
    n = blob[: len(blob) // 100_000]
    assert blob == n * 100_000 and int(n) >= 20

"""Crash-safe checkpoint files: write_atomic, the two-slot SlotFile and CheckpointFile,
whose saves trade places with a spare file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from swarm.runtime import atomic
from swarm.runtime.atomic import CheckpointFile, SlotFile, exchange, write_atomic


def _killed_mid_write(code: str, path) -> None:
    """Run `code` (a writer of `path` in a loop that prints 'go' once it has written a
    while) in its own process, and SIGKILL it then, most likely in the middle of a write."""
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"go"
    proc.send_signal(signal.SIGKILL)
    proc.wait()


@pytest.mark.unit
def test_slot_file_returns_the_newest_write(tmp_path):
    path = tmp_path / "w.ckpt"
    assert SlotFile.read(path) is None
    with SlotFile(path) as f:
        for i in range(7):
            f.write(f"tick {i}".encode())
            assert SlotFile.read(path) == f"tick {i}".encode()


@pytest.mark.unit
def test_slot_file_grows_for_a_bigger_payload_and_keeps_the_data(tmp_path):
    path = tmp_path / "w.ckpt"
    with SlotFile(path) as f:
        f.write(b"small")
        big = os.urandom(50_000)
        f.write(big)
        assert SlotFile.read(path) == big
        f.write(b"small again")
    assert SlotFile.read(path) == b"small again"


@pytest.mark.unit
def test_a_torn_write_falls_back_to_the_write_before(tmp_path):
    path = tmp_path / "w.ckpt"
    with SlotFile(path) as f:
        f.write(b"A" * 100)
        f.write(b"B" * 100)
    blob = bytearray(path.read_bytes())
    # tear the newest slot (seq 2 lives in slot 0): half its payload is garbage
    off = SlotFile.HEAD.size + 50
    blob[off:off + 10] = b"\xff" * 10
    path.write_bytes(bytes(blob))
    assert SlotFile.read(path) == b"A" * 100
    # and both torn: nothing
    half = len(blob) // 2
    blob[half + SlotFile.HEAD.size] ^= 0xFF
    path.write_bytes(bytes(blob))
    assert SlotFile.read(path) is None


@pytest.mark.unit
def test_a_reopened_slot_file_goes_on_after_the_newest(tmp_path):
    path = tmp_path / "w.ckpt"
    with SlotFile(path) as f:
        for i in range(3):
            f.write(b"x%d" % i)
    with SlotFile(path) as f:  # a restarted process
        assert SlotFile.read(path) == b"x2"
        f.write(b"y")
        assert SlotFile.read(path) == b"y"
        f.write(b"z")
    assert SlotFile.read(path) == b"z"


@pytest.mark.proc
def test_a_process_killed_while_writing_leaves_an_intact_checkpoint(tmp_path):
    path = tmp_path / "w.ckpt"
    code = ("import sys, os\nfrom swarm.runtime.atomic import SlotFile\n"
            "f = SlotFile(sys.argv[1])\ni = 0\n"
            "while True:\n    i += 1\n    f.write(str(i).encode() * 2000)\n"
            "    if i == 50: print('go', flush=True)\n")
    _killed_mid_write(code, path)
    blob = SlotFile.read(path)
    assert blob is not None
    n = blob[: len(blob) // 2000]
    assert blob == n * 2000 and int(n) >= 50


@pytest.mark.unit
def test_write_atomic_replaces_the_whole_file(tmp_path):
    path = tmp_path / "s.json"
    write_atomic(path, b"one")
    write_atomic(path, b"two", fsync=False)
    assert path.read_bytes() == b"two"
    assert not list(tmp_path.glob("*.tmp"))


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
    _killed_mid_write(code, path)
    blob = path.read_bytes()
    n = blob[: len(blob) // 100_000]
    assert blob == n * 100_000 and int(n) >= 20

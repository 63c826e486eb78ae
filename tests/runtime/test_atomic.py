"""Crash-safe checkpoint files: write_atomic and the two-slot SlotFile."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from swarm.runtime.atomic import SlotFile, write_atomic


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
    proc = subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"go"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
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

"""World pictures (swarm/runlog/render.py): a PNG of the world's size, trajectories drawn."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from swarm.core.world import load_world
from swarm.runlog.render import render_world

pytestmark = pytest.mark.unit


def test_render_world_png(tmp_path):
    w = load_world("rooms2")
    traj = {0: np.array([[1.0, 15.0], [5.0, 13.0], [6.0, 9.0]]), "r1": np.zeros((0, 2))}
    out = render_world(w, tmp_path / "w.png", trajectories=traj, title="t")
    assert out == tmp_path / "w.png"
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    with Image.open(out) as im:  # 10 inches wide at 100 dpi, the height as the world's
        width, height = im.size
    assert width == 1000 and abs(height - 100 * (10.0 * w.height / w.width + 0.6)) < 1
    render_world(load_world("empty"), tmp_path / "e.png")
    assert (tmp_path / "e.png").stat().st_size > 5_000


def test_a_trajectory_changes_the_picture(tmp_path):
    w = load_world("rooms1")
    bare = render_world(w, tmp_path / "bare.png", title="x")
    drawn = render_world(w, tmp_path / "drawn.png", title="x",
                         trajectories={0: np.array([[2.0, 2.0], [20.0, 15.0]])})
    with Image.open(bare) as a, Image.open(drawn) as b:
        pa = np.asarray(a.convert("RGB"), dtype=np.int16)
        pb = np.asarray(b.convert("RGB"), dtype=np.int16)
    assert pa.shape == pb.shape
    changed = np.abs(pa - pb).sum(axis=2) > 0
    assert changed.sum() > 500  # a line across the world and its legend entry
    again = render_world(w, tmp_path / "again.png", title="x")
    with Image.open(again) as c:
        assert np.array_equal(np.asarray(c.convert("RGB"), dtype=np.int16), pa)

"""World pictures (swarm/runlog/render.py): a PNG of the world's size, trajectories drawn."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from swarm.core.world import load_world
from swarm.runlog.render import render_world


@pytest.mark.unit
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


@pytest.mark.unit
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


@pytest.mark.unit
def test_an_occupancy_panel_says_which_shade_is_what():
    from matplotlib.figure import Figure

    from swarm.runlog.render import map_panel

    ax = Figure().add_subplot(1, 1, 1)
    grid = np.array([[-1.0, 0.0], [1.0, -1.0]])  # free, unknown, wall, free
    map_panel(ax, grid, (0.0, 0.0), 0.1, "occupancy", "robot 0")
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["free", "wall", "unknown"]


@pytest.mark.sim
def test_a_replay_into_a_used_directory_leaves_no_old_frame(tmp_path):
    from swarm.runlog.frames import render_replay
    from swarm.runlog.reader import open_run

    log = Path(__file__).parents[1] / "data" / "wire-v2.mcap"
    out = tmp_path / "pics"
    out.mkdir()
    for stale in ("world_t99999.png", "robot7_t00001.png", "run.gif"):
        (out / stale).write_bytes(b"old")
    (out / "notes.txt").write_text("mine")
    render_replay(open_run(log), out, every=80, gif=False, progress=False)
    names = {p.name for p in out.iterdir()}
    assert not names & {"world_t99999.png", "robot7_t00001.png", "run.gif"}
    assert "notes.txt" in names and any(n.startswith("world_t") for n in names)

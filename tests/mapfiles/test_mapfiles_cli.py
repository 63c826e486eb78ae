"""The commands: `swarm worlds import` (bad input: exit 2 naming the field) and, on a real
run's log, `swarm replay --export-maps` and the field metrics."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image
from scipy import ndimage

from swarm.cli import cli
from swarm.core.mapfile import FREE_PIXEL, OCCUPIED_PIXEL, UNKNOWN_PIXEL
from swarm.core.messages import Truth
from swarm.core.world import load_world, parse_world, rasterise
from swarm.runlog.field_metrics import field_metrics
from swarm.runlog.mapfiles import read_map
from swarm.runlog.reader import open_run
from swarm.runlog.summary import run_header, summarize
from tests.conftest import ROOT, run_swarm, swarm_cmd

YAML = ("image: {image}\nresolution: 0.1\norigin: [-2.0, 1.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: {occ}\nfree_thresh: 0.196\nmode: trinary\n")


def _box_map(folder: Path, occ: float = 0.65) -> Path:
    """A 6 x 4 m room: a wall ring two cells thick, a pillar, free inside."""
    px = np.full((40, 60), FREE_PIXEL, dtype=np.uint8)
    px[:2, :] = px[-2:, :] = px[:, :2] = px[:, -2:] = OCCUPIED_PIXEL
    px[18:22, 28:32] = OCCUPIED_PIXEL
    px[2:4, 50:58] = UNKNOWN_PIXEL
    Image.fromarray(px, "L").save(folder / "box.pgm")
    (folder / "box.yaml").write_text(YAML.format(image="box.pgm", occ=occ))
    return folder / "box.yaml"


@pytest.mark.unit
def test_import_writes_a_world_the_loader_loads(tmp_path):
    out = tmp_path / "box.toml"
    res = CliRunner().invoke(cli, ["worlds", "import", str(_box_map(tmp_path)), "-o", str(out),
                                   "--sectors", "3x2", "--tolerance", "0.05"])
    assert res.exit_code == 0, res.output
    world = load_world(str(out))
    assert (world.width, world.height, world.sectors) == (6.0, 4.0, (3, 2))
    assert "(-2, 1) m in the map's frame" in out.read_text()
    # the ring's inner edge, the pillar's four sides and the unknown patch's outline
    truth = rasterise(world, 0.1)
    assert truth.occupied[20, 30] == np.False_  # inside the pillar: walls only on its edge
    # its bottom and left edges (y = 1.8, x = 2.8 m; a cell either side, by rounding)
    assert truth.occupied[17:19, 30].any() and truth.occupied[20, 27:29].any()
    x0, y0, x1, y1 = world.start
    assert 0.2 <= x0 < x1 <= 5.8 and 0.2 <= y0 < y1 <= 3.8


@pytest.mark.unit
@pytest.mark.parametrize("args, words", [
    (["--start", "2.5,1.5,3.5,2.5"], "--start: region [2.5, 1.5, 3.5, 2.5] is not free"),
    (["--start", "1,1,9,2"], "--start: region [1.0, 1.0, 9.0, 2.0] is not inside"),
    (["--start", "1,2"], "--start: expected N,N,N,N"),
    (["--sectors", "3by2"], "--sectors: expected NxN"),
    (["--sectors", "0x2"], "--sectors: columns and rows must be >= 1"),
    (["--tolerance", "-1"], "--tolerance: must be a number >= 0"),
])
def test_import_bad_options_exit_2_naming_the_flag(tmp_path, args, words):
    res = CliRunner().invoke(cli, ["worlds", "import", str(_box_map(tmp_path)), "-o",
                                   str(tmp_path / "w.toml"), *args])
    assert res.exit_code == 2 and words in res.output, res.output
    assert not (tmp_path / "w.toml").exists()


@pytest.mark.proc
def test_import_bad_map_files_exit_2_naming_the_field(tmp_path):
    """The real command line, in a subprocess: a bad threshold, an image that does not
    match its YAML, a missing field, and a map with no room for a start."""
    good = _box_map(tmp_path)
    cases = {
        "thresh.yaml": (YAML.format(image="box.pgm", occ=0.1), "field 'free_thresh'"),
        "short.yaml": (YAML.format(image="short.pgm", occ=0.65), "field 'image': the PGM header"),
        "nores.yaml": (YAML.format(image="box.pgm", occ=0.65).replace("resolution: 0.1\n", ""),
                       "field 'resolution': missing field"),
        "full.yaml": (YAML.format(image="full.pgm", occ=0.65), "no free start region"),
    }
    (tmp_path / "short.pgm").write_bytes(b"P5\n60 40\n255\n" + bytes(100))
    Image.fromarray(np.zeros((40, 60), np.uint8), "L").save(tmp_path / "full.pgm")
    for name, (text, words) in cases.items():
        (tmp_path / name).write_text(text)
        proc = subprocess.run(swarm_cmd("worlds", "import", str(tmp_path / name), "-o",
                                        str(tmp_path / "w.toml")),
                              capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert proc.returncode == 2 and words in proc.stderr, (name, proc.stderr)
    assert good.exists() and not (tmp_path / "w.toml").exists()


@pytest.fixture(scope="module")
def short_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("maps-run")
    run_swarm(out, "--robots", "2", "--iterations", "150", "--seed", "3", "--set",
              "noise=false", "--no-integration")
    return out


@pytest.mark.net
def test_export_maps_of_a_real_run(short_run, tmp_path):
    out = tmp_path / "maps"
    proc = subprocess.run(swarm_cmd("replay", str(short_run), "--export-maps", str(out)),
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == [
        "robot_0.pgm", "robot_0.yaml", "robot_1.pgm", "robot_1.yaml", "truth.pgm", "truth.yaml"]
    meta, truth = read_map(out / "truth.yaml")
    world = rasterise(load_world("rooms1"), 0.1)
    assert np.array_equal(truth == 100, world.occupied) and np.array_equal(truth == 0, world.free)
    assert meta.origin == (0.0, 0.0, 0.0)
    text = (out / "robot_0.yaml").read_text()
    assert "robot_0/map" in text and "in the world frame" in text
    meta0, grid0 = read_map(out / "robot_0.yaml")
    img = np.asarray(Image.open(out / "robot_0.pgm"))
    assert img.shape == grid0.shape and set(np.unique(img)) <= {0, 205, 254}
    # the robot starts at its frame's origin: its own map knows free space around there
    ix = int(np.floor(-meta0.origin[0] / meta0.resolution))
    iy = int(np.floor(-meta0.origin[1] / meta0.resolution))
    assert (grid0[iy - 10:iy + 11, ix - 10:ix + 11] == 0).sum() > 50
    # the start pose the comment gives places the robot's walls on the true walls
    x, y, th = map(float, re.search(r"= \(([^)]*)\) in the world frame", text)[1].split(","))
    iy0, ix0 = np.nonzero(grid0 == 100)
    px = meta0.origin[0] + (ix0 + 0.5) * meta0.resolution
    py = meta0.origin[1] + (iy0 + 0.5) * meta0.resolution
    wx, wy = x + np.cos(th) * px - np.sin(th) * py, y + np.sin(th) * px + np.cos(th) * py
    near = ndimage.binary_dilation(world.occupied, np.ones((3, 3), bool), iterations=1)
    on_wall = near[np.clip((wy / 0.1).astype(int), 0, 199), np.clip((wx / 0.1).astype(int), 0, 299)]
    assert len(on_wall) > 50 and on_wall.mean() > 0.95
    # and a wall-only import of the truth gives back rooms1's size and sectors
    res = CliRunner().invoke(cli, ["worlds", "import", str(out / "truth.yaml"), "-o",
                                   str(tmp_path / "r.toml"), "--start", "0.5,14.5,9.5,19.5"])
    assert res.exit_code == 0, res.output
    assert load_world(str(tmp_path / "r.toml")).sectors == (6, 4)


@pytest.mark.net
def test_field_metrics_of_a_real_run(short_run):
    log = open_run(short_run)
    fig = field_metrics(log, *run_header(log)[1:])
    summary = summarize(short_run)
    assert summary["iterations"] == 150
    # without noise and merging, a robot's own map holds what its laser saw: the share of
    # true free cells it knows is close to the coverage its scans at the true poses give
    for k in ("0", "1"):
        mapped = summary["robots"][k]["mapped_area_fraction"]
        assert 0.02 < fig["coverage"][k] and abs(fig["coverage"][k] - mapped) < 0.03, (k, mapped)
        assert fig["bytes_sent"][k] == summary["robots"][k]["bytes_sent"]
    assert fig["overlap_rate"] == pytest.approx(sum(fig["coverage"].values()) - 1)
    assert fig["team_coverage"] <= sum(fig["coverage"].values()) + 1e-12
    assert fig["time_to_99"] == 150 and not fig["reached_99"]  # 150 ticks map no building
    # path length: the true track, recomputed from the truths
    xy: dict[int, list[tuple[float, float]]] = {0: [], 1: []}
    for _topic, _ns, payload in log.iter_raw(topics=["/zenoh/world/truth"]):
        for r in Truth.decode(payload).robots:
            xy[r.robot].append((r.x, r.y))
    for k, pts in xy.items():
        a = np.array(pts)
        assert fig["path_length"][str(k)] == pytest.approx(np.hypot(*np.diff(a, axis=0).T).sum())
        assert fig["path_length"][str(k)] > 1.0


@pytest.mark.net
def test_field_metrics_in_the_summary_inspect_and_trials_csv(short_run, tmp_path):
    from swarm.analysis.experiment.table import columns, read_csv, write_csv
    from swarm.runlog.field_metrics import CSV_COLUMNS, csv_figures

    written = json.loads((short_run / "summary.json").read_text())
    assert written["field"] == field_metrics(open_run(short_run), *run_header(open_run(short_run))[1:])
    res = CliRunner().invoke(cli, ["inspect", str(short_run)])
    assert res.exit_code == 0 and "field metrics: T90 150 (not reached)" in res.output
    res = CliRunner().invoke(cli, ["inspect", str(short_run), "--json"])
    assert json.loads(res.output)["field"]["path_length"] == written["field"]["path_length"]
    row = {"suite": "s", "robots": 2, **csv_figures(written)}
    assert set(CSV_COLUMNS) <= set(columns(2)) and set(row) >= set(CSV_COLUMNS)
    back = read_csv(write_csv([row], tmp_path / "trials.csv"))[0]
    assert back["time_to_90"] == 150 and isinstance(back["time_to_90"], int)
    assert back["overlap_rate"] == pytest.approx(written["field"]["overlap_rate"])
    assert back["path_length_mean"] == pytest.approx(
        sum(written["field"]["path_length"].values()) / 2)


@pytest.mark.net
def test_run_on_a_map_yaml_imports_it_on_the_fly(short_run, tmp_path):
    maps = tmp_path / "maps"
    assert CliRunner().invoke(cli, ["replay", str(short_run), "--export-maps",
                                    str(maps)]).exit_code == 0
    out = tmp_path / "run"
    summary = run_swarm(out, "--world", str(maps / "truth.yaml"), "--robots", "2",
                        "--iterations", "40")
    assert summary["iterations"] == 40 and summary["config"]["world"].endswith("truth.yaml")
    attached = open_run(out).attachments()["world.toml"].decode()
    assert attached.startswith("# Imported from truth.yaml")
    world = parse_world(attached)
    assert (world.width, world.height, world.sectors) == (30.0, 20.0, (6, 4))
    # the world the run used has rooms1's outline: its explorable area is rooms1's, less
    # the cells the doubled walls take
    assert 560 < summary["field"]["explorable_area_m2"] < 583

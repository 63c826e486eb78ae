"""map_server files: the pure codec (swarm/core/mapfile.py) and real files on disk."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from swarm.core.mapfile import (
    MapFileError,
    MapMeta,
    decode_pgm,
    encode_pgm,
    grid_from_shades,
    grid_of_logodds,
    meta_text,
    parse_meta,
    trinary_pixels,
)
from swarm.runlog.mapfiles import read_map, write_map

pytestmark = pytest.mark.unit

GOOD = {"image": "m.pgm", "resolution": 0.05, "origin": [-1.0, 2.0, 0.0], "negate": 0,
        "occupied_thresh": 0.65, "free_thresh": 0.196, "mode": "trinary"}


def test_trinary_pixels_are_map_savers_values_top_row_first():
    grid = np.array([[-1, 0, 20, 21], [64, 65, 100, 50]], dtype=np.int8)  # row 0 = bottom
    px = trinary_pixels(grid)
    # top image row is the grid's last row
    assert px.tolist() == [[205, 0, 0, 205], [205, 254, 254, 205]]


def test_pgm_p5_round_trip_and_header_comments():
    px = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    blob = encode_pgm(px)
    assert blob.startswith(b"P5\n4 3\n255\n")
    assert np.array_equal(np.rint(decode_pgm(blob) * 255).astype(np.uint8), px)
    commented = b"P5\n# made by hand\n4 3\n# max\n255\n" + px.tobytes()
    assert np.array_equal(decode_pgm(commented), decode_pgm(blob))


def test_pgm_p2_and_16_bit():
    p2 = b"P2\n# text\n3 2\n10\n0 5 10\n10 5 0\n"
    assert decode_pgm(p2).tolist() == [[0.0, 0.5, 1.0], [1.0, 0.5, 0.0]]
    vals = np.array([[0, 65535], [32768, 1]], dtype=">u2")
    p5 = b"P5 2 2 65535\n" + vals.tobytes()
    assert decode_pgm(p5)[0, 1] == 1.0 and decode_pgm(p5)[1, 0] == 32768 / 65535


@pytest.mark.parametrize("blob, words", [
    (b"P6\n1 1\n255\n\x00\x00\x00", "not a PGM"),
    (b"P5\n4 3\n255\n" + bytes(5), "holds 5"),
    (b"P2\n2 1\n255\n1\n", "holds 1"),
    (b"P5\nx 3\n255\n", "width"),
    (b"P2\n1 1\n10\n11\n", "maxval"),
])
def test_bad_pgm_names_the_image(blob, words):
    with pytest.raises(MapFileError) as exc:
        decode_pgm(blob, "m.pgm")
    assert exc.value.field == "image" and words in str(exc.value)


@pytest.mark.parametrize("change, field", [
    ({"image": ""}, "image"), ({"resolution": 0}, "resolution"),
    ({"resolution": "fine"}, "resolution"), ({"origin": [0, 0]}, "origin"),
    ({"origin": [0, "a", 0]}, "origin[1]"), ({"occupied_thresh": 1.5}, "occupied_thresh"),
    ({"free_thresh": -0.1}, "free_thresh"), ({"free_thresh": 0.7}, "free_thresh"),
    ({"negate": 2}, "negate"), ({"mode": "fancy"}, "mode"),
])
def test_bad_fields_are_named(change, field):
    with pytest.raises(MapFileError) as exc:
        parse_meta({**GOOD, **change}, "m.yaml")
    assert exc.value.field == field and str(exc.value).startswith("m.yaml: field")


@pytest.mark.parametrize("missing", ["image", "resolution", "origin", "occupied_thresh",
                                     "free_thresh"])
def test_missing_fields_are_named(missing):
    with pytest.raises(MapFileError, match=f"field '{missing}': missing field"):
        parse_meta({k: v for k, v in GOOD.items() if k != missing}, "m.yaml")


def test_defaults_of_optional_fields():
    meta = parse_meta({k: v for k, v in GOOD.items() if k not in ("negate", "mode")})
    assert meta.mode == "trinary" and meta.negate is False
    assert parse_meta({**GOOD, "negate": True, "mode": "Raw"}).negate is True


def test_read_modes_as_map_server():
    meta = parse_meta(GOOD)
    shade = np.array([[254 / 255, 205 / 255, 0.0, 0.5]])
    assert grid_from_shades(shade, meta).tolist() == [[0, -1, 100, -1]]
    neg = parse_meta({**GOOD, "negate": 1})
    assert grid_from_shades(shade, neg).tolist() == [[100, 100, 0, -1]]
    scale = parse_meta({**GOOD, "mode": "scale", "free_thresh": 0.25})
    # occupancy 0.45 is (0.45 - 0.25) / 0.4 = 50 %; a transparent pixel is unknown
    s2 = np.array([[0.55, 0.55, 1.0]])
    got = grid_from_shades(s2, scale, alpha=np.array([[1.0, 0.0, 1.0]]))
    assert got.tolist() == [[50, -1, 0]]
    raw = parse_meta({**GOOD, "mode": "raw"})
    assert grid_from_shades(np.array([[0.0, 40 / 255, 100 / 255, 101 / 255]]),
                            raw).tolist() == [[0, 40, 100, -1]]


def test_meta_text_is_yaml_map_server_reads(tmp_path):
    import yaml

    meta = MapMeta("r.pgm", 0.1, (-3.2, 0.0, 0.0))
    doc = yaml.safe_load(meta_text(meta, ("a comment",)))
    assert parse_meta(doc) == meta
    assert doc["free_thresh"] == 0.196 and doc["negate"] == 0 and doc["mode"] == "trinary"


def test_written_files_pillow_reads_and_we_read_back(tmp_path):
    grid = np.array([[-1, 0, 10], [80, 100, 50]], dtype=np.int8)
    path = write_map(tmp_path, "robot_0", grid, 0.1, (-1.5, 2.0, 0.0), ("frame robot_0/map",))
    assert path.read_text().startswith("# frame robot_0/map\nimage: robot_0.pgm\n")
    img = Image.open(tmp_path / "robot_0.pgm")
    assert img.format == "PPM" and img.mode == "L" and img.size == (3, 2)
    assert np.asarray(img).tolist() == [[0, 0, 205], [205, 254, 254]]
    meta, back = read_map(path)
    assert meta.origin == (-1.5, 2.0, 0.0) and meta.resolution == 0.1
    assert back.tolist() == [[-1, 0, 0], [100, 100, -1]]


def test_png_via_pillow_rgba_scale_mode(tmp_path):
    rgba = np.zeros((1, 3, 4), dtype=np.uint8)
    rgba[0, 0] = [255, 255, 255, 255]  # free
    rgba[0, 1] = [0, 0, 0, 255]  # occupied
    rgba[0, 2] = [128, 128, 128, 0]  # transparent: unknown
    Image.fromarray(rgba, "RGBA").save(tmp_path / "m.png")
    (tmp_path / "m.yaml").write_text("image: m.png\nresolution: 0.5\norigin: [0, 0, 0]\n"
                                     "negate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.25\n"
                                     "mode: scale\n")
    _meta, grid = read_map(tmp_path / "m.yaml")
    assert grid.tolist() == [[0, 100, -1]]


def test_image_that_does_not_match_its_yaml(tmp_path):
    y = tmp_path / "m.yaml"
    body = "resolution: 0.1\norigin: [0, 0, 0]\nnegate: 0\noccupied_thresh: 0.65\n" \
           "free_thresh: 0.196\n"
    y.write_text("image: gone.pgm\n" + body)
    with pytest.raises(MapFileError, match="field 'image': cannot read"):
        read_map(y)
    (tmp_path / "bad.pgm").write_bytes(b"P5\n10 10\n255\n" + bytes(20))
    y.write_text("image: bad.pgm\n" + body)
    with pytest.raises(MapFileError, match="field 'image': the PGM header says 10 x 10"):
        read_map(y)
    (tmp_path / "junk.png").write_bytes(b"\x89PNG not really")
    y.write_text("image: junk.png\n" + body)
    with pytest.raises(MapFileError, match="field 'image': not an image"):
        read_map(y)
    y.write_text("image: [unclosed\n")
    with pytest.raises(MapFileError, match="field '\\(syntax\\)'"):
        read_map(y)


def test_a_robots_logodds_as_its_figures_read_them():
    lo = np.array([[0.0, -0.4, 0.85], [-4.0, 4.0, 1e-6]], dtype=np.float32)
    assert grid_of_logodds(lo).tolist() == [[-1, 0, 100], [0, 100, 100]]
    assert trinary_pixels(grid_of_logodds(lo)).tolist() == [[254, 0, 0], [205, 254, 0]]

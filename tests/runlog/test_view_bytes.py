"""The views' byte encoder (swarm/runlog/view_bytes.py) against the reference builders of
tests/runlog/reference_views.py (Google's protobuf with Foxglove's classes): decoded, every
message equals the reference's, field by field."""

from __future__ import annotations

import math

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Grid_pb2 import Grid
from foxglove_schemas_protobuf.LaserScan_pb2 import LaserScan
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from hypothesis import given, settings
from hypothesis import strategies as st

from swarm.core.world import load_world
from swarm.runlog.view_bytes import SCHEMAS, ViewEncoder
from swarm.runlog.views import grid_to_array
from tests.runlog import reference_views as fg

pytestmark = pytest.mark.unit

SPAN = (-math.pi / 2, math.pi / 2)
coords = st.floats(-1e4, 1e4, allow_nan=False)
angles = st.floats(-4.0, 4.0, allow_nan=False)
stamps = st.integers(0, 1 << 50)


def parsed(cls, data: bytes):
    msg = cls()
    msg.ParseFromString(data)
    return msg


@given(stamps, st.integers(0, 63), st.lists(st.floats(0, 30, width=32), min_size=1, max_size=50))
@settings(max_examples=60, deadline=None)
def test_laser_scan(ns, robot, ranges):
    arr = np.array(ranges, dtype=np.float32)
    want = fg.laser_scan(arr, frame_id=f"robot_{robot}", stamp_ns=ns, start_angle=SPAN[0],
                         end_angle=SPAN[1])
    assert parsed(LaserScan, ViewEncoder(0.1, SPAN).laser_scan(robot, arr, ns)) == want


@given(stamps, st.lists(st.tuples(st.sampled_from(["world", "robot_0/map", "robot_12/map"]),
                                  st.sampled_from(["robot_0", "robot_12/truth", "r"]),
                                  coords, coords, angles), max_size=12))
@settings(max_examples=60, deadline=None)
def test_frame_transforms(ns, tfs):
    enc = ViewEncoder(0.1, SPAN)
    for _ in range(2):  # the second time from the cached frame names
        got = parsed(FrameTransforms, enc.frame_transforms(tfs, ns))
        assert got == fg.frame_transforms(tfs, ns)


robots = st.lists(st.tuples(st.integers(0, 30), coords, coords, angles,
                            st.sampled_from([0.2, 0.22]), st.booleans()),
                  max_size=6, unique_by=lambda r: r[0])
links = st.lists(st.tuples(coords, coords, coords, coords), max_size=5)


@given(stamps, st.booleans(), robots, links)
@settings(max_examples=60, deadline=None)
def test_scene_update(ns, static, robot_rows, link_rows):
    world = load_world("rooms1")
    sectors = [world.sector_bounds(i) for i in range(world.n_sectors)]
    enc = ViewEncoder(0.1, SPAN)
    enc.set_static(world.all_walls, sectors)
    want = fg.scene_update(stamp_ns=ns, walls=world.all_walls if static else None,
                           sectors=sectors if static else (), robots=robot_rows,
                           links=link_rows)
    for _ in range(2):
        got = parsed(SceneUpdate, enc.scene_update(ns, static=static, robots=robot_rows,
                                                   links=link_rows))
        assert got == want


@pytest.mark.parametrize("dtype", [np.int8, np.uint8, np.float32])
def test_grid(dtype):
    rng = np.random.default_rng(3)
    enc = ViewEncoder(0.1, SPAN)
    for shape, origin, ns in (((3, 4), (1.5, -2.0), 3_000_000_007), ((64, 96), (-3.2, 0.0), 0)):
        arr = (rng.random(shape) * 100).astype(dtype)
        want = fg.grid(arr, frame_id="robot_2/map", origin_xy=origin, cell_size=0.1,
                       stamp_ns=ns, field_name="layer")
        got = parsed(Grid, enc.grid(arr, frame_id="robot_2/map", origin_xy=origin, ns=ns,
                                    field_name="layer"))
        assert got == want
        back, o, cell, frame = grid_to_array(got)
        assert np.array_equal(back, arr) and (o, cell, frame) == (origin, 0.1, "robot_2/map")
    with pytest.raises(ValueError, match="grid needs"):
        enc.grid(np.zeros((2, 2)), frame_id="f", origin_xy=(0, 0), ns=0, field_name="x")


@given(stamps, st.text(max_size=40), st.sampled_from(["DEBUG", "INFO", "WARNING", "ERROR",
                                                      "fatal"]), st.sampled_from(["world", ""]))
@settings(max_examples=60, deadline=None)
def test_log(ns, text, level, name):
    want = fg.log(text, stamp_ns=ns, level=level, name=name)
    assert parsed(Log, ViewEncoder.log(text, ns, level=level, name=name)) == want


def test_an_unknown_log_level_is_refused():
    with pytest.raises(ValueError, match="unknown log level 'LOUD'"):
        ViewEncoder.log("x", 0, level="LOUD")


@pytest.mark.parametrize("cls", [FrameTransforms, Grid, LaserScan, Log, SceneUpdate])
def test_the_schemas_are_foxgloves(cls):
    """The channels' schemas (the SDK's) name the same messages, with the same fields, as
    the classes the reference builds: a reader decodes the encoder's bytes with either."""
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    schema = SCHEMAS[cls.__name__]
    assert (schema.name, schema.encoding) == (cls.DESCRIPTOR.full_name, "protobuf")
    files = {f.name: f for f in FileDescriptorSet.FromString(schema.data).file}
    declared = files[cls.DESCRIPTOR.file.name].message_type
    fields = {(f.name, f.number, f.type) for m in declared if m.name == cls.__name__
              for f in m.field}
    assert fields == {(f.name, f.number, f.type) for f in cls.DESCRIPTOR.fields}

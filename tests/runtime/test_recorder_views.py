"""The views a recorder builds, light or full (swarm/runlog/view_modes.py): the same run's
messages recorded in this process both ways. Light views hold full's grids at a robot's
keyframes and its final snapshot, τ as uint8 in 1/255 steps, in lz4 chunks; everything
else of the views, and the wire channels, are the same; a file opens with the plain `mcap`
reader either way."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from swarm.core.keys import Keys, Topics
from swarm.core.robot import KEYFRAME_EVERY
from swarm.runlog.inspection import inspect_log, report_text
from swarm.runlog.reader import open_run
from swarm.runlog.recording import Recorder, derive_views
from swarm.runlog.view_bytes import GRID_TYPES
from swarm.runlog.view_modes import CHUNK_COMPRESSION, LIGHT, ViewOptions, view_options
from swarm.runlog.views import grid_to_array, link_segments, tau_uint8
from swarm.runlog.writer import RunWriter
from tests.runtime.test_recorder import RUN, TICKS, S, wire_run

pytestmark = pytest.mark.unit

FULL = ViewOptions("full")
LAYERS = ("occupancy", "pheromone", "trace")


@pytest.fixture(scope="module")
def messages() -> list[tuple[str, bytes]]:
    return wire_run()


def record(path: Path, messages, views: ViewOptions | None) -> Path:
    mode = "none" if views is None else views.mode
    with RunWriter(path, views=views is not None, compression=CHUNK_COMPRESSION[mode]) as w:
        rec = Recorder(w, Keys(RUN), views=views)
        for key, payload in messages:
            rec.handle(key, payload)
        rec.finish()
    return path


def grids(path: Path, topic: str) -> dict[int, tuple[np.ndarray, int]]:
    """Log time -> (the grid's array, its field's numeric type)."""
    return {ns: (grid_to_array(m)[0], m.fields[0].type)
            for _, ns, m in open_run(path).iter_proto(topic)}


def snapshot_ticks(k: int) -> list[int]:
    return [t for t in range(TICKS) if (t + k) % S.log_every == 0 or t == TICKS - 1]


def ns_of(t: int) -> int:
    return int(round(t * S.dt * 1e9))


@pytest.fixture(scope="module")
def logs(messages, tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("views")
    return {"full": record(d / "full.mcap", messages, FULL),
            "light": record(d / "light.mcap", messages, LIGHT),
            "none": record(d / "none.mcap", messages, None)}


def test_tau_as_uint8_is_in_steps_of_1_over_255_with_0_unknown():
    tau = np.array([np.nan, 0.0, 1e-4, 1 / 255, 0.25, 0.5, 0.999, 1.0], dtype=np.float32)
    got = tau_uint8(tau)
    assert got.dtype == np.uint8
    assert got.tolist() == [0, 1, 1, 1, 64, 128, 255, 255]
    rng = np.random.default_rng(3)
    tau = rng.random((64, 64), dtype=np.float32)
    tau[tau < 0.1] = np.nan
    got = tau_uint8(tau)
    known = ~np.isnan(tau)
    assert (got[~known] == 0).all() and (got[known] >= 1).all()
    err = np.abs(got[known] / 255.0 - tau[known])
    assert err.max() <= 0.5 / 255 + 1e-6  # each known cell to the nearest step


def test_link_segments_are_the_links_between_robots_of_the_truth():
    from swarm.core.messages import RobotTruth, Truth

    rng = np.random.default_rng(8)
    for _ in range(200):
        ids = rng.integers(0, 12, rng.integers(0, 9)).tolist()  # repeats: the last counts
        robots = tuple(RobotTruth(int(k), *map(float, rng.normal(size=3)), True, 0, False)
                       for k in ids)
        links = tuple((int(i), int(j)) for i, j in rng.integers(0, 12, (rng.integers(0, 20), 2)))
        msg = Truth(t=1, robots=robots, starts=(), links=links)
        pos = {r.robot: (r.x, r.y) for r in robots}
        want = [(*pos[i], *pos[j]) for i, j in links if i in pos and j in pos]
        got = link_segments(msg)
        assert got.shape == (len(want), 4) and got.tolist() == [list(w) for w in want]


def test_the_grid_types_are_foxglove_s():
    from foxglove.messages import PackedElementFieldNumericType as T

    assert GRID_TYPES == {np.dtype(np.uint8): T.Uint8.value, np.dtype(np.int8): T.Int8.value,
                          np.dtype("<f4"): T.Float32.value}


def test_light_grids_are_full_s_at_each_keyframe_and_the_final_snapshot(logs):
    every = S.log_every * KEYFRAME_EVERY
    assert LIGHT.interval(S) == every and FULL.interval(S) is None
    for k in (0, 1):
        ticks = snapshot_ticks(k)
        # the first snapshot of each `every`-tick window (a keyframe), and the last
        due = sorted({min(t for t in ticks if t // every == w) for w in {t // every
                                                                         for t in ticks}}
                     | {TICKS - 1})
        for layer in LAYERS:
            full = grids(logs["full"], f"/robot_{k}/{layer}")
            light = grids(logs["light"], f"/robot_{k}/{layer}")
            assert sorted(full) == [ns_of(t) for t in ticks], layer
            assert sorted(light) == [ns_of(t) for t in due], layer
            for ns, (arr, kind) in light.items():
                want, want_kind = full[ns]
                if layer == "pheromone":
                    assert (want_kind, kind) == (GRID_TYPES[np.dtype("<f4")],
                                                 GRID_TYPES[np.dtype(np.uint8)])
                    assert np.array_equal(arr, tau_uint8(want))
                    assert (arr == 0).any() and (arr > 0).any()
                else:
                    assert kind == want_kind and np.array_equal(arr, want), (layer, ns)


def test_light_views_are_full_s_but_the_grids_and_their_explored_fractions(logs):
    full, light = open_run(logs["full"]), open_run(logs["light"])
    assert set(full.topics()) == set(light.topics())
    for topic in full.topics():
        if Topics.is_raw(topic):
            assert list(full.iter_raw(topic)) == list(light.iter_raw(topic)), topic
        elif not topic.endswith(("/occupancy", "/pheromone", "/trace", "/stats")):
            assert [(ns, m.SerializeToString()) for _, ns, m in full.iter_proto(topic)] == \
                [(ns, m.SerializeToString()) for _, ns, m in light.iter_proto(topic)], topic
    for k in (0, 1):
        want = dict(json_records(logs["full"], f"/robot_{k}/stats"))
        got = dict(json_records(logs["light"], f"/robot_{k}/stats"))
        # with each robot's grids, the same figure as full's at that snapshot
        assert sorted(got) == sorted(grids(logs["light"], f"/robot_{k}/trace"))
        assert all(got[ns] == want[ns] for ns in got), k
    assert full.metadata() == light.metadata()


def json_records(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with open(path, "rb") as f:
        return [(m.log_time, m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def test_each_mode_s_chunks_and_the_plain_mcap_reader(logs):
    """light and none: lz4 chunks, full: zstd; each file reads whole with the `mcap`
    package alone, the grids decoding with the schema the file holds."""
    from mcap_protobuf.decoder import DecoderFactory

    for mode, path in logs.items():
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            assert summary is not None
            assert {c.compression for c in summary.chunk_indexes} == {CHUNK_COMPRESSION[mode]}
            n = 0
            for _schema, channel, _m, decoded in reader.iter_decoded_messages(
                    topics=[f"/robot_{k}/{layer}" for k in (0, 1) for layer in LAYERS]):
                n += 1
                assert decoded.column_count > 0 and len(decoded.data) % decoded.row_stride == 0
                if channel.topic.endswith("/pheromone"):
                    want = "UINT8" if mode == "light" else "FLOAT32"
                    assert decoded.fields[0].type == decoded.fields[0].NumericType.Value(want)
            assert (n > 0) == (mode != "none"), mode
    assert CHUNK_COMPRESSION == {"light": "lz4", "full": "zstd", "none": "lz4"}


def test_a_run_cut_short_still_ends_with_each_robot_s_latest_map(messages, tmp_path):
    """No final snapshot (a run stopped at tick 40): `finish` writes the grids of each
    robot's latest snapshot, which are full's last ones."""
    cut = [(key, p) for key, p in messages if not _after(key, p, 40)]
    full = record(tmp_path / "full.mcap", cut, FULL)
    light = record(tmp_path / "light.mcap", cut, LIGHT)
    for k in (0, 1):
        for layer in LAYERS:
            f, li = grids(full, f"/robot_{k}/{layer}"), grids(light, f"/robot_{k}/{layer}")
            last = max(f)
            assert max(li) == last
            want = tau_uint8(f[last][0]) if layer == "pheromone" else f[last][0]
            assert np.array_equal(li[last][0], want), layer


def _after(key: str, payload: bytes, tick: int) -> bool:
    import msgpack

    t = msgpack.unpackb(payload, raw=False).get("t", 0) if "info" not in key else 0
    return isinstance(t, int) and t > tick


@pytest.mark.parametrize("every, want", [(10, 10), (3, S.log_every), (None, 50)])
def test_view_every_spaces_the_grids_never_below_log_every(messages, tmp_path, every, want):
    views = ViewOptions("light", every)
    assert views.interval(S) == want
    path = record(tmp_path / "light.mcap", messages, views)
    ticks = sorted(round(ns / (S.dt * 1e9)) for ns in grids(path, "/robot_0/occupancy"))
    windows = [t // want for t in ticks if t != TICKS - 1]
    assert windows == sorted(set(windows)), "one grid per window"
    assert len(windows) == math.ceil(TICKS / want) and ticks[-1] == TICKS - 1


def test_view_options_refuse_what_they_cannot_build():
    assert view_options("none") is None
    assert view_options("full", 20) == ViewOptions("full", 20)
    with pytest.raises(ValueError, match="views 'fancy'"):
        view_options("fancy")
    with pytest.raises(ValueError, match="view_every 0"):
        ViewOptions("light", 0)
    with pytest.raises(ValueError, match="light or full"):
        ViewOptions("none")


def test_derived_views_are_the_recorded_ones_in_either_mode(logs, tmp_path):
    """`swarm log views --views light|full` of the wire-only log gives the file the
    recorder writes live with those views."""
    for mode, views in (("light", LIGHT), ("full", FULL)):
        out = tmp_path / f"{mode}.mcap"
        derive_views(logs["none"], out, views)
        live = open_run(logs[mode])
        derived = open_run(out)
        assert derived.topics() == live.topics()
        assert [(t, ns, m.SerializeToString()) for t, ns, m in derived.iter_proto()] == \
            [(t, ns, m.SerializeToString()) for t, ns, m in live.iter_proto()]
        meta = derived.metadata("recorder")
        assert meta["views"] == mode and meta["view_every"] == views.interval(S)
        with open(out, "rb") as f:
            chunks = make_reader(f).get_summary().chunk_indexes
        assert {c.compression for c in chunks} == {CHUNK_COMPRESSION[mode]}
        said = report_text(inspect_log(derived))  # `swarm inspect` says which views
        assert ("views     light, a robot's grids every 50 ticks" if mode == "light" else
                "views     full, a robot's grids at each snapshot") in said

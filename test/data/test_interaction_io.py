"""Readers of the INTERACTION formats: layouts, validation errors, maps and projection."""
from __future__ import annotations

import numpy as np
import pytest
from recog_ros.common.errors import MapFileError, TrackFileError
from recog_ros.data.interaction import InteractionRoot, read_lanelet_map, read_track_csv
from recog_ros.data.interaction.projection import latlon_to_xy, xy_to_latlon
from scenes import toy_map, toy_tracks

HEADER = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad,length,width\n"


def test_v1x_root_loads_and_matches_generated_values(toy_root):
    root = InteractionRoot(toy_root)
    assert root.layout == "v1.x"
    assert root.scenarios() == ["toy_road"]
    (recording, tracks), = root.load("toy_road")
    assert recording.name == "toy_road/vehicle_tracks_000"
    expected = toy_tracks()
    assert len(tracks) == len(expected)
    for name in ("track_id", "frame_id", "timestamp_ms", "agent_type"):
        np.testing.assert_array_equal(getattr(tracks, name), getattr(expected, name))
    for name in ("x", "y", "vx", "vy", "psi", "length", "width"):
        np.testing.assert_allclose(getattr(tracks, name), getattr(expected, name), atol=1e-3)
    pedestrian = tracks.agent_type == 1
    assert np.isnan(tracks.psi[pedestrian]).all()
    assert tracks.label(np.flatnonzero(pedestrian)[0]) == "pedestrian/bicycle/P1"


def test_v12_root_splits_cases(toy_root_v12):
    root = InteractionRoot(toy_root_v12)
    assert root.layout == "v1.2"
    recordings = root.load("toy_road")
    assert [r.name for r, _ in recordings] == ["toy_road/train/case_1", "toy_road/train/case_2"]
    assert all((t.case_id == r.case_id).all() for r, t in recordings)


@pytest.mark.parametrize("body, line, column, fragment", [
    ("1,1,100,car,1.0,abc,0,0,0,4,2\n", 2, "y", "not a number"),
    ("1,1,100,car,1.0,2.0,0,0,0,4,2\n1,1,100,car,1.0,2.0,0,0,0,4,2\n", 3, "frame_id", "duplicate"),
    ("1,1,100,car,1.0,2.0,0,0,0,4,2\n1,2,200,car,1.0,2.0,0,0,0,4,2\n1,4,400,car,1,2,0,0,0,4,2\n",
     4, "frame_id", "frame gap"),
    ("1,1,100,truck,1.0,2.0,0,0,0,4,2\n", 2, "agent_type", "unknown agent_type"),
    ("1,1,100,car,1.0,2.0,0,0,,4,2\n", 2, "psi_rad", "not a number"),
    ("1,1,100,car,nan,2.0,0,0,0,4,2\n", 2, "x", "not a finite"),
    ("1,1.5,100,car,1,2.0,0,0,0,4,2\n", 2, "frame_id", "not an integer"),
    ("1,1,100,car,1.0,2.0,0,0,0,4\n", 2, None, "expected 11 fields"),
])
def test_track_errors_name_file_line_and_column(tmp_path, body, line, column, fragment):
    path = tmp_path / "vehicle_tracks_007.csv"
    path.write_text(HEADER + body)
    with pytest.raises(TrackFileError) as info:
        read_track_csv(path)
    error = info.value
    assert (error.path, error.line, error.column) == (str(path), line, column)
    assert fragment in str(error) and f"{path}:{line}" in str(error)


def test_wrong_header_is_named(tmp_path):
    path = tmp_path / "vehicle_tracks_000.csv"
    path.write_text(HEADER.replace("vx,vy", "vy,vx") + "1,1,100,car,1,2,0,0,0,4,2\n")
    with pytest.raises(TrackFileError, match="column 7 is 'vy', expected 'vx'") as info:
        read_track_csv(path)
    assert info.value.line == 1


def test_pedestrian_rows_may_leave_psi_and_size_empty(tmp_path):
    path = tmp_path / "vehicle_tracks_000.csv"
    path.write_text(HEADER + "P3,1,100,pedestrian/bicycle,1.0,2.0,0.5,0,,,\n")
    tracks = read_track_csv(path)
    assert tracks.track_id[0] == -3 and np.isnan(tracks.psi[0])
    assert tracks.headings[0] == 0.0  # velocity heading of (0.5, 0)


def test_projection_matches_utm31_reference():
    # UTM zone 31: the central meridian (3 deg E) lies at easting 500000 by definition, and
    # (0, 0) at easting 166021.4431 m; so x = 333978.557 m at (lat 0, lon 3).
    x, y = latlon_to_xy(0.0, 3.0)
    assert float(x) == pytest.approx(500000.0 - 166021.4431, abs=1e-3)
    assert float(y) == pytest.approx(0.0, abs=1e-6)
    x, y = latlon_to_xy(0.0, 0.0)
    assert abs(float(x)) < 1e-6 and abs(float(y)) < 1e-6
    # one millidegree of latitude near the equator is about 110.6 m (times the UTM scale factor)
    _, y = latlon_to_xy(0.001, 0.0)
    assert float(y) == pytest.approx(110.574 * 1.00097, rel=2e-4)
    lat, lon = xy_to_latlon(123.456, -78.9)
    back = latlon_to_xy(lat, lon)
    assert np.allclose(back, (123.456, -78.9), atol=1e-6)


def test_map_round_trip_keeps_geometry_and_types(toy_root):
    lanelet_map = read_lanelet_map(toy_root / "maps" / "toy_road.osm")
    original = toy_map()
    assert [(w.id, w.type, w.subtype) for w in lanelet_map.ways] == [
        (w.id, w.type, w.subtype) for w in original.ways]
    for read, written in zip(lanelet_map.ways, original.ways):
        np.testing.assert_allclose(read.points, written.points, atol=0.01)
    pairs = [(lanelet.id, lanelet.left, lanelet.right) for lanelet in lanelet_map.lanelets]
    assert pairs == [(2001, 1002, 1003), (2002, 1001, 1002)]


def test_map_accepts_local_xy_tags(tmp_path):
    path = tmp_path / "m.osm"
    path.write_text("""<?xml version='1.0'?><osm>
      <node id='1' lat='0' lon='0'><tag k='local_x' v='10.5'/><tag k='local_y' v='-2'/></node>
      <node id='2' lat='0' lon='0'><tag k='local_x' v='20.5'/><tag k='local_y' v='-2'/></node>
      <way id='5'><nd ref='1'/><nd ref='2'/><tag k='type' v='curbstone'/></way></osm>""")
    (way,) = read_lanelet_map(path).ways
    np.testing.assert_allclose(way.points, [[10.5, -2.0], [20.5, -2.0]])


@pytest.mark.parametrize("text, fragment", [
    ("<osm><node id='1' lat='x' lon='0'/></osm>", "numeric lat/lon"),
    ("<osm><node id='1' lat='0' lon='0'/><way id='3'><nd ref='9'/><nd ref='1'/></way></osm>",
     "unknown node"),
    ("<osm><node id='1' lat='0' lon='0'>", "not well-formed"),
    ("<map/>", "expected <osm>"),
])
def test_malformed_osm_is_named(tmp_path, text, fragment):
    path = tmp_path / "bad.osm"
    path.write_text(text)
    with pytest.raises(MapFileError, match=fragment) as info:
        read_lanelet_map(path)
    assert str(path) in str(info.value)

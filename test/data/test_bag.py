"""CSV -> bag -> read back, the bag's topics/types/QoS, and the mcap library's view of it."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from recog_ros.common.errors import BagError
from recog_ros.data.bag import bag_summary, read_bag, TOPIC_CLOCK, TOPIC_MAP, TOPIC_OBJECTS
from recog_ros.data.interaction import InteractionRoot, read_lanelet_map
from recog_ros.data.raster import MapRaster
from recog_ros.tools.cli import main as recog


@pytest.fixture
def toy_bag(toy_root, tmp_path):
    out = tmp_path / "bag"
    assert recog(["bag", "--root", str(toy_root), "--scenario", "toy_road", "--file", "0",
                  "--out", str(out)]) == 0
    return out


def test_bag_round_trip_reproduces_every_state(toy_root, toy_bag):
    (_, csv_tracks), = InteractionRoot(toy_root).load("toy_road")
    tracks, raster = read_bag(toy_bag)
    assert len(tracks) == len(csv_tracks)
    for name in ("track_id", "frame_id", "timestamp_ms", "agent_type"):
        np.testing.assert_array_equal(getattr(tracks, name), getattr(csv_tracks, name))
    for name in ("x", "y", "vx", "vy"):
        np.testing.assert_allclose(getattr(tracks, name), getattr(csv_tracks, name), atol=1e-9)
    yaw_error = (tracks.psi - csv_tracks.headings + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(yaw_error, 0.0, atol=1e-9)
    expected = MapRaster.from_lanelet_map(read_lanelet_map(toy_root / "maps" / "toy_road.osm"))
    np.testing.assert_array_equal(raster.image, expected.image)
    assert (raster.x_min, raster.y_max) == pytest.approx((expected.x_min, expected.y_max))


def test_bag_topics_types_and_qos(toy_bag):
    summary = bag_summary(toy_bag)
    topics = summary["topics"]
    assert topics[TOPIC_OBJECTS]["type"] == "nav_msgs/msg/Odometry"
    assert topics[TOPIC_MAP] == {"type": "nav_msgs/msg/OccupancyGrid", "count": 1,
                                 "durability": ["TRANSIENT_LOCAL"], "reliability": ["RELIABLE"]}
    assert topics[TOPIC_CLOCK]["type"] == "rosgraph_msgs/msg/Clock"
    assert topics[TOPIC_CLOCK]["count"] == 80  # one per frame
    assert summary["start_s"] == pytest.approx(0.1) and summary["end_s"] == pytest.approx(8.0)
    metadata = (toy_bag / "metadata.yaml").read_text()
    assert "storage_identifier: mcap" in metadata and "serialization_format: cdr" in metadata


def test_mcap_library_reads_the_bag(toy_bag):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap_file,) = toy_bag.glob("*.mcap")
    seen = {}
    with mcap_file.open("rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            seen.setdefault(channel.topic, []).append((schema.name, message.log_time, decoded))
    name, log_time, odometry = seen[TOPIC_OBJECTS][0]
    assert name == "nav_msgs/msg/Odometry"
    stamp_ns = odometry.header.stamp.sec * 10**9 + odometry.header.stamp.nanosec
    assert log_time == stamp_ns  # log times equal header stamps
    assert odometry.header.frame_id == "map" and odometry.child_frame_id.startswith("car/")
    assert seen[TOPIC_MAP][0][2].info.resolution == pytest.approx(0.25)


def test_time_window_and_v12_case(toy_root_v12, tmp_path, capsys):
    out = tmp_path / "case"
    assert recog(["bag", "--root", str(toy_root_v12), "--scenario", "toy_road", "--case", "2",
                  "--start", "1.0", "--duration", "2.0", "--out", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["start_s"] == pytest.approx(1.1) and printed["end_s"] == pytest.approx(3.0)
    tracks, _ = read_bag(out)
    assert tracks.timestamp_ms.min() == 1100 and tracks.timestamp_ms.max() == 3000


def test_corrupt_and_missing_bags_fail_clearly(toy_bag, tmp_path, capsys):
    with pytest.raises(BagError, match="bag not found"):
        read_bag(tmp_path / "nope")
    (mcap_file,) = toy_bag.glob("*.mcap")
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=str(toy_bag)):
        read_bag(toy_bag)
    # the CLI refuses to overwrite and exits non-zero with the path in the message
    assert recog(["bag", "--root", str(tmp_path), "--scenario", "x", "--file", "0",
                  "--out", str(toy_bag)]) == 2
    assert "not an INTERACTION root" in capsys.readouterr().err


def test_occupancy_grid_adapter_round_trip_and_validation(toy_root):
    from nav_msgs.msg import OccupancyGrid

    from msg_adapters import occupancy_grid_to_raster, raster_to_occupancy_grid
    from recog_ros.common.errors import RecogError

    raster = MapRaster.from_lanelet_map(read_lanelet_map(toy_root / "maps" / "toy_road.osm"))
    msg = raster_to_occupancy_grid(raster, 5 * 10**9)
    assert msg.info.width * msg.info.height == len(msg.data) and max(msg.data) == 100
    back = occupancy_grid_to_raster(msg)
    np.testing.assert_array_equal(back.image, raster.image)
    assert (back.x_min, back.y_max) == pytest.approx((raster.x_min, raster.y_max))
    bad = OccupancyGrid()
    bad.header.frame_id = "map"
    bad.info.width, bad.info.height, bad.info.resolution = 10, 10, 0.25
    bad.data = [0] * 99
    with pytest.raises(RecogError, match="width 10 x height 10 = 100 cells, data has 99"):
        occupancy_grid_to_raster(bad)
    bad.data = [0] * 100
    assert occupancy_grid_to_raster(bad).image.shape == (10, 10)
    with pytest.raises(RecogError, match="more than max_map_cells"):
        occupancy_grid_to_raster(bad, max_cells=99)
    bad.info.origin.position.x = math.nan
    with pytest.raises(RecogError, match="info.origin.position.x.*not finite"):
        occupancy_grid_to_raster(bad)
    bad.info.origin.position.x = 2e9
    with pytest.raises(RecogError, match="origin beyond"):
        occupancy_grid_to_raster(bad, max_abs_position_m=1e7)
    bad.info.origin.position.x, bad.header.frame_id = 0.0, "odom"
    with pytest.raises(RecogError, match="frame must be 'map'.*'odom'"):
        occupancy_grid_to_raster(bad)


def test_replay_of_a_truncated_bag_exits_non_zero_naming_the_bag(toy_bag, capsys, monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", "211")
    (mcap_file,) = toy_bag.glob("*.mcap")
    data = mcap_file.read_bytes()
    mcap_file.write_bytes(data[: len(data) * 2 // 3])
    assert recog(["replay", str(toy_bag), "--rate", "1000", "--wait", "0"]) == 2
    assert str(toy_bag) in capsys.readouterr().err
    assert recog(["replay", str(toy_bag.parent / "missing"), "--wait", "0"]) == 2
    assert "bag not found" in capsys.readouterr().err

"""The ~/predictions/modes cloud: its bytes, its layout, what a reader gets back."""
from __future__ import annotations

from msg_adapters.modes import cloud_to_modes, encode_modes_cdr, FIELDS, modes_to_cloud
import numpy as np
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2, PointField

S = 1_000_000_000


def _modes(rng, objects=4, k=3, points=6):
    modes = rng.normal(size=(objects, k, points, 2)) * 50 + 1000
    probabilities = rng.dirichlet(np.ones(k), objects)
    probabilities = -np.sort(-probabilities, axis=1)
    counts = np.full(objects, k)
    counts[1] = 1  # a fallback: one mode, probability 1
    probabilities[1] = [1.0] + [0.0] * (k - 1)
    return modes, probabilities, counts


def test_the_bytes_deserialize_to_the_message_the_object_form_builds(rng):
    modes, probabilities, counts = _modes(rng)
    raw = encode_modes_cdr(12 * S + 345, "map", modes, probabilities, counts)
    read = deserialize_message(raw, PointCloud2)
    built = modes_to_cloud(12 * S + 345, "map", modes, probabilities, counts)
    assert read.header == built.header and read.fields == built.fields
    assert (read.height, read.width, read.point_step, read.row_step, read.is_bigendian,
            read.is_dense) == (built.height, built.width, built.point_step, built.row_step,
                               built.is_bigendian, built.is_dense)
    assert bytes(read.data) == bytes(built.data)
    assert read.header.stamp.sec == 12 and read.header.stamp.nanosec == 345


def test_every_mode_point_and_probability_is_in_a_typed_field(rng):
    modes, probabilities, counts = _modes(rng)
    read = deserialize_message(encode_modes_cdr(S, "map", modes, probabilities, counts),
                               PointCloud2)
    types = {f.name: f.datatype for f in read.fields}
    assert types == {"x": PointField.FLOAT32, "y": PointField.FLOAT32, "z": PointField.FLOAT32,
                     "probability": PointField.FLOAT32, "object": PointField.UINT32,
                     "mode": PointField.UINT32, "step": PointField.UINT32}
    points = cloud_to_modes(read)
    assert read.width == len(points) == (counts.sum()) * modes.shape[2]
    for i in range(len(modes)):
        mine = points[points["object"] == i]
        assert sorted(set(mine["mode"].tolist())) == list(range(counts[i]))
        for k in range(counts[i]):
            mode = mine[mine["mode"] == k]
            assert mode["step"].tolist() == list(range(modes.shape[2]))
            np.testing.assert_allclose(mode["x"], modes[i, k, :, 0], rtol=1e-6)
            np.testing.assert_allclose(mode["y"], modes[i, k, :, 1], rtol=1e-6)
            assert np.allclose(mode["probability"], probabilities[i, k])
            assert (mode["z"] == 0).all()
    assert len(FIELDS) == 7


def test_an_update_without_objects_is_an_empty_cloud():
    read = deserialize_message(encode_modes_cdr(S, "map", np.zeros((0, 1, 51, 2)),
                                                np.zeros((0, 1)), np.zeros(0, np.int64)),
                               PointCloud2)
    assert read.width == 0 and len(read.data) == 0 and read.header.frame_id == "map"


def test_bounds_keep_the_likeliest_modes_over_the_floor_and_every_nth_point(rng):
    from msg_adapters.modes import bound_modes, encode_bounded_modes_cdr
    modes = rng.normal(size=(3, 6, 51, 2))
    probabilities = np.array([[0.5, 0.2, 0.1, 0.08, 0.07, 0.05],
                              [0.96, 0.01, 0.01, 0.01, 0.005, 0.005],   # one mode over the floor
                              [1.0, 0, 0, 0, 0, 0]])
    counts = np.array([6, 6, 1])                                        # object 2: a fallback
    kept, kept_p, kept_counts, steps = bound_modes(modes, probabilities, counts, 4, 0.09, 5)
    assert kept_counts.tolist() == [3, 1, 1]
    assert steps.tolist() == list(range(0, 51, 5))
    assert kept.shape == (3, 4, 11, 2)
    np.testing.assert_array_equal(kept[0, 2], modes[0, 2, ::5])
    np.testing.assert_array_equal(kept_p[0, :3], probabilities[0, :3])  # not renormalised
    _, _, _, odd = bound_modes(modes, probabilities, counts, 6, 0.0, 7)
    assert odd.tolist() == [0, 7, 14, 21, 28, 35, 42, 49, 50]  # the last point always
    # a floor above every mode still sends the most likely one
    assert bound_modes(modes, probabilities, counts, 6, 1.0, 1)[2].tolist() == [1, 1, 1]
    points = cloud_to_modes(deserialize_message(encode_bounded_modes_cdr(
        S, "map", modes, probabilities, counts, 4, 0.09, 5), PointCloud2))
    assert len(points) == (3 + 1 + 1) * 11
    assert sorted(set(points["step"].tolist())) == list(range(0, 51, 5))
    first = points[(points["object"] == 0) & (points["mode"] == 1)]
    np.testing.assert_allclose(first["x"], modes[0, 1, ::5, 0].astype(np.float32))


def test_an_update_of_50_vehicles_stays_within_the_sizes_docs_interface_states(rng):
    """At the shipped defaults at most 92 KB (50 x 6 x 11 points of 28 bytes), unbounded 428 KB."""
    from msg_adapters.modes import bound_modes
    from recog_ros.predictor.parameters import BY_NAME
    defaults = (6, 0.05, 5)  # modes_max, modes_probability_floor, modes_point_stride: stated here
    assert tuple(BY_NAME[name].default for name in (
        "modes_max", "modes_probability_floor", "modes_point_stride")) == defaults
    modes = rng.normal(size=(50, 6, 50, 2)) * 50 + 1000
    probabilities = np.full((50, 6), 1 / 6)  # every mode over the floor: the largest message
    counts = np.full(50, 6)
    for bounds, limit in ((defaults, 92_400), ((6, 0.0, 1), 428_000)):
        raw = encode_modes_cdr(S, "map", *bound_modes(modes, probabilities, counts, *bounds))
        points = 50 * 6 * (11 if bounds == defaults else 50)
        assert points * 28 <= len(raw) <= limit + 1_000, (bounds, len(raw))  # + the header

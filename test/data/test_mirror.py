"""``recog mirror``: the left-hand-traffic copy of a root."""
from __future__ import annotations

import numpy as np
from recog_ros.data.interaction import InteractionRoot, read_lanelet_map
from recog_ros.data.interaction.mirror import mirror_root
from recog_ros.learning.samples import build_recording_samples
from recog_ros.tools.cli import main as recog


def test_mirroring_twice_gives_the_root_back(toy_root, tmp_path):
    mirror_root(toy_root, tmp_path / "left")
    mirror_root(tmp_path / "left", tmp_path / "back")
    (_, original), = InteractionRoot(toy_root).load("toy_road")
    (_, left), = InteractionRoot(tmp_path / "left").load("toy_road")
    (_, back), = InteractionRoot(tmp_path / "back").load("toy_road")
    assert not np.allclose(left.x, original.x)
    for name in ("x", "y", "vx", "vy"):
        np.testing.assert_allclose(getattr(back, name), getattr(original, name), atol=2e-3)
    turn = np.angle(np.exp(1j * (back.psi - original.psi)))  # NaN where the dataset has none
    np.testing.assert_allclose(turn, 0.0 * original.psi, atol=2e-3)
    maps = [read_lanelet_map(root / "maps" / "toy_road.osm")
            for root in (toy_root, tmp_path / "left", tmp_path / "back")]
    for way, back_way in zip(maps[0].ways, maps[2].ways):
        np.testing.assert_allclose(back_way.points, way.points, atol=1e-3)
    # a lanelet keeps its driving direction, so its bounds trade sides
    assert [(lane.left, lane.right) for lane in maps[1].lanelets] == \
        [(lane.right, lane.left) for lane in maps[0].lanelets]


def test_a_mirrored_sample_is_the_sample_reflected_in_its_heading(toy_root, tmp_path):
    """In the target's own frame, a reflection of the world flips the lateral axis only."""
    mirror_root(toy_root, tmp_path / "left")
    (_, original), = InteractionRoot(toy_root).load("toy_road")
    (_, left), = InteractionRoot(tmp_path / "left").load("toy_road")
    base = build_recording_samples(original, th=10, tf=20, stride_frames=10)
    mirrored = build_recording_samples(left, th=10, tf=20, stride_frames=10)
    flip = np.array([1.0, -1.0, 1.0, -1.0, -1.0])  # x, y, vx, vy, heading
    np.testing.assert_allclose(mirrored["target_hist"], base["target_hist"] * flip, atol=5e-3)
    np.testing.assert_allclose(mirrored["future"], base["future"] * flip[:2], atol=5e-3)
    np.testing.assert_allclose(mirrored["neighbour_hist"], base["neighbour_hist"] * flip,
                               atol=5e-3)


def test_mirror_refuses_its_own_source_as_the_output(toy_root, capsys):
    assert recog(["mirror", "--root", str(toy_root), "--out", str(toy_root)]) == 2
    assert "must not be the source root" in capsys.readouterr().err

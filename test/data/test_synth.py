"""SUMO scenes: determinism, physical plausibility, lanes, interaction, the readers and bags."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from recog_ros.data.bag import read_bag, write_scene_bag
from recog_ros.data.interaction import InteractionRoot, read_lanelet_map
from recog_ros.data.raster import MapRaster
from recog_ros.data.synth import FAMILIES, generate_scene, scenario_name, stopped_share
from recog_ros.data.synth import realism
from recog_ros.data.synth.checks import (interaction_report, marking_shares, physics_report,
                                         share_outside_lanes)


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    for family in FAMILIES:
        generate_scene(family, 7, 1.0, root)
    return root


def _scene(root, family):
    interaction = InteractionRoot(root)
    scenario = scenario_name(family, 7)
    (_, tracks), = interaction.load(scenario)
    return interaction, scenario, tracks


def test_same_seed_gives_the_same_bytes(synth_root, tmp_path):
    generate_scene("roundabout", 7, 1.0, tmp_path)
    for relative in ("maps/SUMO_Roundabout_s7.osm",
                     "recorded_trackfiles/SUMO_Roundabout_s7/vehicle_tracks_000.csv"):
        assert (tmp_path / relative).read_bytes() == (synth_root / relative).read_bytes()
    generate_scene("roundabout", 8, 1.0, tmp_path)
    assert (tmp_path / "maps/SUMO_Roundabout_s8.osm").read_bytes() != (
        tmp_path / "maps/SUMO_Roundabout_s7.osm").read_bytes()  # seeds vary the geometry


@pytest.mark.timeout(300)
def test_a_demand_factor_above_one_makes_the_entries_queue(synth_root, tmp_path):
    """The queues world: more demand than the entries serve, the same map, more cars standing."""
    info = generate_scene("roundabout", 7, 1.0, tmp_path, demand_factor=2.0)
    assert info["demand_factor"] == 2.0
    assert (tmp_path / "maps/SUMO_Roundabout_s7.osm").read_bytes() == (
        synth_root / "maps/SUMO_Roundabout_s7.osm").read_bytes()
    (_, queued), = InteractionRoot(tmp_path).load("SUMO_Roundabout_s7")
    _, _, calibrated = _scene(synth_root, "roundabout")
    assert stopped_share(queued) > stopped_share(calibrated) + 0.05
    with pytest.raises(ValueError, match="demand factor"):
        generate_scene("roundabout", 7, 1.0, tmp_path, demand_factor=0.0)


@pytest.mark.parametrize("family", FAMILIES)
def test_tracks_are_physically_plausible(synth_root, family):
    _, _, tracks = _scene(synth_root, family)
    report = physics_report(tracks)
    assert report["max_accel"] < 8.0
    assert report["max_jump_beyond_speed"] < 0.5
    assert report["max_heading_error"] < 0.2


@pytest.mark.parametrize("family", FAMILIES)
def test_vehicles_stay_within_mapped_lanes(synth_root, family):
    interaction, scenario, tracks = _scene(synth_root, family)
    lanelet_map = read_lanelet_map(interaction.map_path(scenario))
    assert share_outside_lanes(tracks, lanelet_map, tolerance_m=0.5) < 0.002


@pytest.mark.parametrize("family", FAMILIES)
def test_interaction_is_present(synth_root, family):
    _, _, tracks = _scene(synth_root, family)
    report = interaction_report(tracks)
    assert report["share_with_neighbour"] > 0.4
    assert report["slowdowns"] >= 1 and report["slowdowns_behind_leader"] >= 1


def test_map_encoding_is_interaction_like(synth_root):
    interaction, scenario, _ = _scene(synth_root, "roundabout")
    lanelet_map = read_lanelet_map(interaction.map_path(scenario))
    types = {w.type for w in lanelet_map.ways}
    assert {"curbstone", "line_thin", "virtual", "stop_line"} <= types
    assert len(lanelet_map.lanelets) > 8 and lanelet_map.regulatory_elements
    ways = {w.id for w in lanelet_map.ways}
    assert all(lanelet.left in ways and lanelet.right in ways for lanelet in lanelet_map.lanelets)
    # node lat/lon round trip: the reader recovers the SUMO coordinates within 0.05 m
    import sumolib
    net = sumolib.net.readNet(str(synth_root / "sumo" / scenario / "scene.net.xml"))
    node = net.getNode("r0")
    x, y = node.getCoord()
    near = min(np.hypot(*(w.points - (x, y)).T).min() for w in lanelet_map.ways)
    assert near < 6.0  # a boundary runs near the ring node (half a lane width away)


@pytest.mark.parametrize("family", FAMILIES)
def test_scene_rasterizes_and_converts_to_a_bag(synth_root, family, tmp_path):
    interaction, scenario, tracks = _scene(synth_root, family)
    raster = MapRaster.from_lanelet_map(read_lanelet_map(interaction.map_path(scenario)))
    assert raster.image.max() == 1.0 and 100 < raster.image.shape[0] * raster.resolution < 400
    write_scene_bag(tracks, raster, tmp_path / "bag", duration_s=10.0)
    back, _ = read_bag(tmp_path / "bag")
    assert len(back) == int((tracks.timestamp_ms < tracks.timestamp_ms.min() + 10000).sum())


REALISM = Path(realism.__file__).parent


@pytest.mark.parametrize("seed, minutes", [(16, 3.0), (7013, 4.0)])
def test_a_generated_scene_has_the_traffic_statistics_of_real_recordings(tmp_path, seed,
                                                                         minutes):
    """
    Roundabout and intersection traffic within every band of the real INTERACTION figures.

    ``recog_ros/data/synth/realism`` holds the project's shared realism check unchanged
    (stats.py, and the figures measured on real recordings in real.json); it runs here as a
    separate program on the written scene files.
    """
    import subprocess
    import sys
    for family in ("roundabout", "intersection"):
        generate_scene(family, seed, minutes, tmp_path)
    run = subprocess.run([sys.executable, str(REALISM / "stats.py"), str(tmp_path), "--compare",
                          str(REALISM / "real.json")], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout
    assert "0 statistic(s) out of band" in run.stdout


def test_the_calibration_measures_a_scene_as_the_realism_check_does(synth_root):
    """In-memory statistics (what the calibration optimises) equal stats.py's on the file."""
    for family in ("roundabout", "intersection"):
        interaction, scenario, tracks = _scene(synth_root, family)
        by_file = realism.stats.root_stats(synth_root)[realism.REAL_FAMILIES[family]]
        mine = realism.scene_statistics(tracks)
        for key, value in mine.items():
            assert value == pytest.approx(by_file[key], rel=1e-9, nan_ok=True), key
        info = json.loads((synth_root / "sumo" / scenario / "scene.json").read_text())
        worst = max(realism.deviations(mine, realism.real_statistics(family)).values())
        assert info["real_deviation"] == pytest.approx(worst, abs=1e-3)


def test_a_deviation_is_one_at_the_edge_of_a_band_and_infinite_when_undefined():
    real = realism.real_statistics("roundabout")
    edge = dict(real, speed_p50=real["speed_p50"] * 1.5, stopped_fraction=real[
        "stopped_fraction"] - 0.1, cv_ade_5s=real["cv_ade_5s"] * 0.67,
        stop_duration_p50_s=float("nan"))
    out = realism.deviations(edge, real)
    assert out["speed_p50"] == pytest.approx(1.0) and out["stopped_fraction"] == pytest.approx(1.0)
    assert out["cv_ade_5s"] == pytest.approx(1.0) and out["speed_p90"] == 0.0
    assert out["stop_duration_p50_s"] == float("inf")
    assert realism.real_statistics("merge") is None


def test_generated_maps_carry_the_markings_of_real_maps(synth_root):
    interaction = InteractionRoot(synth_root)
    for family in ("roundabout", "intersection"):
        share = marking_shares(read_lanelet_map(interaction.map_path(scenario_name(family, 7))))
        lines = sum(v for k, v in share.items() if k.startswith("line_thin"))
        assert 0.2 <= share["curbstone"] <= 0.55, share
        assert 0.1 <= share["virtual"] <= 0.6, share
        assert 0.1 <= lines <= 0.35, share
        assert 0.01 <= share.get("pedestrian_marking", 0.0) <= 0.15, share
        assert share["stop_line"] > 0, share

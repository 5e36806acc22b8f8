"""Route coverage: whether a model's modes take the exit the target took."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
from recog_ros.data.interaction.lanelet_map import Lanelet, LaneletMap, MapWay
from recog_ros.learning.routes import coverage, RoadMap


def _junction_map() -> LaneletMap:
    """Road A (x < 0) into a junction (x 0-4), exits B straight on (+x) and C left (+y)."""
    ways = [MapWay(1, "line_thin", "solid", np.array([[-40.0, 2], [0, 2]])),
            MapWay(2, "curbstone", "high", np.array([[-40.0, -2], [0, -2]])),
            # two connections through the junction: straight on (to B) and left (to C)
            MapWay(3, "virtual", "", np.array([[0.0, 2], [4, 2]])),
            MapWay(4, "virtual", "", np.array([[0.0, -2], [4, -2]])),
            MapWay(15, "virtual", "", np.array([[0.0, 2], [0, 6]])),
            MapWay(16, "virtual", "", np.array([[0.0, -2], [4, -2], [4, 6]])),
            MapWay(5, "line_thin", "solid", np.array([[4.0, 2], [40, 2]])),
            MapWay(6, "curbstone", "high", np.array([[4.0, -2], [40, -2]])),
            MapWay(7, "line_thin", "solid", np.array([[0.0, 6], [0, 40]])),
            MapWay(8, "curbstone", "high", np.array([[4.0, 6], [4, 40]])),
            # a second lane left of exit B, same direction: the same road
            MapWay(9, "curbstone", "high", np.array([[4.0, 6], [40, 6]]))]
    lanelets = [Lanelet(10, 1, 2), Lanelet(11, 3, 4), Lanelet(12, 5, 6), Lanelet(13, 7, 8),
                Lanelet(14, 9, 5), Lanelet(17, 15, 16)]
    return LaneletMap("test", ways, lanelets)


def _path(*corners, steps=50) -> np.ndarray:
    """Points evenly spaced along the polyline through ``corners`` (local frame)."""
    corners = np.asarray(corners, float)
    along = np.r_[0, np.cumsum(np.linalg.norm(np.diff(corners, axis=0), axis=1))]
    at = np.linspace(0, along[-1], steps + 1)[1:]
    return np.stack([np.interp(at, along, corners[:, k]) for k in range(2)], -1)


def test_a_mode_takes_the_exit_only_when_it_reaches_the_road_the_target_left_on():
    roads = {0: RoadMap(_junction_map())}
    turn_left = _path((0, 0), (12, 0), (12, 25))           # from (-10, 0): into exit C
    straight_on = _path((0, 0), (45, 0))                   # exit B
    slow_left = _path((0, 0), (12, 0), (12, 12))           # exit C, slower
    other_lane = _path((0, 0), (14, 0), (20, 4), (40, 4))  # exit B's left lane
    samples = SimpleNamespace(
        tf=50, scenarios=["SUMO_Intersection_s0"], scenario_index=np.zeros(3, int),
        pose=np.array([[-10.0, 0, 0]] * 3),
        future=np.stack([turn_left, straight_on, straight_on]))
    modes = np.stack([np.stack([straight_on, slow_left]),   # the left turn is the second mode
                      np.stack([straight_on, slow_left]),
                      np.stack([slow_left, other_lane])])   # exit B, one lane over
    scored = coverage(modes, samples, roads)
    assert scored["junctions"] == {"targets": 3, "route_coverage": 1.0, "top_share": 1 / 3,
                                   "reached_share": 1.0}
    assert scored["Intersection"] == scored["junctions"]
    assert scored["Roundabout"] == {"targets": 0, "route_coverage": None, "top_share": None,
                                    "reached_share": None}
    only_straight = coverage(modes[:, :1], samples, roads)["junctions"]
    assert only_straight["route_coverage"] == 1 / 3  # the top modes: only target 1


def test_a_slow_mode_on_the_turning_lane_takes_the_exit_one_where_turns_overlap_does_not():
    roads = {0: RoadMap(_junction_map())}
    samples = SimpleNamespace(
        tf=50, scenarios=["SUMO_Roundabout_s0"], scenario_index=np.zeros(2, int),
        pose=np.array([[-10.0, 0, 0]] * 2),
        future=np.stack([_path((0, 0), (12, 0), (12, 25))] * 2))
    modes = np.stack([_path((0, 0), (12, 0), (12, 4.5))[None],   # in the left turn only
                      _path((0, 0), (12, 0))[None]])             # where both connections are
    scored = coverage(modes, samples, roads)["junctions"]
    assert scored["targets"] == 2 and scored["route_coverage"] == 0.5
    assert scored["reached_share"] == 0.0  # neither is on exit C's road by the horizon


def test_a_target_that_passes_no_junction_is_not_counted():
    roads = {0: RoadMap(_junction_map())}
    samples = SimpleNamespace(tf=50, scenarios=["SUMO_Intersection_s0"],
                              scenario_index=np.zeros(1, int), pose=np.array([[-35.0, 0, 0]]),
                              future=_path((0, 0), (20, 0))[None])
    assert coverage(samples.future[:, None], samples, roads)["junctions"]["targets"] == 0


def test_a_target_already_inside_the_junction_is_not_counted():
    roads = {0: RoadMap(_junction_map())}
    samples = SimpleNamespace(tf=50, scenarios=["SUMO_Intersection_s0"],
                              scenario_index=np.zeros(1, int), pose=np.array([[2.0, 4.5, 1.57]]),
                              future=_path((0, 0), (20, 0))[None])
    assert coverage(samples.future[:, None], samples, roads)["junctions"]["targets"] == 0


def test_recog_eval_tables_route_coverage_by_junction_kind():
    from recog_ros.learning.evaluate import write_tables
    roads = {0: RoadMap(_junction_map())}
    turn_left, straight_on = _path((0, 0), (12, 0), (12, 25)), _path((0, 0), (45, 0))
    samples = SimpleNamespace(
        tf=50, scenarios=["SUMO_Intersection_s0"], scenario_index=np.zeros(2, int),
        pose=np.array([[-10.0, 0, 0]] * 2), future=np.stack([turn_left, straight_on]))
    routes = coverage(np.stack([straight_on, straight_on])[:, None], samples, roads)
    one_path = {"K": 1, "n": 2, "minADE": 1.0, "minFDE": 2.0, "miss_rate": 0.5,
                "brier_minFDE": 2.0, "top_ADE": 1.0, "top_FDE": 2.0}
    markdown = write_tables([{"method": "GH", "scenario": "ALL", "n": 2, "ADE": 1.0, "FDE": 2.0,
                              "benchmark": {"5s": one_path}, "routes": routes}], None, None)
    table = markdown[markdown.index("| method | route coverage"):].strip().splitlines()
    assert len({line.count("|") for line in table}) == 1  # every row as wide as the header
    assert table[2] == "| GH | 0.500 (2) | 0.500 (2) | - (0) | 0.500 | 0.500 | 0.500 (2) |"

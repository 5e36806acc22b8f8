"""
A SUMO network as a Lanelet2 map in the INTERACTION encoding.

Every lane (junction-internal ones included) becomes a ``lanelet`` with left/right boundary
ways offset half a lane width from SUMO's centre line. Outer borders are ``curbstone`` (or
``road_border`` on the highway), lane separators ``line_thin`` dashed, the centre line between
opposite directions ``line_thin`` solid, junction-internal boundaries ``virtual``; the junction
outline away from lane mouths is ``curbstone``; lanes whose links yield get a ``stop_line``.
"""
from __future__ import annotations

import numpy as np

from ..interaction.lanelet_map import Lanelet, LaneletMap, MapWay

YIELDING_LINK_STATES = {"m", "s", "w", "Z"}  # minor, stop, all-way stop, zipper
CROSSING_SETBACK_M = 1.5   # from the lane's end at the junction to the crossing's near edge
CROSSING_WIDTH_M = 3.0
PARKING_WIDTH_M = 2.8


def offset_polyline(points: np.ndarray, distance: float) -> np.ndarray:
    """Shift a polyline sideways, to the left for positive distance (vertex normals averaged)."""
    direction = np.diff(points, axis=0)
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
    segment_normals = np.stack([-direction[:, 1], direction[:, 0]], 1)
    normals = np.empty_like(points)
    normals[0], normals[-1] = segment_normals[0], segment_normals[-1]
    mean = segment_normals[:-1] + segment_normals[1:]
    mean /= np.maximum(np.linalg.norm(mean, axis=1, keepdims=True), 1e-9)
    # keep the offset distance on both segments at a bend (miter), bounded for sharp corners
    cos_half = np.clip(np.sum(mean * segment_normals[1:], axis=1, keepdims=True), 0.5, 1.0)
    normals[1:-1] = mean / cos_half
    return points + distance * normals


def net_to_lanelet_map(net_file, outer_type: str = "curbstone", crossings=(),
                       double_centre_line: bool = False, parking=()) -> LaneletMap:
    """
    Lanelets and line ways of a SUMO network, with the markings real INTERACTION maps carry.

    ``crossings`` names the entry edges that get a pedestrian crossing (two ``pedestrian_marking``
    lines across the whole road, a few metres before the junction); ``double_centre_line`` draws
    the line between opposite directions as ``solid_solid``; ``parking`` (lane id, start,
    end) adds a kerb-side parking lanelet beside that stretch of the lane, where SUMO puts the cars
    parked there.
    """
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=True)
    ways: list[MapWay] = []
    lanelets: list[Lanelet] = []
    rules: dict[int, dict[str, str]] = {}
    next_id = [10000]

    def new_way(way_type: str, subtype: str, points) -> int:
        next_id[0] += 1
        ways.append(MapWay(next_id[0], way_type, subtype, np.asarray(points, np.float64)))
        return next_id[0]

    mouths = []  # (point, half width) of every lane end at a junction
    for edge in net.getEdges(withInternal=True):
        internal = edge.getFunction() == "internal"
        lanes = sorted(edge.getLanes(), key=lambda lane: lane.getIndex())
        if internal:
            for lane in lanes:
                shape = np.asarray(lane.getShape())
                if len(shape) < 2:
                    continue
                half = lane.getWidth() / 2
                right = new_way("virtual", "", offset_polyline(shape, -half))
                left = new_way("virtual", "", offset_polyline(shape, half))
                next_id[0] += 1
                lanelets.append(Lanelet(next_id[0], left, right))
            continue
        opposite = any(e.getToNode() == edge.getFromNode() for e in edge.getToNode().getOutgoing())
        boundary = None
        for lane in lanes:
            shape = np.asarray(lane.getShape())
            half = lane.getWidth() / 2
            mouths.append((shape[0], half))
            mouths.append((shape[-1], half))
            if boundary is None:
                boundary = new_way(outer_type, "high" if outer_type == "curbstone" else "",
                                   offset_polyline(shape, -half))
            right = boundary
            top = lane.getIndex() == len(lanes) - 1
            left_type, left_subtype = ("line_thin", "dashed")
            if top:
                centre = "solid_solid" if double_centre_line else "solid"
                left_type, left_subtype = (("line_thin", centre) if opposite
                                           else (outer_type,
                                                 "high" if outer_type == "curbstone" else ""))
            boundary = new_way(left_type, left_subtype, offset_polyline(shape, half))
            next_id[0] += 1
            lanelet = Lanelet(next_id[0], boundary, right)
            states = {c.getState() for c in lane.getOutgoing()}
            if states & YIELDING_LINK_STATES:
                end, before = shape[-1], shape[-2]
                direction = (end - before) / max(np.linalg.norm(end - before), 1e-9)
                normal = np.array([-direction[1], direction[0]])
                stop = new_way("stop_line", "", [end - normal * half, end + normal * half])
                next_id[0] += 1
                rules[next_id[0]] = {"type": "regulatory_element", "subtype": "right_of_way",
                                     "ref_line": str(stop)}
                lanelet.regulatory_elements.append(next_id[0])
            lanelets.append(lanelet)

    for edge_id in crossings:
        lanes = sorted(net.getEdge(edge_id).getLanes(), key=lambda lane: lane.getIndex())
        shape = np.asarray(lanes[0].getShape())
        half = lanes[0].getWidth() / 2
        width = sum(lane.getWidth() for lane in lanes)
        reverse = [e for e in net.getEdge(edge_id).getToNode().getOutgoing()
                   if e.getToNode() == net.getEdge(edge_id).getFromNode()]
        if reverse:
            width += sum(lane.getWidth() for lane in reverse[0].getLanes())
        end, before = shape[-1], shape[-2]
        direction = (end - before) / max(np.linalg.norm(end - before), 1e-9)
        normal = np.array([-direction[1], direction[0]])
        for back in (CROSSING_SETBACK_M, CROSSING_SETBACK_M + CROSSING_WIDTH_M):
            centre = end - direction * back
            new_way("pedestrian_marking", "", [centre - normal * half,
                                               centre + normal * (width - half)])
    for lane_id, start, end in parking:
        lane = net.getLane(lane_id)
        shape = np.asarray(lane.getShape())
        along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape, axis=0), axis=1))])
        stretch = np.stack([np.interp(np.linspace(start, end, 8), along, shape[:, k])
                            for k in range(2)], 1)
        half = lane.getWidth() / 2
        inner = new_way("virtual", "", offset_polyline(stretch, -half))
        outer = new_way(outer_type, "high" if outer_type == "curbstone" else "",
                        offset_polyline(stretch, -half - PARKING_WIDTH_M))
        next_id[0] += 1
        lanelets.append(Lanelet(next_id[0], inner, outer, subtype="parking"))
    for node in net.getNodes():
        outline = np.asarray(node.getShape())
        if len(outline) < 3:
            continue
        outline = np.vstack([outline, outline[:1]])
        for piece in _outline_away_from_mouths(outline, mouths):
            new_way("curbstone", "high", piece)
    return LaneletMap(str(net_file), ways, lanelets, rules)


def _outline_away_from_mouths(outline: np.ndarray, mouths, spacing: float = 0.5):
    """Split a closed junction outline into runs farther than a lane half-width from lane ends."""
    dense = [outline[0]]
    for a, b in zip(outline[:-1], outline[1:]):
        steps = max(int(np.ceil(np.linalg.norm(b - a) / spacing)), 1)
        dense.extend(a + (b - a) * (k / steps) for k in range(1, steps + 1))
    dense = np.asarray(dense)
    if not mouths:
        return [dense]
    centres = np.asarray([m[0] for m in mouths])
    halves = np.asarray([m[1] for m in mouths])
    distance = np.linalg.norm(dense[:, None, :] - centres[None], axis=2)
    free = ~(distance < halves[None] + 0.3).any(axis=1)
    pieces, run = [], []
    for point, ok in zip(dense, free):
        if ok:
            run.append(point)
        elif run:
            pieces.append(run)
            run = []
    if run:
        pieces.append(run)
    return [np.asarray(p) for p in pieces if len(p) >= 3]

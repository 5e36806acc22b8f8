"""
Whether a model's modes take the route the target took: the exit it leaves a junction on.

A planner at a junction needs the turn it fears among the modes, not five speeds of the likeliest
one. This scores that on the lanelet map of each scenario. Lanelets whose two boundaries are
both ``virtual`` are junction-internal (the INTERACTION encoding, and ``recog synth``'s); the
others are joined into roads, lanelets side by side in one direction (one's left boundary the
other's right), so that a mode one lane over on the same exit still takes that exit.

A target counts when it is on a road now and its true future passes a junction-internal lanelet
and then reaches another road: that road is its realized exit (a target already inside the
junction is not counted: every path from there is on its turn). A mode takes the exit
when any of its points lies on that road, or inside the junction on lanelets that lead only
onto it: a mode on the right turn but slower than the target, still in the junction at the
horizon, takes it; one where the turns' lanelets still overlap has not chosen yet.
``route_coverage`` is the share of the counted targets for which at least one mode does;
``top_share`` the same for the most likely mode; ``reached_share`` the stricter share where a
mode reaches the exit road within the horizon.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

#: every how many future steps a path is looked up on the map (the lanelets are metres long)
POINT_STRIDE = 5
OFF_MAP, INTERNAL = -1, -2
SHARES = ("route_coverage", "top_share", "reached_share")
PROBE_M = 0.5  # how far past a junction-internal lanelet's end the road it leads onto is read
#: the scenes whose routes branch (INTERACTION's and ``recog synth``'s scenario names): the
#: headline; merges are counted in ``all``, where every route joins one road
JUNCTION_SCENES = ("Intersection", "Roundabout")


class RoadMap:
    """
    The lanelet polygons of one map, as roads and junction-internal lanelets.

    Each junction-internal lanelet knows the road it leads onto: the road under a point just past
    its end.
    """

    def __init__(self, lanelet_map):
        from matplotlib.path import Path as Polygon
        ways = {w.id: w for w in lanelet_map.ways}
        lanelets = [ll for ll in lanelet_map.lanelets
                    if ll.subtype != "parking" and ll.left in ways and ll.right in ways]
        parent = {ll.id: ll.id for ll in lanelets}

        def root(i):
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        internal = {ll.id for ll in lanelets
                    if ways[ll.left].type == "virtual" and ways[ll.right].type == "virtual"}
        by_right = {}
        for ll in lanelets:
            if ll.id not in internal:
                by_right.setdefault(ll.right, []).append(ll.id)
        for ll in lanelets:  # the lanelet left of ll in the same direction has ll's left as right
            for other in by_right.get(ll.left, []) if ll.id not in internal else []:
                parent[root(other)] = root(ll.id)
        self.roads, self.internal, pending = [], [], []  # (polygon, box, road / exit)
        for ll in lanelets:
            outline = np.concatenate([ways[ll.left].points, ways[ll.right].points[::-1]])
            box = (*outline.min(0), *outline.max(0))
            if ll.id in internal:
                pending.append((Polygon(outline), box, ways[ll.left].points,
                                ways[ll.right].points))
            else:
                self.roads.append((Polygon(outline), box, root(ll.id)))
        self.internal = [(polygon, box, self._leads_to(left, right))  # the roads are read
                         for polygon, box, left, right in pending]

    def _leads_to(self, left: np.ndarray, right: np.ndarray) -> int:
        """Find the road just past the end of a junction-internal lanelet (``OFF_MAP`` if none)."""
        end = (left[-1] + right[-1]) / 2
        before = (left[-2] + right[-2]) / 2 if len(left) > 1 and len(right) > 1 else end
        direction = end - before
        direction /= max(float(np.linalg.norm(direction)), 1e-9)
        return int(self.label(end + PROBE_M * direction)[0])

    @staticmethod
    def _inside(entries, flat: np.ndarray):
        """Yield (rows of ``flat`` inside, value) for each (polygon, box, value) of ``entries``."""
        for polygon, (x0, y0, x1, y1), value in entries:
            near = np.flatnonzero((flat[:, 0] >= x0) & (flat[:, 0] <= x1) & (flat[:, 1] >= y0)
                                  & (flat[:, 1] <= y1))
            if near.size:
                yield near[polygon.contains_points(flat[near])], value

    def label(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        (..., 2) map points -> (road id, ``INTERNAL`` or ``OFF_MAP``; the exit it commits to).

        A point in junction-internal lanelets that all lead onto one road commits to that road
        (a mode slower than the truth, still in the junction, on the lane that turns there);
        where the lanelets of several turns overlap, it commits to none (``OFF_MAP``).
        """
        flat = points.reshape(-1, 2)
        road = np.full(len(flat), OFF_MAP, np.int64)
        for rows, value in self._inside(self.roads, flat):
            road[rows] = value
        commit = np.full(len(flat), OFF_MAP, np.int64)
        conflict = np.zeros(len(flat), bool)
        for rows, leads_to in self._inside(self.internal, flat):
            road[rows[road[rows] == OFF_MAP]] = INTERNAL
            conflict[rows] |= (commit[rows] != OFF_MAP) & (commit[rows] != leads_to)
            commit[rows] = leads_to
        commit[conflict | (road >= 0)] = OFF_MAP
        shape = points.shape[:-1]
        return road.reshape(shape), commit.reshape(shape)


def to_map(local: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(N, ..., 2) points in each target's frame -> map frame, ``pose`` (N, 3) x, y, heading."""
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    shape = (len(pose),) + (1,) * (local.ndim - 2)
    c, s = c.reshape(shape), s.reshape(shape)
    return np.stack([c * local[..., 0] - s * local[..., 1] + pose[:, 0].reshape(shape),
                     s * local[..., 0] + c * local[..., 1] + pose[:, 1].reshape(shape)], -1)


def realized_exits(labels: np.ndarray, start: np.ndarray) -> np.ndarray:
    """
    (N,) the road each true future leaves a junction on, or ``OFF_MAP`` where it does not.

    ``labels`` (N, T) of the future's points, ``start`` (N,) the road the target is on now.
    """
    t = labels.shape[1]
    inside = labels == INTERNAL
    last_inside = np.where(inside.any(1), t - 1 - np.argmax(inside[:, ::-1], axis=1), -1)
    after = (np.arange(t)[None] > last_inside[:, None]) & (labels >= 0)
    first_after = np.argmax(after, axis=1)
    exits = np.where(after.any(1) & (last_inside >= 0),
                     labels[np.arange(len(labels)), first_after], OFF_MAP)
    # a target already inside the junction has chosen its turn: any path from there takes it
    return np.where((exits == start) | (start < 0), OFF_MAP, exits)


def coverage(modes: np.ndarray, samples, roads: dict[int, RoadMap]) -> dict:
    """
    Route coverage of (N, K, Tf, 2) modes (most likely first) on the samples' scenarios.

    ``roads`` maps a scenario index to its :class:`RoadMap`; scenarios without one are left out.
    Per scenario, over all, over the ``JUNCTION_SCENES`` (``junctions``: the headline) and over
    each of them (the key is the word: ``Intersection``, ``Roundabout``), where the misses lie.
    """
    per_scenario = {}
    steps = np.arange(POINT_STRIDE - 1, samples.tf, POINT_STRIDE)
    for s, road_map in roads.items():
        pick = np.flatnonzero(samples.scenario_index == s)
        if not pick.size:
            continue
        pose = samples.pose[pick]
        truth = road_map.label(to_map(samples.future[pick][:, steps], pose))[0]
        start = road_map.label(pose[:, :2])[0]
        exits = realized_exits(truth, start)
        counted = exits != OFF_MAP
        on_road, commits = road_map.label(to_map(modes[pick][:, :, steps], pose))  # (n, K, T)
        reaches = (on_road == exits[:, None, None]).any(-1)[counted]
        takes = (reaches | (commits == exits[:, None, None]).any(-1)[counted])
        covered, top = takes.any(1), takes[:, 0]
        per_scenario[samples.scenarios[s]] = {
            "targets": int(counted.sum()),
            "route_coverage": float(covered.mean()) if covered.size else None,
            "top_share": float(top.mean()) if top.size else None,
            "reached_share": float(reaches.any(1).mean()) if top.size else None}
    out = {"per_scenario": per_scenario}
    kinds = {word: [n for n in per_scenario if word in n] for word in JUNCTION_SCENES}
    for name, chosen in (("all", per_scenario),
                         ("junctions", [n for n in per_scenario
                                        if any(n in names for names in kinds.values())]),
                         *kinds.items()):
        counted = [per_scenario[n] for n in chosen if per_scenario[n]["targets"]]
        total = sum(c["targets"] for c in counted)
        out[name] = {"targets": total,
                     **{key: (sum(c[key] * c["targets"] for c in counted) / total
                              if total else None) for key in SHARES}}
    return out


def road_maps(samples) -> dict[int, RoadMap]:
    """Read the road map of each of the samples' scenarios whose map is under the cache's root."""
    from ..data.interaction.lanelet_map import read_lanelet_map
    from ..common.errors import RecogError
    root = samples.meta.get("root")
    out = {}
    for s, scenario in enumerate(samples.scenarios):
        path = Path(root or "") / "maps" / f"{scenario}.osm"
        if root and path.is_file():
            try:
                out[s] = RoadMap(read_lanelet_map(path))
            except RecogError:
                continue
    return out

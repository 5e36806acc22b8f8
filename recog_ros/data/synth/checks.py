"""Plausibility and interaction measures of a generated scene (the synth tests use them)."""
from __future__ import annotations

from matplotlib.path import Path as PolygonPath
import numpy as np
from scipy.spatial import cKDTree

from ..interaction.lanelet_map import LaneletMap
from ..interaction.tracks import Tracks
from ...common.frames import STEP_S


def _per_track(tracks: Tracks):
    starts = np.flatnonzero(np.r_[True, np.diff(tracks.track_id) != 0])
    return zip(starts, np.r_[starts[1:], len(tracks)])


def physics_report(tracks: Tracks, dt: float = STEP_S) -> dict[str, float]:
    """Worst acceleration, position jump beyond speed*dt, and psi/velocity-heading mismatch."""
    worst_accel = worst_jump = worst_heading = 0.0
    for lo, hi in _per_track(tracks):
        vx, vy, x, y = tracks.vx[lo:hi], tracks.vy[lo:hi], tracks.x[lo:hi], tracks.y[lo:hi]
        if hi - lo > 1:
            accel = np.hypot(np.diff(vx), np.diff(vy)) / dt
            worst_accel = max(worst_accel, float(accel.max()))
            speed = np.hypot(vx, vy)
            step = np.hypot(np.diff(x), np.diff(y)) - np.maximum(speed[1:], speed[:-1]) * dt
            worst_jump = max(worst_jump, float(step.max()))
        speed = np.hypot(vx, vy)
        fast = speed > 2.0
        if fast.any():
            mismatch = np.abs((tracks.psi[lo:hi][fast] - np.arctan2(vy[fast], vx[fast]) + np.pi)
                              % (2 * np.pi) - np.pi)
            worst_heading = max(worst_heading, float(mismatch.max()))
    return {"max_accel": worst_accel, "max_jump_beyond_speed": worst_jump,
            "max_heading_error": worst_heading}


def share_outside_lanes(tracks: Tracks, lanelet_map: LaneletMap,
                        tolerance_m: float = 0.5) -> float:
    """Fraction of track points not inside any lanelet polygon (grown by tolerance_m)."""
    ways = {w.id: w.points for w in lanelet_map.ways}
    points = np.stack([tracks.x, tracks.y], 1)
    inside = np.zeros(len(points), bool)
    for lanelet in lanelet_map.lanelets:
        polygon = np.vstack([ways[lanelet.left], ways[lanelet.right][::-1]])
        lo, hi = polygon.min(0) - tolerance_m, polygon.max(0) + tolerance_m
        candidates = ~inside & (points >= lo).all(1) & (points <= hi).all(1)
        if candidates.any():
            path = PolygonPath(polygon)
            hit = (path.contains_points(points[candidates], radius=tolerance_m)
                   | path.contains_points(points[candidates], radius=-tolerance_m))
            inside[np.flatnonzero(candidates)[hit]] = True
    return float(1.0 - inside.mean())


def interaction_report(tracks: Tracks, radius: float = 20.0) -> dict[str, float]:
    """Share of states with a neighbour within radius, and counts of yielding/following events."""
    with_neighbour = 0
    frames = np.unique(tracks.frame_id)
    for frame in frames:
        rows = np.flatnonzero(tracks.frame_id == frame)
        if rows.size < 2:
            continue
        tree = cKDTree(np.stack([tracks.x[rows], tracks.y[rows]], 1))
        counts = np.asarray([len(n) for n in tree.query_ball_point(tree.data, radius)])
        with_neighbour += int((counts > 1).sum())
    slowdowns = following = 0
    for lo, hi in _per_track(tracks):
        speed = np.hypot(tracks.vx[lo:hi], tracks.vy[lo:hi])
        if hi - lo < 30:
            continue
        # a slow-down: speed falls by 3 m/s or more within 3 s, then the vehicle goes on
        for k in range(0, hi - lo - 30, 10):
            low = speed[k:k + 30].min()
            if speed[k] - low >= 3.0 and speed[k + 30:].max(initial=0) > low + 1.0:
                slowdowns += 1
                middle = lo + k + 15
                frame, x, y = tracks.frame_id[middle], tracks.x[middle], tracks.y[middle]
                heading = np.arctan2(tracks.vy[lo + k], tracks.vx[lo + k])
                others = np.flatnonzero((tracks.frame_id == frame)
                                        & (tracks.track_id != tracks.track_id[lo]))
                ahead = ((tracks.x[others] - x) * np.cos(heading)
                         + (tracks.y[others] - y) * np.sin(heading))
                near = np.hypot(tracks.x[others] - x, tracks.y[others] - y) < radius
                following += int(((ahead > 0) & near).any())
                break
    return {"share_with_neighbour": with_neighbour / max(len(tracks), 1),
            "tracks": int(np.unique(tracks.track_id).size),
            "slowdowns": slowdowns, "slowdowns_behind_leader": following}


def marking_shares(lanelet_map: LaneletMap) -> dict[str, float]:
    """Share of the map's line length per way type (``line_thin`` split by solid / dashed)."""
    length: dict[str, float] = {}
    for way in lanelet_map.ways:
        key = way.type + (f"/{way.subtype}" if way.type == "line_thin" and way.subtype else "")
        run = float(np.linalg.norm(np.diff(way.points, axis=0), axis=1).sum())
        length[key] = length.get(key, 0.0) + run
    total = sum(length.values()) or 1.0
    return {key: value / total for key, value in sorted(length.items())}


def main(argv=None) -> int:
    """``python -m recog_ros.data.synth.checks ROOT``: the marking shares of every map."""
    import sys
    from pathlib import Path
    from ..interaction import read_lanelet_map
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m recog_ros.data.synth.checks ROOT", file=sys.stderr)
        return 2
    for path in sorted(Path(args[0], "maps").glob("*.osm")):
        shares = marking_shares(read_lanelet_map(path))
        print(path.stem, " ".join(f"{k}={v:.2f}" for k, v in shares.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

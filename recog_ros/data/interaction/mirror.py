"""
``recog mirror``: an INTERACTION root as it would be recorded where traffic keeps left.

Every map and every track is reflected in the vertical line through the middle of the
scenario's map (x' = 2 c - x): a right-hand roundabout becomes a left-hand one that turns the
other way, an unprotected left turn becomes a right turn across traffic. Speeds and headings are
reflected with the positions (vx' = -vx, psi' = pi - psi); a lanelet's left and right bounds swap,
since its driving direction is kept. The result is a world the packaged model never saw, made
from scenes whose realism is already checked: the statistics of ``realism/stats.py`` do not
change under a reflection. It reads and writes both layouts, and a user's own recordings too.
"""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from .lanelet_map import Lanelet, LaneletMap, MapWay, read_lanelet_map, write_lanelet_map
from .layout import InteractionRoot
from .tracks import read_track_csv, Tracks, write_track_csv
from ...common.errors import InputFileError


def mirror_axis(lanelet_map: LaneletMap) -> float:
    """Return the x of the reflection: the middle of the map's extent (coordinates stay near)."""
    x_min, _, x_max, _ = lanelet_map.bounds()
    return round(0.5 * (x_min + x_max), 3)


def mirror_map(lanelet_map: LaneletMap, axis_x: float) -> LaneletMap:
    ways = []
    for way in lanelet_map.ways:
        points = way.points.copy()
        points[:, 0] = 2.0 * axis_x - points[:, 0]
        ways.append(MapWay(way.id, way.type, way.subtype, points))
    lanelets = [Lanelet(lane.id, lane.right, lane.left, lane.subtype,
                        list(lane.regulatory_elements)) for lane in lanelet_map.lanelets]
    return LaneletMap(lanelet_map.source, ways, lanelets, dict(lanelet_map.regulatory_elements))


def mirror_tracks(tracks: Tracks, axis_x: float, source: str) -> Tracks:
    psi = np.where(np.isfinite(tracks.psi), np.angle(np.exp(1j * (np.pi - tracks.psi))),
                   tracks.psi)
    return replace(tracks, source=source, x=2.0 * axis_x - tracks.x, vx=-tracks.vx, psi=psi)


def mirror_root(source: str | Path, out: str | Path,
                scenarios: list[str] | None = None) -> list[dict]:
    """Write the mirrored copy of ``source`` (or of the named scenarios) under ``out``."""
    root = InteractionRoot(source)
    out = Path(out)
    if out.resolve() == root.root.resolve():
        raise InputFileError(out, "the mirrored root must not be the source root")
    names = scenarios or root.scenarios()
    written = []
    for scenario in names:
        lanelet_map = read_lanelet_map(root.map_path(scenario))
        axis = mirror_axis(lanelet_map)
        write_lanelet_map(mirror_map(lanelet_map, axis), out / "maps" / f"{scenario}.osm")
        files = 0
        for path, _ in root.track_files(scenario):
            relative = path.relative_to(root.root)
            mirrored = mirror_tracks(read_track_csv(path), axis, str(out / relative))
            write_track_csv(mirrored, mirrored.source, with_case_id=root.layout == "v1.2")
            files += 1
        written.append({"scenario": scenario, "axis_x": axis, "track_files": files})
    return written

"""
``recog synth``: INTERACTION-format scenes made with the SUMO traffic simulator.

The real dataset cannot be redistributed, so bags, tests and the packaged model use these.
One call writes ``ROOT/maps/<scenario>.osm`` and
``ROOT/recorded_trackfiles/<scenario>/vehicle_tracks_000.csv`` (v1.x layout) plus the SUMO
inputs under ``ROOT/sumo/<scenario>/`` so a scene can be inspected or re-run.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .lanelets import net_to_lanelet_map
from .networks import BUILDERS, FAMILIES, FAMILY_NAMES
from .simulate import build_network, fcd_to_tracks, read_fcd, run_sumo, WARMUP_S, write_demand
from ..interaction.lanelet_map import write_lanelet_map
from ..interaction.tracks import write_track_csv


def scenario_name(family: str, seed: int) -> str:
    return f"SUMO_{FAMILY_NAMES[family]}_s{seed}"


def generate_scene(family: str, seed: int, minutes: float, root: str | Path) -> dict:
    """Simulate one scene; deterministic for a given (family, seed, minutes, SUMO version)."""
    if family not in BUILDERS:
        raise ValueError(f"unknown family {family!r}, expected one of {FAMILIES}")
    root = Path(root)
    scenario = scenario_name(family, seed)
    rng = np.random.default_rng([seed, FAMILIES.index(family)])
    net = BUILDERS[family](rng)
    workdir = root / "sumo" / scenario
    net_file = build_network(net, workdir)
    seconds = WARMUP_S + minutes * 60.0
    demand_rng = np.random.default_rng([seed, FAMILIES.index(family), 1])
    vehicles = write_demand(net, demand_rng, seconds, workdir / "demand.rou.xml")
    fcd = run_sumo(net_file, workdir / "demand.rou.xml", seed, seconds, workdir)
    vtypes = _read_vtypes(workdir / "demand.rou.xml")
    tracks = fcd_to_tracks(read_fcd(fcd), vtypes, WARMUP_S,
                           str(root / "recorded_trackfiles" / scenario / "vehicle_tracks_000.csv"))
    fcd.unlink()  # large and derivable: rerun SUMO from the kept inputs
    lanelet_map = net_to_lanelet_map(net_file, "road_border" if family == "merge" else "curbstone")
    write_lanelet_map(lanelet_map, root / "maps" / f"{scenario}.osm")
    write_track_csv(tracks, tracks.source)
    info = {"scenario": scenario, "family": family, "seed": seed, "minutes": minutes,
            "geometry": net.description, "vehicles_inserted": vehicles,
            "tracks": int(np.unique(tracks.track_id).size), "rows": len(tracks)}
    (workdir / "scene.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def _read_vtypes(routes: Path) -> list[dict]:
    import xml.etree.ElementTree as ET
    return [dict(e.attrib) for e in ET.parse(routes).getroot().iter("vType")]


__all__ = ["FAMILIES", "generate_scene", "scenario_name"]

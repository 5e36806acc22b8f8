"""
``recog synth``: INTERACTION-format scenes made with the SUMO traffic simulator.

The real dataset cannot be redistributed, so bags, tests and the packaged model use these.
One call writes ``ROOT/maps/<scenario>.osm`` and
``ROOT/recorded_trackfiles/<scenario>/vehicle_tracks_000.csv`` (v1.x layout) plus the SUMO
inputs under ``ROOT/sumo/<scenario>/`` so a scene can be inspected or re-run.
"""
from __future__ import annotations

from dataclasses import replace
import json
from pathlib import Path

import numpy as np

from .lanelets import net_to_lanelet_map
from .networks import BUILDERS, DriverRanges, FAMILIES, FAMILY_NAMES
from .realism import deviations, real_statistics, scene_statistics
from .simulate import (build_network, fcd_to_tracks, read_fcd, run_sumo, WARMUP_S, write_demand,
                       write_parking)
from ..interaction.lanelet_map import write_lanelet_map
from ..interaction.tracks import write_track_csv
from ...common.frames import NEIGHBOUR_RADIUS_M


# position error of one detection (m, one standard deviation); see docs/scenes.md
DETECTOR_NOISE_M = 0.015
DETECTOR_DRIFT_M = 0.08
# demand calibration: bisection bounds on the demand scale, rounds, accepted distance to target
CALIBRATION_SCALES = (0.3, 3.0)
CALIBRATION_ROUNDS = 6
CALIBRATION_TOLERANCE = 0.1  # relative
# calibration against the real recordings' statistics: accept a scene whose worst statistic is
# within this share of its band; otherwise try these (demand factor, driver assertiveness) pairs
REAL_ACCEPT = 0.8
REAL_CANDIDATES = ((1.0, 1.4), (1.0, 0.7), (0.8, 1.0), (1.25, 1.0), (0.8, 1.4), (1.25, 0.7),
                   (0.67, 1.0), (1.5, 1.0), (0.67, 1.4), (1.5, 0.7))
REAL_REFINE_ROUNDS = 2  # then steps of REAL_STEP in either knob around the best run
REAL_STEP = 1.15
REAL_SPEED_FACTORS = (0.9, 1.1, 0.8)  # tried last, only while a statistic is still out of band


def scenario_name(family: str, seed: int) -> str:
    return f"SUMO_{FAMILY_NAMES[family]}_s{seed}"


def generate_scene(family: str, seed: int, minutes: float, root: str | Path,
                   demand_factor: float = 1.0) -> dict:
    """
    Simulate one scene; deterministic for a given (family, seed, minutes, SUMO version).

    ``demand_factor`` multiplies the calibrated demand: above 1 the entries take more than
    they can serve, and queues stop and go there (a site where learning may not help).
    """
    if not demand_factor > 0:
        raise ValueError(f"demand factor {demand_factor} must be positive")
    if family not in BUILDERS:
        raise ValueError(f"unknown family {family!r}, expected one of {FAMILIES}")
    root = Path(root)
    scenario = scenario_name(family, seed)
    rng = np.random.default_rng([seed, FAMILIES.index(family)])
    net = BUILDERS[family](rng)
    workdir = root / "sumo" / scenario
    net_file = build_network(net, workdir)
    parking_file = workdir / "parking.add.xml"
    spots = write_parking(net, net_file, parking_file)
    seconds = WARMUP_S + minutes * 60.0
    source = str(root / "recorded_trackfiles" / scenario / "vehicle_tracks_000.csv")

    def demand(scale: float, drivers: DriverRanges) -> int:
        demand_rng = np.random.default_rng([seed, FAMILIES.index(family), 1])
        return write_demand(replace(net, drivers=drivers), demand_rng, seconds,
                            workdir / "demand.rou.xml", scale)

    def simulate(scale: float, drivers: DriverRanges = net.drivers):
        vehicles = demand(scale, drivers)
        fcd = run_sumo(net_file, workdir / "demand.rou.xml", seed, seconds, workdir,
                       parking_file)
        tracks = fcd_to_tracks(read_fcd(fcd), _read_vtypes(workdir / "demand.rou.xml"),
                               WARMUP_S, source, noise_m=DETECTOR_NOISE_M,
                               drift_m=DETECTOR_DRIFT_M,
                               rng=np.random.default_rng([seed, FAMILIES.index(family), 2]))
        fcd.unlink()  # large and derivable: rerun SUMO from the kept inputs
        return vehicles, tracks

    scale, drivers, (vehicles, tracks) = 1.0, net.drivers, simulate(1.0)
    deviation = None
    if net.calibration is not None:
        name, low, high = net.calibration
        target = np.random.default_rng([seed, FAMILIES.index(family), 3]).uniform(low, high)
        scale, vehicles, tracks = _calibrate(simulate, CALIBRATED[name], target, vehicles,
                                             tracks)
        real = real_statistics(family)
        if real is not None:
            scale, drivers, vehicles, tracks, deviation = _calibrate_to_real(
                simulate, real, scale, net.drivers, vehicles, tracks)
    if demand_factor != 1.0:
        scale *= demand_factor
        vehicles, tracks = simulate(scale, drivers)
    elif net.calibration is not None:
        demand(scale, drivers)  # the kept SUMO inputs are those of the scene written
    lanelet_map = net_to_lanelet_map(net_file, "road_border" if family == "merge" else "curbstone",
                                     net.crossings, net.double_centre_line, spots)
    write_lanelet_map(lanelet_map, root / "maps" / f"{scenario}.osm")
    write_track_csv(tracks, tracks.source)
    info = {"scenario": scenario, "family": family, "seed": seed, "minutes": minutes,
            "geometry": net.description, "demand_scale": round(scale, 3),
            "demand_factor": demand_factor,
            "drivers": drivers.description, "real_deviation": deviation,
            "vehicles_inserted": vehicles,
            "tracks": int(np.unique(tracks.track_id).size), "rows": len(tracks)}
    (workdir / "scene.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def stopped_share(tracks) -> float:
    """Share of track rows standing (below 0.5 m/s), the quantity the demand is calibrated to."""
    return float(np.mean(np.hypot(tracks.vx, tracks.vy) < 0.5)) if len(tracks) else 0.0


def neighbours_mean(tracks) -> float:
    """Mean count of other vehicles within 20 m, sampled once a second (density)."""
    counts = []
    sampled = tracks.frame_id % 10 == 0
    frames, xs, ys = tracks.frame_id[sampled], tracks.x[sampled], tracks.y[sampled]
    for frame in np.unique(frames):
        here = frames == frame
        points = np.stack([xs[here], ys[here]], 1)
        distance = np.linalg.norm(points[:, None] - points[None], axis=2)
        counts.append((distance < NEIGHBOUR_RADIUS_M).sum(1) - 1)
    return float(np.concatenate(counts).mean()) if counts else 0.0


CALIBRATED = {"stopped_share": stopped_share, "neighbours": neighbours_mean}


def _calibrate(simulate, measure, target: float, vehicles: int, tracks,
               rounds: int = CALIBRATION_ROUNDS):
    """
    Scale the demand until ``measure(tracks)`` (rising with demand) is near ``target``.

    Queueing and density depend on demand against a capacity that every drawn geometry sets
    differently (lanes, radius, arms, speeds, control), so a fixed demand range gives
    free-flowing scenes for some seeds and gridlock for others. Traffic engineers calibrate
    demand to observed queueing or counts; this does the same by bisection on a log scale,
    keeping the closest run.
    """
    low, high, scale = CALIBRATION_SCALES[0], CALIBRATION_SCALES[1], 1.0
    value = measure(tracks)
    best = (abs(value - target) / target, 1.0, vehicles, tracks)
    for _ in range(rounds):
        if abs(value - target) / target < CALIBRATION_TOLERANCE:
            break
        low, high = (scale, high) if value < target else (low, scale)
        scale = float(np.sqrt(low * high))
        vehicles, tracks = simulate(scale)
        value = measure(tracks)
        best = min(best, (abs(value - target) / target, scale, vehicles, tracks),
                   key=lambda entry: entry[0])
    return best[1], best[2], best[3]


def _calibrate_to_real(simulate, real: dict, scale: float, drivers: DriverRanges,
                       vehicles: int, tracks):
    """
    Calibrate a scene against the traffic statistics of real recordings of its family.

    The demand calibration sets one quantity; stop durations, how many stopped cars move off
    within 5 s, speeds and density then still depend on how assertive the drawn drivers are at
    that geometry. Like a traffic model calibrated to field data, this tries demand factors and
    driver assertiveness levels around the first calibration (``REAL_CANDIDATES``), then a
    pattern search around the best of them, and keeps the run whose worst statistic is nearest
    the real figure, in units of the band the realism check allows (``realism.deviations``); it
    stops at the first run within ``REAL_ACCEPT`` of every band. While a statistic is still out
    of band after that, the drivers' mean speed factor is the last knob.
    Returns (scale, drivers, vehicles, tracks, worst deviation).
    """
    def with_speed(level: float, speed: float) -> DriverRanges:
        chosen = drivers.assertive(level)
        return chosen if speed == 1.0 else replace(chosen, speed_factor_mean=speed)

    def worst(candidate) -> float:
        return max(deviations(scene_statistics(candidate), real).values())

    best = (worst(tracks), (1.0, 1.0, 1.0), vehicles, tracks)
    tried = {best[1]}

    def run(factor: float, level: float, speed: float = 1.0, accept: float = REAL_ACCEPT):
        nonlocal best
        key = (round(factor, 3), round(level, 3), speed)
        if best[0] <= accept or key in tried:
            return
        tried.add(key)
        run_vehicles, run_tracks = simulate(scale * factor, with_speed(level, speed))
        deviation = worst(run_tracks)
        if deviation < best[0]:
            best = (deviation, (factor, level, speed), run_vehicles, run_tracks)

    for factor, level in REAL_CANDIDATES:
        run(factor, level)
    for _ in range(REAL_REFINE_ROUNDS):
        factor, level, _ = best[1]
        for f, a in ((factor * REAL_STEP, level), (factor / REAL_STEP, level),
                     (factor, level * REAL_STEP), (factor, level / REAL_STEP)):
            run(f, a)
    factor, level, _ = best[1]
    for speed in REAL_SPEED_FACTORS:  # only while a statistic is still out of band
        run(factor, level, speed, accept=1.0)
    deviation, (factor, level, speed), vehicles, tracks = best
    return scale * factor, with_speed(level, speed), vehicles, tracks, round(float(deviation), 3)


def _read_vtypes(routes: Path) -> list[dict]:
    import xml.etree.ElementTree as ET
    return [dict(e.attrib) for e in ET.parse(routes).getroot().iter("vType")]


__all__ = ["FAMILIES", "generate_scene", "scenario_name"]

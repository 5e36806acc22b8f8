"""
Run SUMO on a generated network and export its vehicles as INTERACTION tracks.

Demand: Poisson arrivals per entry edge, each vehicle with its own vType (speed factor,
accel/decel, tau, imperfection sigma, length, width) drawn from the seed. 0.1 s steps, smooth
lane changes (``--lanechange.duration``). Export: SUMO's front-bumper position and compass angle
become centre position and psi (rad, counter-clockwise from +x); positions are lightly smoothed
(as the dataset's own tracks are filtered), vx/vy are their derivatives; a teleport or any jump
splits the track so no track jumps.
"""
from __future__ import annotations

import math
from pathlib import Path
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np

from .networks import DriverRanges, PlainNetwork
from ..interaction.tracks import CAR, Tracks, tracks_from_arrays
from ...common.errors import RecogError
from ...common.frames import STEP_S

WARMUP_S = 60.0
# odd; tracks lose SMOOTH_FRAMES // 2 frames at each end, where the filter is short
SMOOTH_FRAMES = 7
MIN_TRACK_FRAMES = 10
DRIFT_TIME_S = 0.6


def sumo_binary(name: str) -> str:
    """Find a SUMO program in the eclipse-sumo wheel (or on PATH)."""
    candidates = [Path(sys.prefix) / "bin" / name]
    try:
        import sumo
        candidates.append(Path(sumo.SUMO_HOME) / "bin" / name)
    except ImportError:
        pass
    for candidate in candidates:
        if candidate.is_file():
            return str(candidate)
    found = shutil.which(name)
    if not found:
        raise RecogError(f"SUMO program '{name}' not found: install eclipse-sumo "
                         "(requirements.txt)")
    return found


def _run(args: list[str], where: Path) -> None:
    result = subprocess.run(args, cwd=where, capture_output=True, text=True)
    if result.returncode != 0:
        raise RecogError(f"{Path(args[0]).name} failed in {where} (exit {result.returncode}):\n"
                         f"{result.stderr.strip()[-2000:]}")


def build_network(net: PlainNetwork, workdir: Path) -> Path:
    workdir.mkdir(parents=True, exist_ok=True)
    net.write(workdir / "plain.nod.xml", workdir / "plain.edg.xml", workdir / "plain.con.xml")
    out = workdir / "scene.net.xml"
    _run([sumo_binary("netconvert"), "--node-files", "plain.nod.xml", "--edge-files",
          "plain.edg.xml", "--connection-files", "plain.con.xml", "--output-file", out.name,
          "--offset.disable-normalization", "true", "--no-turnarounds", "true",
          "--junctions.corner-detail", "8", "--junctions.limit-turn-speed", "3.0",
          *(net.netconvert_options or ["--default.junctions.radius", "9"]), "--no-warnings",
          "true"], workdir)
    return out


def vehicle_types(rng: np.random.Generator, count: int, driver: "DriverRanges") -> list[dict]:
    """
    One vType per vehicle, so that every driver has parameters of their own.

    Car following is the family's model (IDM: smooth accelerations; Krauss, with its drawn
    imperfection, at all-way stops, where its late, firm braking gives short rolling stops); the
    junction model's gap acceptance, impatience and stop-sign wait are drawn per driver so that
    some accept short gaps and some wait.
    """
    types = []
    for i in range(count):
        length = float(np.clip(rng.normal(4.6, 0.35), 3.6, 5.6))
        speed_factor = float(np.clip(rng.normal(driver.speed_factor_mean,
                                                driver.speed_factor_sd), 0.6, 1.4))
        rolling = rng.uniform() < driver.rolling_stop_share
        stop_wait = rng.uniform(0.0, 0.2) if rolling else rng.uniform(*driver.stop_sign_wait_s)
        types.append({
            "id": f"t{i}", "carFollowModel": driver.car_follow_model, "length": f"{length:.2f}",
            "width": f"{float(np.clip(rng.normal(1.85, 0.08), 1.6, 2.1)):.2f}",
            "minGap": f"{rng.uniform(*driver.min_gap_m):.2f}",
            "accel": f"{rng.uniform(*driver.accel_mps2):.2f}",
            "decel": f"{rng.uniform(*driver.decel_mps2):.2f}", "emergencyDecel": "7.0",
            "apparentDecel": "4.0", "delta": "4",
            "tau": f"{rng.uniform(*driver.tau_s):.2f}",
            "speedFactor": f"{speed_factor:.3f}", "speedDev": "0",
            "lcCooperative": f"{rng.uniform(0.6, 1.0):.2f}",
            "lcAssertive": f"{rng.uniform(1.0, 2.0):.2f}",
            "jmTimegapMinor": f"{rng.uniform(*driver.timegap_minor_s):.2f}",
            "jmStopSignWait": f"{stop_wait:.2f}", "jmAllwayStopWait": f"{stop_wait:.2f}",
            "impatience": f"{rng.uniform(*driver.impatience):.2f}",
        })
        if driver.car_follow_model == "Krauss":
            types[-1]["sigma"] = f"{rng.uniform(*driver.sigma):.2f}"
    return types


def write_demand(net: PlainNetwork, rng: np.random.Generator, seconds: float, path: Path,
                 scale: float = 1.0) -> int:
    arrivals = []
    for entry, per_hour in sorted(net.demand_veh_per_h.items()):
        per_hour *= scale
        t = rng.exponential(3600.0 / per_hour)
        exits = [to for frm, to in net.routes if frm == entry]
        while t < seconds:
            arrivals.append((round(t, 1), entry, exits[rng.integers(len(exits))]))
            t += max(rng.exponential(3600.0 / per_hour), net.min_headway_s.get(entry, 1.2))
    arrivals.sort()
    # parked cars drive to their kerb spot at the start of the warm-up and stand there for a
    # drawn time (some leave during the recording)
    parked = [(3.0 * k, entry, next(to for frm, to in net.routes if frm == entry),
               f"park{k}", float(rng.uniform(60.0, 2.0 * seconds)))
              for k, (entry, _) in enumerate(net.parking)]
    types = vehicle_types(rng, len(arrivals) + len(parked), net.drivers)
    with path.open("w") as handle:
        handle.write("<routes>\n")
        for vtype in types:
            handle.write("  <vType " + " ".join(f'{k}="{v}"' for k, v in vtype.items()) + "/>\n")
        for i, (depart, entry, exit_) in enumerate(arrivals):
            handle.write(f'  <trip id="v{i}" type="t{i}" depart="{depart:.1f}" from="{entry}" '
                         f'to="{exit_}" departLane="best" departSpeed="desired"/>\n')
        for i, (depart, entry, exit_, spot, duration) in enumerate(parked, len(arrivals)):
            handle.write(f'  <trip id="v{i}" type="t{i}" depart="{depart:.1f}" from="{entry}" '
                         f'to="{exit_}" departLane="0" departSpeed="0">'
                         f'<stop parkingArea="{spot}" duration="{duration:.0f}"/></trip>\n')
        handle.write("</routes>\n")
    return len(arrivals) + len(parked)


PARKING_SPOT_M = 7.0   # kerb length of one parking spot


def write_parking(net: PlainNetwork, net_file: Path, path: Path) -> list[tuple[str, float, float]]:
    """SUMO parking areas of the network's kerb spots; (lane, start, end) of each, for the map."""
    import sumolib
    spots = []
    if net.parking:
        sumo_net = sumolib.net.readNet(str(net_file))
        for edge, where in net.parking:
            lane = sumo_net.getEdge(edge).getLanes()[0]
            start = where * lane.getLength()
            spots.append((lane.getID(), start, min(start + PARKING_SPOT_M, lane.getLength())))
    with path.open("w") as handle:
        handle.write("<additional>\n")
        for k, (lane, start, end) in enumerate(spots):
            handle.write(f'  <parkingArea id="park{k}" lane="{lane}" startPos="{start:.2f}" '
                         f'endPos="{end:.2f}" roadsideCapacity="1"/>\n')
        handle.write("</additional>\n")
    return spots


def run_sumo(net_file: Path, routes: Path, seed: int, seconds: float, workdir: Path,
             additional: Path | None = None) -> Path:
    fcd = workdir / "fcd.xml"
    extra = ["--additional-files", additional.name] if additional is not None else []
    _run([sumo_binary("sumo"), "--net-file", net_file.name, "--route-files", routes.name, *extra,
          "--step-length", f"{STEP_S}", "--begin", "0", "--end", f"{seconds:.1f}",
          "--seed", str(seed), "--fcd-output", fcd.name, "--lanechange.duration", "2.5",
          "--time-to-teleport", "90", "--collision.action", "warn", "--no-step-log", "true",
          "--no-warnings", "true", "--default.speeddev", "0"], workdir)
    return fcd


def read_fcd(fcd: Path) -> dict[str, np.ndarray]:
    """Columns of an FCD file: time, vehicle index, x, y (front bumper), angle (deg), speed."""
    rows = {"time": [], "vehicle": [], "x": [], "y": [], "angle": [], "speed": []}
    time = 0.0
    for _, element in ET.iterparse(fcd, events=("start",)):
        if element.tag == "timestep":
            time = float(element.get("time"))
        elif element.tag == "vehicle":
            rows["time"].append(time)
            rows["vehicle"].append(int(element.get("id")[1:]))
            rows["x"].append(float(element.get("x")))
            rows["y"].append(float(element.get("y")))
            rows["angle"].append(float(element.get("angle")))
            rows["speed"].append(float(element.get("speed")))
    return {k: np.asarray(v) for k, v in rows.items()}


def _smooth(values: np.ndarray, frames: int) -> np.ndarray:
    """
    Smooth with a centred moving average whose window shrinks symmetrically at the ends.

    Straight constant-speed motion passes unchanged (no end bias in the derived velocity).
    """
    index = np.arange(values.size)
    half = np.minimum(np.minimum(index, values.size - 1 - index), frames // 2)
    cumulative = np.concatenate([[0.0], np.cumsum(values)])
    lo, hi = index - half, index + half + 1
    return (cumulative[hi] - cumulative[lo]) / (hi - lo)


def _drift(rng: np.random.Generator, sigma: float, new: np.ndarray) -> np.ndarray:
    """Slowly varying box error: AR(1) with DRIFT_TIME_S correlation, restarted at each track."""
    if sigma <= 0:
        return np.zeros(new.size)
    keep = math.exp(-STEP_S / DRIFT_TIME_S)
    shocks = rng.normal(0.0, sigma * math.sqrt(1 - keep ** 2), new.size)
    shocks[new] = rng.normal(0.0, sigma, int(new.sum()))
    out = np.empty(new.size)
    value = 0.0
    for i in range(new.size):  # offline export, once per scene
        value = shocks[i] if new[i] else keep * value + shocks[i]
        out[i] = value
    return out


def fcd_to_tracks(fcd: dict[str, np.ndarray], types: list[dict], warmup_s: float, source: str,
                  noise_m: float = 0.0, drift_m: float = 0.0,
                  rng: np.random.Generator | None = None) -> Tracks:
    """
    INTERACTION tracks from SUMO's exact positions, as the dataset's pipeline would record them.

    ``noise_m`` is the standard deviation of the detector's position error per frame (the
    dataset's boxes come from drone video); the same smoother then runs over the noisy centres.
    """
    keep = fcd["time"] >= warmup_s - 1e-6
    fcd = {k: v[keep] for k, v in fcd.items()}
    order = np.lexsort((fcd["time"], fcd["vehicle"]))
    fcd = {k: v[order] for k, v in fcd.items()}
    lengths = np.array([float(t["length"]) for t in types])
    widths = np.array([float(t["width"]) for t in types])
    heading = np.deg2rad(90.0 - fcd["angle"])
    vehicle_length = lengths[fcd["vehicle"]]
    cx = fcd["x"] - 0.5 * vehicle_length * np.cos(heading)
    cy = fcd["y"] - 0.5 * vehicle_length * np.sin(heading)
    frame = np.rint((fcd["time"] - warmup_s) / STEP_S).astype(np.int64) + 1
    # a new track wherever the vehicle changes, a frame is missing, or the position jumps
    step = np.hypot(np.diff(cx), np.diff(cy))
    allowed = np.maximum(fcd["speed"][1:], fcd["speed"][:-1]) * STEP_S + 0.5
    new = np.ones(frame.size, bool)
    new[1:] = (np.diff(fcd["vehicle"]) != 0) | (np.diff(frame) != 1) | (step > allowed)
    if noise_m > 0 or drift_m > 0:
        rng = rng if rng is not None else np.random.default_rng(0)
        along = _drift(rng, drift_m, new)  # box length error: along the vehicle's heading
        cx = cx + rng.normal(0.0, noise_m, cx.size) + along * np.cos(heading)
        cy = cy + rng.normal(0.0, noise_m, cy.size) + along * np.sin(heading)
    starts = np.flatnonzero(new)
    ends = np.append(starts[1:], frame.size)
    columns = {k: [] for k in ("track_id", "frame_id", "x", "y", "vx", "vy", "psi", "length",
                               "width")}
    track_id = 0
    for lo, hi in zip(starts, ends):
        if hi - lo < MIN_TRACK_FRAMES:
            continue
        track_id += 1
        trim = slice(SMOOTH_FRAMES // 2, hi - lo - SMOOTH_FRAMES // 2)
        x, y = _smooth(cx[lo:hi], SMOOTH_FRAMES), _smooth(cy[lo:hi], SMOOTH_FRAMES)
        vx, vy = np.gradient(x, STEP_S)[trim], np.gradient(y, STEP_S)[trim]
        x, y = x[trim], y[trim]
        lo, hi = lo + trim.start, lo + trim.stop
        moving = np.hypot(vx, vy) > 0.5
        psi = np.where(moving, np.arctan2(vy, vx), np.nan)
        # hold the last moving heading while stopped (SUMO's own angle before the first move)
        psi[0] = psi[0] if moving[0] else heading[lo]
        filled = np.maximum.accumulate(np.where(np.isfinite(psi), np.arange(psi.size), 0))
        psi = psi[filled]
        vehicle = fcd["vehicle"][lo]
        columns["track_id"].append(np.full(hi - lo, track_id))
        columns["frame_id"].append(frame[lo:hi])
        for name, values in (("x", x), ("y", y), ("vx", vx), ("vy", vy), ("psi", psi)):
            columns[name].append(values)
        columns["length"].append(np.full(hi - lo, lengths[vehicle]))
        columns["width"].append(np.full(hi - lo, widths[vehicle]))
    arrays = {k: np.concatenate(v) if v else np.zeros(0) for k, v in columns.items()}
    arrays["track_id"] = arrays["track_id"].astype(np.int64)
    arrays["frame_id"] = arrays["frame_id"].astype(np.int64)
    arrays["timestamp_ms"] = arrays["frame_id"] * 100
    arrays["agent_type"] = np.full(arrays["track_id"].size, CAR, np.int8)
    arrays["psi"] = (arrays["psi"] + math.pi) % (2 * math.pi) - math.pi
    return tracks_from_arrays(source, **arrays)

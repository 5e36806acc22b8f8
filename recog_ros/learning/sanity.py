"""
Kinematic sanity: what any model the node publishes must do on plain, constructed traffic.

A car that stood still alone stays within a metre; a lone car cruising on a straight lane keeps
its speed within 10 % and its lane; a queue creeping at 2-4 m/s is not predicted at free-flow
speed. A map model (GH) sees a straight two-lane road (:func:`straight_road_raster`); the others
no map. The cases are built as a recording and cut into samples by the code of ``recog dataset``
(the node's tick gives the same inputs: ``test/predictor/test_tick_inputs.py``), and the model's
most likely mode is judged: the path ``~/predictions`` carries.

``test/predictor/test_model_behaviour.py`` holds the packaged models to these cases as the node
runs them; the live adaptation worker holds every candidate to the cases its starting model
passes (:func:`passed_cases`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .samples import build_recording_samples, SampleSet
from ..accel.predict import predict
from ..common.frames import STEP_S
from ..data.interaction.lanelet_map import LaneletMap, MapWay
from ..data.interaction.tracks import CAR, tracks_from_arrays
from ..data.raster import MapRaster

LANE_Y = -1.75  # the centre of the right-hand lane of the straight road
QUEUE_SPEEDS = (2.0, 2.5, 3.0, 3.5, 4.0, 3.0)


@dataclass(frozen=True)
class Case:
    """One constructed scene: cars along +x in the lane, (start x, speed) each; and its rule."""

    name: str
    cars: tuple[tuple[float, float], ...]
    rule: str  # "stays", "keeps_speed" or "slow"


CASES = (
    Case("a car standing for 3 s stays within 1 m", ((0.0, 0.0),), "stays"),
    Case("a lone car at 6 m/s keeps its speed and lane", ((-40.0, 6.0),), "keeps_speed"),
    Case("a lone car at 10 m/s keeps its speed and lane", ((-40.0, 10.0),), "keeps_speed"),
    Case("a lone car at 14 m/s keeps its speed and lane", ((-40.0, 14.0),), "keeps_speed"),
    Case("a queue at 2-4 m/s is not predicted at free-flow speed",
         tuple((-60.0 + 8.0 * i, s) for i, s in enumerate(QUEUE_SPEEDS)), "slow"),
)


def straight_road_raster() -> MapRaster:
    """Two lanes of 3.5 m along +x, curbs outside, a dashed line between, 400 m long."""
    x = np.array([-200.0, 200.0])
    ways = [MapWay(1, "curbstone", "high", np.stack([x, [-3.5, -3.5]], 1)),
            MapWay(2, "line_thin", "dashed", np.stack([x, [0.0, 0.0]], 1)),
            MapWay(3, "curbstone", "high", np.stack([x, [3.5, 3.5]], 1))]
    return MapRaster.from_lanelet_map(LaneletMap("straight road", ways))


def case_samples(case: Case, th: int, tf: int, raster: MapRaster) -> SampleSet:
    """Make the case a recording of Th + Tf frames, sampled at its last history frame."""
    frames = th + tf
    k = np.arange(frames)
    rows = {name: [] for name in ("track_id", "frame_id", "x", "vx")}
    for track, (x0, speed) in enumerate(case.cars, start=1):
        rows["track_id"].append(np.full(frames, track))
        rows["frame_id"].append(k + 1)
        rows["x"].append(x0 + speed * k * STEP_S)
        rows["vx"].append(np.full(frames, speed))
    arrays = {name: np.concatenate(value) for name, value in rows.items()}
    n = arrays["x"].size
    tracks = tracks_from_arrays(case.name, case_id=np.full(n, -1), track_id=arrays["track_id"],
                                frame_id=arrays["frame_id"],
                                timestamp_ms=arrays["frame_id"] * 100,
                                agent_type=np.full(n, CAR), x=arrays["x"],
                                y=np.full(n, LANE_Y), vx=arrays["vx"], vy=np.zeros(n),
                                psi=np.zeros(n), length=np.full(n, 4.5), width=np.full(n, 1.8))
    samples = SampleSet.from_arrays(build_recording_samples(tracks, th, tf, stride_frames=1),
                                    [case.name], [raster])
    return samples.subset(np.flatnonzero(samples.frame_id == th))


def judge(case: Case, paths: np.ndarray, tf: int) -> tuple[bool, str]:
    """Whether the most likely paths (N, Tf, 2) of a case keep its rule, and what they did."""
    if case.rule == "stays":
        moved = float(np.linalg.norm(paths[0], axis=1).max())
        return moved < 1.0, f"moved {moved:.2f} m in 5 s"
    if case.rule == "keeps_speed":  # over the last second (the whole horizon if shorter)
        speed = case.cars[0][1]
        path = np.concatenate([np.zeros((1, 2)), paths[0]])  # point 0: the current position
        start = max(tf - 10, 0)
        final = float(np.linalg.norm(path[tf] - path[start]) / ((tf - start) * STEP_S))
        sideways = float(np.abs(paths[0, :, 1]).max())
        ok = abs(final - speed) <= 0.1 * speed and sideways < 1.75
        return ok, f"{final:.2f} m/s at 5 s, {sideways:.2f} m sideways"
    mean = np.linalg.norm(paths[:, tf - 1], axis=1) / (tf * STEP_S)
    return bool((mean < 6.0).all()), f"{mean.max():.2f} m/s over 5 s at most"


def sanity_results(model) -> dict[str, tuple[bool, str]]:
    """Every case's verdict for ``model``: name -> (passed, what it did)."""
    c = model.config
    raster = straight_road_raster()
    out = {}
    for case in CASES:
        samples = case_samples(case, c.th, c.tf, raster)
        out[case.name] = judge(case, predict(model, samples), c.tf)
    return out


def passed_cases(model) -> list[str]:
    """Name the cases ``model`` passes: what a candidate started from it must pass too."""
    return [name for name, (passed, _) in sanity_results(model).items() if passed]


def failed_cases(model, required: list[str]) -> list[str]:
    """Name the required cases ``model`` fails, each with what it did."""
    results = sanity_results(model)
    return [f"{name} ({results[name][1]})" for name in required if not results[name][0]]

"""
Traffic statistics of real INTERACTION recordings, and how far a generated scene is from them.

``stats.py`` is the project's shared realism check, vendored unchanged (it is not linted here):
``python -m recog_ros.data.synth.realism.stats ROOT --compare REAL_JSON`` prints a root's
statistics beside the real ones. ``real.json`` holds the figures measured on real recordings
(roundabout and intersection families). The scene generator calibrates each scene against them
(docs/scenes.md); this module gives it the same statistics on tracks in memory and one number,
the worst deviation in units of each statistic's band.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from . import stats

REAL_JSON = Path(__file__).with_name("real.json")
# the scene families that have real figures, by the name stats.py gives them
REAL_FAMILIES = {"roundabout": "Roundabout", "intersection": "Intersection"}


def real_statistics(family: str) -> dict | None:
    """Return the real recordings' figures of a scene family (None: no real reference)."""
    name = REAL_FAMILIES.get(family)
    return json.loads(REAL_JSON.read_text()).get(name) if name else None


def track_arrays(tracks) -> dict:
    """stats.py's input from a Tracks table: {track id: (frames, 6) frame, x, y, vx, vy, psi}."""
    from ...interaction.tracks import CAR

    cars = tracks.agent_type == CAR
    table = np.stack([tracks.frame_id, tracks.x, tracks.y, tracks.vx, tracks.vy, tracks.psi],
                     1)[cars].astype(float)
    ids = tracks.track_id[cars]
    order = np.lexsort((table[:, 0], ids))
    ids, table = ids[order], table[order]
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
    return {int(ids[s]): part for s, part in zip(starts, np.split(table, starts[1:]))}


def scene_statistics(tracks) -> dict:
    """stats.py's statistics of one recording (the keys of real.json's families)."""
    summary = stats.file_stats(track_arrays(tracks))
    speed = np.concatenate(summary["speed"]) if summary["speed"] else np.zeros(0)
    accel = np.concatenate(summary["accel"]) if summary["accel"] else np.zeros(0)
    yaw = np.concatenate(summary["yaw_rate"]) if summary["yaw_rate"] else np.zeros(0)

    def q(values, p):
        values = np.asarray(values, float)
        return float(np.percentile(values, p)) if values.size else math.nan

    def m(key):
        return float(np.mean(summary[key])) if summary[key] else math.nan

    return {
        "speed_p10": q(speed, 10), "speed_p50": q(speed, 50), "speed_p90": q(speed, 90),
        "stopped_fraction": float(np.mean(speed < stats.STOP)) if speed.size else math.nan,
        "tracks_with_stop_fraction": summary["tracks_with_stop"] / max(summary["tracks"], 1),
        "stop_duration_p50_s": q(summary["stop_dur"], 50),
        "stays_stopped_5s": m("stays"),
        "accel_abs_p50": q(accel, 50), "accel_abs_p95": q(accel, 95),
        "yaw_rate_abs_p50": q(yaw, 50), "yaw_rate_abs_p95": q(yaw, 95),
        "neighbours_20m_mean": m("nbr"),
        "cv_ade_5s": m("ade"), "cv_fde_5s": m("fde"), "cv_ade_5s_moving": m("ade_moving"),
    }


def deviations(mine: dict, real: dict) -> dict[str, float]:
    """Each statistic's distance from the real figure in units of its band (1 = band edge)."""
    out = {}
    for key, band in stats.BANDS.items():
        value, reference = mine.get(key, math.nan), real[key]
        if not (math.isfinite(value) and math.isfinite(reference)):
            out[key] = math.inf
        elif band[0] == "abs":
            out[key] = abs(value - reference) / band[1]
        elif value <= 0 or reference <= 0:
            out[key] = math.inf
        else:
            ratio = value / reference
            out[key] = (math.log(ratio) / math.log(band[2]) if ratio >= 1
                        else math.log(ratio) / math.log(band[1]))
    return out

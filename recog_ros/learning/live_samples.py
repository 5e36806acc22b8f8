"""
Live adaptation's samples: a tracker's observations on the 0.1 s grid, checked, then sampled.

The node sends every accepted observation as a row of ``live.protocol.ROW_FIELDS``
with its own stamp. :class:`SampleRecorder` brings each track onto the 0.1 s grid with the
resampling the node's history buffers use (``common.resampling``), so a 20 Hz or jittered
tracker gives the samples a 10 Hz one gives, and builds the samples with
``samples.build_recording_samples``, the code of ``recog dataset``.

What the worker learns from must not be a tracker's fault, so a sample is kept only when its
target's track passes physical checks over the whole window (:class:`TrackChecks`): no gap
between observations longer than ``max_gap_s``, no jump (a step further than its speed allows:
an id switch or a jumped track), accelerations and yaw rates within limits. Each refused
sample is counted by its reason (``REFUSALS``), which the node reports in ``/diagnostics``.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
import os
from pathlib import Path

import numpy as np

from .samples import build_recording_samples, SampleSet, select
from ..common.frames import STEP_NS, STEP_S, wrap_angle
from ..common.resampling import resample_rings
from ..data.interaction.tracks import Tracks
from ..live.protocol import ROW_FIELDS, SAMPLE_REFUSALS

VALIDATION_SHARE = 0.2     # the newest fifth of the store, in time: judges a round, a prior
#: why a sample is refused, in the order the checks run
REFUSALS = SAMPLE_REFUSALS
STEP_MS = STEP_NS / 1e6


@dataclass(frozen=True)
class TrackChecks:
    """The physical limits a target's track must keep over a sample's window."""

    max_gap_s: float = 0.25       # between two observations the grid interpolates across
    jump_m: float = 1.0           # a step may exceed its speed x 0.1 s by this much at most
    max_accel_mps2: float = 10.0  # between consecutive grid steps
    max_yaw_rate: float = 1.5     # rad/s, while moving
    moving_mps: float = 2.0       # below this speed the heading is not judged


def grid_states(rows: np.ndarray, frames: np.ndarray, max_gap_s: float):
    """
    Resample every track of ``rows`` onto the grid ``frames`` (0.1 s steps of the stamps).

    Returns (track ids, agent codes, (T, F, 5) states, (T, F) covered, (T, F) across a gap): the
    node's history resampling, over rings made of each track's observations in stamp order, the
    last row of a repeated stamp kept (the buffers replace a duplicate stamp).
    """
    stamp_ns = np.round(rows[:, 0] * 1e6).astype(np.int64)
    track = rows[:, 1].astype(np.int64)
    order = np.lexsort((np.arange(len(rows)), stamp_ns, track))
    rows, stamp_ns, track = rows[order], stamp_ns[order], track[order]
    last = np.ones(len(rows), bool)
    last[:-1] = (track[1:] != track[:-1]) | (stamp_ns[1:] != stamp_ns[:-1])
    rows, stamp_ns, track = rows[last], stamp_ns[last], track[last]
    ids, start, counts = np.unique(track, return_index=True, return_counts=True)
    which = np.repeat(np.arange(ids.size), counts)
    position = np.arange(len(rows)) - start[which]
    capacity = int(counts.max())
    stamps = np.zeros((ids.size, capacity), np.int64)
    states = np.zeros((ids.size, capacity, 5))
    stamps[which, position] = stamp_ns
    states[which, position] = rows[:, 3:8]
    times = np.asarray(frames, np.int64) * STEP_NS
    out, covered = resample_rings(stamps, states, counts.astype(np.int64),
                                  (counts % capacity).astype(np.int64),
                                  np.arange(ids.size), times, STEP_NS // 2)
    gap = np.zeros_like(covered)
    for k in range(ids.size):  # the interval each grid time falls in, per track
        own = stamps[k, :counts[k]]
        after = np.searchsorted(own, times, side="right")
        inside = (after > 0) & (after < own.size)
        span = np.where(inside, own[np.minimum(after, own.size - 1)]
                        - own[np.maximum(after - 1, 0)], 0)
        gap[k] = covered[k] & inside & (span > max_gap_s * 1e9)
    agent = rows[start + counts - 1, 2].astype(np.int8)
    return ids, agent, out, covered, gap


def window_faults(states: np.ndarray, gap: np.ndarray, checks: TrackChecks) -> np.ndarray:
    """
    (N,) the index into ``REFUSALS`` of each window's first fault, or -1 for a clean one.

    ``states`` (N, W, 5) and ``gap`` (N, W): a target's grid states over its sample's window.
    """
    position, velocity = states[..., :2], states[..., 2:4]
    speed = np.linalg.norm(velocity, axis=-1)
    step = np.linalg.norm(np.diff(position, axis=1), axis=-1)
    allowed = np.maximum(speed[:, 1:], speed[:, :-1]) * STEP_S + checks.jump_m
    accel = np.linalg.norm(np.diff(velocity, axis=1), axis=-1) / STEP_S
    moving = np.minimum(speed[:, 1:], speed[:, :-1]) > checks.moving_mps
    yaw_rate = np.abs(wrap_angle(np.diff(states[..., 4], axis=1))) / STEP_S
    faults = np.stack([gap.any(1), (step > allowed).any(1),
                       (accel > checks.max_accel_mps2).any(1),
                       (moving & (yaw_rate > checks.max_yaw_rate)).any(1)], 1)
    return np.where(faults.any(1), faults.argmax(1), -1)


def nearest_frame(stamp_ms: np.ndarray) -> np.ndarray:
    """Return the 0.1 s grid frame nearest each stamp."""
    return np.floor(stamp_ms / STEP_MS + 0.5).astype(np.int64)


class SampleRecorder:
    """Observation rows in; every clean sample whose Th + Tf frames have been seen out, once."""

    def __init__(self, th: int, tf: int, stride_s: float, checks: TrackChecks = TrackChecks(),
                 refused: Counter | None = None):
        """``refused`` counts the refused samples by reason (a counter of the caller's)."""
        self.th, self.tf = th, tf
        self.stride_frames = max(int(round(stride_s / STEP_S)), 1)
        self.checks = checks
        self._chunks: list[np.ndarray] = []
        self.next_anchor: int | None = None  # the first anchor frame not sampled yet
        self.refused: Counter[str] = refused if refused is not None else Counter()

    def add(self, rows: np.ndarray) -> None:
        if len(rows):
            self._chunks.append(np.asarray(rows, np.float64).reshape(-1, len(ROW_FIELDS)))

    def take(self) -> dict[str, np.ndarray] | None:
        """Build the clean samples whose window is complete now; None while there are none."""
        if not self._chunks:
            return None
        rows = np.concatenate(self._chunks)
        frames = nearest_frame(rows[:, 0])
        if self.next_anchor is None:
            self.next_anchor = int(frames.min()) + self.th - 1
        # the newest frame may still be arriving (a tracker sends its objects one by one):
        # the frames before it are complete
        last_anchor = int(frames.max()) - 1 - self.tf
        if last_anchor < self.next_anchor:
            self._chunks = [rows]
            return None
        grid = np.arange(self.next_anchor - self.th + 1, last_anchor + self.tf + 1)
        arrays = self._samples(rows[frames <= grid[-1] + 1], grid)
        self.next_anchor = last_anchor + 1
        # keep what the histories of the next anchors still need, and the observation before
        # them that the first grid time is interpolated from
        self._chunks = [rows[frames >= self.next_anchor - self.th]]
        return arrays if arrays["target_hist"].shape[0] else None

    def _samples(self, rows: np.ndarray, grid: np.ndarray) -> dict[str, np.ndarray]:
        ids, agent, states, covered, gap = grid_states(rows, grid, self.checks.max_gap_s)
        track, column = np.nonzero(covered)
        n = track.size
        nan = np.full(n, np.nan)
        s = states[track, column]
        tracks = Tracks(source="live", case_id=np.full(n, -1, np.int64), track_id=ids[track],
                        frame_id=grid[column], timestamp_ms=grid[column] * int(STEP_MS),
                        agent_type=agent[track], x=s[:, 0], y=s[:, 1], vx=s[:, 2], vy=s[:, 3],
                        psi=s[:, 4], length=nan, width=nan, line=np.arange(n, dtype=np.int64))
        arrays = build_recording_samples(tracks, self.th, self.tf, self.stride_frames)
        if not arrays["target_hist"].shape[0]:
            return arrays
        row = np.searchsorted(ids, arrays["track_id"].astype(np.int64))
        window = (arrays["frame_id"].astype(np.int64)[:, None] - grid[0]
                  + np.arange(-self.th + 1, self.tf + 1)[None])
        faults = window_faults(states[row[:, None], window], gap[row[:, None], window],
                               self.checks)
        self.refused.update(REFUSALS[f] for f in faults[faults >= 0])
        return select(arrays, faults < 0)


def recording_rows(tracks: Tracks) -> np.ndarray:
    """Observation rows of a recording, frame by frame, as a tracker would send them."""
    order = np.lexsort((tracks.track_id, tracks.frame_id))
    return np.stack([tracks.timestamp_ms, tracks.track_id, tracks.agent_type, tracks.x,
                     tracks.y, tracks.vx, tracks.vy, tracks.headings],
                    1)[order].astype(np.float64)


class SampleStore:
    """
    Samples within ``cap_bytes``, oldest evicted first; the newest slice validates.

    With a ``folder`` (the site's ``store``) every part is written there as it is added and
    removed as it is evicted, and the parts found there are the store at start: a worker that
    dies, or a node that restarts, loses no sample that was stored.
    """

    def __init__(self, cap_bytes: int, folder: Path | None = None):
        self.cap_bytes = cap_bytes
        self.folder = folder
        self._parts: list[dict[str, np.ndarray]] = []
        self._files: list[Path | None] = []
        self.evicted = 0
        self.added = 0
        self._next = 1
        if folder is not None:
            for path in sorted(folder.glob("[0-9]" * 8 + ".npz")):
                self._parts.append(dict(np.load(path)))
                self._files.append(path)
                self._next = int(path.stem) + 1
            self._evict()

    @staticmethod
    def _bytes(part: dict) -> int:
        return sum(v.nbytes for v in part.values())

    @property
    def nbytes(self) -> int:
        return sum(self._bytes(p) for p in self._parts)

    def __len__(self) -> int:
        return sum(int(p["target_hist"].shape[0]) for p in self._parts)

    def add(self, part: dict[str, np.ndarray]) -> None:
        path = None
        if self.folder is not None:
            path = self.folder / f"{self._next:08d}.npz"
            partial = self.folder / f".{path.name}.partial"
            with partial.open("wb") as handle:
                np.savez(handle, **part)
            os.replace(partial, path)
            self._next += 1
        self._parts.append(part)
        self._files.append(path)
        self.added += int(part["target_hist"].shape[0])
        self._evict()

    def _evict(self) -> None:
        while self._parts and (self.nbytes > self.cap_bytes):
            self.evicted += int(self._parts.pop(0)["target_hist"].shape[0])
            path = self._files.pop(0)
            if path is not None:
                path.unlink(missing_ok=True)

    def oldest_frame(self) -> int | None:
        return int(self._parts[0]["frame_id"].min()) if self._parts else None

    def arrays(self) -> dict[str, np.ndarray] | None:
        """Return every stored sample, oldest first, in one dict of arrays; None while empty."""
        if not self._parts:
            return None
        return {k: np.concatenate([p[k] for p in self._parts]) for k in self._parts[0]}

    def split(self, th: int, tf: int, raster, validation: float = VALIDATION_SHARE
              ) -> tuple[SampleSet, SampleSet] | None:
        """(train, validation): the newest share by anchor frame, Th + Tf frames apart."""
        merged = self.arrays()
        if merged is None:
            return None
        merged["scenario_index"] = np.zeros(merged["target_hist"].shape[0], np.int32)
        samples = SampleSet.from_arrays(merged, ["live"], [raster], {"part": "live"})
        frames = samples.frame_id
        cut = np.quantile(frames, 1.0 - validation)
        train = np.flatnonzero(frames + tf < cut - th + 1)
        held = np.flatnonzero(frames >= cut)
        if not train.size or not held.size:
            return None
        return samples.subset(train), samples.subset(held)

"""
The model's vehicle rows for a slice of a tick's targets, made in the shard that runs them.

A target's graph holds its own history and each neighbour's, all in the target's frame
(``common.frames.to_local``), the target's with its missing early steps filled back
(``kinematics.fill_back``), a neighbour's with its missing steps zeroed, as the training samples
have them; the graph takes them interleaved, ``[target 0, its neighbours..., target 1, ...]``
(``model.graph``). :class:`PendingHistories` holds the tick's resampled histories and makes those
rows for the slice of targets a shard asks for, in the shard's own thread: one compiled pass
(Numba) writes the float32 rows straight from the float64 histories (no per-neighbour copy of
the history, no float64 rows, no second copy into the graph's layout). It gives the numbers of
the training samples' functions (``test/predictor/test_tick_inputs.py``): the same float64
operations in the same order, then rounded to float32.
"""
from __future__ import annotations

import numba
import numpy as np

from ..common.frames import STEP_S


class PendingHistories:
    """
    The targets' vehicle rows, made for a slice of the targets when a shard takes it.

    ``history`` (S, Th, 5) and ``valid`` (S, Th) are every object's resampled states and mask;
    ``targets`` (B,) the target rows of them, ``neighbour_rows`` their neighbours' rows grouped
    by target (``counts`` (B,) per target); ``origin`` (B, 2) and ``heading`` (B,) the targets'
    frames.
    """

    def __init__(self, history: np.ndarray, valid: np.ndarray, targets: np.ndarray,
                 neighbour_rows: np.ndarray, counts: np.ndarray, origin: np.ndarray,
                 heading: np.ndarray):
        self.history = np.ascontiguousarray(history, np.float64)
        self.valid = np.ascontiguousarray(valid, np.bool_)
        self.targets = np.asarray(targets, np.int64)
        self.neighbour_rows = np.asarray(neighbour_rows, np.int64)
        self.counts = np.asarray(counts, np.int64)
        self.start = np.concatenate([[0], np.cumsum(self.counts)])
        self.origin = np.ascontiguousarray(origin, np.float64)
        self.heading = np.ascontiguousarray(heading, np.float64)
        # numpy's, as to_local takes them (Numba's libm may differ in the last bit)
        self.cos, self.sin = np.cos(self.heading), np.sin(self.heading)

    def __len__(self) -> int:
        return len(self.targets)

    def rows(self, lo: int, hi: int, dims: int, with_neighbours: bool = True
             ) -> tuple[np.ndarray, np.ndarray]:
        """
        (V, Th, dims) float32 rows of targets lo..hi-1 and their neighbours, interleaved.

        ``dims``: the state columns the model reads; without neighbours (R) the targets alone.
        Returns the rows and each target's neighbour count in them (all zero without).
        """
        counts = self.counts[lo:hi] if with_neighbours else np.zeros(hi - lo, np.int64)
        th = self.history.shape[1]
        out = np.empty((int(hi - lo + counts.sum()), th, dims), np.float32)
        _rows(self.history, self.valid, self.targets, self.neighbour_rows, self.start,
              self.origin, self.heading, self.cos, self.sin, lo, hi, with_neighbours, out)
        return out, counts


@numba.njit(nogil=True, cache=False)
def _write(out, row, k, x, y, vx, vy, yaw, ox, oy, c, s, heading):
    """One state in the target's frame, as ``to_local`` computes it, rounded to float32."""
    dims = out.shape[2]
    dx, dy = x - ox, y - oy
    out[row, k, 0] = c * dx + s * dy
    out[row, k, 1] = -s * dx + c * dy
    if dims > 2:
        out[row, k, 2] = c * vx + s * vy
        out[row, k, 3] = -s * vx + c * vy
    if dims > 4:
        out[row, k, 4] = (yaw - heading + np.pi) % (2.0 * np.pi) - np.pi


@numba.njit(nogil=True, cache=False)
def _rows(history, valid, targets, neighbour_rows, start, origin, heading, cos, sin, lo,
          hi, with_neighbours, out):
    th = history.shape[1]
    row = 0
    for b in range(lo, hi):
        t = targets[b]
        ox, oy, h, c, s = origin[b, 0], origin[b, 1], heading[b], cos[b], sin[b]
        # fill_back: the steps before the last run of valid ones, back from its first
        first = th
        while first > 0 and valid[t, first - 1]:
            first -= 1
        e = min(first, th - 1)
        for k in range(th):
            if k < first:
                back = (first - k) * STEP_S
                _write(out, row, k, history[t, e, 0] - history[t, e, 2] * back,
                       history[t, e, 1] - history[t, e, 3] * back, history[t, e, 2],
                       history[t, e, 3], history[t, e, 4], ox, oy, c, s, h)
            else:
                _write(out, row, k, history[t, k, 0], history[t, k, 1], history[t, k, 2],
                       history[t, k, 3], history[t, k, 4], ox, oy, c, s, h)
        row += 1
        if not with_neighbours:
            continue
        for q in range(start[b], start[b + 1]):
            j = neighbour_rows[q]
            for k in range(th):
                if valid[j, k]:
                    _write(out, row, k, history[j, k, 0], history[j, k, 1],
                           history[j, k, 2], history[j, k, 3], history[j, k, 4],
                           ox, oy, c, s, h)
                else:
                    out[row, k, :] = 0.0
            row += 1

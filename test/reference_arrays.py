"""
The array-operation versions of the node's compiled input passes: the yardsticks of the tests.

Each function computes with NumPy what a compiled pass of the product computes
(``HistoryBuffers.resample``, ``PendingHistories.rows``); ``test/predictor/test_tick_inputs.py``
holds the two equal, bit for bit.
"""
from __future__ import annotations

import numpy as np
from recog_ros.common.frames import STEP_NS, to_local
from recog_ros.common.resampling import _NO_STAMP
from recog_ros.model.graph import interleave_vehicle_rows
from recog_ros.predictor.kinematics import fill_back


def ordered(buffers, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stamps and states of the chosen slots oldest-first, right-aligned, with a mask."""
    k = np.arange(buffers.capacity)
    index = (buffers.head[slots, None] + k[None, :]) % buffers.capacity
    valid = k[None, :] >= buffers.capacity - buffers.count[slots, None]
    rows = slots[:, None]
    return buffers.stamps[rows, index], buffers.states[rows, index], valid


def resample(buffers, slots: np.ndarray, times_ns: np.ndarray, tolerance_ns: int = STEP_NS // 2,
             extrapolate_ns: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``HistoryBuffers.resample`` as array operations: the yardstick of its compiled pass."""
    slots = np.ascontiguousarray(slots, np.int64)
    times_ns = np.ascontiguousarray(times_ns, np.int64)
    stamps, states, valid = ordered(buffers, slots)
    stamps = np.where(valid, stamps, _NO_STAMP)
    after = last_at_or_before(stamps, times_ns)                             # (S, T)
    first_valid = buffers.capacity - buffers.count[slots]
    lo = np.clip(after, 0, buffers.capacity - 1)
    hi = np.clip(after + 1, 0, buffers.capacity - 1)
    rows = np.arange(len(slots))[:, None]
    t_lo, t_hi = stamps[rows, lo], stamps[rows, hi]
    have_lo = after >= first_valid[:, None]
    have_hi = (after + 1 <= buffers.capacity - 1) & (after + 1 >= first_valid[:, None])
    span = np.maximum(t_hi - t_lo, 1)
    w = np.clip((times_ns[None, :] - t_lo) / span, 0.0, 1.0)
    s_lo, s_hi = states[rows, lo], states[rows, hi]
    both = have_lo & have_hi
    out = np.where(both[..., None], s_lo + (s_hi - s_lo) * w[..., None], 0.0)
    # yaw interpolates on the circle
    dyaw = (s_hi[..., 4] - s_lo[..., 4] + np.pi) % (2 * np.pi) - np.pi
    out[..., 4] = np.where(both, s_lo[..., 4] + dyaw * w, 0.0)
    ahead = times_ns[None, :] - t_lo
    near_lo = have_lo & (np.abs(ahead) <= tolerance_ns)
    near_hi = have_hi & (np.abs(t_hi - times_ns[None, :]) <= tolerance_ns)
    only_lo = ~both & near_lo
    only_hi = ~both & ~near_lo & near_hi
    out[only_lo] = s_lo[only_lo]
    out[only_hi] = s_hi[only_hi]
    covered = both | only_lo | only_hi
    if extrapolate_ns:
        # after the newest observation: on at its velocity, for at most extrapolate_ns
        beyond = have_lo & ~have_hi & (ahead > 0) & (ahead <= extrapolate_ns)
        dt = np.where(beyond, ahead, 0) / 1e9
        moved = s_lo.copy()
        moved[..., 0:2] += s_lo[..., 2:4] * dt[..., None]
        out = np.where(beyond[..., None], moved, out)
        covered |= beyond
    return out, covered


_ROW_SPAN = 1 << 40  # ns (about 18 min): stamps are clipped to +-this around the grid


def last_at_or_before(stamps: np.ndarray, times_ns: np.ndarray) -> np.ndarray:
    """
    (S, T) index of each row's last stamp <= each grid time (-1 if none); rows are sorted.

    One searchsorted over all rows at once, O(S T log(S C)) instead of comparing every stamp with
    every grid time: each row's stamps, relative to the grid, are clipped to +-_ROW_SPAN (which
    keeps their order against any grid time) and shifted into a band of their own.
    """
    rows, capacity = stamps.shape
    if rows == 0 or times_ns.size == 0:
        return np.zeros((rows, times_ns.size), np.int64)
    base = int(times_ns.min())
    if int(times_ns.max()) - base >= _ROW_SPAN or rows >= 1 << 20:  # not the node's 3-5 s grids
        return (stamps[:, None, :] <= times_ns[None, :, None]).sum(-1) - 1
    band = np.arange(rows, dtype=np.int64)[:, None] * (4 * _ROW_SPAN)
    keys = (np.clip(stamps - base, -_ROW_SPAN, _ROW_SPAN) + band).ravel()
    found = np.searchsorted(keys, (times_ns[None, :] - base) + band, side="right")
    return found - np.arange(rows, dtype=np.int64)[:, None] * capacity - 1


def vehicle_rows(pending, lo: int, hi: int, dims: int, with_neighbours: bool = True
                 ) -> tuple[np.ndarray, np.ndarray]:
    """``PendingHistories.rows`` by the training samples' functions (to_local, fill_back)."""
    counts = pending.counts[lo:hi] if with_neighbours else np.zeros(hi - lo, np.int64)
    target, neighbour = plain_rows(pending, lo, hi)
    if not with_neighbours:
        neighbour = neighbour[:0]
    return interleave_vehicle_rows(target, neighbour, counts, dims), counts


def plain_rows(pending, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
    """(targets' rows, neighbours' rows) of lo..hi-1 in float64, by the samples' functions."""
    targets = pending.targets[lo:hi]
    flat = pending.neighbour_rows[pending.start[lo]:pending.start[hi]]
    owner = np.repeat(np.arange(hi - lo), pending.counts[lo:hi])
    origin, heading = pending.origin[lo:hi], pending.heading[lo:hi]
    target = to_local(fill_back(pending.history[targets], pending.valid[targets]), origin,
                      heading)
    neighbour = to_local(pending.history[flat], origin[owner], heading[owner])
    neighbour[~pending.valid[flat]] = 0.0
    return target, neighbour

"""
Stamped states brought onto a time grid: one compiled pass, shared by the node and its learning.

The node's history buffers (``predictor.history``) bring every object onto the model's 0.1 s grid
with it, and live adaptation (``learning.live``) makes its training samples with it, so a sample
is built from the states the tick would have read, whatever the tracker's rate or jitter.

States live in ring buffers, one row per object: ``stamps`` (S, C) int64 ns and ``states``
(S, C, 5), ``count`` valid entries per row, ``head`` the next write position.
"""
from __future__ import annotations

import numba
import numpy as np

from .frames import STATE_DIM

#: the stamp given to a ring's unused entries: before any grid time (and no overflow after it)
_NO_STAMP = -(np.iinfo(np.int64).max // 4)


def resample_rings(stamps: np.ndarray, states: np.ndarray, count: np.ndarray, head: np.ndarray,
                   slots: np.ndarray, times_ns: np.ndarray, tolerance_ns: int,
                   extrapolate_ns: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """
    (len(slots), len(times_ns), 5) states of the chosen rows at each time, and where they exist.

    Linear between observations (the yaw along the shorter way), the nearest observation within
    ``tolerance_ns`` at the ends, and up to ``extrapolate_ns`` past a row's newest observation at
    its velocity; zero and False where none of these covers a time.
    """
    slots = np.ascontiguousarray(slots, np.int64)
    times_ns = np.ascontiguousarray(times_ns, np.int64)
    out = np.empty((len(slots), len(times_ns), STATE_DIM))
    covered = np.empty((len(slots), len(times_ns)), np.bool_)
    _resample(stamps, states, count, head, slots, times_ns, int(tolerance_ns),
              int(extrapolate_ns), out, covered)
    return out, covered


@numba.njit(nogil=True, cache=False)
def _resample(stamps, states, count, head, slots, times_ns, tolerance_ns, extrapolate_ns,
              out, covered):
    capacity = stamps.shape[1]
    ordered = np.empty(capacity, np.int64)
    for i in range(len(slots)):
        slot = slots[i]
        first_valid = capacity - count[slot]
        for k in range(capacity):  # oldest first, right-aligned, as ``ordered`` has them
            ordered[k] = (stamps[slot, (head[slot] + k) % capacity] if k >= first_valid
                          else _NO_STAMP)
        for j in range(len(times_ns)):
            t = times_ns[j]
            after = np.searchsorted(ordered, t, side="right") - 1
            lo = min(max(after, 0), capacity - 1)
            hi = min(max(after + 1, 0), capacity - 1)
            t_lo, t_hi = ordered[lo], ordered[hi]
            have_lo = after >= first_valid
            have_hi = after + 1 <= capacity - 1 and after + 1 >= first_valid
            p_lo = (head[slot] + lo) % capacity
            p_hi = (head[slot] + hi) % capacity
            ahead = t - t_lo
            both = have_lo and have_hi
            near_lo = have_lo and abs(ahead) <= tolerance_ns
            near_hi = have_hi and abs(t_hi - t) <= tolerance_ns
            beyond = (extrapolate_ns != 0 and have_lo and not have_hi and ahead > 0
                      and ahead <= extrapolate_ns)
            if beyond:
                dt = ahead / 1e9
                out[i, j, 0] = states[slot, p_lo, 0] + states[slot, p_lo, 2] * dt
                out[i, j, 1] = states[slot, p_lo, 1] + states[slot, p_lo, 3] * dt
                for c in range(2, 5):
                    out[i, j, c] = states[slot, p_lo, c]
            elif both:
                span = max(t_hi - t_lo, 1)
                w = min(max((t - t_lo) / span, 0.0), 1.0)
                for c in range(4):
                    a = states[slot, p_lo, c]
                    out[i, j, c] = a + (states[slot, p_hi, c] - a) * w
                a = states[slot, p_lo, 4]
                dyaw = (states[slot, p_hi, 4] - a + np.pi) % (2 * np.pi) - np.pi
                out[i, j, 4] = a + dyaw * w
            elif near_lo:
                for c in range(5):
                    out[i, j, c] = states[slot, p_lo, c]
            elif near_hi:
                for c in range(5):
                    out[i, j, c] = states[slot, p_hi, c]
            else:
                for c in range(5):
                    out[i, j, c] = 0.0
            covered[i, j] = both or near_lo or near_hi or beyond

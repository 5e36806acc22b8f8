"""
History of every tracked object, keyed by id and timed by message stamps (never the wall clock).

All objects live in two preallocated ring-buffer arrays, so bringing every object onto the
model's 0.1 s grid is one compiled pass over the slots and grid times (``resample``), not a
Python loop over objects.
"""
from __future__ import annotations

import numpy as np

from ..common.frames import STATE_DIM, STEP_NS
from ..common.resampling import resample_rings


class HistoryBuffers:
    """
    Fixed-size ring buffers of stamped states (x, y, vx, vy, yaw), one slot per object.

    Each slot also keeps the steady (monotonic) time its newest observation arrived, so that an
    object times out when either its stamps or the wall clock say it has not been seen for
    ``timeout_s`` (a paused or finished bag stops the ROS clock but not the wall clock).
    """

    def __init__(self, capacity: int = 80, timeout_s: float = 1.0, max_objects: int = 4096):
        self.capacity = capacity
        self.timeout_ns = int(timeout_s * 1e9)
        self.max_objects = max_objects
        self.stamps = np.zeros((0, capacity), np.int64)
        self.states = np.zeros((0, capacity, STATE_DIM), np.float64)
        self.count = np.zeros(0, np.int64)   # valid entries per slot
        self.head = np.zeros(0, np.int64)    # next write position per slot
        self.received = np.zeros(0, np.float64)  # steady seconds of the newest observation
        self.labels: list[str | None] = []
        self.agent: list[str] = []
        self.slot_of: dict[str, int] = {}
        self.free: list[int] = []

    def __len__(self) -> int:
        return len(self.slot_of)

    def clear(self) -> None:
        self.__init__(self.capacity, self.timeout_ns / 1e9, self.max_objects)

    def _slot(self, label: str, agent: str) -> int:
        slot = self.slot_of.get(label)
        if slot is not None:
            return slot
        if len(self.slot_of) >= self.max_objects:
            raise OverflowError(f"history full ({self.max_objects} objects): "
                                f"{label!r} not tracked")
        if self.free:
            slot = self.free.pop()
            self.labels[slot], self.agent[slot] = label, agent
        else:
            slot = len(self.labels)
            grow = max(16, slot)
            if slot >= self.stamps.shape[0]:
                self.stamps = np.concatenate([self.stamps,
                                              np.zeros((grow, self.capacity), np.int64)])
                self.states = np.concatenate([self.states,
                                              np.zeros((grow, self.capacity, STATE_DIM))])
                self.count = np.concatenate([self.count, np.zeros(grow, np.int64)])
                self.head = np.concatenate([self.head, np.zeros(grow, np.int64)])
                self.received = np.concatenate([self.received, np.zeros(grow)])
            self.labels.append(label)
            self.agent.append(agent)
        self.count[slot] = self.head[slot] = 0
        self.slot_of[label] = slot
        return slot

    def add(self, label: str, agent: str, stamp_ns: int, state, received_s: float = 0.0) -> str:
        """
        Store one observation.

        Returns 'ok', 'duplicate' (same stamp as the object's newest: replaced) or
        'out_of_order' (older than the object's newest: dropped). Judging a stamp against the
        clock is the caller's (``Predictor.observe``).
        """
        slot = self._slot(label, agent)
        n = self.count[slot]
        if n:
            last = (self.head[slot] - 1) % self.capacity
            last_stamp = self.stamps[slot, last]
            if stamp_ns == last_stamp:
                self.states[slot, last] = state
                self.received[slot] = received_s
                return "duplicate"
            if stamp_ns < last_stamp:
                return "out_of_order"
        position = self.head[slot]
        self.stamps[slot, position] = stamp_ns
        self.states[slot, position] = state
        self.head[slot] = (position + 1) % self.capacity
        self.count[slot] = min(n + 1, self.capacity)
        self.received[slot] = received_s
        return "ok"

    def last_observation(self, label: str) -> tuple[int, np.ndarray] | None:
        """(stamp ns, state) of the object's newest observation, or None if it is not held."""
        slot = self.slot_of.get(label)
        if slot is None or not self.count[slot]:
            return None
        last = (self.head[slot] - 1) % self.capacity
        return int(self.stamps[slot, last]), self.states[slot, last].copy()

    def last_stamps(self, slots) -> np.ndarray:
        """Stamp of the newest observation of each chosen slot."""
        return self.stamps[slots, (self.head[slots] - 1) % self.capacity]

    def prune(self, now_ns: int, now_s: float | None = None) -> list[str]:
        """
        Forget objects not observed for ``timeout_s``; return their labels.

        Message time (``now_ns`` against each object's newest stamp) and, when ``now_s`` is
        given, steady time (against when that observation arrived) both count.
        """
        slots = self.active()
        stale = now_ns - self.last_stamps(slots) > self.timeout_ns
        if now_s is not None:
            stale |= now_s - self.received[slots] > self.timeout_ns / 1e9
        gone_slots = slots[stale]
        gone = [self.labels[slot] for slot in gone_slots]
        for label, slot in zip(gone, gone_slots.tolist()):
            del self.slot_of[label]
            self.labels[slot] = None
            self.free.append(slot)
        return gone

    def active(self) -> np.ndarray:
        return np.fromiter(self.slot_of.values(), np.int64, len(self.slot_of))

    def resample(self, slots: np.ndarray, times_ns: np.ndarray, tolerance_ns: int = STEP_NS // 2,
                 extrapolate_ns: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """
        Return the states of each slot at each grid time, and a mask of where they exist.

        States are linearly interpolated between observations, and the nearest observation
        within tolerance at the ends. Grid times up to ``extrapolate_ns`` after an object's
        newest observation are extrapolated from it at its velocity (an object of an update is
        brought to the update's prediction time from its own stamp). The mask is False where
        none of these covers a grid time (the states there are zero). One compiled pass
        (``common.resampling``, which live adaptation's samples use too; the same numbers as
        the array operations of ``test/reference_arrays.py``).
        """
        return resample_rings(self.stamps, self.states, self.count, self.head, slots, times_ns,
                              tolerance_ns, extrapolate_ns)


def trailing_true(valid: np.ndarray) -> np.ndarray:
    """Length of the run of True at the end of each row."""
    reversed_ = valid[:, ::-1]
    first_false = np.where(reversed_.all(1), valid.shape[1], np.argmin(reversed_, axis=1))
    return first_false

"""
The node scores its own predictions: realized ADE/FDE once each prediction's future is observed.

Every model prediction is kept, with the constant-velocity path for the same object, until Tf
steps of message time have passed; then both are compared with what the object actually did
(its history buffer), so the model and constant velocity are measured on the same objects.
The model's path is its most likely mode; a multi-mode model's modes are scored too, as the
benchmark scores them: the best mode's ADE / FDE (minADE_K, minFDE_K) and INTERPRET's miss rate
(a prediction misses when every mode misses; a single path is one mode).
"""
from __future__ import annotations

from collections import deque
import math

import numpy as np

from .history import HistoryBuffers
from ..common.evidence import WINDOW
from ..common.frames import STEP_NS
from ..common.metrics import displacement_errors, misses


class RollingAccuracy:
    """Realized ADE/FDE of past predictions once their future has been observed."""

    def __init__(self, window: int = WINDOW):
        self.ade = deque(maxlen=window)
        self.fde = deque(maxlen=window)
        self.total = np.zeros(3)  # ADE sum, FDE sum, count since start

    def add(self, ade: np.ndarray, fde: np.ndarray) -> None:
        self.ade.extend(ade.tolist())
        self.fde.extend(fde.tolist())
        self.total += (ade.sum(), fde.sum(), ade.size)

    def cumulative(self) -> tuple[float, float, int]:
        if not self.total[2]:
            return math.nan, math.nan, 0
        return self.total[0] / self.total[2], self.total[1] / self.total[2], int(self.total[2])

    def summary(self) -> tuple[float, float, int]:
        if not self.ade:
            return math.nan, math.nan, 0
        return float(np.mean(self.ade)), float(np.mean(self.fde)), len(self.ade)


def realized(buffers: HistoryBuffers, stamp_ns: int, labels: list[str], tf: int):
    """(rows of ``labels`` still tracked with their whole future seen, (R, Tf, 2) that future)."""
    slots_now = [buffers.slot_of.get(label) for label in labels]
    keep = [i for i, s in enumerate(slots_now) if s is not None]
    if not keep:
        return None, None
    times = stamp_ns + np.arange(1, tf + 1, dtype=np.int64) * STEP_NS
    truth, covered = buffers.resample(np.array([slots_now[i] for i in keep]), times)
    complete = covered.all(axis=1)
    if not complete.any():
        return None, None
    return np.array(keep)[complete], truth[complete, :, :2]


class PairedScore:
    """
    Two models' paths for the same objects, scored once their future is in: ``a`` against ``b``.

    What the shadows (``shadow``) are judged by: a model in the shadow (``a``) and the published
    one (``b``), always on the same targets, so their realized ADEs differ by the models alone.
    """

    def __init__(self, tf: int, window: int = WINDOW):
        self.tf = tf
        self.pending: deque = deque()
        self.a, self.b = RollingAccuracy(window), RollingAccuracy(window)

    def add(self, stamp_ns: int, labels: list[str], a: np.ndarray, b: np.ndarray) -> None:
        """Keep both models' (N, Tf, 2) paths made at ``stamp_ns`` until their future is in."""
        if labels:
            self.pending.append((stamp_ns, labels, a, b))

    def score(self, now_ns: int, buffers: HistoryBuffers) -> None:
        """Score every pending pair made Tf steps or more before ``now_ns``."""
        while self.pending and self.pending[0][0] + self.tf * STEP_NS <= now_ns:
            stamp, labels, a, b = self.pending.popleft()
            rows, truth_xy = realized(buffers, stamp, labels, self.tf)
            if rows is None:
                continue
            for store, paths in ((self.a, a), (self.b, b)):
                error = displacement_errors(paths[rows], truth_xy)
                store.add(error.mean(axis=1), error[:, -1])

    @property
    def samples(self) -> int:
        return int(self.a.total[2])


class OnlineScore:
    """Pending predictions of the model and of constant velocity, scored once the future is in."""

    def __init__(self, tf: int, window: int = WINDOW):
        self.tf = tf
        self.window = window
        self.pending: deque[tuple[int, list[str], np.ndarray, np.ndarray]] = deque()
        self.model = RollingAccuracy(window)
        self.constant_velocity = RollingAccuracy(window)
        self.best_mode = RollingAccuracy(window)  # minADE_K / minFDE_K of the model's modes
        self.missed = deque(maxlen=window)         # 1.0 where every mode missed

    def resize(self, window: int) -> None:
        """Change the rolling window, keeping the newest scores."""
        self.window = window
        for store in (self.model, self.constant_velocity, self.best_mode):
            store.ade = deque(store.ade, maxlen=window)
            store.fde = deque(store.fde, maxlen=window)
        self.missed = deque(self.missed, maxlen=window)

    def miss_rate(self) -> float:
        """Share of the window's predictions whose every mode missed (nan before any)."""
        return float(np.mean(self.missed)) if self.missed else math.nan

    def clear_pending(self) -> None:
        """Forget unscored predictions (their future can never be observed after a reset)."""
        self.pending.clear()

    def add(self, stamp_ns: int, labels: list[str], predicted: np.ndarray, cv: np.ndarray,
            modes: np.ndarray | None = None) -> None:
        """
        Keep the model's and constant velocity's paths made at stamp_ns until their future is in.

        (N, Tf, 2) each, without point 0; ``modes`` (N, K, Tf, 2) all the model's modes (None:
        the path is the only one).
        """
        if labels:
            self.pending.append((stamp_ns, labels, predicted, cv,
                                 predicted[:, None] if modes is None else modes))

    def score(self, now_ns: int, buffers: HistoryBuffers) -> None:
        """Score every pending prediction made Tf steps or more before now_ns."""
        tf = self.tf
        while self.pending and self.pending[0][0] + tf * STEP_NS <= now_ns:
            stamp, labels, predicted, cv, modes = self.pending.popleft()
            rows, truth_xy = realized(buffers, stamp, labels, tf)
            if rows is None:
                continue
            for store, paths in ((self.model, predicted), (self.constant_velocity, cv)):
                error = displacement_errors(paths[rows], truth_xy)
                store.add(error.mean(axis=1), error[:, -1])
            error = displacement_errors(modes[rows], truth_xy[:, None])  # (R, K, Tf)
            self.best_mode.add(error.mean(axis=2).min(axis=1), error[:, :, -1].min(axis=1))
            self.missed.extend(misses(modes[rows], truth_xy).all(axis=1).astype(float).tolist())

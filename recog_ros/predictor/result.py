"""
What one tick gives: every object of an update with its futures in ``map``, and why each is so.

N objects, each with K modes (K the model's; one for an object predicted by constant velocity),
the most likely first; ``paths`` is mode 0 of every object, what ``~/predictions`` carries.
Objects the model predicts come first, then the rest by constant velocity, each with its reason
(``REASONS``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .kinematics import path_kinematics
from ..common.frames import constant_velocity, local_to_map

# why an object is not predicted by the model; index = TickResult.reason
REASONS = ("model", "short_history", "other_type", "over_max_targets", "non_finite", "guard")
MODEL, SHORT_HISTORY, OTHER_TYPE, OVER_MAX_TARGETS, NON_FINITE, GUARD = range(len(REASONS))


@dataclass
class TickResult:
    """One update's predictions (see the module): N objects, Tf + 1 points, K modes."""

    stamp_ns: int
    labels: list[str]
    paths: np.ndarray        # (N, Tf + 1, 2) map frame, point 0 = current position
    yaws: np.ndarray         # (N, Tf + 1)
    velocities: np.ndarray   # (N, Tf + 1, 2) map frame
    reason: np.ndarray       # (N,) int: index into REASONS, MODEL for the model's own paths
    modes: np.ndarray        # (N, K, Tf + 1, 2) map frame, mode 0 = paths
    mode_probabilities: np.ndarray  # (N, K), 0 past an object's mode count
    mode_counts: np.ndarray  # (N,) modes of each object: the model's K, or 1
    timings_ms: dict[str, float] = field(default_factory=dict)
    tracks_held: int = 0

    @property
    def fallback(self) -> np.ndarray:
        """(N,) bool: constant velocity instead of the model."""
        return self.reason != MODEL

    @classmethod
    def empty(cls, stamp_ns: int, tf: int, tracks_held: int = 0) -> "TickResult":
        """Make the result of an update with no object left (every track timed out)."""
        paths = np.zeros((0, tf + 1, 2))
        return cls(stamp_ns, [], paths, np.zeros((0, tf + 1)), paths.copy(),
                   np.zeros(0, np.int64), paths[:, None], np.ones((0, 1)),
                   np.ones(0, np.int64), {}, tracks_held)


def assemble(stamp_ns: int, labels: np.ndarray, current: np.ndarray, heading: np.ndarray,
             reason: np.ndarray, targets: np.ndarray, local_modes: tuple[np.ndarray, np.ndarray],
             guarded: bool, tracks_held: int) -> tuple[TickResult, tuple]:
    """
    Put one update's result together: the model's targets first, then constant velocity.

    ``current`` (S, 5) states of the update's objects and ``heading`` their frames, ``reason``
    each one's (-1: no prediction), ``targets`` the rows the model predicted and
    ``local_modes`` their (T, K, Tf, 2) modes in each target's frame with (T, K) probabilities.
    A target whose modes are not all finite goes to constant velocity (``NON_FINITE``): the
    model's output is never published unless finite. ``guarded``: the model ran in the shadow;
    every object goes out by constant velocity, one mode each. Returns the result and what the
    scoring compares: (the model targets published, their modes in ``map``, the
    constant-velocity paths of every published object, without point 0): (the model targets'
    rows, their modes in ``map``, the constant-velocity paths).
    """
    local, probabilities = local_modes
    count, k, tf = local.shape[:3]
    model_modes = local_to_map(local.reshape(count, k * tf, 2), current[targets, :2],
                               heading[targets]).reshape(count, k, tf, 2)
    finite = (np.isfinite(model_modes).all(axis=(1, 2, 3))
              & np.isfinite(probabilities).all(axis=1))
    if not finite.all():
        reason[targets[~finite]] = NON_FINITE
        targets, model_modes = targets[finite], model_modes[finite]
        probabilities = probabilities[finite]
    model = model_modes[:, 0]
    others = np.flatnonzero(reason > MODEL)
    chosen = np.concatenate([targets, others])
    origin = current[chosen, :2]
    cv = constant_velocity(origin, current[chosen, 2:4], tf)
    future = cv if guarded else np.concatenate([model, cv[targets.size:]])
    paths = np.concatenate([origin[:, None, :], future], axis=1)
    yaws, velocities = path_kinematics(paths, current[chosen, 4], current[chosen, 2:4])
    published_reason = reason[chosen]
    if guarded:
        published_reason[:targets.size] = GUARD
    count = len(chosen)
    modes = np.zeros((count, k) + paths.shape[1:])
    modes[:, 0] = paths
    weights = np.zeros((count, k))
    weights[:, 0] = 1.0
    counts = np.ones(count, np.int64)
    if not guarded and k > 1:  # under the guard every object is one constant-velocity mode
        modes[:targets.size, :, 0] = origin[:targets.size, None]
        modes[:targets.size, :, 1:] = model_modes
        weights[:targets.size] = probabilities
        counts[:targets.size] = k
    result = TickResult(stamp_ns, labels[chosen].tolist(), paths, yaws, velocities,
                        published_reason, modes, weights, counts, tracks_held=tracks_held)
    return result, (targets, model_modes, cv)

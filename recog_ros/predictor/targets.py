"""
Which objects of an update the model predicts, and why each other one gets constant velocity.

Model targets are covered at the update's time, of a target type, with enough history, and
within ``max_targets`` (most recently updated first); the reasons are ``result.REASONS``.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from .history import trailing_true
from .result import MODEL, OTHER_TYPE, OVER_MAX_TARGETS, SHORT_HISTORY


def select_targets(settings, agents: np.ndarray, labels: np.ndarray, valid: np.ndarray,
                   last_stamps: Callable[[np.ndarray], np.ndarray]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """
    Rows for the model, and every row's reason (MODEL or why constant velocity).

    ``agents`` and ``labels`` (S,) of the update's objects, ``valid`` (S, Th) their history
    masks, ``last_stamps(rows)`` the newest stamps of the chosen rows. With ``fallback`` none,
    the objects the model does not predict get no prediction: their reason is -1.
    """
    s = settings
    reason = np.full(len(agents), MODEL, np.int64)
    reason[~np.isin(agents, s.target_agent_types)] = OTHER_TYPE
    reason[(reason == MODEL) & (trailing_true(valid) < s.min_history_steps)] = SHORT_HISTORY
    reason[~valid[:, -1]] = -1  # not covered at the update's time: nothing to predict from
    candidates = np.flatnonzero(reason == MODEL)
    if s.max_targets and candidates.size > s.max_targets:
        # most recently updated first; ties broken by label for determinism
        order = np.lexsort((labels[candidates], -last_stamps(candidates)))
        reason[candidates[order[s.max_targets:]]] = OVER_MAX_TARGETS
    if s.fallback != "constant_velocity":
        reason[reason != MODEL] = -1
    return np.flatnonzero(reason == MODEL), reason

"""
Predicted paths as a planner reads them: yaw and velocity along a path, short histories filled.

Constant velocity (``common.frames.constant_velocity``) serves every object the model does not
(other agent types, short histories, overflow beyond ``max_targets``) and is the baseline the
node scores the model against.
"""
from __future__ import annotations

import numpy as np

from .history import trailing_true
from ..common.frames import STEP_S


def path_kinematics(paths: np.ndarray, first_yaw: np.ndarray, first_velocity: np.ndarray):
    """Yaw from consecutive points (held where the vehicle barely moves) and velocity per point."""
    step = np.diff(paths, axis=1)
    velocities = np.concatenate([first_velocity[:, None], step / STEP_S], axis=1)
    moving = np.linalg.norm(step, axis=-1) > 0.02
    yaw = np.where(moving, np.arctan2(step[..., 1], step[..., 0]), np.nan)
    yaw = np.concatenate([first_yaw[:, None], yaw], axis=1)
    # hold the previous yaw where the step is too short to define one
    index = np.where(np.isfinite(yaw), np.arange(yaw.shape[1])[None], 0)
    index = np.maximum.accumulate(index, axis=1)
    return np.take_along_axis(yaw, index, 1), velocities


def fill_back(history: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Missing early states of a short history: extrapolated back at the earliest velocity."""
    if valid.all():
        return history
    th = history.shape[1]
    first = th - np.minimum(trailing_true(valid), th)         # index of the earliest state kept
    earliest = history[np.arange(len(history)), np.minimum(first, th - 1)]
    back = first[:, None] - np.arange(th)[None, :]            # steps before the earliest state
    missing = back > 0
    out = history.copy()
    out[..., :2] = np.where(missing[..., None], earliest[:, None, :2]
                            - earliest[:, None, 2:4] * (back * STEP_S)[..., None],
                            history[..., :2])
    out[..., 2:] = np.where(missing[..., None], earliest[:, None, 2:], history[..., 2:])
    return out

"""
Displacement errors and INTERPRET's miss rule, shared by ``recog eval``, training and the node.

:func:`displacement_errors` is the one definition of a path's error (its ADE is the mean over
the steps, its FDE the last step's).

A prediction misses when its last point is, in the ground truth's final heading, over 1 m off
sideways or over a speed-dependent limit off along it; a case of several modes misses when every
mode misses.
"""
from __future__ import annotations

import numpy as np

from .frames import STEP_S

MISS_LATERAL_M = 1.0
MISS_LONGITUDINAL_M = ((1.4, 1.0), (11.0, 2.0))  # (speed m/s, limit m): linear between, flat out
STANDING_STEP_M = 0.01  # a last step shorter than this has no heading of its own


def displacement_errors(paths: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(..., T) Euclidean distance of each predicted point from the true one, in metres."""
    return np.linalg.norm(paths - truth, axis=-1)


def miss_limits(speed: np.ndarray) -> np.ndarray:
    """Longitudinal limit (m) of a miss at the ground truth's final speed (m/s)."""
    (low_v, low_m), (high_v, high_m) = MISS_LONGITUDINAL_M
    return np.interp(speed, [low_v, high_v], [low_m, high_m])


def misses(modes: np.ndarray, future: np.ndarray) -> np.ndarray:
    """
    (N, K) bool: mode k of sample i misses at the last step of ``future`` (INTERPRET's rule).

    ``modes`` (N, K, T, 2), ``future`` (N, T, 2) in one frame. The error is rotated into the
    ground truth's final heading (that of its last step; a standing vehicle keeps the frame's
    heading, +x); a miss is lateral over 1 m or longitudinal over the limit of
    :func:`miss_limits`.
    """
    last = future[:, -1] - future[:, -2]
    step = np.linalg.norm(last, axis=-1)
    heading = np.where(step > STANDING_STEP_M, np.arctan2(last[:, 1], last[:, 0]), 0.0)
    error = modes[:, :, -1] - future[:, None, -1]
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    longitudinal = error[..., 0] * c + error[..., 1] * s
    lateral = -error[..., 0] * s + error[..., 1] * c
    limit = miss_limits(step / STEP_S)[:, None]
    return (np.abs(lateral) > MISS_LATERAL_M) | (np.abs(longitudinal) > limit)

"""
Frames, time step and neighbourhood shared by the training samples and the node.

Training (``learning.samples``) and inference (``predictor``) both put every state into the
frame of its target: origin at the target's position at time t, rotated so the target heading
is +x (the paper's frame). Both call the functions here, so the two cannot
drift apart: the same heading rule, the same 0.1 s step, the same 20 m neighbourhood, the same
160 x 160 map patch at 0.25 m per pixel.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

STEP_S = 0.1                  # the dataset's and the model's step (10 Hz)
STEP_NS = 100_000_000
STATE_DIM = 5                 # x, y, vx, vy, psi; inputs d2 / d4 / d5 take the first 2 / 4 / 5
NEIGHBOUR_RADIUS_M = 20.0     # vehicles this close to the target at t join its graph
RESOLUTION_M = 0.25           # map raster metres per pixel
PATCH_PX = 160                # local map patch side: 40 m at RESOLUTION_M
SLOW_SPEED_MPS = 1.0          # below this the velocity direction is noise: heading from psi
MAP_FRAME = "map"


def yaw_to_quaternion(yaw) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return (x, y, z, w) of a rotation about +z."""
    half = np.asarray(yaw, np.float64) / 2.0
    zero = np.zeros_like(half)
    return zero, zero, np.sin(half), np.cos(half)


def quaternion_to_yaw(x, y, z, w):
    """Yaw of a quaternion (rotation about +z; roll and pitch are ignored)."""
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def world_to_body(vx, vy, yaw):
    """Rotate a map-frame vector into the body frame (forward, left): nav_msgs twist convention."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy


def body_to_world(forward, left, yaw):
    """Inverse of :func:`world_to_body`."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * forward - s * left, s * forward + c * left


def wrap_angle(angle):
    """Angle into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def target_heading(vx, vy, psi):
    """Velocity heading where the vehicle moves, psi where it is slow (velocity is noise)."""
    speed = np.hypot(vx, vy)
    fallback = np.where(np.isfinite(psi), psi, 0.0)
    return np.where(speed > SLOW_SPEED_MPS, np.arctan2(vy, vx), fallback)


def to_local(states: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """
    Rotate (N, T, 5) map-frame states into per-row target frames.

    ``origin`` (N, 2) and ``heading`` (N,) are given per row of ``states``.
    """
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    dx = states[..., 0] - origin[:, 0:1]
    dy = states[..., 1] - origin[:, 1:2]
    out = np.empty_like(states)
    out[..., 0] = c * dx + s * dy
    out[..., 1] = -s * dx + c * dy
    out[..., 2] = c * states[..., 2] + s * states[..., 3]
    out[..., 3] = -s * states[..., 2] + c * states[..., 3]
    out[..., 4] = wrap_angle(states[..., 4] - heading[:, None])
    return out


def local_to_map(local: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(N, T, 2) positions in target frames back to ``map``: the inverse of :func:`to_local`."""
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    return np.stack([origin[:, 0:1] + c * local[..., 0] - s * local[..., 1],
                     origin[:, 1:2] + s * local[..., 0] + c * local[..., 1]], -1)


def step_offsets(steps: int) -> np.ndarray:
    """Seconds of steps 1..steps ahead: the times of a predicted path's points after point 0."""
    return np.arange(1, steps + 1) * STEP_S


def constant_velocity(position: np.ndarray, velocity: np.ndarray, steps) -> np.ndarray:
    """
    (N, T, 2): each position moved on at its velocity, 0.1 s steps ahead.

    ``steps`` is a count n (steps 1..n, a predicted path's points after point 0) or an array of
    step numbers. The arithmetic keeps the inputs' precision (float32 samples stay float32).
    The one constant-velocity prediction of the project: the node's fallback and baseline,
    ``recog eval``'s CV row, the demo's.
    """
    offsets = step_offsets(steps) if np.ndim(steps) == 0 else np.asarray(steps) * STEP_S
    offsets = offsets.astype(np.result_type(position, velocity), copy=False)
    return position[:, None, :] + velocity[:, None, :] * offsets[None, :, None]


def neighbours(positions: np.ndarray, targets: np.ndarray, radius: float = NEIGHBOUR_RADIUS_M
               ) -> tuple[np.ndarray, np.ndarray]:
    """
    Rows of ``positions`` within ``radius`` of each target row, the target itself excluded.

    Returns (rows, counts): the neighbours of target k are ``rows[sum(counts[:k]):][:counts[k]]``,
    in ascending row order. KD-trees, so the cost grows with the neighbours, not with all pairs.
    """
    targets = np.asarray(targets, np.int64)
    if targets.size == 0 or len(positions) == 0:
        return np.zeros(0, np.int64), np.zeros(targets.size, np.int64)
    # every (target, object) pair within the radius, as arrays (no Python loop over the hits)
    pairs = cKDTree(positions[targets]).sparse_distance_matrix(cKDTree(positions), radius,
                                                               output_type="ndarray")
    owner, rows = pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)
    keep = rows != targets[owner]
    owner, rows = owner[keep], rows[keep]
    order = np.lexsort((rows, owner))
    rows, owner = rows[order], owner[order]
    return rows, np.bincount(owner, minlength=targets.size)

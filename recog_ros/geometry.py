"""Small planar geometry shared by the bag writer, the adapters and the sample builder."""
from __future__ import annotations

import numpy as np


def yaw_to_quaternion(yaw) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, z, w) of a rotation about +z."""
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

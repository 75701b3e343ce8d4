"""Geometry a module computes in its own frame: its joints' effect on a point, and messages between frames.

Module ``i``'s frame is ``F_i = F_{i-1} · Trans(0, 0, l_{i-1}) · Ry(θy_i) · Rx(θx_i)``: its joints at
the origin, its link along ``+z``. Points on this module's link or any link towards the end
effector are fixed in ``F_i`` while the module turns. Units: m, rad.
"""

from __future__ import annotations

import math

import numpy as np

from mdc_env.kinematics import module_rotation

__all__ = ["closest_axis_point", "distance_gradient", "relay_request", "repel_direction", "theta_y_axis"]


def theta_y_axis(theta_x: np.ndarray) -> np.ndarray:
    """The θy joint axis in the module frame: ``Rx(−θx) · ŷ = (0, cos θx, −sin θx)``."""
    theta_x = np.asarray(theta_x, dtype=float)
    return np.stack([np.zeros_like(theta_x), np.cos(theta_x), -np.sin(theta_x)], axis=-1)


def distance_gradient(arm_point: np.ndarray, obstacle_point: np.ndarray, theta_x: np.ndarray | float) -> np.ndarray:
    """``∂|a − o|/∂(θx, θy)`` (m/rad): how the module's own two joints change the distance between
    ``arm_point`` ``a`` and ``obstacle_point`` ``o``, both ``(..., 3)`` in its frame (m).

    A point fixed in the frame moves by ``x̂ × a`` per unit θx and by ``u_y × a`` per unit θy
    (``u_y`` from :func:`theta_y_axis`); the distance changes by the unit separation ``d̂``
    dotted with those: ``(d̂ · (x̂ × a), d̂ · (u_y × a))``. Zero where the points coincide.
    """
    a = np.asarray(arm_point, dtype=float)
    away = a - np.asarray(obstacle_point, dtype=float)
    if a.shape == (3,) and away.shape == (3,) and np.ndim(theta_x) == 0:
        return _one_point_gradient(a, away, float(theta_x))
    return _batched_gradient(a, away, theta_x)


def _batched_gradient(a: np.ndarray, away: np.ndarray, theta_x: np.ndarray | float) -> np.ndarray:
    norm = np.linalg.norm(away, axis=-1, keepdims=True)
    away = np.where(norm > 1e-9, away / np.maximum(norm, 1e-9), 0.0)
    x_axis = np.broadcast_to(np.array([1.0, 0.0, 0.0]), a.shape)
    y_axis = np.broadcast_to(theta_y_axis(theta_x), a.shape)
    return np.stack([np.sum(away * np.cross(x_axis, a), axis=-1), np.sum(away * np.cross(y_axis, a), axis=-1)], axis=-1)


def _one_point_gradient(a: np.ndarray, away: np.ndarray, theta_x: float) -> np.ndarray:
    """:func:`distance_gradient` of one point in float arithmetic (the controllers' hot path):
    ``x̂ × a = (0, −a_z, a_y)`` and ``u_y × a = (c·a_z + s·a_y, −s·a_x, −c·a_x)``, ``(c, s) = (cos, sin) θx``."""
    ax, ay, az = a.tolist()
    dx, dy, dz = away.tolist()
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    if norm <= 1e-9:
        return np.zeros(2)
    c, s = math.cos(theta_x), math.sin(theta_x)
    return np.array([(-dy * az + dz * ay) / norm, (dx * (c * az + s * ay) - dy * s * ax - dz * c * ax) / norm])


def repel_direction(arm_point: np.ndarray, obstacle_point: np.ndarray, theta_x: np.ndarray | float) -> np.ndarray:
    """Unit joint-rate direction ``(θx, θy)`` that moves ``arm_point`` away from ``obstacle_point`` fastest:
    :func:`distance_gradient` normalised; zero when the point cannot be moved (it lies on the joint)
    or coincides with the obstacle point."""
    a = np.asarray(arm_point, dtype=float)
    grad = _batched_gradient(a, a - np.asarray(obstacle_point, dtype=float), theta_x)
    g = np.linalg.norm(grad, axis=-1, keepdims=True)
    return np.where(g > 1e-9, grad / np.maximum(g, 1e-9), 0.0)


def closest_axis_point(obstacle_point: np.ndarray, link_length: float) -> np.ndarray:
    """The point of the module's link axis ``[0, l]·ẑ`` nearest to a sensed point (module frame, m)."""
    s = float(np.clip(obstacle_point[2], 0.0, link_length))
    return np.array([0.0, 0.0, s])


def relay_request(
    arm_point: np.ndarray, obstacle_point: np.ndarray, sender_angles: np.ndarray, receiver_length: float
) -> tuple[np.ndarray, np.ndarray]:
    """Map two points from the sender's frame into its base-side neighbour's frame (eqs. 2-3).

    ``^{i-1}p = Trans(0, 0, l_{i-1}) · Ry(θy_i) · Rx(θx_i) · ^ip``: the sender's joint angles
    travel with the message, the receiver knows its own length ``l_{i-1}``.
    """
    rot = module_rotation(np.asarray(sender_angles, dtype=float))
    offset = np.array([0.0, 0.0, receiver_length])
    return rot @ arm_point + offset, rot @ obstacle_point + offset

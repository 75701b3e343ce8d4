"""Forward kinematics, frame maps and capsule distances, vectorized in numpy.

Every function broadcasts over leading batch dimensions so the same code serves
one arm (PyBullet backend) and many arms at once (kinematic backend).

Conventions (see :mod:`mdc_env.arm`): joint angles have shape ``(..., N, 2)`` with
columns ``(θx, θy)``; module ``i``'s frame is ``F_i = F_{i-1} · Trans(0, 0,
l_{i-1}) · Ry(θy_i) · Rx(θx_i)`` with ``F_{-1}`` the base frame and ``l_{-1} = 0``.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "module_rotation",
    "forward_kinematics",
    "to_local",
    "to_world",
    "closest_points_segments",
]

_EPS = 1e-12


def module_rotation(angles: np.ndarray) -> np.ndarray:
    """``Ry(θy) · Rx(θx)`` for angles ``(..., 2)`` with columns ``(θx, θy)`` → ``(..., 3, 3)``."""
    ax = angles[..., 0]
    ay = angles[..., 1]
    ca, sa = np.cos(ax), np.sin(ax)
    cb, sb = np.cos(ay), np.sin(ay)
    out = np.empty(ca.shape + (3, 3))  # filled entry by entry: a quarter of the cost of nested stacks
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = cb, sb * sa, sb * ca
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = 0.0, ca, -sa
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2] = -sb, cb * sa, cb * ca
    return out


def forward_kinematics(
    angles: np.ndarray,
    lengths: np.ndarray,
    base_rotation: np.ndarray | None = None,
    base_position: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World frames of every module and the end effector.

    Args:
        angles: ``(..., N, 2)`` joint angles (rad), columns ``(θx, θy)``.
        lengths: ``(..., N)`` or ``(N,)`` link lengths (m).
        base_rotation: ``(3, 3)`` or ``(..., 3, 3)``; identity by default.
        base_position: ``(3,)`` or ``(..., 3)``; origin by default.

    Returns:
        ``rotations (..., N, 3, 3)``: module frame axes in world coordinates;
        ``origins (..., N, 3)``: module joint positions (m, world);
        ``end_effector (..., 3)`` (m, world).
    """
    angles = np.asarray(angles, dtype=float)
    batch = angles.shape[:-2]
    n = angles.shape[-2]
    lengths = np.broadcast_to(np.asarray(lengths, dtype=float), batch + (n,))
    local = module_rotation(angles)
    rot = np.broadcast_to(np.eye(3) if base_rotation is None else base_rotation, batch + (3, 3))
    pos = np.broadcast_to(np.zeros(3) if base_position is None else base_position, batch + (3,))
    rotations = np.empty(batch + (n, 3, 3))
    origins = np.empty(batch + (n, 3))
    for i in range(n):
        if i > 0:
            # Trans(0, 0, l_{i-1}) in the parent's frame: the parent's z axis times its length.
            pos = pos + rot[..., :, 2] * lengths[..., i - 1, None]
        rot = rot @ local[..., i, :, :]
        rotations[..., i, :, :] = rot
        origins[..., i, :] = pos
    end_effector = pos + rot[..., :, 2] * lengths[..., n - 1, None]
    return rotations, origins, end_effector


def to_local(rotations: np.ndarray, origins: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points ``(..., 3)`` seen from every module frame → ``(..., N, 3)``: ``R_iᵀ (p − o_i)``."""
    rel = points[..., None, :] - origins
    return np.einsum("...ji,...j->...i", rotations, rel)


def to_world(rotations: np.ndarray, origins: np.ndarray, local_points: np.ndarray) -> np.ndarray:
    """Inverse of :func:`to_local`: ``(..., N, 3)`` module-frame points → world ``(..., N, 3)``."""
    return np.einsum("...ij,...j->...i", rotations, local_points) + origins


def _unit_clip(x: np.ndarray) -> np.ndarray:
    """``np.clip(x, 0, 1)``, NaN kept, without ``np.clip``'s Python-level wrapper."""
    return np.minimum(np.maximum(x, 0.0), 1.0)


def closest_points_segments(
    p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest points between segments ``[p1, q1]`` and ``[p2, q2]``, broadcasting over ``(..., 3)``.

    Degenerate segments (points) are handled, so a sphere is a segment of zero length.
    Returns ``(c1, c2)``, the closest point on each segment (Ericson, *Real-Time
    Collision Detection*, 5.1.9).
    """
    d1 = q1 - p1
    d2 = q2 - p2
    r = p1 - p2
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    safe_a = np.where(a > _EPS, a, 1.0)
    safe_e = np.where(e > _EPS, e, 1.0)
    denom = a * e - b * b
    safe_denom = np.where(denom > _EPS, denom, 1.0)
    # General case; parallel segments (denom ≈ 0) start from s = 0.
    s = np.where(denom > _EPS, _unit_clip((b * f - c * e) / safe_denom), 0.0)
    t = (b * s + f) / safe_e
    # Clamp t and recompute s for the clamped t.
    s = np.where(t < 0.0, _unit_clip(-c / safe_a), np.where(t > 1.0, _unit_clip((b - c) / safe_a), s))
    t = _unit_clip(t)
    # Degenerate first segment: s = 0, t from the point-segment projection.
    point1 = a <= _EPS
    s = np.where(point1, 0.0, s)
    t = np.where(point1, _unit_clip(f / safe_e), t)
    # Degenerate second segment: t = 0, s from projecting p2 onto segment 1.
    point2 = e <= _EPS
    t = np.where(point2, 0.0, t)
    s = np.where(point2 & ~point1, _unit_clip(-c / safe_a), s)
    c1 = p1 + d1 * s[..., None]
    c2 = p2 + d2 * t[..., None]
    return c1, c2

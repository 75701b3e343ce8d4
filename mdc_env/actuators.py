"""Actuator model: turns a commanded joint velocity into one that respects the limits.

The same rule drives every backend, so limits mean the same everywhere. From the
measured joint state ``(q, q̇)`` and a control period ``dt`` the commanded velocity is

1. clipped to ``±max_velocity``;
2. kept within ``q̇ ± max_acceleration · dt`` (acceleration limit);
3. kept small enough to stop exactly at ``±joint_limit`` decelerating by at most
   ``max_acceleration · dt`` per step (the exact discrete braking distance), so
   ``q + v · dt`` never crosses the limit. Should the two ever disagree (a state
   the rule itself never produces, e.g. after a contact), the range limit wins.

Failed joints get velocity 0 (a brake locks them at once).
"""

from __future__ import annotations

import numpy as np

from mdc_env import kernels

__all__ = ["braking_speed", "limit_velocity"]


def braking_speed(room: np.ndarray, a_max: np.ndarray, dt: float) -> np.ndarray:
    """Largest speed from which the steps ``v, v − h, v − 2h, …`` (``h = a·dt``) stop within ``room`` (rad).

    The distance covered from ``v`` in ``[m·h, (m+1)·h)`` is ``dt·((m+1)·v − h·m(m+1)/2)``; inverting it
    exactly (not the continuous ``v²/2a``) keeps every later step within the acceleration limit.
    """
    h = a_max * dt
    room = np.maximum(room, 0.0)
    m = np.floor((np.sqrt(1.0 + 8.0 * room / (dt * h)) - 1.0) / 2.0)
    return (room / dt + h * m * (m + 1.0) / 2.0) / (m + 1.0)


def limit_velocity(
    target: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    joint_limit: np.ndarray,
    max_velocity: np.ndarray,
    max_acceleration: np.ndarray,
    dt: float,
    healthy: np.ndarray | None = None,
) -> np.ndarray:
    """Commanded joint velocities (rad/s) within every limit; all arrays broadcast ``(..., N, 2)``.

    ``joint_limit``, ``max_velocity`` and ``max_acceleration`` may be ``(N, 1)`` per module.
    ``healthy`` (``(..., N)`` bool) zeroes the command of failed modules.
    """
    if not _per_module_shapes(target, q, qd, joint_limit, max_velocity, max_acceleration, healthy):
        return _limit_velocity_numpy(target, q, qd, joint_limit, max_velocity, max_acceleration, dt, healthy)
    out = np.empty(target.shape)
    arrays = [target, q, qd, joint_limit, max_velocity, max_acceleration]
    try:  # the env's own arrays are laid out as the kernel takes them
        kernels.compiled.limit_velocity(*arrays, float(dt), healthy, out)
    except TypeError:  # views, other dtypes: converted first
        arrays = [np.ascontiguousarray(a, dtype=float) for a in arrays]
        mask = None if healthy is None else np.ascontiguousarray(healthy, dtype=bool)
        kernels.compiled.limit_velocity(*arrays, float(dt), mask, out)
    return out


def _per_module_shapes(target, q, qd, joint_limit, max_velocity, max_acceleration, healthy) -> bool:
    """Whether the arguments have the compiled kernel's layout: ``(..., N, 2)`` joints, ``(N, 1)`` limits.

    (The kernel itself checks dtypes and contiguity, and raises ``TypeError`` for anything else.)
    """
    shape = getattr(target, "shape", None)
    if shape is None or len(shape) < 2 or shape[-1] != 2 or getattr(q, "shape", None) != shape:
        return False
    column = (shape[-2], 1)
    return (
        getattr(qd, "shape", None) == shape
        and getattr(joint_limit, "shape", None) == column
        and getattr(max_velocity, "shape", None) == column
        and getattr(max_acceleration, "shape", None) == column
        and (healthy is None or getattr(healthy, "shape", None) == shape[:-1])
    )


def _limit_velocity_numpy(
    target: np.ndarray,
    q: np.ndarray,
    qd: np.ndarray,
    joint_limit: np.ndarray,
    max_velocity: np.ndarray,
    max_acceleration: np.ndarray,
    dt: float,
    healthy: np.ndarray | None = None,
) -> np.ndarray:
    """The numpy reference of :func:`limit_velocity` (any broadcastable shapes)."""
    # np.minimum/np.maximum: the same values as np.clip without its Python-level wrapper.
    v = np.minimum(np.maximum(target, -max_velocity), max_velocity)
    dv = max_acceleration * dt
    v = np.minimum(np.maximum(v, qd - dv), qd + dv)
    # Room to the upper and the lower stop in one call (elementwise the same as two).
    up, down = braking_speed(np.array((joint_limit - q, joint_limit + q)), max_acceleration, dt)
    v = np.minimum(v, np.maximum(up, 0.0))
    v = np.maximum(v, -np.maximum(down, 0.0))
    if healthy is not None:
        v = np.where(healthy[..., None], v, 0.0)
    return v


limit_velocity = kernels.choose("limit_velocity", limit_velocity, _limit_velocity_numpy)

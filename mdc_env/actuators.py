"""Actuator model: turns a commanded joint velocity into one that respects the limits.

The same rule drives every backend, so limits mean the same everywhere. From the
measured joint state ``(q, q̇)`` and a control period ``dt`` the commanded velocity is

1. clipped to ``±max_velocity``;
2. kept within ``q̇ ± max_acceleration · dt`` (acceleration limit);
3. kept small enough to stop before ``±joint_limit`` decelerating at
   ``max_acceleration`` (discrete braking distance), and never so large that
   ``q + v · dt`` would cross the limit. The position limit wins over the
   acceleration limit when the two disagree (a hard stop).

Failed joints get velocity 0 (a brake locks them at once).
"""

from __future__ import annotations

import numpy as np

__all__ = ["limit_velocity"]


def _braking_speed(room: np.ndarray, a_max: np.ndarray, dt: float) -> np.ndarray:
    """Largest speed from which steps of ``v, v − a·dt, …`` stop within ``room`` (rad)."""
    half = 0.5 * a_max * dt
    return -half + np.sqrt(half * half + 2.0 * a_max * np.maximum(room, 0.0))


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
    v = np.clip(target, -max_velocity, max_velocity)
    dv = max_acceleration * dt
    v = np.clip(v, qd - dv, qd + dv)
    up = np.minimum(_braking_speed(joint_limit - q, max_acceleration, dt), (joint_limit - q) / dt)
    down = np.minimum(_braking_speed(joint_limit + q, max_acceleration, dt), (joint_limit + q) / dt)
    v = np.minimum(v, np.maximum(up, 0.0))
    v = np.maximum(v, -np.maximum(down, 0.0))
    if healthy is not None:
        v = np.where(healthy[..., None], v, 0.0)
    return v

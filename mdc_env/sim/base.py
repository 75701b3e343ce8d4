"""The small physics interface the env talks to; backends implement it.

The env owns everything else (actuator limits, kinematics, sensing, reward), so a
backend only moves joints, reports their state and reports contacts.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from mdc_env.arm import ArmSpec
from mdc_env.obstacles import Obstacle

__all__ = ["SimBackend"]


class SimBackend(Protocol):
    """Physics of one arm among static obstacles. Joint arrays are ``(N, 2)``, columns ``(θx, θy)``."""

    #: control period (s): one :meth:`step` advances the world by this much
    control_dt: float

    # Optional: a backend that computes the arm's geometry itself (the kinematic one) may
    # expose it as ``pose`` (a :class:`mdc_env.core.Geometry` at the current joint angles)
    # so the env does not compute it twice; the env reads it with ``getattr(sim, "pose", None)``.

    def build(self, arm: ArmSpec, obstacles: Sequence[Obstacle]) -> None:
        """(Re)create the world from scratch: the arm and the obstacles, nothing else."""

    def set_joint_state(self, angles: np.ndarray, velocities: np.ndarray) -> None:
        """Teleport the joints (rad, rad/s)."""

    def step(self, velocities: np.ndarray, locked: np.ndarray, clearance: float | None = None) -> None:
        """Track the commanded joint velocities (rad/s) for one control period; ``locked`` (N,) modules hold still.

        ``clearance``, if the caller knows it, is the arm's surface-to-obstacle clearance (m) at the
        step's start; a backend may use it to skip contact work when no link can reach an obstacle.
        """

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured joint angles (rad) and velocities (rad/s)."""

    def contacts(self) -> np.ndarray:
        """``(N,)`` number of obstacles each module's link touches now."""

    def render(self, width: int, height: int, target: np.ndarray, distance: float) -> np.ndarray:
        """An ``(height, width, 3)`` uint8 picture looking at ``target`` (world m)."""

    def close(self) -> None:
        """Free every resource; calling it twice is fine."""

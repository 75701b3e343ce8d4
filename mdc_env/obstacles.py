"""Static obstacles and the arm–obstacle geometry queries (proximity, clearance).

Every obstacle is a capsule: a segment with a radius. A :class:`Bar` is a finite
capsule between two points; a :class:`Sphere` is a capsule of zero length. The
arm's links are capsules too (the link axis with the module's ``radius``), so one
segment–segment distance serves proximity, clearance and the kinematic contacts.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from mdc_env.kinematics import closest_points_segments

__all__ = ["Bar", "Sphere", "Obstacle", "ObstacleArrays", "obstacle_arrays", "link_obstacle_geometry"]


def _point(owner: str, name: str, value: object) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{owner}.{name} must have shape (3,) in metres, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{owner}.{name} must be finite, got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _radius(owner: str, value: object) -> float:
    try:
        r = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TypeError(f"{owner}.radius must be a real number in metres, got {value!r}") from None
    if not math.isfinite(r) or r <= 0.0:
        raise ValueError(f"{owner}.radius must be positive and finite, got {value!r}")
    return r


@dataclass(frozen=True)
class Bar:
    """A static bar: a capsule of ``radius`` (m) around the segment ``start``→``end`` (world m)."""

    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius: float = 0.01

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _point("Bar", "start", self.start))
        object.__setattr__(self, "end", _point("Bar", "end", self.end))
        object.__setattr__(self, "radius", _radius("Bar", self.radius))
        # np.allclose's test (rtol 1e-5, atol 1e-8) on three floats, without its array machinery.
        if all(abs(a - b) <= 1e-8 + 1e-5 * abs(b) for a, b in zip(self.start, self.end, strict=True)):
            raise ValueError(f"Bar.start and Bar.end must differ, got {self.start} twice (use Sphere for a point)")


@dataclass(frozen=True)
class Sphere:
    """A static sphere of ``radius`` (m) at ``center`` (world m)."""

    center: tuple[float, float, float]
    radius: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", _point("Sphere", "center", self.center))
        object.__setattr__(self, "radius", _radius("Sphere", self.radius))

    @property
    def start(self) -> tuple[float, float, float]:
        return self.center

    @property
    def end(self) -> tuple[float, float, float]:
        return self.center


Obstacle = Bar | Sphere


@dataclass(frozen=True)
class ObstacleArrays:
    """Obstacles as arrays: ``starts``/``ends`` ``(M, 3)`` and ``radii`` ``(M,)``."""

    starts: np.ndarray
    ends: np.ndarray
    radii: np.ndarray

    def __len__(self) -> int:
        return int(self.radii.shape[0])


def obstacle_arrays(obstacles: Iterable[Obstacle]) -> ObstacleArrays:
    obstacles = tuple(obstacles)
    for k, ob in enumerate(obstacles):
        if not isinstance(ob, (Bar, Sphere)):
            raise TypeError(f"obstacles[{k}] must be a Bar or a Sphere, got {ob!r}")
    if not obstacles:
        empty = np.zeros((0, 3))
        return ObstacleArrays(empty, empty.copy(), np.zeros(0))
    return ObstacleArrays(
        starts=np.array([ob.start for ob in obstacles], dtype=float),
        ends=np.array([ob.end for ob in obstacles], dtype=float),
        radii=np.array([ob.radius for ob in obstacles], dtype=float),
    )


def link_obstacle_geometry(
    origins: np.ndarray, tips: np.ndarray, obstacles: ObstacleArrays
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distance from every link axis to every obstacle surface.

    Args:
        origins, tips: ``(..., N, 3)`` link axis end points (world m).
        obstacles: ``M`` capsules.

    Returns:
        ``axis_distance (..., N, M)``: link axis to obstacle surface (m, negative inside);
        ``axis_point (..., N, M, 3)``: closest point on each link axis;
        ``surface_point (..., N, M, 3)``: closest point on each obstacle surface.
    """
    p1 = origins[..., :, None, :]
    q1 = tips[..., :, None, :]
    c1, c2 = closest_points_segments(p1, q1, obstacles.starts, obstacles.ends)
    delta = c1 - c2
    centre_distance = np.sqrt(np.einsum("...i,...i->...", delta, delta))
    axis_distance = centre_distance - obstacles.radii
    # Surface point: from the obstacle's core segment towards the axis point, by its radius.
    direction = delta / np.maximum(centre_distance, 1e-12)[..., None]
    surface_point = c2 + direction * obstacles.radii[..., None]
    return axis_distance, c1, surface_point

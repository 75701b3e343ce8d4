"""Figures like the paper's (figs. 4-7) and GIF videos, headless (matplotlib's Agg backend).

Every function takes a :class:`Trajectory` recorded by :func:`baselines.evaluate.run_episode`
and writes one file. Lengths are drawn in millimetres and angles in degrees, as in the paper.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mdc_env.arm import ArmSpec  # noqa: E402
from mdc_env.core import ArmConstants, BatchObstacles, geometry  # noqa: E402
from mdc_env.kinematics import forward_kinematics  # noqa: E402
from mdc_env.obstacles import Bar, Obstacle  # noqa: E402

__all__ = [
    "Trajectory",
    "arm_points",
    "plot_angles",
    "plot_end_effector",
    "plot_path",
    "plot_proximity",
    "plot_summary",
    "sensor_distances",
    "write_video",
]


@dataclass
class Trajectory:
    """One recorded episode: ``T + 1`` samples (the reset state and every step).

    ``times`` (s), ``angles`` ``(T+1, N, 2)`` rad, ``end_effector`` ``(T+1, 3)`` world m,
    ``goal`` ``(3,)`` world m, the arm, the obstacles, and a title for figures. Optionally the
    sensors: ``proximity`` ``(T+1, N)`` bool, each module's sensor as the env reported it, and
    ``obstacle_distance`` ``(T+1, N, M)`` m, link axis to each obstacle's surface
    (:func:`sensor_distances`), which tells which obstacle a firing sensor sees.
    """

    times: np.ndarray
    angles: np.ndarray
    end_effector: np.ndarray
    goal: np.ndarray
    arm: ArmSpec
    obstacles: tuple[Obstacle, ...]
    title: str = ""
    proximity: np.ndarray | None = None
    obstacle_distance: np.ndarray | None = None


def sensor_distances(arm: ArmSpec, obstacles: Sequence[Obstacle], angles: np.ndarray) -> np.ndarray:
    """``(T, N, M)`` m: every link axis to every obstacle surface at joint angles ``(T, N, 2)`` rad
    (the distance the proximity sensors compare with their range)."""
    angles = np.asarray(angles, dtype=float)
    if not obstacles:
        return np.zeros(angles.shape[:2] + (0,))
    batch = BatchObstacles.from_lists([tuple(obstacles)] * angles.shape[0])
    return geometry(angles, ArmConstants.from_arm(arm), batch).axis_distance


def arm_points(arm: ArmSpec, angles: np.ndarray) -> np.ndarray:
    """Joint positions and the end effector, ``(..., N + 1, 3)`` world m, for joint angles ``(..., N, 2)``."""
    _, origins, ee = forward_kinematics(angles, arm.lengths, arm.base_rotation, np.array(arm.base_position))
    return np.concatenate([origins, ee[..., None, :]], axis=-2)


def _snapshot_indices(end_effector: np.ndarray, snapshots: int) -> np.ndarray:
    """Samples evenly spaced along the end-effector path (so fast motion is not skipped), ends included."""
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(end_effector, axis=0), axis=1))])
    if arc[-1] <= 0.0:
        return np.array([0, len(arc) - 1])
    wanted = np.linspace(0.0, arc[-1], max(2, snapshots))
    indices = np.searchsorted(arc, wanted).clip(0, len(arc) - 1)
    return np.unique(np.concatenate([indices, [len(arc) - 1]]))


def _draw_path(ax, traj: Trajectory, snapshots: int) -> None:
    mm = 1000.0
    indices = _snapshot_indices(traj.end_effector, snapshots)
    points = arm_points(traj.arm, traj.angles[indices]) * mm
    shades = plt.cm.viridis(np.linspace(0.0, 0.9, len(indices)))
    for k, (arm_pose, colour) in enumerate(zip(points, shades, strict=False)):
        label = f"arm at t = {traj.times[indices[k]]:.1f} s" if k in (0, len(indices) - 1) else None
        ax.plot(*arm_pose.T, "-o", color=colour, markersize=2.5, linewidth=1.5, alpha=0.8, label=label)
    ee = traj.end_effector * mm
    ax.plot(*ee.T, color="crimson", linewidth=1.2, label="end-effector path")
    ax.scatter(*(traj.goal * mm), color="green", marker="*", s=120, label="goal", depthshade=False)
    for ob in traj.obstacles:
        if isinstance(ob, Bar):
            seg = np.array([ob.start, ob.end]) * mm
            ax.plot(*seg.T, color="royalblue", linewidth=4, alpha=0.7)
        else:
            ax.scatter(*(np.array(ob.center) * mm), color="royalblue", s=(ob.radius * mm) ** 2 / 4, alpha=0.7)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    _equal_axes(ax, np.concatenate([points.reshape(-1, 3), ee, traj.goal[None] * mm]))
    ax.legend(loc="upper left", fontsize=7)


def _equal_axes(ax, points: np.ndarray) -> None:
    centre = (points.max(axis=0) + points.min(axis=0)) / 2
    half = max(float(np.max(points.max(axis=0) - points.min(axis=0))) / 2, 50.0)
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=False):
        setter(c - half, c + half)


def _draw_angles(axes: Sequence, traj: Trajectory) -> None:
    degrees = np.degrees(traj.angles)
    firing = _firing(traj)
    for column, (ax, name) in enumerate(zip(axes, ("θx", "θy"), strict=False)):
        for i in range(degrees.shape[1]):
            (line,) = ax.plot(traj.times, degrees[:, i, column], label=f"module {i + 1}")
            if firing is not None and firing[:, i].any():
                # A wide pale band under the curve while the module's sensor fires (fig. 6's hindered motions).
                marked = np.where(firing[:, i], degrees[:, i, column], np.nan)
                ax.plot(traj.times, marked, color=line.get_color(), linewidth=6, alpha=0.3, solid_capstyle="butt")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)" if firing is None else "time (s); wide pale band: the module's sensor fires")
    axes[0].legend(fontsize=7, ncol=3)


def _firing(traj: Trajectory) -> np.ndarray | None:
    """``(T+1, N)`` bool: each module's sensor fires (as recorded), or ``None`` without sensor data."""
    if traj.proximity is not None:
        return np.asarray(traj.proximity, dtype=bool)
    if traj.obstacle_distance is not None:
        return _sensed_obstacles(traj).any(axis=2)
    return None


def _sensed_obstacles(traj: Trajectory) -> np.ndarray:
    """``(T+1, N, M)`` bool: module ``i``'s sensor fires with obstacle ``m`` inside its range."""
    assert traj.obstacle_distance is not None
    within = traj.obstacle_distance <= traj.arm.column("sensor_range")[None, :, None]
    if traj.proximity is not None:
        within &= np.asarray(traj.proximity, dtype=bool)[:, :, None]
    return within


def _draw_end_effector(axes: Sequence, traj: Trajectory) -> None:
    mm = 1000.0
    ee = traj.end_effector * mm
    to_goal = traj.goal * mm - ee
    for ax, data, what in ((axes[0], ee, "EE position (mm)"), (axes[1], to_goal, "goal − EE (mm)")):
        for k, axis in enumerate("xyz"):
            ax.plot(traj.times, data[:, k], label=axis)
        ax.set_ylabel(what)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[1].plot(traj.times, np.linalg.norm(to_goal, axis=1), "k--", label="distance")
    axes[1].legend(fontsize=7)
    axes[-1].set_xlabel("time (s)")


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_path(traj: Trajectory, path: str | Path, snapshots: int = 8) -> Path:
    """3-D end-effector path with obstacles and arm snapshots (like figs. 4 and 5)."""
    fig = plt.figure(figsize=(6.5, 6))
    ax = fig.add_subplot(projection="3d")
    _draw_path(ax, traj, snapshots)
    ax.set_title(traj.title)
    return _save(fig, path)


def plot_angles(traj: Trajectory, path: str | Path) -> Path:
    """Every module's actuator angles over time (like fig. 6)."""
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    _draw_angles(axes, traj)
    axes[0].set_title(f"actuator angles — {traj.title}")
    fig.tight_layout()
    return _save(fig, path)


def plot_end_effector(traj: Trajectory, path: str | Path) -> Path:
    """End-effector position and end-effector → goal vector over time (like fig. 7)."""
    fig, axes = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
    _draw_end_effector(axes, traj)
    axes[0].set_title(f"end effector — {traj.title}")
    fig.tight_layout()
    return _save(fig, path)


def plot_summary(traj: Trajectory, path: str | Path, snapshots: int = 8) -> Path:
    """One picture with the 3-D path, the actuator angles and the end-effector curves."""
    fig = plt.figure(figsize=(12, 7.5))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1.0))
    _draw_path(fig.add_subplot(grid[:, 0], projection="3d"), traj, snapshots)
    angle_axes = grid[0, 1].subgridspec(2, 1, hspace=0.05)
    ee_axes = grid[1, 1].subgridspec(2, 1, hspace=0.05)
    top = [fig.add_subplot(angle_axes[k]) for k in range(2)]
    bottom = [fig.add_subplot(ee_axes[k]) for k in range(2)]
    _draw_angles(top, traj)
    _draw_end_effector(bottom, traj)
    for ax in (top[0], bottom[0]):
        ax.tick_params(labelbottom=False)
    fig.suptitle(traj.title)
    fig.tight_layout()
    return _save(fig, path)


#: Obstacle colours of the sensor figure, in the episode's obstacle order (cycled).
_OBSTACLE_COLOURS = ("tab:orange", "tab:purple", "tab:cyan", "tab:brown", "tab:pink", "tab:olive")


def _obstacle_label(obstacle: Obstacle, index: int) -> str:
    mm = 1000.0
    if isinstance(obstacle, Bar):
        mid = (np.array(obstacle.start) + np.array(obstacle.end)) / 2 * mm
        return f"bar {index + 1} (centre {mid[0]:.0f}, {mid[1]:.0f}, {mid[2]:.0f} mm)"
    centre = np.array(obstacle.center) * mm
    return f"sphere {index + 1} (centre {centre[0]:.0f}, {centre[1]:.0f}, {centre[2]:.0f} mm)"


def plot_proximity(traj: Trajectory, path: str | Path) -> Path:
    """Which module's proximity sensor fired, on which obstacle, and when: one row per module
    (the end effector's at the top), each obstacle's distance from the link axis over time, shaded
    in the obstacle's colour while the module senses it. Needs ``traj.obstacle_distance``."""
    if traj.obstacle_distance is None:
        raise ValueError("the trajectory has no sensor data (record it with run_episode(..., record=True))")
    mm = 1000.0
    distance = traj.obstacle_distance * mm
    sensed = _sensed_obstacles(traj)
    n = traj.arm.num_modules
    ranges = traj.arm.column("sensor_range") * mm
    radii = traj.arm.column("radius") * mm
    ceiling = 3.0 * float(ranges.max())
    fig, axes = plt.subplots(n, 1, figsize=(7, 1.0 + 0.75 * n), sharex=True, squeeze=False)
    for row, ax in enumerate(axes[:, 0]):
        i = n - 1 - row  # the end effector's module on top, as the arm stands
        for m, obstacle in enumerate(traj.obstacles):
            colour = _OBSTACLE_COLOURS[m % len(_OBSTACLE_COLOURS)]
            label = _obstacle_label(obstacle, m) if row == 0 else None
            ax.plot(traj.times, np.minimum(distance[:, i, m], ceiling), color=colour, linewidth=1.2, label=label)
            ax.fill_between(
                traj.times,
                0,
                1,
                where=sensed[:, i, m],
                step="mid",
                color=colour,
                alpha=0.3,
                transform=ax.get_xaxis_transform(),
                linewidth=0,
            )
        ax.axhline(ranges[i], color="k", linestyle="--", linewidth=0.8)
        ax.axhline(radii[i], color="k", linestyle=":", linewidth=0.8)
        ax.set_ylim(0.0, ceiling)
        ax.set_ylabel(f"module_{i}\n(link {i + 1})", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)", fontsize=8)
    fig.supylabel(f"link axis → obstacle surface (mm, shown up to {ceiling:.0f}); shaded: sensed", fontsize=8)
    fig.text(0.99, 0.005, "dashed: sensor range · dotted: link radius (contact)", ha="right", va="bottom", fontsize=7)
    axes[0, 0].set_title(f"proximity sensors — {traj.title}", fontsize=9)
    fig.tight_layout()
    return _save(fig, path)


def write_video(frames: Sequence[np.ndarray], path: str | Path, fps: float = 10.0) -> Path:
    """Write ``rgb_array`` frames as a GIF (or MP4 when the imageio-ffmpeg plugin is installed)."""
    import imageio.v2 as imageio

    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        # imageio's pillow GIF writer takes the frame duration in milliseconds.
        imageio.mimsave(path, [np.asarray(f, dtype=np.uint8) for f in frames], duration=1000.0 / fps, loop=0)
        return path
    try:
        imageio.mimsave(path, [np.asarray(f, dtype=np.uint8) for f in frames], fps=fps)
    except (ImportError, ValueError, RuntimeError) as err:
        raise RuntimeError(
            f"cannot write {path.suffix} video ({err}); use a .gif path or pip install imageio-ffmpeg"
        ) from err
    return path

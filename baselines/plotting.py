"""Figures like the paper's (figs. 4-7) and GIF videos, headless (matplotlib's Agg backend).

Every function takes a :class:`Trajectory` recorded by :func:`mdc_baselines.evaluate.run_episode`
and writes one file. Lengths are drawn in millimetres and angles in degrees, as in the paper.
Video frames (:class:`VideoFrames`) are drawn from the trajectory too, so they look the same
on every physics backend and show what the env's own ``rgb_array`` pictures do not: the goal,
the sensor shells of modules whose proximity sensor fires, the time and the distance to goal.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from mpl_toolkits.mplot3d import proj3d  # noqa: E402

from mdc_env.arm import ArmSpec  # noqa: E402
from mdc_env.core import ArmConstants, BatchObstacles, geometry  # noqa: E402
from mdc_env.kinematics import forward_kinematics  # noqa: E402
from mdc_env.obstacles import Bar, Obstacle  # noqa: E402

__all__ = [
    "DEFAULT_VIDEO_SIZE",
    "Trajectory",
    "VideoFrames",
    "arm_points",
    "plot_angles",
    "plot_end_effector",
    "plot_path",
    "plot_proximity",
    "plot_summary",
    "scene_limits",
    "sensor_distances",
    "write_trajectory_video",
    "write_video",
]

#: Video frame size (width, height) in pixels unless asked otherwise.
DEFAULT_VIDEO_SIZE = (640, 480)
_MM = 1000.0
_OBSTACLE_COLOUR = "royalblue"
_GOAL_COLOUR = "green"
_ARM_COLOUR = (0.85, 0.55, 0.15)  # the PyBullet backend's arm colour
_FIRING_COLOUR = "red"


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


def _draw_obstacles(ax, obstacles: Sequence[Obstacle]) -> None:
    """Bars as thick segments and spheres as discs, one legend entry per kind."""
    labelled: set[str] = set()
    for ob in obstacles:
        kind = "obstacle bar" if isinstance(ob, Bar) else "obstacle sphere"
        label = None if kind in labelled else kind
        labelled.add(kind)
        if isinstance(ob, Bar):
            seg = np.array([ob.start, ob.end]) * _MM
            ax.plot(*seg.T, color=_OBSTACLE_COLOUR, linewidth=4, alpha=0.7, label=label)
        else:
            size = (ob.radius * _MM) ** 2 / 4
            ax.scatter(*(np.array(ob.center) * _MM), color=_OBSTACLE_COLOUR, s=size, alpha=0.7, label=label)


def _draw_path(ax, traj: Trajectory, snapshots: int) -> None:
    indices = _snapshot_indices(traj.end_effector, snapshots)
    points = arm_points(traj.arm, traj.angles[indices]) * _MM
    shades = plt.cm.viridis(np.linspace(0.0, 0.9, len(indices)))
    for k, (arm_pose, colour) in enumerate(zip(points, shades, strict=False)):
        label = f"arm at t = {traj.times[indices[k]]:.1f} s" if k in (0, len(indices) - 1) else None
        ax.plot(*arm_pose.T, "-o", color=colour, markersize=2.5, linewidth=1.5, alpha=0.8, label=label)
    ee = traj.end_effector * _MM
    ax.plot(*ee.T, color="crimson", linewidth=1.2, label="end-effector path")
    ax.scatter(*(traj.goal * _MM), color=_GOAL_COLOUR, marker="*", s=120, label="goal", depthshade=False)
    _draw_obstacles(ax, traj.obstacles)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    _equal_axes(ax, scene_limits(traj, points.reshape(-1, 3) / _MM))
    ax.legend(loc="upper left", fontsize=7)


def _obstacle_corners(obstacle: Obstacle) -> np.ndarray:
    """``(2, 3)`` m: the lower and upper corners of the box around an obstacle, its radius included."""
    ends = np.array([obstacle.start, obstacle.end])
    return np.array([ends.min(axis=0) - obstacle.radius, ends.max(axis=0) + obstacle.radius])


def scene_limits(traj: Trajectory, arm_points_m: np.ndarray | None = None) -> np.ndarray:
    """``(3, 2)`` mm: x, y and z limits of equal span around the arm, the end-effector path, the goal
    and every obstacle (so no obstacle is cut off). ``arm_points_m`` ``(K, 3)`` world m: the arm
    points to keep in view (default every joint of every sample)."""
    if arm_points_m is None:
        arm_points_m = arm_points(traj.arm, traj.angles).reshape(-1, 3)
    parts = [np.asarray(arm_points_m, dtype=float), traj.end_effector, traj.goal[None]]
    parts += [_obstacle_corners(ob) for ob in traj.obstacles]
    points = np.concatenate(parts) * _MM
    centre = (points.max(axis=0) + points.min(axis=0)) / 2
    half = max(float(np.max(points.max(axis=0) - points.min(axis=0))) / 2, 50.0)
    return np.stack([centre - half, centre + half], axis=1)


def _equal_axes(ax, limits: np.ndarray) -> None:
    for setter, (low, high) in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), limits, strict=True):
        setter(low, high)
    ax.set_box_aspect((1.0, 1.0, 1.0))  # a millimetre is as long on every axis


def _draw_angles(axes: Sequence, traj: Trajectory) -> None:
    degrees = np.degrees(traj.angles)
    firing = _firing(traj)
    banded = firing is not None and bool(firing.any())
    for column, (ax, name) in enumerate(zip(axes, ("θx", "θy"), strict=False)):
        for i in range(degrees.shape[1]):
            (line,) = ax.plot(traj.times, degrees[:, i, column], label=f"module {i + 1}")
            if banded and firing[:, i].any():
                # A wide pale band under the curve while the module's sensor fires (fig. 6's hindered motions).
                marked = np.where(firing[:, i], degrees[:, i, column], np.nan)
                ax.plot(traj.times, marked, color=line.get_color(), linewidth=6, alpha=0.3, solid_capstyle="butt")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
    # The key to the bands only where there are bands.
    axes[-1].set_xlabel("time (s); wide pale band: the module's sensor fires" if banded else "time (s)")
    # Above the axes, one row: inside them it covers a curve (module 1's θx ends low, others high).
    columns = min(degrees.shape[1], 8)
    axes[0].legend(fontsize=7, ncol=columns, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)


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


def _capsule_mesh(start: np.ndarray, end: np.ndarray, radius: float, around: int = 16, rows: int = 5):
    """X, Y, Z grids of a capsule's surface: ``radius`` around the segment ``start``→``end`` (same units)."""
    axis = end - start
    length = float(np.linalg.norm(axis))
    u = axis / length if length > 0 else np.array([0.0, 0.0, 1.0])
    helper = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    v = np.cross(u, helper)
    v /= np.linalg.norm(v)
    w = np.cross(u, v)
    theta = np.linspace(0.0, 2.0 * np.pi, around)
    # Polar angle from the start's pole to the equator, then from the end's equator to its pole.
    phi = np.concatenate([np.linspace(np.pi, np.pi / 2, rows), np.linspace(np.pi / 2, 0.0, rows)])
    along = radius * np.cos(phi) + np.where(np.arange(2 * rows) < rows, 0.0, length)
    ring = radius * np.sin(phi)
    circle = np.cos(theta)[:, None] * v + np.sin(theta)[:, None] * w  # (around, 3)
    points = start + along[:, None, None] * u + ring[:, None, None] * circle[None]
    return points[..., 0], points[..., 1], points[..., 2]


def _sample_step(times: np.ndarray) -> float:
    """The control period (s) of a recorded episode, from its sample times (0.1 s if there is one sample)."""
    steps = np.diff(np.asarray(times, dtype=float))
    return float(np.median(steps)) if steps.size and np.median(steps) > 0 else 0.1


class VideoFrames:
    """Pictures of a recorded episode, one per sample, ``size`` = (width, height) pixels.

    Each shows the arm (joints as dots), the end-effector path so far, the goal (a green star
    drawn over everything), the obstacles, and, for every module whose proximity sensor fires,
    its link in red inside a translucent red shell of the sensor's range; a caption gives the
    time (s), the distance to goal (mm) and the firing modules. The view is fixed for the whole
    episode (:func:`scene_limits`), so motion reads as motion.
    """

    def __init__(self, traj: Trajectory, size: tuple[int, int] = DEFAULT_VIDEO_SIZE) -> None:
        width, height = size
        if width < 1 or height < 1:
            raise ValueError(f"frame size must be at least 1 x 1 pixels, got {width} x {height}")
        self.traj = traj
        self.size = (int(width), int(height))
        self._joints = arm_points(traj.arm, traj.angles) * _MM  # (T+1, N+1, 3)
        self._firing = _firing(traj)
        self._ranges = traj.arm.column("sensor_range") * _MM
        self._distance = np.linalg.norm(traj.goal[None] - traj.end_effector, axis=1) * _MM
        self._build_figure()

    def __len__(self) -> int:
        return len(self.traj.times)

    def _build_figure(self) -> None:
        width, height = self.size
        dpi = 100.0
        self._fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        FigureCanvasAgg(self._fig)
        font = max(5.0, 8.0 * min(width / 640.0, height / 480.0))
        ax = self._fig.add_axes((0.0, 0.0, 1.0, 0.88), projection="3d")
        _equal_axes(ax, scene_limits(self.traj))
        for setter, name in zip((ax.set_xlabel, ax.set_ylabel, ax.set_zlabel), "xyz", strict=True):
            setter(f"{name} (mm)", fontsize=font, labelpad=-2)
        ax.tick_params(labelsize=font * 0.8, pad=0)
        _draw_obstacles(ax, self.traj.obstacles)
        # What changes from frame to frame is animated: drawn over a saved background, in this order.
        (self._path,) = ax.plot([], [], [], color="0.45", linewidth=1.0, animated=True)
        (self._arm,) = ax.plot([], [], [], "-o", color=_ARM_COLOUR, linewidth=3, markersize=3, animated=True)
        (self._sensing,) = ax.plot([], [], [], color=_FIRING_COLOUR, linewidth=4, animated=True)
        goal = self.traj.goal * _MM
        (self._goal,) = ax.plot(*goal[:, None], "*", color=_GOAL_COLOUR, markersize=font * 2, animated=True)
        handles = [
            Line2D([], [], color=_ARM_COLOUR, linewidth=3, marker="o", markersize=3, label="arm"),
            Line2D([], [], color="0.45", label="end-effector path"),
            Line2D([], [], color=_GOAL_COLOUR, marker="*", linestyle="none", markersize=8, label="goal"),
            Patch(facecolor=_FIRING_COLOUR, alpha=0.4, label="sensor firing (range shell)"),
        ]
        handles += ax.get_legend_handles_labels()[0]  # the obstacles
        ax.legend(handles=handles, loc="upper right", fontsize=font * 0.85, framealpha=0.8)
        self._fig.text(0.01, 0.98, self.traj.title, fontsize=font, va="top")
        self._caption = self._fig.text(0.01, 0.93, "", fontsize=font * 1.1, va="top", family="monospace")
        self._caption.set_animated(True)
        self._ax = ax
        # Axes, grid, ticks, obstacles and legend are drawn once: a frame costs a few artists.
        self._fig.canvas.draw()
        self._background = self._fig.canvas.copy_from_bbox(self._fig.bbox)

    def firing_modules(self, k: int) -> list[int]:
        """0-based indices of the modules whose sensor fires at sample ``k``."""
        if self._firing is None:
            return []
        return [int(i) for i in np.flatnonzero(self._firing[k])]

    def caption(self, k: int) -> str:
        """The text of frame ``k``: time, distance to goal and the firing sensors."""
        firing = self.firing_modules(k)
        sensing = ", ".join(f"module_{i}" for i in firing) if firing else "none"
        return f"t = {self.traj.times[k]:5.1f} s   distance to goal {self._distance[k]:6.1f} mm   sensing: {sensing}"

    def draw(self, k: int) -> np.ndarray:
        """Frame ``k`` as an ``(height, width, 3)`` uint8 array."""
        joints = self._joints[k]
        self._arm.set_data_3d(*joints.T)
        self._path.set_data_3d(*(self.traj.end_effector[: k + 1] * _MM).T)
        self._fig.canvas.restore_region(self._background)
        segments: list[np.ndarray] = []
        for i in self.firing_modules(k):
            link = joints[i : i + 2]
            self._draw_shell(link, float(self._ranges[i]))
            segments += [link, np.full((1, 3), np.nan)]  # NaN rows break the line between links
        self._sensing.set_data_3d(*(np.concatenate(segments) if segments else np.empty((0, 3))).T)
        self._caption.set_text(self.caption(k))
        for artist in (self._path, self._arm, self._sensing, self._goal):  # the goal over everything
            self._ax.draw_artist(artist)
        self._fig.draw_artist(self._caption)
        return self._pixels()

    def _draw_shell(self, link: np.ndarray, radius: float) -> None:
        """A translucent capsule of ``radius`` (mm) around ``link`` ``(2, 3)`` mm, drawn now and removed."""
        mesh = _capsule_mesh(link[0], link[1], radius)
        shell = self._ax.plot_surface(*mesh, color=_FIRING_COLOUR, alpha=0.18, linewidth=0, shade=False, animated=True)
        shell.do_3d_projection()  # Axes3D.draw would; draw_artist does not
        self._ax.draw_artist(shell)
        shell.remove()

    def _pixels(self) -> np.ndarray:
        """The canvas as exactly ``size`` pixels (Agg may round the figure size by one pixel)."""
        width, height = self.size
        rgba = np.asarray(self._fig.canvas.buffer_rgba())[:height, :width, :3]
        frame = np.full((height, width, 3), 255, dtype=np.uint8)
        frame[: rgba.shape[0], : rgba.shape[1]] = rgba
        return frame

    def pixel(self, point: np.ndarray) -> tuple[float, float]:
        """Column and row (from the top left) at which a world point (m) appears in the frames."""
        x, y, _ = proj3d.proj_transform(*(np.asarray(point, dtype=float) * _MM), self._ax.get_proj())
        column, up = self._ax.transData.transform((x, y))
        return float(column), float(self._fig.bbox.height - up)

    def close(self) -> None:
        self._fig.clear()


def write_trajectory_video(
    traj: Trajectory, path: str | Path, every: int = 1, size: tuple[int, int] = DEFAULT_VIDEO_SIZE
) -> tuple[Path, int]:
    """Write every ``every``-th sample of ``traj`` as a :class:`VideoFrames` video playing in real time;
    returns the path and the number of frames."""
    frames = VideoFrames(traj, size)
    indices = range(0, len(frames), every)
    try:
        written = write_video((frames.draw(k) for k in indices), path, fps=1.0 / (_sample_step(traj.times) * every))
    finally:
        frames.close()
    return written, len(indices)


def write_video(frames: Iterable[np.ndarray], path: str | Path, fps: float = 10.0) -> Path:
    """Write ``(height, width, 3)`` uint8 frames as a GIF (or MP4 when the imageio-ffmpeg plugin is
    installed), one at a time: ``frames`` may be a generator."""
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise ValueError("no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        _write_gif(path, first, frames, fps)
        return path
    import imageio.v2 as imageio

    try:
        with imageio.get_writer(path, fps=fps) as writer:
            for frame in itertools.chain([first], frames):
                writer.append_data(np.asarray(frame, dtype=np.uint8))
    except (ImportError, ValueError, RuntimeError) as err:
        raise RuntimeError(
            f"cannot write {path.suffix} video ({err}); use a .gif path or pip install imageio-ffmpeg"
        ) from err
    return path


def _write_gif(path: Path, first: np.ndarray, rest: Iterable[np.ndarray], fps: float) -> None:
    from PIL import Image

    def paletted(frame: np.ndarray) -> Image.Image:
        # Octree quantization: a sixth of the time of Pillow's default median cut, alike to the eye.
        picture = Image.fromarray(np.asarray(frame, dtype=np.uint8))
        return picture.quantize(method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)

    head = paletted(first)
    # Pillow takes the frame duration in milliseconds.
    head.save(path, save_all=True, append_images=map(paletted, rest), duration=1000.0 / fps, loop=0)

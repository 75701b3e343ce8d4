"""Kinematic backend: joints follow the (already limited) commanded velocity exactly.

The paper's own simulation was kinematic (a first-order response in Simulink), so
this backend integrates ``q ← q + v · control_dt`` with no dynamics, no gravity and
no motor saturation, vectorized in numpy over ``B`` arms (:class:`KinematicBatch`).
:class:`KinematicSim` is the one-arm :class:`~mdc_env.sim.base.SimBackend` behind
``ModularArmEnv(backend="kinematic")``; :mod:`mdc_env.vector` drives a batch directly.

Contacts come from geometry: every link is a capsule of the module's radius around
its axis and every obstacle a capsule (:mod:`mdc_env.obstacles`).

* **Non-penetration.** If the whole step would make any link of an arm penetrate an
  obstacle, that arm moves by the largest fraction ``α ∈ [0, 1)`` of its step that
  keeps every link outside (found by regula falsi on the arm's smallest gap until the
  arm touches, i.e. is within half the contact margin; only verified-free fractions
  are used), and its joint velocities are reported as ``α · v``. The arm so
  stops at the surface instead of passing through, as PyBullet's rigid contacts stop
  it (``tests/test_kinematic.py``: both touch at the same step, within 2 mm). Motion
  away from an obstacle is never blocked, because it does not penetrate. What differs
  is what happens while a joint keeps pushing: PyBullet's motors are torque-limited
  (``max_torque``), so a pushing joint back-drives the others (within their speed and
  range limits) and the arm wraps round or slides along the obstacle; the kinematic arm
  stays stopped (every joint of the arm is scaled by the same ``α``) until the command
  turns away.
* **Contact reports.** A module touches an obstacle while its link surface is within
  :data:`CONTACT_MARGIN` of the obstacle surface. PyBullet (this project's settings)
  reports a contact at a 1.0 mm gap and none at 1.5 mm, so the margin is 1 mm.
* **Failures.** A locked module's joints do not move (the actuator model already
  commands them zero velocity).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mdc_env.arm import ArmSpec
from mdc_env.core import ArmConstants, BatchObstacles, Geometry, frames, geometry
from mdc_env.obstacles import Obstacle

__all__ = ["CONTACT_MARGIN", "KinematicBatch", "KinematicSim"]

#: Gap (m) between a link surface and an obstacle surface at or under which they touch.
CONTACT_MARGIN = 1e-3
#: Most geometry evaluations spent finding where a penetrating step first touches.
_MAX_ITERATIONS = 10


class KinematicBatch:
    """Kinematic physics of ``B`` arms of one :class:`ArmSpec`, each among its own obstacles.

    Joint arrays are ``(B, N, 2)`` with columns ``(θx, θy)`` (rad, rad/s).
    :attr:`pose` is the :class:`~mdc_env.core.Geometry` at the current angles (frames
    and link ↔ obstacle distances), kept so the env does not compute it twice.

    Args:
        arm: the arm every slot of the batch uses.
        batch_size: ``B``.
        control_dt: one :meth:`step` (s).
    """

    def __init__(self, arm: ArmSpec, batch_size: int, control_dt: float = 0.1) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size!r}")
        self.arm = arm
        self.constants = ArmConstants.from_arm(arm)
        self.batch_size = int(batch_size)
        self.control_dt = float(control_dt)
        n = arm.num_modules
        self.angles = np.zeros((batch_size, n, 2))
        self.velocities = np.zeros((batch_size, n, 2))
        self.obstacles = BatchObstacles.from_lists([()] * batch_size)
        self.pose = geometry(self.angles, self.constants, self.obstacles)

    def set_obstacles(self, obstacles: BatchObstacles) -> None:
        """Replace the obstacles of every arm (``B`` rows, padded)."""
        if obstacles.radii.shape[0] != self.batch_size:
            raise ValueError(f"obstacles must have {self.batch_size} rows, got {obstacles.radii.shape[0]}")
        self.obstacles = obstacles
        self.pose = geometry(self.angles, self.constants, obstacles)

    def set_state(self, angles: np.ndarray, velocities: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Teleport the joints of ``rows`` (default: all arms) (rad, rad/s)."""
        if rows is None:
            rows = np.arange(self.batch_size)
        self.angles[rows] = angles
        self.velocities[rows] = velocities
        self.pose.put(rows, geometry(self.angles[rows], self.constants, self.obstacles.take(rows)))

    def surface_gaps(self, pose: Geometry | None = None) -> np.ndarray:
        """``(B, N, M)`` link surface to obstacle surface (m) of ``pose`` (default: now); ``inf`` for padding."""
        pose = self.pose if pose is None else pose
        return pose.axis_distance - self.constants.radii[:, None]

    def step(self, velocities: np.ndarray, locked: np.ndarray | None = None) -> None:
        """Move every arm for one control period at ``velocities`` (rad/s); ``locked`` ``(B, N)`` modules hold."""
        v = np.asarray(velocities, dtype=float)
        if locked is not None:
            v = np.where(locked[..., None], 0.0, v)
        proposed = self.angles + v * self.control_dt
        pose = geometry(proposed, self.constants, self.obstacles)
        if self.obstacles.count:
            smallest = self.surface_gaps(pose).min(axis=(1, 2))
            blocked = np.flatnonzero(smallest < 0.0)
            if blocked.size:
                delta = v[blocked] * self.control_dt
                fraction, free_pose = self._largest_free_fraction(blocked, delta, smallest[blocked])
                v = v.copy()
                v[blocked] *= fraction[:, None, None]
                # The same expression as the verified pose, so the stored angles are the checked ones.
                proposed[blocked] = self.angles[blocked] + fraction[:, None, None] * delta
                pose.put(blocked, free_pose)
        self.angles, self.velocities, self.pose = proposed, v, pose

    def _largest_free_fraction(
        self, rows: np.ndarray, delta: np.ndarray, high_gap: np.ndarray
    ) -> tuple[np.ndarray, Geometry]:
        """Largest verified fraction of ``delta`` (rad) the arms ``rows`` can move without penetrating.

        Regula falsi (Illinois variant) on the arm's smallest surface gap ``g(α)`` along
        the step, bracketed by a free fraction (``g ≥ 0``, initially 0: the current pose)
        and a penetrating one (``g < 0``, initially 1 with gap ``high_gap``). An arm is
        done once its free end touches (``g ≤ CONTACT_MARGIN / 2``, so the contact is
        reported as PyBullet would) or after :data:`_MAX_ITERATIONS`. Returns the free
        fractions and the geometry there (so it is not computed again).
        """
        obstacles = self.obstacles.take(rows)
        start = self.angles[rows]
        radii = self.constants.radii[:, None]
        low, high = np.zeros(rows.size), np.ones(rows.size)
        low_pose = self.pose.take(rows)
        low_gap = self.surface_gaps(low_pose).min(axis=(1, 2))
        high_gap = high_gap.copy()
        side = np.zeros(rows.size)  # +1 / −1: which end moved last (Illinois halving)
        for _ in range(_MAX_ITERATIONS):
            active = np.flatnonzero((low_gap > 0.5 * CONTACT_MARGIN) & (high - low > 2.0**-12))
            if not active.size:
                break
            lo, hi, g_lo, g_hi = low[active], high[active], low_gap[active], high_gap[active]
            # Secant point aimed inside the accepted window (gap CONTACT_MARGIN / 10, not 0,
            # so one evaluation usually lands inside it), kept inside the inner 98 % of the bracket
            # so the bracket always shrinks.
            fraction = (g_lo - 0.1 * CONTACT_MARGIN) / (g_lo - g_hi)
            alpha = lo + (hi - lo) * np.minimum(np.maximum(fraction, 0.01), 0.99)
            subset = obstacles if active.size == rows.size else obstacles.take(active)
            pose = geometry(start[active] + alpha[:, None, None] * delta[active], self.constants, subset)
            gap = (pose.axis_distance - radii).min(axis=(1, 2))
            free = gap >= 0.0
            last = side[active]
            # Illinois: when the same end is kept twice, halve the other end's gap so the secant moves off it.
            g_hi = np.where(free & (last > 0), 0.5 * g_hi, g_hi)
            g_lo = np.where(~free & (last < 0), 0.5 * g_lo, g_lo)
            low[active] = np.where(free, alpha, lo)
            low_gap[active] = np.where(free, gap, g_lo)
            high[active] = np.where(free, hi, alpha)
            high_gap[active] = np.where(free, g_hi, gap)
            side[active] = np.where(free, 1.0, -1.0)
            if free.any():
                low_pose.put(active[free], pose.take(np.flatnonzero(free)))
        return low, low_pose

    def contacts(self) -> np.ndarray:
        """``(B, N)`` number of obstacles each link touches (surface gap ≤ :data:`CONTACT_MARGIN`)."""
        touching = (self.surface_gaps() <= CONTACT_MARGIN).astype(np.int64)
        return np.einsum("bnm->bn", touching)  # over the short last axis: 3x faster than .sum(axis=2)


class KinematicSim:
    """One arm on :class:`KinematicBatch`; see :class:`mdc_env.sim.base.SimBackend`.

    Args:
        control_dt: control period (s).
        physics_dt, solver_iterations, gui, visual_shapes: accepted for interface compatibility
            with :class:`~mdc_env.sim.pybullet.PyBulletSim` and ignored (the integration is exact
            for a constant velocity over the control period; pictures are drawn with matplotlib).
    """

    def __init__(
        self,
        control_dt: float = 0.1,
        physics_dt: float | None = None,
        solver_iterations: int | None = None,
        gui: bool = False,
        visual_shapes: bool = True,
    ) -> None:
        if gui:
            raise ValueError("the kinematic backend has no GUI; use render_mode='rgb_array'")
        self.control_dt = float(control_dt)
        self._batch: KinematicBatch | None = None
        self._obstacle_list: tuple[Obstacle, ...] = ()

    def build(self, arm: ArmSpec, obstacles: Sequence[Obstacle]) -> None:
        self._batch = KinematicBatch(arm, 1, self.control_dt)
        self._obstacle_list = tuple(obstacles)
        self._batch.set_obstacles(BatchObstacles.from_lists([self._obstacle_list]))

    def _require(self) -> KinematicBatch:
        if self._batch is None:
            raise RuntimeError("KinematicSim.build() must be called before using the simulation")
        return self._batch

    def set_joint_state(self, angles: np.ndarray, velocities: np.ndarray) -> None:
        self._require().set_state(np.asarray(angles, dtype=float)[None], np.asarray(velocities, dtype=float)[None])

    def step(self, velocities: np.ndarray, locked: np.ndarray, clearance: float | None = None) -> None:
        self._require().step(np.asarray(velocities, dtype=float)[None], np.asarray(locked, dtype=bool)[None])

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        batch = self._require()
        return batch.angles[0].copy(), batch.velocities[0].copy()

    def contacts(self) -> np.ndarray:
        return self._require().contacts()[0]

    @property
    def pose(self) -> Geometry:
        """Frames and link ↔ obstacle geometry at the current joint angles (batch of one).

        Optional backend attribute: :meth:`ModularArmEnv._read` passes it to
        :func:`mdc_env.core.read` so the geometry this backend already computed for its
        contacts is not computed again.
        """
        return self._require().pose

    def render(self, width: int, height: int, target: np.ndarray, distance: float) -> np.ndarray:
        """A matplotlib 3-D line drawing of the arm and the obstacles (no physics engine involved)."""
        batch = self._require()
        _, origins, ee = frames(batch.angles, batch.constants)
        return _draw_arm(origins[0], ee[0], self._obstacle_list, width, height, np.asarray(target), distance)

    def close(self) -> None:
        self._batch = None


def _draw_arm(
    origins: np.ndarray,
    end_effector: np.ndarray,
    obstacles: Sequence[Obstacle],
    width: int,
    height: int,
    target: np.ndarray,
    distance: float,
) -> np.ndarray:
    """``(height, width, 3)`` uint8 picture: links as a polyline, obstacles as thick segments, ``distance`` (m) wide."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection="3d")
    ax.view_init(elev=25.0, azim=-135.0)
    points = np.vstack([origins, end_effector[None]])
    ax.plot(points[:, 0], points[:, 1], points[:, 2], "-o", color=(0.85, 0.55, 0.15), markersize=3, linewidth=3)
    for ob in obstacles:
        seg = np.array([ob.start, ob.end])
        ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], "-o", color=(0.35, 0.4, 0.9), linewidth=4, markersize=4)
    half = distance / 2
    for setter, centre in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), target, strict=True):
        setter(centre - half, centre + half)
    fig.tight_layout(pad=0)
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    return rgba[:height, :width, :3].copy()

"""Kinematic backend: joints follow the (already limited) commanded velocity exactly, except at contacts.

The paper's own simulation was kinematic (a first-order response in Simulink), so
this backend integrates ``q ← q + v · control_dt`` with no dynamics and no gravity,
vectorized over ``B`` arms (:class:`KinematicBatch`); only where a link meets an
obstacle do joints give way, as torque-limited motors would (below).
:class:`KinematicSim` is the one-arm :class:`~mdc_env.sim.base.SimBackend` behind
``ModularArmEnv(backend="kinematic")``; :mod:`mdc_env.vector` drives a batch directly.

Contacts come from geometry: every link is a capsule of the module's radius around
its axis and every obstacle a capsule (:mod:`mdc_env.obstacles`).

* **Free motion is exact.** An arm none of whose links can come within
  :data:`CONTACT_MARGIN` of an obstacle during the step (a bound on how far any link
  point can move: ``Σ |Δθ| ·`` lever over the base-side joints, :func:`travel_bounds`),
  or whose start and end poses show that none does (:func:`_path_clear`), moves by
  exactly ``v · control_dt``: free-space trajectories are bitwise those of plain
  integration.
* **No tunnelling.** Any other arm's step is swept (:func:`sweep_arm`, compiled as the
  ``contact_sweep`` kernel): cut into sub-steps in which each link travels at most half
  its clearance, or :data:`SUBSTEP_TRAVEL` (5 mm) near obstacles, each checked on the
  pose it reaches, so a link cannot pass through a thin bar between two checks.
  ``tests/test_kinematic.py`` samples the joint-space path actually taken
  (:meth:`KinematicBatch.step_path`) finely: no link is ever more than 1 mm inside.
* **Sliding contact.** In a sub-step, a link that touches (or would reach) an obstacle
  keeps its gap at :data:`HOLD_GAP`: the joint velocity gives way by the least
  torque-weighted change ``Σ max_torque_j |Δθ̇_j|`` that stops every such link closing
  its gap (``n · J θ̇ ≥ …``, with ``n`` the contact normal and ``J`` the Jacobian of the
  link's closest point; a small linear programme, :func:`give_way`). This is how
  PyBullet's torque-limited, non-backdrivable motors give way to a rigid contact: the
  motor the contact loads most for its strength (the joint of the largest lever along
  the normal) is back-driven, the others hold their commands, the next only once that
  one is held at a speed or range limit. The touching link so slides along the obstacle
  and the rest of the arm moves on; joints on the end-effector side of a touching link
  are not involved and keep their commanded motion exactly, and so does every joint the
  contact did not back-drive. Reported velocities are the ones achieved (displacement
  over ``control_dt``), within the speed limits; locked modules never move.
* **Contact reports.** A module touches an obstacle while its link surface is within
  :data:`CONTACT_MARGIN` of the obstacle surface, at the end of the step or of any of its
  sub-steps (PyBullet reports the contacts of every physics substep). PyBullet (this
  project's settings) reports a contact at a 1.0 mm gap and none at 1.5 mm, so the
  margin is 1 mm.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mdc_env import kernels
from mdc_env.arm import ArmSpec
from mdc_env.core import ArmConstants, BatchObstacles, Geometry, frames, geometry
from mdc_env.obstacles import Obstacle

__all__ = [
    "CONTACT_MARGIN",
    "HOLD_GAP",
    "SUBSTEP_TRAVEL",
    "KinematicBatch",
    "KinematicSim",
    "gap_rates",
    "give_way",
    "lever_matrix",
    "sweep_arm",
    "travel_bounds",
]

#: Gap (m) between a link surface and an obstacle surface at or under which they touch.
CONTACT_MARGIN = 1e-3
#: Gap (m) at which a link pushing into an obstacle is held: inside the contact margin, so it is reported.
HOLD_GAP = 0.5 * CONTACT_MARGIN
#: Farthest (m) any link point travels in one sub-step once a link is within reach of an obstacle.
SUBSTEP_TRAVEL = 5e-3
#: Spare factor on a sub-step's predicted link speeds (their first-order value at its start).
_SPEED_GROWTH = 1.25
#: Farthest a link point strays from both ends of its way within a sub-step, as a fraction of the
#: way's chord: half, plus 10 % for the way's curvature (joint angles change by under 0.1 rad).
_PATH_SLACK = 0.55
#: Sub-steps after which the rest of a control step is taken in one (a safeguard; never reached in tests).
_MAX_SUBSTEPS = 400
#: Retries of a sub-step that ended inside an obstacle (with the pair constrained, then halved).
_MAX_RETRIES = 8
#: Price of a unit of shortfall of a contact constraint in the give-way programme: far above any
#: torque cost, so the constraints are met whenever the bounds allow.
_INFEASIBLE_COST = 1e6
#: Pivots after which the give-way programme stops (a safeguard: a few per contact in practice).
_SIMPLEX_PIVOTS = 200
#: Reduced costs and pivot entries under this (relative) count as zero.
_SIMPLEX_TOLERANCE = 1e-12


def lever_matrix(lengths: np.ndarray) -> np.ndarray:
    """``(N, N)``: entry ``[i, j]`` is the chain length from joint ``j`` to the tip of link ``i`` (m), 0 for ``j > i``.

    No point of link ``i`` is farther than that from joint ``j``, so a turn of ``Δθ`` there moves
    it at most ``|Δθ|`` times as far.
    """
    n = lengths.shape[0]
    tips = np.cumsum(lengths)
    starts = np.concatenate([[0.0], tips[:-1]])
    lever = tips[:, None] - starts[None, :]
    return np.where(np.arange(n)[None, :] <= np.arange(n)[:, None], lever, 0.0)


def travel_bounds(delta: np.ndarray, lever: np.ndarray) -> np.ndarray:
    """``(B, N)`` bound (m) on how far any point of each link moves while the joints turn by ``delta`` ``(B, N, 2)``.

    Both of a module's joints turn about axes through its origin, so each moves a point of link
    ``i`` by at most ``|Δθ|`` times its lever (:func:`lever_matrix`); the bound holds along the
    whole straight joint-space path, not only at its end.
    """
    return np.abs(delta).sum(axis=2) @ lever.T


@dataclass
class _Sweep:
    """One arm's control step through its contacts (see :meth:`KinematicBatch._sweep`)."""

    angles: np.ndarray  # (N, 2) rad at the end of the step
    velocities: np.ndarray  # (N, 2) rad/s achieved: displacement / control_dt
    touched: np.ndarray  # (N, M) pairs within CONTACT_MARGIN at some sub-step end
    waypoints: np.ndarray  # (K + 1, N, 2) joint angles at the sub-step ends, the start first
    constrained: bool  # whether a contact changed any joint's motion


class KinematicBatch:
    """Kinematic physics of ``B`` arms of one :class:`ArmSpec`, each among its own obstacles.

    Joint arrays are ``(B, N, 2)`` with columns ``(θx, θy)`` (rad, rad/s).
    :attr:`pose` is the :class:`~mdc_env.core.Geometry` at the current angles (frames
    and link ↔ obstacle distances), kept so the env does not compute it twice. Contacts
    and sliding as in the module docstring; :meth:`step_path` gives the joint-space path
    each arm took in the last step, for checking it.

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
        self.lever = lever_matrix(self.constants.lengths)
        # Each joint's motor strength relative to the strongest: how readily a contact back-drives it.
        torques = np.repeat(arm.column("max_torque"), 2)
        self.torque_cost = torques / torques.max()
        self.batch_size = int(batch_size)
        self.control_dt = float(control_dt)
        n = arm.num_modules
        self.angles = np.zeros((batch_size, n, 2))
        self.velocities = np.zeros((batch_size, n, 2))
        self.obstacles = BatchObstacles.from_lists([()] * batch_size)
        self.pose = geometry(self.angles, self.constants, self.obstacles)
        self._touched = np.zeros((batch_size, n, 0), dtype=bool)
        self._paths: dict[int, np.ndarray] = {}
        self._start = self.angles.copy()
        #: Keep the joint-space waypoints of the arms that came near an obstacle (:meth:`step_path`).
        self.record_paths = False

    def set_obstacles(self, obstacles: BatchObstacles) -> None:
        """Replace the obstacles of every arm (``B`` rows, padded)."""
        if obstacles.radii.shape[0] != self.batch_size:
            raise ValueError(f"obstacles must have {self.batch_size} rows, got {obstacles.radii.shape[0]}")
        self.obstacles = obstacles
        self.pose = geometry(self.angles, self.constants, obstacles)
        self._touched = np.zeros((self.batch_size, self.constants.num_modules, obstacles.count), dtype=bool)

    def set_state(self, angles: np.ndarray, velocities: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Teleport the joints of ``rows`` (default: all arms) (rad, rad/s)."""
        if rows is None:
            rows = np.arange(self.batch_size)
        self.angles[rows] = angles
        self.velocities[rows] = velocities
        self.pose.put(rows, geometry(self.angles[rows], self.constants, self.obstacles.take(rows)))
        self._touched[rows] = False

    def surface_gaps(self, pose: Geometry | None = None) -> np.ndarray:
        """``(B, N, M)`` link surface to obstacle surface (m) of ``pose`` (default: now); ``inf`` for padding."""
        pose = self.pose if pose is None else pose
        return pose.axis_distance - self.constants.radii[:, None]

    def step(self, velocities: np.ndarray, locked: np.ndarray | None = None) -> None:
        """Move every arm for one control period at ``velocities`` (rad/s); ``locked`` ``(B, N)`` modules hold."""
        v = np.asarray(velocities, dtype=float)
        if locked is not None:
            v = np.where(locked[..., None], 0.0, v)
        self._start = self.angles
        self._paths = {}
        proposed = self.angles + v * self.control_dt
        pose = geometry(proposed, self.constants, self.obstacles)
        if self.obstacles.count:
            self._touched[:] = False
            near = self._within_reach(v)
            if near.size:
                held = np.zeros(v.shape[:2], dtype=bool) if locked is None else np.asarray(locked, dtype=bool)
                angles, achieved, touched, constrained = self._sweep(near, v, held, pose)
                self._touched[near] = touched
                swept = near[constrained]
                if swept.size:
                    v = v.copy()
                    proposed[swept], v[swept] = angles[constrained], achieved[constrained]
                    pose.put(swept, geometry(proposed[swept], self.constants, self.obstacles.take(swept)))
        self.angles, self.velocities, self.pose = proposed, v, pose

    def _within_reach(self, v: np.ndarray) -> np.ndarray:
        """Arms a link of which may come within :data:`CONTACT_MARGIN` of an obstacle during the step.

        The others cannot touch anything before the step ends (:func:`travel_bounds`), so they
        move exactly as commanded with no further work.
        """
        bound = travel_bounds(v * self.control_dt, self.lever)
        closest = self.surface_gaps() - bound[:, :, None]
        return np.flatnonzero((closest <= CONTACT_MARGIN).any(axis=(1, 2)))

    def _sweep(
        self, rows: np.ndarray, v: np.ndarray, locked: np.ndarray, end: Geometry
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step arms ``rows`` through their contacts (:func:`sweep_arm`; compiled where built).

        ``v`` and ``locked`` are the whole batch's, ``end`` its geometry at the commanded end
        of the step. Returns the arms' end angles, achieved velocities, ``(R, N, M)`` pairs
        touched on the way and whether a contact changed each arm's motion; records their
        paths if :attr:`record_paths`.
        """
        r, n, o = rows.size, self.constants.num_modules, self.obstacles
        angles, achieved = np.empty((2, r, n, 2))
        touched = np.empty((r, n, o.count), dtype=bool)
        constrained = np.empty(r, dtype=bool)
        waypoints = counts = None
        if self.record_paths:
            waypoints = np.empty((r, _MAX_SUBSTEPS + 1, n, 2))
            counts = np.empty(r, dtype=np.int64)
        kernels.compiled.contact_sweep(
            rows.astype(np.int64),
            self.angles,
            np.ascontiguousarray(v),
            np.ascontiguousarray(locked),
            *kernels.geometry_outputs(self.pose),
            *kernels.geometry_outputs(end),
            *self._sweep_constants(),
            o.starts,
            o.directions,
            o.radii,
            o.valid,
            angles,
            achieved,
            touched,
            constrained,
            waypoints,
            counts,
        )
        if waypoints is not None:
            self._paths = {int(k): waypoints[j, : counts[j]] for j, k in enumerate(rows)}
        return angles, achieved, touched, constrained

    def _sweep_numpy(
        self, rows: np.ndarray, v: np.ndarray, locked: np.ndarray, end: Geometry
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The numpy reference of :meth:`_sweep`: :func:`sweep_arm` arm by arm."""
        results = [
            sweep_arm(
                self.angles[k], v[k], locked[k], self, self.obstacles.take([k]), self.pose.take([k]), end.take([k])
            )
            for k in rows
        ]
        if self.record_paths:
            self._paths = {int(k): r.waypoints for k, r in zip(rows, results, strict=True)}
        return (
            np.stack([r.angles for r in results]),
            np.stack([r.velocities for r in results]),
            np.stack([r.touched for r in results]),
            np.array([r.constrained for r in results]),
        )

    _sweep = kernels.choose("contact_sweep", _sweep, _sweep_numpy)

    def _sweep_constants(self) -> tuple:
        """The ``contact_sweep`` kernel's arm arguments and settings, in its order."""
        c = self.constants
        settings = np.array(
            [
                self.control_dt,
                CONTACT_MARGIN,
                HOLD_GAP,
                SUBSTEP_TRAVEL,
                _SPEED_GROWTH,
                _PATH_SLACK,
                _MAX_SUBSTEPS,
                _MAX_RETRIES,
                _INFEASIBLE_COST,
                _SIMPLEX_PIVOTS,
                _SIMPLEX_TOLERANCE,
            ]
        )
        return (
            c.lengths,
            c.base_rotation,
            c.base_position,
            c.radii,
            np.ascontiguousarray(c.joint_limit[:, 0]),
            np.ascontiguousarray(c.max_velocity[:, 0]),
            self.torque_cost,
            settings,
        )

    def step_path(self, row: int) -> np.ndarray:
        """``(K + 1, N, 2)`` joint angles (rad) arm ``row`` passed through in the last step, its start first.

        Between consecutive waypoints the joints moved in a straight line at constant rates.
        Needs :attr:`record_paths` set before the step.
        """
        if not self.record_paths:
            raise RuntimeError("set record_paths = True before the step to keep its paths")
        path = self._paths.get(int(row))
        if path is None:  # not swept: one straight line
            return np.stack([self._start[row], self.angles[row]])
        return path

    def contacts(self) -> np.ndarray:
        """``(B, N)`` obstacles each link touched (surface gap ≤ :data:`CONTACT_MARGIN`) now or during the last step."""
        touching = self.surface_gaps() <= CONTACT_MARGIN
        if self._touched.shape == touching.shape:
            touching |= self._touched
        return np.einsum("bnm->bn", touching.astype(np.int64))  # over the short last axis: 3x faster than .sum


def sweep_arm(
    q0: np.ndarray,
    v: np.ndarray,
    locked: np.ndarray,
    batch: KinematicBatch,
    obstacles: BatchObstacles,
    start: Geometry,
    end: Geometry,
) -> _Sweep:
    """One arm's control step from ``q0`` at commanded ``v`` ``(N, 2)`` among ``obstacles`` (a batch of one).

    ``start`` and ``end`` are the arm's geometry at ``q0`` and at ``q0 + v · control_dt``. If
    the poses show that no link comes within the contact margin on the way (:func:`_path_clear`),
    the arm moves as commanded. Otherwise the step is cut into sub-steps (:func:`_substep`) in
    which each link travels at most half its clearance to the nearest obstacle, or
    :data:`SUBSTEP_TRAVEL` where that is more: few far from obstacles, short ones near them.
    Their length is predicted from the link speeds at the last sub-step's velocity (first
    order, :func:`_link_speeds`, with :data:`_SPEED_GROWTH` to spare) and checked on the poses
    reached. Joints no contact ever changed end exactly where the command takes them; the
    others report the velocity they achieved, their displacement over ``control_dt``.
    ``locked`` ``(N,)`` modules never move. This is the reference of the compiled
    ``contact_sweep`` kernel.
    """
    c, dt = batch.constants, batch.control_dt
    gaps = batch.surface_gaps(start)[0]
    touched = np.zeros(gaps.shape, dtype=bool)
    if _path_clear(start, end, gaps, batch.surface_gaps(end)[0]).all():
        return _Sweep(q0 + v * dt, v, touched, np.stack([q0, q0 + v * dt]), False)
    q, pose = q0, start
    locked_joints = np.broadcast_to(locked[:, None], v.shape)
    deviated = np.zeros(v.shape, dtype=bool)
    waypoints = [q0]
    pace, done = v, 0.0  # the velocity the next sub-step's length is predicted from
    for count in range(_MAX_SUBSTEPS):
        remaining = 1.0 - done
        if remaining <= 1e-12:
            break
        clear = gaps.min(axis=1) - CONTACT_MARGIN
        allow = np.maximum(0.5 * clear, SUBSTEP_TRAVEL)  # (N,) m each link may travel in this sub-step
        speeds = (_SPEED_GROWTH * dt) * _link_speeds(pose, c, pace)  # (N,) m per control step
        with np.errstate(divide="ignore"):
            h = min(remaining, (allow / speeds).min())
        if count == _MAX_SUBSTEPS - 1:
            h = remaining
        h, v_sub, q_new, pose_new = _substep(q, pose, gaps, v, h, allow, locked_joints, deviated, batch, obstacles)
        gaps_new = batch.surface_gaps(pose_new)[0]
        touched |= gaps_new <= CONTACT_MARGIN
        deviated |= v_sub != v
        q, pose, gaps, pace = q_new, pose_new, gaps_new, v_sub
        done += h
        waypoints.append(q)
    if not deviated.any():
        return _Sweep(q0 + v * dt, v, touched, np.stack(waypoints), False)
    angles = np.where(deviated, q, q0 + v * dt)
    velocities = np.where(deviated, (angles - q0) / dt, v)
    return _Sweep(angles, velocities, touched, np.stack(waypoints), True)


def _substep(
    q: np.ndarray,
    pose: Geometry,
    gaps: np.ndarray,
    v: np.ndarray,
    h: float,
    allow: np.ndarray,
    locked: np.ndarray,
    deviated: np.ndarray,
    batch: KinematicBatch,
    obstacles: BatchObstacles,
) -> tuple[float, np.ndarray, np.ndarray, Geometry]:
    """A sub-step of ``h`` (fraction of the control step) from ``q``; returns ``(h, v_sub, q_new, pose_new)``.

    Pairs a link's predicted travel could close are watched: the velocity is the commanded
    one given way to those it would close (:func:`_contact_velocity`); joints a contact has
    already pushed off their commanded way (``deviated``) go on at their command only as
    far as their range allows, as against an end stop. The sub-step is
    shortened while a link's predicted travel at that velocity exceeds ``allow``, and taken
    again: shorter if a link travelled more than twice ``allow`` (the prediction was off),
    with more pairs watched if an unwatched one may have come within the margin on the way
    (:func:`_path_clear`), with the pair constrained, or shorter, if a link ended it inside
    an obstacle.
    """
    c, dt = batch.constants, batch.control_dt
    travel = (_SPEED_GROWTH * h * dt) * _link_speeds(pose, c, v)
    watched = gaps - CONTACT_MARGIN <= travel[:, None]
    forced = np.zeros(gaps.shape, dtype=bool)
    for attempt in range(_MAX_RETRIES):
        last = attempt == _MAX_RETRIES - 1
        tau = h * dt
        low, high = _joint_bounds(q, tau, c, locked)
        command = np.where(deviated, np.minimum(np.maximum(v, low), high), v) if deviated.any() else v
        v_sub, active = _contact_velocity(
            pose, gaps, watched, command, tau, low, high, forced, c, obstacles, batch.torque_cost
        )
        if v_sub is not command:
            excess = (_SPEED_GROWTH * tau * _link_speeds(pose, c, v_sub) / allow).max()
            if excess > 1.0 + 1e-9 and not last:  # back-driven joints would carry a link farther than it may go
                h /= excess
                continue
        q_new = q + v_sub * tau
        pose_new = geometry(q_new[None], c, obstacles)
        if last:
            break
        if (_chords(pose, pose_new) > 2.0 * allow).any():
            h *= 0.5
            continue
        gaps_new = batch.surface_gaps(pose_new)[0]
        unsafe = ~watched & ~_path_clear(pose, pose_new, gaps, gaps_new)
        if unsafe.any():
            watched |= unsafe
            continue
        inside = gaps_new < np.minimum(gaps, 0.0)
        if not inside.any():
            break
        if (inside & ~active).any():
            forced |= inside
        else:
            h *= 0.5
    return h, v_sub, q_new, pose_new


def _path_clear(before: Geometry, after: Geometry, gaps_before: np.ndarray, gaps_after: np.ndarray) -> np.ndarray:
    """``(N, M)`` pairs that cannot have come within :data:`CONTACT_MARGIN` between two nearby poses of one arm.

    No point of a link strays farther from both ends of its way than about half the way's
    length, the farther-moving link end's displacement (:func:`_chords`; :data:`_PATH_SLACK`
    allows for the way's curvature): a pair whose gap at both poses exceeds that by the
    margin stayed clear.
    """
    reach = _PATH_SLACK * _chords(before, after)
    return np.minimum(gaps_before, gaps_after) - CONTACT_MARGIN > reach[:, None]


def _link_speeds(pose: Geometry, c: ArmConstants, u: np.ndarray) -> np.ndarray:
    """``(N,)`` speed (m/s) of each link's faster end at joint velocities ``u`` ``(N, 2)`` (rad/s), ``pose`` one arm's.

    A rigid link's points move at velocities affine along it, so its ends bound them all.
    Module ``j`` turns at ``ω_j = θ̇x_j x_j + θ̇y_j y_j`` about its origin ``o_j``; a point on
    link ``i`` moves at ``Σ_{j≤i} ω_j × (p − o_j) = W_i × p − Σ_{j≤i} ω_j × o_j``.
    """
    rotations, origins = pose.rotations[0], pose.origins[0]
    y_axes = np.concatenate([c.base_rotation[None, :, 1], rotations[:-1, :, 1]])
    spin = u[:, 0, None] * rotations[:, :, 0] + u[:, 1, None] * y_axes  # (N, 3) ω_j
    total = np.cumsum(spin, axis=0)
    offset = np.cumsum(np.cross(spin, origins), axis=0)
    ends = np.vstack([origins, pose.end_effector])  # (N + 1, 3): link i runs from ends[i] to ends[i + 1]
    index = np.minimum(np.arange(c.num_modules + 1), c.num_modules - 1)
    speed = np.linalg.norm(np.cross(total[index], ends) - offset[index], axis=1)
    return np.maximum(speed[:-1], speed[1:])


def _chords(before: Geometry, after: Geometry) -> np.ndarray:
    """``(N,)`` how far each link's farther-moving end went between two poses of one arm (m)."""
    moved = np.linalg.norm(
        np.vstack([after.origins[0], after.end_effector]) - np.vstack([before.origins[0], before.end_effector]),
        axis=1,
    )
    return np.maximum(moved[:-1], moved[1:])


def _joint_bounds(q: np.ndarray, tau: float, c: ArmConstants, locked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(N, 2)`` joint velocity bounds (rad/s) for a sub-step of ``tau`` s: speed and range limits, 0 if locked."""
    vmax = np.broadcast_to(c.max_velocity, q.shape)
    low = np.maximum(-vmax, (-c.joint_limit - q) / tau)
    high = np.maximum(np.minimum(vmax, (c.joint_limit - q) / tau), low)  # a joint past a stop may come back
    return np.where(locked, 0.0, low), np.where(locked, 0.0, high)


def gap_rates(
    pose: Geometry, c: ArmConstants, obstacles: BatchObstacles, links: np.ndarray, obstacle_index: np.ndarray
) -> np.ndarray:
    """``(P, N, 2)``: rate (m/s per rad/s) at which each joint opens the gap of each (link, obstacle) pair.

    ``pose`` and ``obstacles`` are one arm's (batch of one). The gap's rate is the contact
    normal (from the obstacle's core to the link axis) dotted with the velocity of the link
    axis's closest point; joints on the end-effector side of the link do not move it (0).
    """
    rotations, origins = pose.rotations[0], pose.origins[0]
    s = pose.axis_parameter[0, links, obstacle_index]
    t = pose.core_parameter[0, links, obstacle_index]
    point = origins[links] + rotations[links, :, 2] * (c.lengths[links] * s)[:, None]
    core = obstacles.starts[0, obstacle_index] + obstacles.directions[0, obstacle_index] * t[:, None]
    normal = point - core
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-12)[:, None]
    # Joint axes: θx of module j turns about its own x axis, θy about the parent's y axis.
    x_axes = rotations[:, :, 0]
    y_axes = np.concatenate([c.base_rotation[None, :, 1], rotations[:-1, :, 1]])
    lever = point[:, None, :] - origins[None, :, :]  # (P, N, 3)
    rates = np.empty((links.shape[0], c.num_modules, 2))
    rates[..., 0] = np.einsum("pk,pnk->pn", normal, np.cross(x_axes[None], lever))
    rates[..., 1] = np.einsum("pk,pnk->pn", normal, np.cross(y_axes[None], lever))
    rates[np.arange(c.num_modules)[None, :] > links[:, None]] = 0.0
    return rates


def _contact_velocity(
    pose: Geometry,
    gaps: np.ndarray,
    within: np.ndarray,
    v: np.ndarray,
    tau: float,
    low: np.ndarray,
    high: np.ndarray,
    forced: np.ndarray,
    c: ArmConstants,
    obstacles: BatchObstacles,
    cost: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Joint velocity for a sub-step of ``tau`` s: ``v``, given way to the pairs ``within`` reach it would close.

    A pair is constrained when moving at the velocity would take its gap below ``0`` (a
    free pair) or below ``min(gap, HOLD_GAP)`` (a touching one, ``gap ≤ CONTACT_MARGIN``), or
    when ``forced``; a constrained pair must end the sub-step at :data:`HOLD_GAP` or
    farther to first order. The velocity meets every constraint at the least
    torque-weighted change (:func:`give_way`); pairs the new velocity would take inside
    are added until none is. Returns the velocity (``v`` itself when nothing is
    constrained) and the ``(N, M)`` constrained pairs.
    """
    active_pairs = np.zeros(gaps.shape, dtype=bool)
    links, index = np.nonzero(within | forced)
    if not links.size:
        return v, active_pairs
    g = gaps[links, index]
    rates = gap_rates(pose, c, obstacles, links, index).reshape(links.size, -1)
    threshold = np.where(g > CONTACT_MARGIN, 0.0, np.minimum(g, HOLD_GAP))
    required = (HOLD_GAP - g) / tau  # gap rate (m/s) that ends the sub-step at HOLD_GAP
    flat_v = v.reshape(-1)
    active = forced[links, index] | (g + tau * (rates @ flat_v) < threshold)
    if not active.any():
        return v, active_pairs
    while True:
        v_sub = give_way(flat_v, rates[active], required[active], low.reshape(-1), high.reshape(-1), cost)
        more = ~active & (g + tau * (rates @ v_sub) < threshold)
        if not more.any():
            break
        active |= more
    active_pairs[links, index] = active
    return v_sub.reshape(v.shape), active_pairs


def give_way(
    v: np.ndarray,
    rows: np.ndarray,
    required: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    cost: np.ndarray,
) -> np.ndarray:
    """The joint velocity ``u`` that meets ``rows @ u ≥ required`` within bounds at the least torque-weighted change.

    Minimises ``Σ cost_j |u_j − v_j|`` subject to ``rows @ u ≥ required`` and ``low ≤ u ≤ high``
    (``v`` first brought within the bounds), a small linear programme. With ``cost`` the
    motors' torque limits this is how torque-limited, non-backdrivable motors give way to
    rigid contacts (its dual variables are the contact forces, and the dual constraints say
    no motor's load ``|Σ_k λ_k rows_kj|`` exceeds its torque): the contact force grows until
    the motor it loads most for its strength saturates, that joint alone is back-driven (the
    joint of the largest lever along the contact normal, for equal motors), and the next
    one only once it is held at a speed or range limit. Where the constraints cannot all be
    met within the bounds, the shortfall is the least possible. Joints that do not give way,
    among them every joint no row involves, keep ``v`` exactly.
    """
    base = np.minimum(np.maximum(v, low), high)
    change = _least_change(rows, required - rows @ base, cost, low - base, high - base)
    return np.where(change != 0.0, base + change, v)


def _least_change(
    rows: np.ndarray, shortfall: np.ndarray, cost: np.ndarray, below: np.ndarray, above: np.ndarray
) -> np.ndarray:
    """``δ`` minimising ``Σ cost |δ|`` with ``rows @ δ ≥ shortfall`` and ``below ≤ δ ≤ above`` (``below ≤ 0 ≤ above``).

    Bounded-variable primal simplex on ``δ = δ⁺ − δ⁻`` with one surplus and one artificial
    variable per row; the artificials cost :data:`_INFEASIBLE_COST`, so where the rows cannot
    all be met the total shortfall is the least (phase one and two at once). Bland's rule
    (lowest index enters and leaves) rules out cycling. ``K`` rows, ``J`` joints: variables
    ``[δ⁺ (J), δ⁻ (J), surplus (K), artificial (K)]``.
    """
    k_rows, joints = rows.shape
    sign = np.where(shortfall >= 0.0, 1.0, -1.0)  # rows already met start with their surplus basic
    columns = np.hstack([rows, -rows, -np.eye(k_rows), np.eye(k_rows)]) * sign[:, None]
    columns[:, 2 * joints + k_rows :] = np.eye(k_rows)
    upper = np.concatenate([above, -below, np.full(k_rows, np.inf), np.where(sign > 0, np.inf, 0.0)])
    prices = np.concatenate([cost, cost, np.zeros(k_rows), np.full(k_rows, _INFEASIBLE_COST)])
    basis = np.where(sign > 0, 2 * joints + k_rows, 2 * joints) + np.arange(k_rows)
    values = np.zeros(prices.size)
    values[basis] = sign * shortfall
    at_upper = np.zeros(prices.size, dtype=bool)
    for _ in range(_SIMPLEX_PIVOTS):
        matrix = columns[:, basis]
        duals = np.linalg.solve(matrix.T, prices[basis])
        reduced = prices - duals @ columns
        nonbasic = np.ones(prices.size, dtype=bool)
        nonbasic[basis] = False
        tolerance = _SIMPLEX_TOLERANCE * (1.0 + np.abs(prices))
        rising = nonbasic & ~at_upper & (reduced < -tolerance) & (upper > 0.0)
        falling = nonbasic & at_upper & (reduced > tolerance)
        candidates = np.flatnonzero(rising | falling)
        if not candidates.size:
            break
        entering = int(candidates[0])
        direction = 1.0 if rising[entering] else -1.0
        w = np.linalg.solve(matrix, columns[:, entering]) * direction  # basics fall by t · w
        step, leaving, to_upper = upper[entering], -1, False  # a bound flip, unless a basic stops it first
        for row in np.argsort(basis, kind="stable"):  # Bland: among equal ratios, the lowest variable leaves
            var = basis[row]
            if w[row] > _SIMPLEX_TOLERANCE:
                ratio, hits_upper = values[var] / w[row], False
            elif w[row] < -_SIMPLEX_TOLERANCE and np.isfinite(upper[var]):
                ratio, hits_upper = (upper[var] - values[var]) / -w[row], True
            else:
                continue
            if ratio < step:
                step, leaving, to_upper = max(ratio, 0.0), row, hits_upper
        values[basis] -= step * w
        values[entering] += direction * step
        if leaving < 0:  # the entering variable went from one bound to the other
            at_upper[entering] = direction > 0.0
            values[entering] = upper[entering] if direction > 0.0 else 0.0
            continue
        var = basis[leaving]
        values[var] = upper[var] if to_upper else 0.0
        at_upper[var] = to_upper
        at_upper[entering] = False
        basis[leaving] = entering
    return values[:joints] - values[joints : 2 * joints]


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

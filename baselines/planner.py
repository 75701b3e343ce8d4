"""A centralized sampling-based planner: what a controller with full knowledge can achieve.

:class:`PlannerController` sees everything the modules do not: the whole arm, the goal and
every obstacle. At ``reset`` it

1. solves the goal position's inverse kinematics (damped least squares from the start pose
   and seeded random poses), keeping up to :data:`MAX_GOAL_STATES` solutions whose links
   clear every obstacle by the safety margin;
2. plans a joint-space path from the start pose to one of them with RRT-Connect (the Open
   Motion Planning Library's Python bindings, ``pip install 'mdc-env[plan]'``), after trying
   the straight joint-space line first;
3. shortens the path (OMPL's path simplifier, then a greedy shortcut);
4. time-parameterizes it for the env's actuators: every straight segment is driven at the
   highest speed and acceleration the slowest-to-finish joint allows (a fraction of the
   limits, leaving room for feedback), stopping at every vertex, so the arm follows the
   checked straight segments exactly;

and ``act`` then commands that trajectory with a proportional correction towards it,
ending with a joint-space approach to the goal pose.

Collision checks use the env's own capsule distances (:func:`mdc_env.core.geometry`, many
poses per call). A pose is valid when every link surface is at least ``margin_m`` from every
obstacle surface. A straight joint-space motion is checked at poses spaced so that no point
of the arm moves more than :data:`SWEEP_RESOLUTION_M` between two of them (a joint of module
``m`` moves a point at most its distance to that joint, at most the length of the links from
``m`` on); as the gap changes no faster than the points move, the whole motion then keeps a
gap of at least ``margin_m − SWEEP_RESOLUTION_M / 2``. Self-collision is not checked (the env
does not model it).

Units: metres, radians, seconds.
"""

from __future__ import annotations

import functools
import math
import numbers
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mdc_env.actuators import braking_speed
from mdc_env.arm import ArmSpec
from mdc_env.core import OBS, ArmConstants, BatchObstacles, frames, geometry
from mdc_env.obstacles import Obstacle

__all__ = [
    "DEFAULT_MARGIN_M",
    "STATUSES",
    "SWEEP_RESOLUTION_M",
    "CapsuleChecker",
    "PlannerController",
    "Trajectory",
    "solve_ik",
    "time_parameterize",
]

#: Default safety margin (m): link surface to obstacle surface, at every checked pose.
DEFAULT_MARGIN_M = 0.008
#: Largest movement (m) of any point of the arm between two checked poses of a motion.
SWEEP_RESOLUTION_M = 0.004
#: Outcomes of a reset: a path was found; none within the budget; no collision-free IK
#: solution of the goal; the start pose itself is within the margin of an obstacle.
STATUSES = ("solved", "timeout", "unreachable", "start_too_close")
#: Most IK solutions handed to the planner as goal states.
MAX_GOAL_STATES = 4
#: End-effector error (m) under which an IK solution counts as reaching the goal.
IK_TOLERANCE_M = 2e-5
#: Fractions of the actuator speed and acceleration limits the trajectory uses; the rest is
#: left to the feedback correction (the PyBullet arm tracks its commands closely, not exactly).
SPEED_FRACTION = 0.9
ACCELERATION_FRACTION = 0.8
#: Share of the remaining tracking error corrected per control step.
FEEDBACK_GAIN = 0.5
#: RRT-Connect's extension step in joint space (rad, Euclidean over all 2N joints).
RRT_RANGE_RAD = 1.0
#: Joint bounds of the planner lie this far (rad) inside the actuators' range limits, so the
#: actuators' braking rule at the stops never bends the planned motion.
BOUND_INSET_RAD = 0.02

_IK_ITERATIONS = 150
_IK_DAMPING_M = 0.02
_IK_MAX_STEP_RAD = 0.3
_IK_RANDOM_SEEDS = 24
_IK_NEAR_START_SEEDS = 7
_IK_ROUNDS = 2
#: When every IK solution is too close to an obstacle, this many are pushed clear (see _push_clear)
#: in this many steps of this size (rad, largest joint change), the gradient by this nudge (rad).
_IK_PUSHED = 8
_PUSH_ITERATIONS = 40
_PUSH_STEP_RAD = 0.03
_GRADIENT_STEP_RAD = 1e-4
#: IK solutions closer than this (rad, largest joint difference) count as the same.
_IK_DISTINCT_RAD = 0.05
#: Pose batch sizes the checker evaluates (smaller batches are padded up to one of these).
_BATCH_SIZES = (1, 8, 64)


# -- collision checks --------------------------------------------------------------------------------
class CapsuleChecker:
    """Margin checks of joint poses and straight joint-space motions against one episode's obstacles.

    Args:
        arm: the arm.
        obstacles: the episode's obstacles.
        margin_m: least link surface to obstacle surface gap (m) of a valid pose.
        resolution_m: largest movement (m) of any point of the arm between checked poses of a motion.
    """

    def __init__(
        self,
        arm: ArmSpec,
        obstacles: tuple[Obstacle, ...],
        margin_m: float,
        resolution_m: float = SWEEP_RESOLUTION_M,
    ) -> None:
        self.constants = ArmConstants.from_arm(arm)
        self.obstacles = tuple(obstacles)
        self.margin_m = float(margin_m)
        self.resolution_m = float(resolution_m)
        # Module m's joints move any point of links m.. at most (its distance to them) ≤ these lengths.
        lever = np.cumsum(self.constants.lengths[::-1])[::-1]
        self.levers = np.repeat(lever, 2).reshape(-1, 2)  # (N, 2), like the joint angles
        self.bounds = np.maximum(self.constants.joint_limit - BOUND_INSET_RAD, 0.0)  # (N, 1) rad
        self._batches: dict[int, BatchObstacles] = {}
        self.poses_checked = 0

    def _obstacle_batch(self, size: int) -> BatchObstacles:
        batch = self._batches.get(size)
        if batch is None:
            batch = self._batches[size] = BatchObstacles.from_lists([self.obstacles] * size)
        return batch

    def gaps(self, angles: np.ndarray) -> np.ndarray:
        """``(B,)`` smallest link surface to obstacle surface gap (m) of poses ``(B, N, 2)``; inf without obstacles."""
        b = angles.shape[0]
        self.poses_checked += b
        if not self.obstacles:
            return np.full(b, np.inf)
        out = np.empty(b)
        largest = _BATCH_SIZES[-1]
        for first in range(0, b, largest):
            chunk = angles[first : first + largest]
            out[first : first + len(chunk)] = self._chunk_gaps(chunk)
        return out

    def _chunk_gaps(self, chunk: np.ndarray) -> np.ndarray:
        count = len(chunk)
        size = next(s for s in _BATCH_SIZES if s >= count)
        if size > count:  # padded with copies of the last pose: one cached obstacle batch per size
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], size - count, axis=0)])
        pose = geometry(chunk, self.constants, self._obstacle_batch(size))
        surface = pose.axis_distance - self.constants.radii[:, None]
        return surface.min(axis=(1, 2))[:count]

    def within_bounds(self, angles: np.ndarray) -> bool:
        return bool(np.all(np.abs(angles) <= self.bounds))

    def pose_valid(self, angles: np.ndarray) -> bool:
        """Whether pose ``(N, 2)`` is within the planner's joint bounds and clears every obstacle by the margin."""
        return self.within_bounds(angles) and bool(self.gaps(angles[None])[0] >= self.margin_m)

    def sweep_m(self, a: np.ndarray, b: np.ndarray) -> float:
        """Bound (m) on how far any point of the arm moves along the straight joint-space motion ``a`` → ``b``."""
        return float(np.sum(self.levers * np.abs(b - a)))

    def motion_poses(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """The checked poses of the motion ``a`` → ``b`` (``a`` excluded, ``b`` included), ``(K, N, 2)``."""
        count = max(1, math.ceil(self.sweep_m(a, b) / self.resolution_m))
        fractions = np.arange(1, count + 1) / count
        return a + fractions[:, None, None] * (b - a)

    def motion_valid(self, a: np.ndarray, b: np.ndarray) -> bool:
        """Whether every checked pose of ``a`` → ``b`` is valid (``a`` is taken as valid). Coarse poses
        are checked first, as a blocked motion is then usually rejected in one small batch."""
        if not self.within_bounds(b):
            return False
        poses = self.motion_poses(a, b)
        if not self.obstacles:
            return True
        stride = 8
        coarse = poses[stride - 1 :: stride]
        if len(coarse) and np.any(self.gaps(coarse) < self.margin_m):
            return False
        rest = np.delete(poses, np.s_[stride - 1 :: stride], axis=0)
        return not (len(rest) and np.any(self.gaps(rest) < self.margin_m))

    def path_min_gap(self, path: np.ndarray) -> float:
        """Smallest gap (m) over the start and every checked pose of every segment of ``path`` ``(K, N, 2)``."""
        poses = [path[:1]] + [self.motion_poses(a, b) for a, b in zip(path[:-1], path[1:], strict=True)]
        return float(self.gaps(np.concatenate(poses)).min())


# -- inverse kinematics -------------------------------------------------------------------------------
def _position_jacobians(
    rotations: np.ndarray, origins: np.ndarray, end_effector: np.ndarray, constants: ArmConstants
) -> np.ndarray:
    """``(B, 3, 2N)`` end-effector position Jacobians, columns in joint order ``(θx_0, θy_0, θx_1, …)``.

    ``F_i = F_{i−1} · Trans · Ry(θy_i) · Rx(θx_i)``: θy_i turns about the parent's y axis,
    θx_i about module i's own x axis, both through module i's joint.
    """
    b, n = origins.shape[0], origins.shape[1]
    parents = np.empty_like(rotations)
    parents[:, 0] = constants.base_rotation
    parents[:, 1:] = rotations[:, :-1]
    axes = np.stack([rotations[..., :, 0], parents[..., :, 1]], axis=2)  # (B, N, 2, 3)
    levers = (end_effector[:, None, :] - origins)[:, :, None, :]
    return np.cross(axes, levers).reshape(b, 2 * n, 3).transpose(0, 2, 1)


def _dls_ik(seeds: np.ndarray, goal: np.ndarray, constants: ArmConstants, bounds: np.ndarray) -> tuple:
    """Damped least squares from every seed ``(S, N, 2)`` at once: poses and their end-effector errors (m)."""
    q = np.clip(seeds, -bounds, bounds)
    n = q.shape[1]
    damping = _IK_DAMPING_M**2 * np.eye(3)
    for _ in range(_IK_ITERATIONS):
        rotations, origins, ee = frames(q, constants)
        error = goal - ee
        if np.all(np.linalg.norm(error, axis=1) < IK_TOLERANCE_M):
            break
        jac = _position_jacobians(rotations, origins, ee, constants)
        solved = np.linalg.solve(jac @ jac.transpose(0, 2, 1) + damping, error[..., None])
        step = (jac.transpose(0, 2, 1) @ solved)[..., 0].reshape(-1, n, 2)
        largest = np.abs(step).max(axis=(1, 2), keepdims=True)
        step *= np.minimum(1.0, _IK_MAX_STEP_RAD / np.maximum(largest, 1e-12))
        q = np.clip(q + step, -bounds, bounds)
    ee = frames(q, constants)[2]
    return q, np.linalg.norm(goal - ee, axis=1)


def _push_clear(poses: np.ndarray, goal: np.ndarray, checker: CapsuleChecker) -> list[np.ndarray]:
    """IK solutions ``(S, N, 2)`` too close to an obstacle, moved along the self-motion that keeps the
    end effector still (the Jacobian's null space) up their smallest gap's finite-difference gradient,
    with the end effector put back on the goal after every step; those that end clear and on the goal."""
    constants, bounds = checker.constants, checker.bounds
    s, n = poses.shape[0], poses.shape[1]
    joints = 2 * n
    nudges = _GRADIENT_STEP_RAD * np.eye(joints).reshape(joints, n, 2)
    damping = _IK_DAMPING_M**2 * np.eye(3)
    for _ in range(_PUSH_ITERATIONS):
        gaps = checker.gaps(poses)
        if np.all(gaps >= checker.margin_m):
            break
        nudged = checker.gaps((poses[:, None] + nudges).reshape(-1, n, 2)).reshape(s, joints)
        gradient = (nudged - gaps[:, None]) / _GRADIENT_STEP_RAD
        rotations, origins, ee = frames(poses, constants)
        jac = _position_jacobians(rotations, origins, ee, constants)
        jac_t = jac.transpose(0, 2, 1)
        pseudo_inverse = jac_t @ np.linalg.inv(jac @ jac_t + damping)
        null = np.eye(joints) - pseudo_inverse @ jac
        step = (null @ gradient[..., None])[..., 0].reshape(s, n, 2)
        largest = np.abs(step).max(axis=(1, 2), keepdims=True)
        step *= _PUSH_STEP_RAD / np.maximum(largest, 1e-12)
        step[gaps >= checker.margin_m] = 0.0  # clear ones stay where they are
        poses, _ = _dls_ik(poses + step, goal, constants, bounds)
    errors = np.linalg.norm(goal - frames(poses, constants)[2], axis=1)
    keep = (errors < IK_TOLERANCE_M) & (checker.gaps(poses) >= checker.margin_m)
    return list(poses[keep])


def solve_ik(
    checker: CapsuleChecker, goal: np.ndarray, start: np.ndarray, rng: np.random.Generator
) -> list[np.ndarray]:
    """Collision-free poses ``(N, 2)`` whose end effector is at ``goal`` (m), nearest the start first.

    Seeds: the start pose, poses near it and random poses within ±120° (±the joint limit when
    smaller); a second round of fresh random seeds only if the first finds nothing. Solutions that
    reach the goal too close to an obstacle are pushed clear in the null space (:func:`_push_clear`)
    when a round finds no clear one. At most :data:`MAX_GOAL_STATES` distinct solutions (largest
    joint difference ≥ 0.05 rad).
    """
    n = start.shape[0]
    bounds = checker.bounds
    spread = np.minimum(bounds, 2.0 * math.pi / 3.0)
    found: list[np.ndarray] = []
    for round_index in range(_IK_ROUNDS):
        seeds = [rng.uniform(-1.0, 1.0, (_IK_RANDOM_SEEDS, n, 2)) * spread]
        if round_index == 0:
            near = start + rng.normal(0.0, 0.3, (_IK_NEAR_START_SEEDS, n, 2))
            seeds = [start[None], near, *seeds]
        poses, errors = _dls_ik(np.concatenate(seeds), goal, checker.constants, bounds)
        reached = poses[errors < IK_TOLERANCE_M]
        if len(reached):
            gaps = checker.gaps(reached)
            found.extend(reached[gaps >= checker.margin_m])
            if not found:  # every solution too close: move the nearest-to-clear ones off the obstacles
                found.extend(_push_clear(reached[np.argsort(gaps)[::-1][:_IK_PUSHED]], goal, checker))
        if found:
            break
    found.sort(key=lambda pose: float(np.abs(pose - start).max()))
    distinct: list[np.ndarray] = []
    for pose in found:
        if all(np.abs(pose - other).max() >= _IK_DISTINCT_RAD for other in distinct):
            distinct.append(pose)
        if len(distinct) == MAX_GOAL_STATES:
            break
    return distinct


# -- OMPL ------------------------------------------------------------------------------------------------
@functools.cache
def _ompl() -> tuple[Any, Any, Any]:
    """OMPL's ``base``, ``geometric`` and ``util`` modules, console logging off (imported on first use)."""
    try:
        from ompl import base, geometric, util
    except ImportError as err:  # pragma: no cover - depends on the install
        raise ImportError("the planner needs OMPL's Python bindings: pip install 'mdc-env[plan]'") from err
    util.setLogLevel(util.LOG_NONE)  # also hides the "seed changed after sampling started" notice
    return base, geometric, util


@functools.cache
def _motion_validator_class() -> type:
    """An OMPL MotionValidator subclass checking a whole motion in batched geometry calls."""
    base = _ompl()[0]

    class BatchedMotionValidator(base.MotionValidator):
        def __init__(self, si: Any, checker: CapsuleChecker) -> None:
            super().__init__(si)
            self.checker = checker
            self.size = checker.constants.num_modules * 2

        def checkMotion(self, a: Any, b: Any) -> bool:  # noqa: N802 - OMPL's name
            return self.checker.motion_valid(_pose(a, self.size), _pose(b, self.size))

    return BatchedMotionValidator


def _pose(state: Any, size: int) -> np.ndarray:
    return np.array(state[0:size]).reshape(-1, 2)


def _state(si: Any, pose: np.ndarray) -> Any:
    state = si.allocState()
    flat = pose.ravel().tolist()
    state[0 : len(flat)] = flat
    return state


def _rrt_connect(
    checker: CapsuleChecker, start: np.ndarray, goals: list[np.ndarray], time_s: float, seed: int
) -> np.ndarray | None:
    """An exact RRT-Connect path ``(K, N, 2)`` from ``start`` to one of ``goals`` within ``time_s``, shortened
    by OMPL's simplifier; ``None`` if none was found. Every OMPL object lives only in this call (none is
    left for the interpreter's exit, where the bindings would report them as leaks)."""
    base, geometric, util = _ompl()
    util.RNG.setSeed(seed)  # before any sampler exists: planner and simplifier draw from it
    size = start.size
    space = base.RealVectorStateSpace(size)
    bounds = base.RealVectorBounds(size)
    for index, limit in enumerate(np.repeat(checker.bounds[:, 0], 2).tolist()):
        bounds.setLow(index, -limit)
        bounds.setHigh(index, limit)
    space.setBounds(bounds)
    si = base.SpaceInformation(space)
    si.setStateValidityChecker(lambda state: checker.pose_valid(_pose(state, size)))
    si.setMotionValidator(_motion_validator_class()(si, checker))
    si.setup()
    setup = geometric.SimpleSetup(si)
    setup.setStartState(_state(si, start))
    goal = base.GoalStates(si)
    for pose in goals:
        goal.addState(_state(si, pose))
    setup.setGoal(goal)
    planner = geometric.RRTConnect(si)
    planner.setRange(RRT_RANGE_RAD)
    setup.setPlanner(planner)
    status = setup.solve(max(time_s, 0.0))
    if status.getStatus() != base.PlannerStatus.EXACT_SOLUTION:
        return None
    path = setup.getSolutionPath()
    simplifier = geometric.PathSimplifier(si)
    # The simplifier's own sequence less its B-spline smoothing, whose many vertices would each be a stop.
    for _ in range(3):
        simplifier.reduceVertices(path)
    simplifier.partialShortcutPath(path)
    simplifier.collapseCloseVertices(path)
    simplifier.reduceVertices(path)
    return np.array([_pose(state, size) for state in path.getStates()])


def greedy_shortcut(checker: CapsuleChecker, path: np.ndarray) -> np.ndarray:
    """``path`` with every vertex joined straight to the farthest later vertex it reaches."""
    kept = [path[0]]
    i, last = 0, len(path) - 1
    while i < last:
        j = last
        while j > i + 1 and not checker.motion_valid(path[i], path[j]):
            j -= 1
        kept.append(path[j])
        i = j
    return np.array(kept)


# -- trajectory ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Trajectory:
    """Joint positions at the start of every control step ``(K + 1, N, 2)`` rad and the velocities
    commanded during each ``(K, N, 2)`` rad/s; ``positions[k + 1] = positions[k] + velocities[k]·dt``."""

    positions: np.ndarray
    velocities: np.ndarray
    dt: float

    @property
    def duration_s(self) -> float:
        return len(self.velocities) * self.dt


def _segment_rates(delta: np.ndarray, max_velocity: np.ndarray, max_acceleration: np.ndarray, dt: float) -> list:
    """Path-parameter rates ``σ̇`` (1/s), one per step, moving ``σ`` from 0 to 1 at rest at both ends.

    A trapezoid in discrete time: each step takes the largest rate within the speed limit, one
    acceleration step up from the last, and the exact discrete braking speed (the actuators' own
    rule) for the room left, so the segment ends at rest at ``σ = 1``.
    """
    span = np.abs(delta)
    moving = span > 0.0
    rate_limit = float(np.min(max_velocity[moving] / span[moving]))
    acceleration = float(np.min(max_acceleration[moving] / span[moving]))
    rates: list[float] = []
    sigma = rate = 0.0
    while 1.0 - sigma > 1e-12:
        room = 1.0 - sigma
        brake = float(braking_speed(np.array(room), np.array(acceleration), dt))
        rate = min(rate_limit, rate + acceleration * dt, brake, room / dt)
        rates.append(rate)
        sigma += rate * dt
    return rates


def time_parameterize(path: np.ndarray, constants: ArmConstants, dt: float) -> Trajectory:
    """Drive ``path`` ``(K, N, 2)`` segment by segment, stopping at every vertex, within
    :data:`SPEED_FRACTION` and :data:`ACCELERATION_FRACTION` of the actuator limits at period ``dt`` (s)."""
    shape = path.shape[1:]
    max_velocity = np.broadcast_to(SPEED_FRACTION * constants.max_velocity, shape)
    max_acceleration = np.broadcast_to(ACCELERATION_FRACTION * constants.max_acceleration, shape)
    step_limit = max_acceleration * dt
    positions, velocities = [path[0]], []
    for a, b in zip(path[:-1], path[1:], strict=True):
        delta = b - a
        if not np.any(delta):
            continue
        segment = [delta * rate for rate in _segment_rates(delta, max_velocity, max_acceleration, dt)]
        if velocities and np.any(np.abs(segment[0] - velocities[-1]) > step_limit):
            velocities.append(np.zeros(shape))  # one step at rest between two sharply turning segments
            positions.append(positions[-1])
        for velocity in segment:
            velocities.append(velocity)
            positions.append(positions[-1] + velocity * dt)
        positions[-1] = b.copy()  # the exact vertex (the sum of the steps is it within rounding)
    empty = np.zeros((0, *shape))
    return Trajectory(np.array(positions), np.array(velocities) if velocities else empty, float(dt))


# -- the controller -------------------------------------------------------------------------------------
def _check_budget(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 < float(value) < math.inf:
        raise ValueError(f"time_budget_s must be a positive, finite time in seconds, got {value!r}")
    return float(value)


def _check_margin(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= float(value) < math.inf:
        raise ValueError(f"margin_m must be a finite distance >= 0 in metres, got {value!r}")
    return float(value)


def _check_seed(value: object) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"seed must be a non-negative integer or None, got {value!r}")
    return int(value)


class PlannerController:
    """Centralized reference: plans a collision-free joint-space path at reset and tracks it.

    Args:
        time_budget_s: wall-clock budget (s) for the inverse kinematics and the path search of one
            episode (the IK always runs to completion; the search gets what is left). The path
            shortening after a found path is not counted against it.
        margin_m: least link surface to obstacle surface gap (m) of every checked pose; the
            planned motion keeps at least ``margin_m − SWEEP_RESOLUTION_M / 2`` everywhere.
        seed: makes the plans reproducible; combined with ``reset``'s seed when that is given.

    After ``reset``, :meth:`episode_info` says what happened (``planner_status`` one of
    :data:`STATUSES`). With the same seeds the plan is the same, unless the search ends on the
    budget (a slower machine may then time out where a faster one solves).
    """

    name = "planner"

    def __init__(self, time_budget_s: float = 5.0, margin_m: float = DEFAULT_MARGIN_M, seed: int | None = None) -> None:
        self.time_budget_s = _check_budget(time_budget_s)
        self.margin_m = _check_margin(margin_m)
        self.seed = _check_seed(seed)
        self._draws = np.random.default_rng(self.seed)  # per-reset seeds when reset gets none
        self._env: Any = None
        self._constants: ArmConstants | None = None
        self._trajectory: Trajectory | None = None
        self._goal_pose: np.ndarray | None = None
        self._path: np.ndarray | None = None
        self._step = 0
        self._info: dict[str, float | str | bool] = {}

    # -- planning ---------------------------------------------------------------------------------
    def _episode_seed(self, seed: int | None) -> np.random.SeedSequence:
        if seed is not None:
            _check_seed(seed)
            entropy = [int(seed)] if self.seed is None else [self.seed, int(seed)]
            return np.random.SeedSequence(entropy)
        return np.random.SeedSequence(int(self._draws.integers(2**63)))

    def reset(self, env: Any = None, seed: int | None = None) -> None:
        """Plan for ``env``'s current episode from its start pose (call right after ``env.reset``).

        Never raises for an episode it cannot solve: the status goes to :meth:`episode_info` and
        :meth:`act` then holds the arm still.
        """
        env = getattr(env, "parallel", env)
        if env is None:
            raise ValueError("PlannerController.reset needs the env (it plans with the episode's obstacles)")
        self._env = env
        self._constants = ArmConstants.from_arm(env.arm)
        episode = env.episode
        sequence = self._episode_seed(seed)
        ik_seed, ompl_seed = sequence.spawn(2)
        started = time.perf_counter()
        checker = CapsuleChecker(env.arm, tuple(episode.obstacles), self.margin_m)
        start = np.asarray(episode.joint_angles, dtype=float)
        goal = np.asarray(episode.goal, dtype=float)
        self._trajectory = self._goal_pose = self._path = None
        self._step = 0
        info: dict[str, float | str | bool] = {"planner_margin_m": self.margin_m}
        status, path = self._plan(checker, start, goal, ik_seed, ompl_seed, started, info)
        if path is not None:
            self._path = path
            self._goal_pose = path[-1]
            self._trajectory = time_parameterize(path, self._constants, float(env.control_dt))
            info["planner_waypoints"] = len(path)
            info["planner_path_rad"] = float(np.linalg.norm(np.diff(path, axis=0), axis=(1, 2)).sum())
            info["planner_min_gap_m"] = checker.path_min_gap(path)
            info["planner_trajectory_s"] = self._trajectory.duration_s
        info["planner_status"] = status
        info["planner_solvable"] = status == "solved"
        info["planner_time_s"] = time.perf_counter() - started
        info["planner_poses_checked"] = checker.poses_checked
        self._info = info

    def _plan(
        self,
        checker: CapsuleChecker,
        start: np.ndarray,
        goal: np.ndarray,
        ik_seed: np.random.SeedSequence,
        ompl_seed: np.random.SeedSequence,
        started: float,
        info: dict[str, float | str | bool],
    ) -> tuple[str, np.ndarray | None]:
        """IK, then the straight line, then RRT-Connect; the status and the path (``None`` unless solved)."""
        if not (checker.within_bounds(start) and checker.gaps(start[None])[0] >= checker.margin_m):
            info["planner_ik_time_s"] = info["planner_search_time_s"] = 0.0
            return "start_too_close", None
        goals = solve_ik(checker, goal, start, np.random.default_rng(ik_seed))
        ik_done = time.perf_counter()
        info["planner_ik_time_s"] = ik_done - started
        info["planner_goal_states"] = len(goals)
        if not goals:
            info["planner_search_time_s"] = 0.0
            return "unreachable", None
        path = next((np.array([start, g]) for g in goals if checker.motion_valid(start, g)), None)
        if path is None:
            remaining = self.time_budget_s - (ik_done - started)
            seed = int(ompl_seed.generate_state(1)[0]) or 1  # OMPL takes no seed 0
            path = _rrt_connect(checker, start, goals, remaining, seed)  # none left: OMPL times out at once
        info["planner_search_time_s"] = time.perf_counter() - ik_done
        if path is None:
            return "timeout", None
        return "solved", greedy_shortcut(checker, path)

    def episode_info(self) -> dict[str, float | str | bool]:
        """What the last ``reset`` found: ``planner_status``, ``planner_solvable``, ``planner_time_s`` (s,
        IK + search + shortening), the IK and search times, and for a solved episode the path's
        vertex count, joint-space length (rad), smallest checked gap (m) and trajectory duration (s)."""
        return dict(self._info)

    @property
    def path(self) -> np.ndarray | None:
        """The planned joint-space path ``(K, N, 2)`` rad of the last reset (``None`` unless solved)."""
        return None if self._path is None else self._path.copy()

    @property
    def trajectory(self) -> Trajectory | None:
        """The time-parameterized path the controller tracks (``None`` unless solved)."""
        return self._trajectory

    # -- acting ---------------------------------------------------------------------------------------
    def _measured_angles(self, observations: Mapping[str, np.ndarray]) -> np.ndarray:
        agents = self._env.possible_agents
        if all(agent in observations for agent in agents):
            return np.array([observations[agent][OBS["joint_angles"]] for agent in agents], dtype=float)
        n = len(agents)
        return np.asarray(self._env.state()[: 2 * n], dtype=float).reshape(n, 2)

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The trajectory's velocity for this step plus a correction towards where the arm should be,
        then a joint-space approach to the goal pose; zeros (hold still) without a plan."""
        if self._trajectory is None or self._constants is None or self._goal_pose is None:
            return {agent: np.zeros(2, dtype=np.float32) for agent in observations}
        q = self._measured_angles(observations)
        trajectory, k = self._trajectory, self._step
        if k < len(trajectory.velocities):
            rates = trajectory.velocities[k] + FEEDBACK_GAIN * (trajectory.positions[k] - q) / trajectory.dt
        else:
            rates = FEEDBACK_GAIN * (self._goal_pose - q) / trajectory.dt
        self._step += 1
        action = np.clip(rates / self._constants.max_velocity, -1.0, 1.0).astype(np.float32)
        index = {agent: i for i, agent in enumerate(self._env.possible_agents)}
        return {agent: action[index[agent]] for agent in observations}

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """Not available: the planner is centralized and plans per episode at ``reset(env)``."""
        raise NotImplementedError(
            "PlannerController is centralized: it plans at reset(env) from the whole episode and acts "
            "through act(observations) on the parallel env; it has no per-observation predict()"
        )

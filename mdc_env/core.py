"""The env's pure computations, batched: readings, observations, rewards and the global state.

Every function takes arrays with a leading batch dimension ``B`` (arms) and returns
arrays with it, so the same code serves the single PyBullet env (``B = 1``) and the
vectorized kinematic env (:mod:`mdc_env.vector`, ``B`` arms at once). Nothing here
touches a physics engine or keeps state.

Shapes: ``N`` modules per arm, ``M`` obstacles per arm (arms with fewer obstacles are
padded; see :class:`BatchObstacles`). Units are SI: metres, radians, seconds.

The hot path (:func:`geometry`, :func:`read`, :func:`observation_matrix`) runs in the
compiled kernels of :mod:`mdc_env.kernels` when they are built: numpy's per-call
overhead (≈1 µs) dominates the arithmetic on arrays this small, and one kernel call
replaces 50–100 numpy calls. The numpy code below is the reference they are tested
against (``tests/test_kernels.py``) and the fallback where they are not built; it too
is written for small arrays: constants are precomputed once per arm or episode, the
segment distance uses matrix products instead of ``(B, N, M, 3)`` temporaries where
it can, and ``np.minimum``/``np.maximum`` replace the slower ``np.clip``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from mdc_env import kernels
from mdc_env.arm import ArmSpec
from mdc_env.kinematics import forward_kinematics
from mdc_env.obstacles import Obstacle, obstacle_arrays

__all__ = [
    "ArmConstants",
    "BatchObstacles",
    "Readings",
    "OBSERVATION_FIELDS",
    "OBS",
    "OBS_DIM",
    "DEFAULT_REWARD_WEIGHTS",
    "AVOIDANCE_TERMS",
    "ALL_REWARD_TERMS",
    "avoidance_enabled",
    "avoidance_terms",
    "frames",
    "Geometry",
    "geometry",
    "failure_times",
    "healthy_at",
    "link_gaps",
    "read",
    "observation_matrix",
    "reward_terms",
    "reward_matrix",
    "REWARD_TERMS",
    "global_state",
    "saturated_joints",
]

#: Layout of every agent's flat observation: (name, size, unit, meaning).
OBSERVATION_FIELDS: tuple[tuple[str, int, str, str], ...] = (
    ("ee_position", 3, "m", "^iP_a: end effector relative to this module's joint, in its frame"),
    ("goal_position", 3, "m", "^iP_d: goal relative to this module's joint, in its frame"),
    ("joint_angles", 2, "rad", "own joint angles (θx, θy)"),
    ("joint_velocities", 2, "rad/s", "own joint velocities (θx, θy)"),
    ("proximity", 1, "0/1", "1 while an obstacle is within the sensor range of the link axis"),
    ("obstacle_point", 3, "m", "nearest sensed obstacle surface point in this module's frame; 0 when idle"),
    ("obstacle_distance", 1, "m", "link axis to nearest obstacle surface, clipped to [0, sensor_range]"),
    ("healthy", 1, "0/1", "0 once this module has failed"),
    ("hops_to_end_effector", 1, "count", "modules between this one and the end effector (0 = carries it)"),
    ("link_length", 1, "m", "own link length"),
)


def _field_slices() -> dict[str, slice]:
    out, start = {}, 0
    for name, size, _, _ in OBSERVATION_FIELDS:
        out[name] = slice(start, start + size)
        start += size
    return out


#: Slices of the observation vector by field name, e.g. ``obs[OBS["goal_position"]]``.
OBS: dict[str, slice] = _field_slices()
OBS_DIM = sum(size for _, size, _, _ in OBSERVATION_FIELDS)


#: Reward weights: ``reward = progress·(d_prev − d) + success·is_success − collision·contacts − action·mean(a²)``,
#: plus the avoidance terms (:data:`AVOIDANCE_TERMS`, all off by default): ``− contact_event·[contact began]
#: − contact_time·dt·[in contact] − clearance·dt·mean_i(proximity_i·(1 − obstacle_distance_i/sensor_range_i))``.
DEFAULT_REWARD_WEIGHTS: dict[str, float] = {
    "progress": 10.0,
    "success": 2.0,
    "collision": 1.0,
    "action": 0.01,
    "contact_event": 0.0,
    "contact_time": 0.0,
    "clearance": 0.0,
}

#: Where padding obstacles sit (m): far enough never to be sensed, finite to keep the arithmetic clean.
_FAR = 1e6


@dataclass(frozen=True)
class ArmConstants:
    """Per-module constants of one arm, precomputed once (all ``(N,)`` unless noted)."""

    num_modules: int
    lengths: np.ndarray  # m
    radii: np.ndarray  # m
    sensor_range: np.ndarray  # m
    joint_limit: np.ndarray  # (N, 1) rad
    max_velocity: np.ndarray  # (N, 1) rad/s
    max_acceleration: np.ndarray  # (N, 1) rad/s²
    base_rotation: np.ndarray  # (3, 3)
    base_position: np.ndarray  # (3,) m
    hops: np.ndarray  # modules between each module and the end effector
    observation_constants: np.ndarray  # (N, OBS_DIM) float32: hops and link length filled in, zeros elsewhere

    @classmethod
    def from_arm(cls, arm: ArmSpec) -> ArmConstants:
        n = arm.num_modules
        lengths = arm.lengths
        hops = np.arange(n - 1, -1, -1, dtype=float)
        constants = np.zeros((n, OBS_DIM), dtype=np.float32)
        constants[:, OBS["hops_to_end_effector"]] = hops[:, None]
        constants[:, OBS["link_length"]] = lengths[:, None]
        # Contiguous float64 throughout: the compiled kernels take these buffers as they are.
        column = lambda name: np.ascontiguousarray(arm.column(name), dtype=float)  # noqa: E731
        return cls(
            num_modules=n,
            lengths=np.ascontiguousarray(lengths, dtype=float),
            radii=column("radius"),
            sensor_range=column("sensor_range"),
            joint_limit=column("joint_limit")[:, None],
            max_velocity=column("max_velocity")[:, None],
            max_acceleration=column("max_acceleration")[:, None],
            base_rotation=np.ascontiguousarray(arm.base_rotation, dtype=float),
            base_position=np.array(arm.base_position, dtype=float),
            hops=hops,
            observation_constants=constants,
        )


@dataclass(frozen=True)
class BatchObstacles:
    """Obstacles of ``B`` arms, padded to a common count ``M``.

    ``starts``/``ends`` ``(B, M, 3)`` world m, ``radii`` ``(B, M)`` m, ``valid`` ``(B, M)``
    (False for padding). Padding capsules sit :data:`_FAR` away and are masked out of
    every minimum, so they are never sensed nor counted.

    The per-obstacle terms of the segment distance are derived once here, laid out for
    speed: segment matrices transposed *and contiguous* (a batched matrix product with a
    transposed view is about 3× slower), and, through :meth:`expanded`, the terms as full
    ``(B, N, M)`` arrays (elementwise operations that broadcast a ``(B, 1, M)`` operand
    are 3–5× slower than same-shape ones on these small arrays).
    """

    starts: np.ndarray
    ends: np.ndarray
    radii: np.ndarray
    valid: np.ndarray
    directions: np.ndarray = field(init=False, repr=False)  # (B, M, 3) ends − starts
    starts_t: np.ndarray = field(init=False, repr=False)  # (B, 3, M) contiguous
    directions_t: np.ndarray = field(init=False, repr=False)  # (B, 3, M) contiguous
    _expanded: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        # Contiguous, as the compiled kernels take them.
        for name, dtype in (("starts", float), ("ends", float), ("radii", float), ("valid", bool)):
            object.__setattr__(self, name, np.ascontiguousarray(getattr(self, name), dtype=dtype))
        directions = self.ends - self.starts
        object.__setattr__(self, "directions", directions)
        object.__setattr__(self, "starts_t", np.ascontiguousarray(self.starts.transpose(0, 2, 1)))
        object.__setattr__(self, "directions_t", np.ascontiguousarray(directions.transpose(0, 2, 1)))
        object.__setattr__(self, "_expanded", {})

    @property
    def count(self) -> int:
        """``M``, the padded obstacle count."""
        return int(self.radii.shape[1])

    def expanded(self, lengths: np.ndarray) -> dict[str, np.ndarray]:
        """Distance terms as full ``(B, N, M)`` arrays for links of ``lengths`` (m); cached per arm.

        Keys: ``a`` (squared link length), ``e`` (squared segment length), ``inverse_e`` (0 for
        spheres), ``start_dot_direction``, ``start_squared``, ``radii``, ``valid``.
        """
        key = lengths.tobytes()
        cached = self._expanded.get(key)
        if cached is None:
            shape = (self.radii.shape[0], lengths.shape[0], self.count)
            d = self.directions
            e = np.einsum("bmk,bmk->bm", d, d)
            per_obstacle = {
                "e": e,
                "inverse_e": np.divide(1.0, e, out=np.zeros_like(e), where=e > 0.0),
                "start_dot_direction": np.einsum("bmk,bmk->bm", self.starts, d),
                "start_squared": np.einsum("bmk,bmk->bm", self.starts, self.starts),
                "radii": self.radii,
                "valid": self.valid,
            }
            cached = {name: np.broadcast_to(v[:, None, :], shape).copy() for name, v in per_obstacle.items()}
            cached["a"] = np.broadcast_to((lengths * lengths)[None, :, None], shape).copy()
            self._expanded[key] = cached
        return cached

    def take(self, rows: np.ndarray) -> BatchObstacles:
        """The obstacles of some arms of the batch (``rows`` index the first axis), caches included."""
        subset = BatchObstacles(self.starts[rows], self.ends[rows], self.radii[rows], self.valid[rows])
        for key, arrays in self._expanded.items():  # slicing is far cheaper than recomputing
            subset._expanded[key] = {name: value[rows] for name, value in arrays.items()}
        return subset

    def with_rows(self, rows: np.ndarray, other: BatchObstacles) -> BatchObstacles:
        """A copy whose arms ``rows`` hold ``other``'s obstacles (same padded count)."""
        arrays = [a.copy() for a in (self.starts, self.ends, self.radii, self.valid)]
        for array, new in zip(arrays, (other.starts, other.ends, other.radii, other.valid), strict=True):
            array[rows] = new
        return BatchObstacles(*arrays)

    @classmethod
    def from_lists(cls, per_arm: Sequence[Sequence[Obstacle]], count: int | None = None) -> BatchObstacles:
        """Pad the obstacle lists of ``B`` arms to ``count`` (default: the longest list)."""
        m = max((len(obs) for obs in per_arm), default=0) if count is None else int(count)
        b = len(per_arm)
        starts = np.full((b, m, 3), _FAR)
        ends = np.full((b, m, 3), _FAR)
        radii = np.full((b, m), 1e-3)
        valid = np.zeros((b, m), dtype=bool)
        for k, obstacles in enumerate(per_arm):
            if len(obstacles) > m:
                raise ValueError(f"arm {k} has {len(obstacles)} obstacles, more than the padded count {m}")
            arrays = obstacle_arrays(obstacles)
            j = len(arrays)
            starts[k, :j], ends[k, :j], radii[k, :j], valid[k, :j] = arrays.starts, arrays.ends, arrays.radii, True
        return cls(starts, ends, radii, valid)


@dataclass
class Readings:
    """Everything measured or derived after a step for ``B`` arms, computed once."""

    angles: np.ndarray  # (B, N, 2) rad
    velocities: np.ndarray  # (B, N, 2) rad/s
    rotations: np.ndarray  # (B, N, 3, 3) module axes in world coordinates
    origins: np.ndarray  # (B, N, 3) module joints, world m
    end_effector: np.ndarray  # (B, 3) world m
    distance: np.ndarray  # (B,) end effector to goal, m
    proximity: np.ndarray  # (B, N) bool
    obstacle_point: np.ndarray  # (B, N, 3) module frames, m; 0 when idle
    obstacle_distance: np.ndarray  # (B, N) m, clipped to the sensor range
    clearance: np.ndarray  # (B,) arm surface to nearest obstacle surface (m), inf without obstacles
    contacts: np.ndarray  # (B, N) obstacles touched per module
    saturated_joints: np.ndarray  # (B,) joints within 1e-6 rad of their range limit (see saturated_joints)

    def take(self, rows: np.ndarray) -> Readings:
        """The readings of some arms (``rows`` index the first axis of every array), copies."""
        return Readings(**{name: value[rows] for name, value in vars(self).items()})


# -- kinematics --------------------------------------------------------------------------------------
def frames(angles: np.ndarray, constants: ArmConstants) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World frames of ``B`` arms: rotations ``(B, N, 3, 3)``, origins ``(B, N, 3)``, end effectors ``(B, 3)``.

    :func:`mdc_env.kinematics.forward_kinematics` (the one numpy forward kinematics, the reference of
    the kernels' ``frames_one``) with the arm's lengths and base.
    """
    return forward_kinematics(angles, constants.lengths, constants.base_rotation, constants.base_position)


def _link_axis_to_obstacles(
    rotations: np.ndarray, origins: np.ndarray, constants: ArmConstants, obstacles: BatchObstacles
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points between every link axis and every obstacle core segment.

    Returns ``(s, t, axis_distance)``, each ``(B, N, M)``: the closest points'
    parameters along the link axis and along the obstacle segment (Ericson, *Real-Time
    Collision Detection*, 5.1.9) and the link axis to obstacle surface distance (m,
    negative inside, ``inf`` for padding). Every dot product is a matrix product, and
    the distance is expanded in those products, so no ``(B, N, M, 3)`` array is formed;
    the expansion's rounding error is below 1e-8 m even at zero distance. Zero-length
    obstacle segments (spheres) give ``t = 0``.
    """
    full = obstacles.expanded(constants.lengths)
    a, e = full["a"], full["e"]  # (B, N, M) squared link and segment lengths
    d1 = rotations[..., :, 2] * constants.lengths[:, None]  # (B, N, 3) link axis vectors
    b = d1 @ obstacles.directions_t  # (B, N, M)
    # c = d1·(p1 − p2), f = d2·(p1 − p2), |p1 − p2|², without forming the differences.
    c = np.einsum("bnk,bnk->bn", d1, origins)[..., None] - d1 @ obstacles.starts_t
    f = origins @ obstacles.directions_t - full["start_dot_direction"]
    rr = np.einsum("bnk,bnk->bn", origins, origins)[..., None] - 2.0 * (origins @ obstacles.starts_t)
    rr += full["start_squared"]
    ae = a * e
    denom = ae - b * b
    general = denom > 1e-9 * ae  # not parallel and not a sphere
    s = -c / a
    np.divide(b * f - c * e, denom, out=s, where=general)
    s = np.minimum(np.maximum(s, 0.0), 1.0)
    t = (b * s + f) * full["inverse_e"]  # b = f = 0 and 1/e := 0 for spheres, so t = 0
    t = np.minimum(np.maximum(t, 0.0), 1.0)
    # Best s for the clamped t: equal to the unclamped optimum when t was inside [0, 1].
    s = np.minimum(np.maximum((b * t - c) / a, 0.0), 1.0)
    # |p1 + s d1 − p2 − t d2|² expanded in the dot products above.
    squared = rr + s * (a * s + 2.0 * (c - b * t)) + t * (e * t - 2.0 * f)
    centre = np.sqrt(np.maximum(squared, 0.0))
    axis_distance = np.where(full["valid"], centre - full["radii"], np.inf)
    return s, t, axis_distance


def link_gaps(
    rotations: np.ndarray, origins: np.ndarray, constants: ArmConstants, obstacles: BatchObstacles
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Link axis ↔ obstacle geometry for ``B`` arms.

    Returns ``axis_distance (B, N, M)`` (link axis to obstacle surface, m, negative
    inside; ``inf`` for padding), ``axis_point`` and ``core_point`` ``(B, N, M, 3)``
    (closest points on the link axis and on the obstacle's core segment, world m).
    The link surface gap is ``axis_distance − radius``.
    """
    s, t, axis_distance = _link_axis_to_obstacles(rotations, origins, constants, obstacles)
    d1 = rotations[..., :, 2] * constants.lengths[:, None]
    axis_point = origins[:, :, None, :] + d1[:, :, None, :] * s[..., None]
    core_point = obstacles.starts[:, None, :, :] + obstacles.directions[:, None, :, :] * t[..., None]
    return axis_distance, axis_point, core_point


@dataclass
class Geometry:
    """Frames of ``B`` arms and their link ↔ obstacle geometry at one pose (see :func:`geometry`)."""

    rotations: np.ndarray  # (B, N, 3, 3)
    origins: np.ndarray  # (B, N, 3) world m
    end_effector: np.ndarray  # (B, 3) world m
    axis_distance: np.ndarray  # (B, N, M) link axis to obstacle surface, m (inf for padding)
    axis_parameter: np.ndarray  # (B, N, M) closest point on the link axis: origin + s · (tip − origin)
    core_parameter: np.ndarray  # (B, N, M) closest point on the obstacle core: start + t · (end − start)

    def take(self, rows: np.ndarray) -> Geometry:
        """The geometry of some arms of the batch."""
        return Geometry(**{name: value[rows] for name, value in vars(self).items()})

    def put(self, rows: np.ndarray, other: Geometry) -> None:
        """Overwrite the geometry of ``rows`` with ``other`` (in place)."""
        for name, value in vars(self).items():
            value[rows] = getattr(other, name)


def geometry(angles: np.ndarray, constants: ArmConstants, obstacles: BatchObstacles) -> Geometry:
    """Frames and link ↔ obstacle geometry of ``B`` arms at ``angles`` ``(B, N, 2)`` rad."""
    angles = np.ascontiguousarray(angles, dtype=float)
    pose = _empty_geometry(angles.shape[0], angles.shape[1], obstacles.count)
    kernels.compiled.geometry(
        angles, *kernels.geometry_constants(constants, obstacles), *kernels.geometry_outputs(pose)
    )
    return pose


def _empty_geometry(b: int, n: int, m: int) -> Geometry:
    """Uninitialised :class:`Geometry` arrays for ``b`` arms, ``n`` modules, ``m`` obstacles (kernel outputs)."""
    return Geometry(np.empty((b, n, 3, 3)), np.empty((b, n, 3)), np.empty((b, 3)), *np.empty((3, b, n, m)))


def _geometry_numpy(angles: np.ndarray, constants: ArmConstants, obstacles: BatchObstacles) -> Geometry:
    """The numpy reference of :func:`geometry`."""
    rotations, origins, ee = frames(angles, constants)
    if obstacles.count == 0:
        b, n = angles.shape[0], angles.shape[1]
        return Geometry(rotations, origins, ee, np.zeros((b, n, 0)), np.zeros((b, n, 0)), np.zeros((b, n, 0)))
    s, t, axis_distance = _link_axis_to_obstacles(rotations, origins, constants, obstacles)
    return Geometry(rotations, origins, ee, axis_distance, s, t)


geometry = kernels.choose("geometry", geometry, _geometry_numpy)


def _sensed_points(
    pairs: np.ndarray, proximity: np.ndarray, constants: ArmConstants, obstacles: BatchObstacles, pose: Geometry
) -> np.ndarray:
    """``(B, N, 3)`` nearest obstacle surface point of every firing link in its module's frame, 0 elsewhere.

    ``pairs`` are the flat ``(B·N·M)`` indices of the firing links' nearest (link, obstacle)
    pairs; only those are computed (usually few, often none).
    """
    b, n, m = pose.axis_distance.shape
    out = np.zeros((b * n, 3))
    if not pairs.size:
        return out.reshape(b, n, 3)
    links = pairs // m  # flat (B·N) link index
    obstacle = (pairs // (n * m)) * m + pairs % m  # flat (B·M) obstacle index
    origin = pose.origins.reshape(-1, 3)[links]
    rotation = pose.rotations.reshape(-1, 3, 3)[links]
    s = pose.axis_parameter.reshape(-1)[pairs]
    t = pose.core_parameter.reshape(-1)[pairs]
    axis_point = origin + rotation[:, :, 2] * (constants.lengths[links % n] * s)[:, None]
    core = obstacles.starts.reshape(-1, 3)[obstacle] + obstacles.directions.reshape(-1, 3)[obstacle] * t[:, None]
    # Surface point: from the obstacle's core towards the link axis, by the obstacle's radius.
    towards = axis_point - core
    norm = np.sqrt((towards * towards).sum(axis=1))
    surface = core + towards * (obstacles.radii.reshape(-1)[obstacle] / np.maximum(norm, 1e-12))[:, None]
    # R_iᵀ (surface − o_i), as a row vector times R_i.
    out[links] = ((surface - origin)[:, None, :] @ rotation)[:, 0, :]
    return out.reshape(b, n, 3)


# -- health -------------------------------------------------------------------------------------------
def failure_times(failures: Sequence[tuple[int, float]], num_modules: int) -> np.ndarray:
    """``(N,)`` time (s) at which each module fails; ``inf`` for modules that never fail."""
    times = np.full(num_modules, np.inf)
    for index, time_s in failures:
        times[index] = min(times[index], time_s)
    return times


def healthy_at(fail_times: np.ndarray, time_s: np.ndarray | float) -> np.ndarray:
    """Health at ``time_s`` (s): ``fail_times (B, N)`` against ``time_s`` ``(B,)`` or a scalar → ``(B, N)`` bool."""
    if isinstance(time_s, float | int):
        return fail_times > time_s + 1e-9
    time_s = np.asarray(time_s, dtype=float)
    return fail_times > time_s[..., None] + 1e-9


# -- readings, observations, rewards ---------------------------------------------------------------
def read(
    angles: np.ndarray,
    velocities: np.ndarray,
    contacts: np.ndarray,
    goal: np.ndarray,
    constants: ArmConstants,
    obstacles: BatchObstacles,
    pose: Geometry | None = None,
) -> Readings:
    """Derive everything the env reports from joint states (``(B, N, 2)``) and contacts (``(B, N)``).

    ``goal`` is ``(B, 3)`` world m. Proximity: a module senses an obstacle when its
    link axis is within ``sensor_range`` of the obstacle surface (the paper's
    cylindrical shell); the sensed point is the nearest obstacle surface point, in the
    module's frame. ``pose``, if given, is :func:`geometry` at ``angles`` already
    computed (the kinematic backend has it), and is used instead of recomputing it.
    """
    compiled = kernels.compiled
    angles = np.ascontiguousarray(angles, dtype=float)
    goal = np.ascontiguousarray(goal, dtype=float)
    b, n = angles.shape[0], angles.shape[1]
    distance, clearance = np.empty((2, b))
    proximity = np.empty((b, n), dtype=bool)
    obstacle_point = np.empty((b, n, 3))
    obstacle_distance = np.empty((b, n))
    saturated = np.empty(b, dtype=np.int64)
    sensors = (distance, proximity, obstacle_point, obstacle_distance, clearance, saturated)
    arm = kernels.sense_constants(constants)
    if pose is None:  # geometry and sensing in one kernel call
        pose = _empty_geometry(b, n, obstacles.count)
        inputs = (angles, *kernels.geometry_constants(constants, obstacles))
        compiled.read(*inputs, goal, *arm, *kernels.geometry_outputs(pose), *sensors)
    else:
        compiled.sense(
            angles,
            pose.rotations,
            pose.origins,
            pose.end_effector,
            goal,
            pose.axis_distance,
            pose.axis_parameter,
            pose.core_parameter,
            constants.lengths,
            *arm,
            obstacles.starts,
            obstacles.directions,
            obstacles.radii,
            *sensors,
        )
    return _readings(angles, velocities, contacts, pose, *sensors)


def _read_numpy(
    angles: np.ndarray,
    velocities: np.ndarray,
    contacts: np.ndarray,
    goal: np.ndarray,
    constants: ArmConstants,
    obstacles: BatchObstacles,
    pose: Geometry | None = None,
) -> Readings:
    """The numpy reference of :func:`read`."""
    if pose is None:
        pose = _geometry_numpy(angles, constants, obstacles)
    sensors = _sensors_numpy(angles, goal, constants, obstacles, pose)
    return _readings(angles, velocities, contacts, pose, *sensors)


read = kernels.choose("read", read, _read_numpy)


def _readings(
    angles: np.ndarray,
    velocities: np.ndarray,
    contacts: np.ndarray,
    pose: Geometry,
    distance: np.ndarray,
    proximity: np.ndarray,
    obstacle_point: np.ndarray,
    obstacle_distance: np.ndarray,
    clearance: np.ndarray,
    saturated: np.ndarray,
) -> Readings:
    """A :class:`Readings` from the joint state, the pose and the six sensor arrays of ``sense``."""
    return Readings(
        angles=angles,
        velocities=velocities,
        rotations=pose.rotations,
        origins=pose.origins,
        end_effector=pose.end_effector,
        distance=distance,
        proximity=proximity,
        obstacle_point=obstacle_point,
        obstacle_distance=obstacle_distance,
        clearance=clearance,
        contacts=contacts,
        saturated_joints=saturated,
    )


def _sensors_numpy(
    angles: np.ndarray, goal: np.ndarray, constants: ArmConstants, obstacles: BatchObstacles, pose: Geometry
) -> tuple[np.ndarray, ...]:
    """The numpy reference of the compiled ``sense`` kernel: distance, proximity, sensed points,
    obstacle distances, clearance and saturated-joint counts of ``pose``."""
    ee = pose.end_effector
    b, n = angles.shape[0], angles.shape[1]
    sensor_range = constants.sensor_range
    delta = goal - ee
    distance = np.sqrt(np.einsum("bk,bk->b", delta, delta))
    if obstacles.count == 0:
        proximity = np.zeros((b, n), dtype=bool)
        obstacle_point = np.zeros((b, n, 3))
        obstacle_distance = np.broadcast_to(sensor_range, (b, n)).copy()
        clearance = np.full(b, np.inf)
    else:
        m = obstacles.count
        # The nearest obstacle of every link, by flat fancy indexing (cheaper than take_along_axis).
        flat = pose.axis_distance.argmin(axis=2).ravel() + np.arange(b * n) * m
        nearest_distance = pose.axis_distance.reshape(-1)[flat].reshape(b, n)
        proximity = nearest_distance <= sensor_range
        obstacle_point = _sensed_points(flat[proximity.ravel()], proximity, constants, obstacles, pose)
        obstacle_distance = np.minimum(np.maximum(nearest_distance, 0.0), sensor_range)
        clearance = (nearest_distance - constants.radii).min(axis=1)
    return distance, proximity, obstacle_point, obstacle_distance, clearance, saturated_joints(angles, constants)


def observation_matrix(
    readings: Readings, goal: np.ndarray, healthy: np.ndarray, constants: ArmConstants
) -> np.ndarray:
    """``(B, N, OBS_DIM)`` float32 observations, rows laid out as :data:`OBSERVATION_FIELDS`."""
    compiled = kernels.compiled
    obs = np.empty((readings.angles.shape[0], constants.num_modules, OBS_DIM), dtype=np.float32)
    arrays = kernels.observation_inputs(readings, goal, healthy)
    try:  # readings made by read() are laid out as the kernel takes them
        compiled.observations(*arrays, constants.observation_constants, obs)
    except TypeError:  # other layouts or dtypes (views, lists, custom backends): converted first
        dtypes = (float,) * 6 + (bool, float, float, bool)
        arrays = tuple(np.ascontiguousarray(a, dtype=t) for a, t in zip(arrays, dtypes, strict=True))
        compiled.observations(*arrays, constants.observation_constants, obs)
    return obs


def _observation_matrix_numpy(
    readings: Readings, goal: np.ndarray, healthy: np.ndarray, constants: ArmConstants
) -> np.ndarray:
    """The numpy reference of :func:`observation_matrix`."""
    r = readings
    points = np.concatenate([r.end_effector[:, None], goal[:, None]], axis=1)  # (B, 2, 3)
    # R_iᵀ (p − o_i) for the end effector and the goal at once: (B, N, 2, 3).
    rel = points[:, None, :, :] - r.origins[:, :, None, :]
    local = rel @ r.rotations
    obs = np.repeat(constants.observation_constants[None], r.angles.shape[0], axis=0)
    obs[..., 0:6] = local.reshape(local.shape[0], local.shape[1], 6)
    # A ±180° joint may end a rounding error past its ±π stop (a custom backend may let it go
    # further); the same orientation wrapped back into [−π, π] keeps the observation in its space.
    angles = r.angles
    if np.abs(angles).max(initial=0.0) > np.pi:
        angles = np.where(np.abs(angles) > np.pi, np.remainder(angles + np.pi, 2 * np.pi) - np.pi, angles)
    obs[..., OBS["joint_angles"]] = angles
    obs[..., OBS["joint_velocities"]] = r.velocities
    obs[..., 10] = r.proximity
    obs[..., OBS["obstacle_point"]] = r.obstacle_point
    obs[..., 14] = r.obstacle_distance
    obs[..., 15] = healthy
    return obs


observation_matrix = kernels.choose("observations", observation_matrix, _observation_matrix_numpy)


def reward_terms(
    previous_distance: np.ndarray,
    readings: Readings,
    command: np.ndarray,
    weights: Mapping[str, float],
    success_tolerance: float,
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """Team reward terms of ``B`` arms.

    ``command`` is the ``(B, N, 2)`` action in ``[-1, 1]``. Returns ``(terms, reward,
    success)``: each term ``(B,)`` (see :data:`DEFAULT_REWARD_WEIGHTS`), their sum and
    the ``(B,)`` success flags (end effector within ``success_tolerance`` m of the goal).
    """
    matrix, reward, success = reward_matrix(previous_distance, readings, command, weights, success_tolerance)
    return dict(zip(REWARD_TERMS, matrix.T, strict=True)), reward, success


#: The reward terms in the column order of :func:`reward_matrix` (the compiled ``reward`` kernel's).
REWARD_TERMS = kernels.REWARD_TERMS
#: The avoidance terms, in the column order of :func:`avoidance_terms`: numpy only, computed (and added
#: to the reward) only when one of their weights is nonzero, so the default reward is the kernel's, bitwise.
AVOIDANCE_TERMS = ("contact_event", "contact_time", "clearance")
#: Every reward term, in the order of ``infos["reward_terms"]``.
ALL_REWARD_TERMS = REWARD_TERMS + AVOIDANCE_TERMS


def avoidance_enabled(weights: Mapping[str, float]) -> bool:
    """Whether any avoidance term has a nonzero weight (else they are all 0 and left out of the reward);
    a missing weight is 0."""
    get = weights.get
    return get("contact_event", 0.0) != 0.0 or get("contact_time", 0.0) != 0.0 or get("clearance", 0.0) != 0.0


def avoidance_terms(
    previous_contacts: np.ndarray,
    readings: Readings,
    constants: ArmConstants,
    weights: Mapping[str, float],
    control_dt: float,
) -> np.ndarray:
    """``(B, 3)`` avoidance reward terms (columns :data:`AVOIDANCE_TERMS`) of a step ending at ``readings``.

    * ``contact_event = −w`` when the arm (any module, any obstacle) is in contact now and was not at
      the step's start (``previous_contacts``, ``(B, N)``);
    * ``contact_time = −w · control_dt · [in contact]``: per second of contact, at most ``w`` a second
      whatever the contact count or control rate;
    * ``clearance = −w · control_dt · mean_i(proximity_i · (1 − obstacle_distance_i / sensor_range_i))``:
      0 while nothing is sensed, growing as a sensed obstacle nears a link axis, at most ``w`` a second.

    Their sum is what the env adds to the reward of :func:`reward_matrix`. A missing weight is 0.
    """
    touching = readings.contacts.any(axis=1)
    began = touching & ~np.asarray(previous_contacts).any(axis=1)
    closeness = readings.proximity * (1.0 - readings.obstacle_distance / constants.sensor_range)
    out = np.empty((touching.shape[0], 3))
    w_event, w_time, w_clearance = (float(weights.get(name, 0.0)) for name in AVOIDANCE_TERMS)
    out[:, 0] = -w_event * began
    out[:, 1] = -w_time * control_dt * touching
    out[:, 2] = -w_clearance * control_dt * closeness.mean(axis=1)
    return out


def reward_matrix(
    previous_distance: np.ndarray,
    readings: Readings,
    command: np.ndarray,
    weights: Mapping[str, float],
    success_tolerance: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`reward_terms` with the terms as the columns of one ``(B, 4)`` array (order :data:`REWARD_TERMS`)."""
    b = readings.distance.shape[0]
    matrix, reward = np.empty((b, 4)), np.empty(b)
    success = np.empty(b, dtype=bool)
    kernels.compiled.reward(
        np.ascontiguousarray(previous_distance, dtype=float),
        readings.distance,
        np.ascontiguousarray(readings.contacts, dtype=np.int64),
        np.ascontiguousarray(command, dtype=float),
        *kernels.reward_constants(weights, success_tolerance),
        matrix,
        reward,
        success,
    )
    return matrix, reward, success


def _reward_matrix_numpy(
    previous_distance: np.ndarray,
    readings: Readings,
    command: np.ndarray,
    weights: Mapping[str, float],
    success_tolerance: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The numpy reference of :func:`reward_matrix`."""
    terms, reward, success = _reward_terms_numpy(previous_distance, readings, command, weights, success_tolerance)
    return np.stack([terms[name] for name in REWARD_TERMS], axis=1), reward, success


reward_matrix = kernels.choose("reward", reward_matrix, _reward_matrix_numpy)


def _reward_terms_numpy(
    previous_distance: np.ndarray,
    readings: Readings,
    command: np.ndarray,
    weights: Mapping[str, float],
    success_tolerance: float,
) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """The numpy reference of :func:`reward_terms`."""
    success = readings.distance <= success_tolerance
    squared = command * command
    terms = {
        "progress": weights["progress"] * (previous_distance - readings.distance),
        "success": weights["success"] * success,
        "collision": -weights["collision"] * readings.contacts.sum(axis=1),
        # sum / count is what .mean does, without its Python-level wrapper.
        "action": -weights["action"] * (squared.reshape(squared.shape[0], -1).sum(axis=1) / squared[0].size),
    }
    reward = terms["progress"] + terms["success"] + terms["collision"] + terms["action"]
    return terms, reward, success


def saturated_joints(angles: np.ndarray, constants: ArmConstants) -> np.ndarray:
    """``(B,)`` number of joints within 1e-6 rad of their range limit."""
    at_limit = np.abs(angles) >= constants.joint_limit - kernels.SATURATION_TOLERANCE
    return at_limit.reshape(at_limit.shape[0], -1).sum(axis=1)


def global_state(readings: Readings, goal: np.ndarray, healthy: np.ndarray, constants: ArmConstants) -> np.ndarray:
    """``(B, 8N + 6)`` float32 global state: angles, velocities, end effector, goal, health, proximity,
    obstacle distances, link lengths."""
    r = readings
    b = r.angles.shape[0]
    return np.concatenate(
        [
            r.angles.reshape(b, -1),
            r.velocities.reshape(b, -1),
            r.end_effector,
            goal,
            healthy.astype(float),
            r.proximity.astype(float),
            r.obstacle_distance,
            np.broadcast_to(constants.lengths, (b, constants.num_modules)),
        ],
        axis=1,
    ).astype(np.float32)

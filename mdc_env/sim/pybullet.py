"""PyBullet backend: the only module of the project that imports pybullet.

One :class:`~pybullet_utils.bullet_client.BulletClient` per backend, connected
lazily on the first :meth:`PyBulletSim.build` (so an unbuilt env pickles, forks and
spawns), freed by :meth:`PyBulletSim.close`. Every call passes the client id.

The arm is one multibody with a fixed base. Module ``i`` owns two links: a tiny
massless-in-effect *gimbal* link behind a revolute joint about local y (joint
``2i``), and the module link behind a revolute joint about local x (joint
``2i + 1``), carrying a capsule of the module's radius around ``[0, l_i]`` on z.
Obstacles are static capsules and spheres. Self-collision is off (the paper's arm
never folds onto itself and the env does not model it).

Actuators are velocity motors of bounded torque (``ModuleSpec.max_torque``) behind a
non-backdrivable gearbox with end stops: an obstacle may stall a joint or push it
back, but never faster than ``max_velocity`` nor past ``±joint_limit``, and a failed
module's brake holds whatever pushes on it. PyBullet has no velocity-limit
constraint (its ``maxJointVelocity`` clamps velocities after the contact solve and
lets links sink into obstacles), so near obstacles each physics substep is checked
and, if a contact drove a joint beyond its limits, solved again with that joint held
at the limit it broke (:meth:`PyBulletSim._resolve_within_limits`). In free motion
the motors track their commands exactly and the check never fires.

Arms of four or more modules are driven by computed torques while no link touches an
obstacle: per physics substep the inverse dynamics of the whole arm gives the torques that
reach the commanded joint velocities, the same motion to 1e-9 rad at a cost linear in the
number of joints, where the velocity motors' LCP grows faster. A substep in which a link
touches an obstacle is taken back and the velocity motors, checked as above, take the rest
of that control step; so do they where a torque would exceed its motor's
(:meth:`PyBulletSim._computed_torque_substeps`).
"""

from __future__ import annotations

import contextlib
import ctypes
import io
import math
import operator
import os
import sys
import tempfile
from collections.abc import Iterator, Sequence

import numpy as np

from mdc_env import kernels
from mdc_env.arm import ArmSpec
from mdc_env.obstacles import Bar, Obstacle, Sphere

__all__ = ["GLOBAL_CFM", "PyBulletSim", "quiet_stdout"]

_LIBC = ctypes.CDLL(None)
#: The line pybullet's C module prints to fd 2 when it is imported.
_BANNER = b"pybullet build time:"


@contextlib.contextmanager
def _without_banner() -> Iterator[None]:
    """Hold back what C code writes to fd 2 meanwhile, then pass it on without pybullet's banner.

    The banner comes from C, so replacing ``sys.stderr`` would not catch it; anything else written
    (a warning, the reason an import fails) reaches stderr as before, only after the block.
    """
    try:
        saved = os.dup(2)
    except OSError:  # no fd 2 (a detached process): nothing would be shown anyway
        yield
        return
    with tempfile.TemporaryFile() as held:
        with contextlib.suppress(AttributeError, ValueError, OSError):
            sys.stderr.flush()
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            with contextlib.suppress(AttributeError, ValueError, OSError):
                sys.stderr.flush()
            _LIBC.fflush(None)
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            lines = held.read().splitlines(keepends=True)
            kept = b"".join(line for line in lines if not line.startswith(_BANNER))
            if kept:
                os.write(2, kept)


with _without_banner():
    import pybullet
    from pybullet_utils.bullet_client import BulletClient

_GIMBAL_MASS_FRACTION = 0.01
#: Constraint force mixing near obstacles: a tiny regularisation without which the Dantzig LCP solver
#: fails at contacts between motor-driven links and static obstacles and PyBullet falls back to 50
#: iterations of sequential impulses (back-driving joints several times past their speed limit). 1e-14
#: was too little in one soak episode; at 1e-12 tracking stays within 5e-15 rad. Off in free motion.
GLOBAL_CFM = 1e-12
#: A joint held at a limit (or braked) gets this many times the arm's largest motor torque.
_HOLD_TORQUE_FACTOR = 1e3
#: Fewest modules for which free-space computed torques beat the velocity motors' LCP: for shorter
#: arms the per-substep inverse-dynamics call costs more than it saves (``benchmarks/scaling.py``).
_COMPUTED_TORQUE_MIN_MODULES = 4
#: How far inside a broken limit (rad/s) a joint is held.
_HOLD_MARGIN = 1e-4
#: Velocity slack (rad/s) before a substep counts as over a limit: the LCP's own rounding is ~1e-7.
_LIMIT_SLACK = 1e-6
_ARM_COLOR = (0.85, 0.55, 0.15, 1.0)
_OBSTACLE_COLOR = (0.35, 0.4, 0.9, 1.0)


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Silence what PyBullet's C code prints to fd 1 ("argv[0]=", "switched solver", …) on every build."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, io.UnsupportedOperation):  # stdout replaced (e.g. captured by pytest)
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as devnull:
            os.dup2(devnull.fileno(), fd)
        yield
    finally:
        _LIBC.fflush(None)  # C's stdout buffer, so nothing leaks out after fd 1 is restored
        os.dup2(saved, fd)
        os.close(saved)


def _all_within(values: Sequence[float], bounds: Sequence[float]) -> bool:
    """Whether ``|values[i]| <= bounds[i]`` for every ``i`` (False for a NaN); the compiled
    ``all_within`` is this at a third of the cost."""
    return all(map(operator.le, map(abs, values), bounds))


def _quat_z_to(direction: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (xyzw) rotating +z onto ``direction``."""
    d = direction / np.linalg.norm(direction)
    axis = np.cross((0.0, 0.0, 1.0), d)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        return (0.0, 0.0, 0.0, 1.0) if d[2] > 0 else (1.0, 0.0, 0.0, 0.0)
    angle = math.atan2(s, d[2])
    axis = axis / s * math.sin(angle / 2)
    return (float(axis[0]), float(axis[1]), float(axis[2]), math.cos(angle / 2))


class PyBulletSim:
    """Rigid-body physics of one arm; see :class:`mdc_env.sim.base.SimBackend`.

    Args:
        control_dt: control period (s).
        physics_dt: physics time step (s); ``control_dt`` must be a whole multiple.
        solver_iterations: constraint solver iterations per physics step.
        gravity: world gravity (m/s²).
        gui: connect to the PyBullet GUI instead of DIRECT.
        computed_torque: while no link touches an obstacle, drive the joints of arms of 4 or more
            modules by inverse-dynamics torques instead of velocity motors: the same motion, at a
            cost linear in the number of joints (see :meth:`_computed_torque_substeps`).
        visual_shapes: give links and obstacles visual shapes, which only rendering needs (they
            add about a third to a world build's cost; physics is the same without them).
    """

    def __init__(
        self,
        control_dt: float = 0.1,
        physics_dt: float = 0.01,
        solver_iterations: int = 50,
        gravity: Sequence[float] = (0.0, 0.0, -9.81),
        gui: bool = False,
        computed_torque: bool = True,
        visual_shapes: bool = True,
    ) -> None:
        substeps = control_dt / physics_dt
        if abs(substeps - round(substeps)) > 1e-9 or round(substeps) < 1:
            raise ValueError(
                f"control_dt must be a whole multiple of physics_dt, got control_dt={control_dt!r}, "
                f"physics_dt={physics_dt!r}"
            )
        self.control_dt = float(control_dt)
        self.physics_dt = float(physics_dt)
        self.substeps = int(round(substeps))
        self.solver_iterations = int(solver_iterations)
        self.gravity = tuple(float(g) for g in gravity)
        self.gui = bool(gui)
        self.computed_torque = bool(computed_torque)
        self.visual_shapes = bool(visual_shapes) or self.gui
        self._client: BulletClient | None = None
        self._arm_id = -1
        self._obstacle_ids: list[int] = []
        self._num_modules = 0
        self._joints: list[int] = []
        self._torques: list[float] = []
        self._touching: set[tuple[int, int]] = set()
        self._cid = -1  # the client's id, for direct pybullet calls on the hot path
        self._max_velocity: list[float] = []  # per joint, rad/s
        self._joint_limit: list[float] = []  # per joint, rad
        self._hold_torque = 0.0
        self._none_held: list[bool] = []
        self._indices: list[int] = []
        self._torque_mode = False  # joints driven by computed torques (free space) instead of velocity motors
        self._reach_per_step = 0.0  # bound (m) on how far any point of the arm moves in one control step
        self._regularized = False  # whether the solver runs with GLOBAL_CFM (near obstacles)
        # Joint angles and velocities (lists, our (θx, θy) joint order) as of now, when already read.
        self._state: tuple[list[float], list[float]] | None = None
        self.limit_resolves = 0  # substeps solved again because a contact drove a joint past a limit
        # The world last built (arm, obstacles) and PyBullet's in-memory snapshot of it as built.
        self._built: tuple[ArmSpec, tuple[Obstacle, ...]] | None = None
        self._built_state = -1

    # -- lifecycle ------------------------------------------------------------------
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.update(
            _client=None,
            _cid=-1,
            _arm_id=-1,
            _obstacle_ids=[],
            _num_modules=0,
            _joints=[],
            _torques=[],
            _state=None,
            _torque_mode=False,
            _built=None,
            _built_state=-1,
        )
        return state

    def _connect(self) -> BulletClient:
        if self._client is None:
            if self.gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
                # PyBullet's GUI calls exit() when it finds no X server; fail with a clear error instead.
                raise RuntimeError("render_mode='human' needs a display (DISPLAY is unset); use 'rgb_array' headless")
            mode = pybullet.GUI if self.gui else pybullet.DIRECT
            with quiet_stdout():
                self._client = BulletClient(connection_mode=mode)
            self._cid = self._client._client
            if self.gui:
                self._client.configureDebugVisualizer(pybullet.COV_ENABLE_GUI, 0)
        return self._client

    @property
    def connected(self) -> bool:
        return self._client is not None

    def close(self) -> None:
        self._cid = -1
        self._built, self._built_state = None, -1
        # getattr: __del__ also runs on instances whose __init__ raised before the client existed.
        client, self._client = getattr(self, "_client", None), None
        if client is not None:
            try:
                client.disconnect()
            except pybullet.error:
                pass

    def __del__(self) -> None:
        self.close()

    # -- world ------------------------------------------------------------------------
    def build(self, arm: ArmSpec, obstacles: Sequence[Obstacle]) -> None:
        """Build the world of ``arm`` among ``obstacles`` from scratch, as if nothing ran before.

        When it is the world built last time, PyBullet's snapshot of it as built is restored
        instead (a reset's cost falls from 5–9 ms to about 0.1 ms); the episode that follows is
        bitwise the same as after a fresh build (``tests/test_reliability_physics.py``).
        """
        world = (arm, tuple(obstacles))
        if world == self._built and self._client is not None:
            self._restore_built()
            return
        p = self._connect()
        if self._built_state >= 0:
            p.removeState(self._built_state)
        self._built, self._built_state = None, -1
        p.resetSimulation()
        p.setGravity(*self.gravity)
        p.setTimeStep(self.physics_dt)
        # The default sequential-impulse solver cannot make a chain of velocity motors hold
        # (a 6-module arm sags by >1 rad under gravity); the Dantzig LCP solver solves them exactly.
        with quiet_stdout():
            p.setPhysicsEngineParameter(
                numSolverIterations=self.solver_iterations,
                deterministicOverlappingPairs=1,
                constraintSolverType=pybullet.CONSTRAINT_SOLVER_LCP_DANTZIG,
                globalCFM=0.0,
            )
        self._regularized = False
        self._arm_id = self._create_arm(p, arm, self.visual_shapes)
        for i in range(arm.num_modules):
            p.setCollisionFilterGroupMask(self._arm_id, 2 * i, collisionFilterGroup=0, collisionFilterMask=0)
        self._obstacle_ids = [self._create_obstacle(p, ob, self.visual_shapes) for ob in obstacles]
        n = arm.num_modules
        self._num_modules = n
        # Joint order (θx, θy) per module: PyBullet joint 2i is about y, 2i + 1 about x.
        self._joints = [j for i in range(n) for j in (2 * i + 1, 2 * i)]
        self._torques = [m.max_torque for m in arm.modules for _ in range(2)]
        self._max_velocity = [m.max_velocity for m in arm.modules for _ in range(2)]
        self._joint_limit = [m.joint_limit for m in arm.modules for _ in range(2)]
        self._hold_torque = _HOLD_TORQUE_FACTOR * max(self._torques)
        self._none_held = [False] * (2 * n)
        self._indices = list(range(2 * n))
        # Our joint order ↔ PyBullet's index order, a pairwise swap (an involution: one map both ways).
        self._reorder = operator.itemgetter(*self._joints)
        # Each joint turns at most max_velocity; a point moves at most that times its distance from the joint.
        chain = np.cumsum(arm.lengths[::-1])[::-1] + max(m.radius for m in arm.modules)
        self._reach_per_step = self.control_dt * float(2.0 * np.sum(arm.column("max_velocity") * chain))
        self._touching = set()
        self._state = None
        # PyBullet gives links a velocity damping of its own; the actuator model has none, and the
        # computed-torque mode's inverse dynamics must match the forward dynamics exactly.
        for link in range(2 * n):
            p.changeDynamics(self._arm_id, link, linearDamping=0.0, angularDamping=0.0)
        self._hold_still()
        self._built, self._built_state = world, p.saveState()

    def _hold_still(self) -> None:
        """Velocity motors at rest with the modules' torques (PyBullet's default motors replaced by ours)."""
        self._motors([0.0] * len(self._joints), self._torques)
        self._torque_mode = False

    def _restore_built(self) -> None:
        """Back to the world as :meth:`build` left it: bodies' state, motors, solver settings."""
        cid = self._cid
        pybullet.restoreState(self._built_state, physicsClientId=cid)
        pybullet.setPhysicsEngineParameter(globalCFM=0.0, physicsClientId=cid)
        self._regularized = False
        self._hold_still()
        self._touching = set()
        self._state = None

    @staticmethod
    def _create_arm(p: BulletClient, arm: ArmSpec, visual_shapes: bool = True) -> int:
        masses, collisions, visuals, positions, inertial_positions = [], [], [], [], []
        parents, joint_types, axes = [], [], []
        previous_length = 0.0
        for i, module in enumerate(arm.modules):
            # Gimbal link: joint about y at the end of the previous link.
            masses.append(module.mass * _GIMBAL_MASS_FRACTION)
            # A shape gives the gimbal a non-zero inertia (a zero one makes the chain singular);
            # its collisions are filtered out after creation.
            collisions.append(p.createCollisionShape(pybullet.GEOM_SPHERE, radius=module.radius))
            visuals.append(-1)
            positions.append((0.0, 0.0, previous_length))
            inertial_positions.append((0.0, 0.0, 0.0))
            parents.append(2 * i)  # 1-based link index of the previous module link; 0 is the base
            joint_types.append(pybullet.JOINT_REVOLUTE)
            axes.append((0.0, 1.0, 0.0))
            # Module link: joint about x at the gimbal, capsule along z.
            half = (0.0, 0.0, module.length / 2)
            masses.append(module.mass)
            collisions.append(
                p.createCollisionShape(
                    pybullet.GEOM_CAPSULE, radius=module.radius, height=module.length, collisionFramePosition=half
                )
            )
            visuals.append(
                p.createVisualShape(
                    pybullet.GEOM_CAPSULE,
                    radius=module.radius,
                    length=module.length,
                    visualFramePosition=half,
                    rgbaColor=_ARM_COLOR,
                )
                if visual_shapes
                else -1
            )
            positions.append((0.0, 0.0, 0.0))
            inertial_positions.append(half)
            parents.append(2 * i + 1)
            joint_types.append(pybullet.JOINT_REVOLUTE)
            axes.append((1.0, 0.0, 0.0))
            previous_length = module.length
        count = len(masses)
        identity = (0.0, 0.0, 0.0, 1.0)
        return p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=-1,
            basePosition=arm.base_position,
            baseOrientation=arm.base_orientation,
            linkMasses=masses,
            linkCollisionShapeIndices=collisions,
            linkVisualShapeIndices=visuals,
            linkPositions=positions,
            linkOrientations=[identity] * count,
            linkInertialFramePositions=inertial_positions,
            linkInertialFrameOrientations=[identity] * count,
            linkParentIndices=parents,
            linkJointTypes=joint_types,
            linkJointAxis=axes,
        )

    @staticmethod
    def _create_obstacle(p: BulletClient, obstacle: Obstacle, visual_shapes: bool = True) -> int:
        if isinstance(obstacle, Sphere):
            shape = p.createCollisionShape(pybullet.GEOM_SPHERE, radius=obstacle.radius)
            visual = (
                p.createVisualShape(pybullet.GEOM_SPHERE, radius=obstacle.radius, rgbaColor=_OBSTACLE_COLOR)
                if visual_shapes
                else -1
            )
            return p.createMultiBody(0.0, shape, visual, basePosition=obstacle.center)
        if isinstance(obstacle, Bar):
            a, b = np.asarray(obstacle.start), np.asarray(obstacle.end)
            length = float(np.linalg.norm(b - a))
            shape = p.createCollisionShape(pybullet.GEOM_CAPSULE, radius=obstacle.radius, height=length)
            visual = (
                p.createVisualShape(
                    pybullet.GEOM_CAPSULE, radius=obstacle.radius, length=length, rgbaColor=_OBSTACLE_COLOR
                )
                if visual_shapes
                else -1
            )
            return p.createMultiBody(
                0.0, shape, visual, basePosition=((a + b) / 2).tolist(), baseOrientation=_quat_z_to(b - a)
            )
        raise TypeError(f"obstacle must be a Bar or a Sphere, got {obstacle!r}")

    def _require(self) -> BulletClient:
        if self._client is None or self._arm_id < 0:
            raise RuntimeError("PyBulletSim.build() must be called before using the simulation")
        return self._client

    # -- joints -----------------------------------------------------------------------
    def set_joint_state(self, angles: np.ndarray, velocities: np.ndarray) -> None:
        p = self._require()
        q = np.asarray(angles, dtype=float).reshape(-1)
        v = np.asarray(velocities, dtype=float).reshape(-1)
        p.resetJointStatesMultiDof(
            self._arm_id, self._joints, targetValues=[[x] for x in q], targetVelocities=[[x] for x in v]
        )
        self._touching = set()
        self._state = None

    # The hot path calls pybullet directly with the client id: BulletClient's per-call
    # attribute lookup costs about 1.4 µs, and a step makes a dozen or more calls.
    def step(self, velocities: np.ndarray, locked: np.ndarray, clearance: float | None = None) -> None:
        self._require()
        cid = self._cid
        targets = np.asarray(velocities, dtype=float).reshape(-1).tolist()
        locked_modules = np.asarray(locked, dtype=bool).reshape(-1).tolist()
        if any(locked_modules):  # (on a list: numpy's any() costs ten times as much on 6 values)
            held = [h for h in locked_modules for _ in range(2)]
            # A failed module's brake is non-backdrivable: it holds with the hold torque, not the motor's.
            forces = [self._hold_torque if h else f for h, f in zip(held, self._torques, strict=True)]
        else:
            held, forces = self._none_held, self._torques
        near = bool(self._obstacle_ids) and (
            self._within_reach() if clearance is None else clearance < self._reach_per_step
        )
        done, state, contact = 0, self._state, False
        if self.computed_torque and self._num_modules >= _COMPUTED_TORQUE_MIN_MODULES:
            # Computed torques for as long as no link touches an obstacle and no motor saturates.
            done, state, contact = self._computed_torque_substeps(targets, forces)
            if done == self.substeps:
                return
        # The velocity motors take the (rest of the) step: their LCP resolves contacts and
        # saturation consistently; the solver is regularised where contacts may come.
        self._torque_mode = False
        self._motors(targets, forces)
        self._regularize(near or contact)
        # Contacts are collected after every substep: PyBullet reports only the current
        # ones, and a link can touch and leave an obstacle within one control step.
        touching: set[tuple[int, int]] = set()
        self._state = None
        remaining = self.substeps - done
        if not self._obstacle_ids:
            for _ in range(remaining):
                pybullet.stepSimulation(physicsClientId=cid)
            self._touching = touching
            return
        # Only a substep whose solve had contact rows can break a limit (elsewhere the motors
        # track exactly), and PyBullet reports the contact points that solve used: joints are
        # read and checked from the first such substep on. The rest of the step is checked
        # too: the step's commands were planned to brake at a stop from where the joints were
        # at its start, and a contact may have pushed them ahead of that plan.
        before = state  # the exact joint state before the next substep, when known
        perturbed = False
        arm_id, contact_points = self._arm_id, pybullet.getContactPoints
        for _ in range(remaining):
            pybullet.stepSimulation(physicsClientId=cid)
            points = contact_points(bodyA=arm_id, physicsClientId=cid)
            if not (perturbed or points):  # contact-free (the common case): no Python-level work
                before = None
                continue
            pairs = self._touching_pairs(points)
            perturbed = perturbed or bool(pairs)
            if perturbed:
                q1, v1 = self._joint_lists()
                if not self._within_limits(q1, v1, held):
                    if before is None:
                        # After a contact-free substep the joints moved at their targets, and this
                        # substep integrated q1 = q0 + dt · v1.
                        dt = self.physics_dt
                        before = ([a - dt * x for a, x in zip(q1, v1, strict=True)], targets)
                    q1, v1 = self._resolve_within_limits(before, q1, v1, targets, forces, held)
                    pairs = self._touching_pairs()
                before = (q1, v1)
            else:
                before = None
            touching.update(pairs)
        self._state = before
        self._touching = touching

    def _computed_torque_substeps(
        self, targets: list[float], forces: list[float]
    ) -> tuple[int, tuple[list[float], list[float]], bool]:
        """Drive each joint by the torque that reaches its target now, substep by substep.

        Per physics substep the inverse dynamics of the whole arm (gravity and coupling included)
        gives the torques that bring every joint to its target velocity within the substep. This
        tracks the commands exactly, as the velocity motors do, but costs PyBullet linear time in
        the number of joints instead of an LCP solve over every motor (``benchmarks/scaling.py``).
        It stops before a substep whose torques would exceed a motor's, and takes back a substep in
        which a link touched an obstacle (its joints are reset to where they were): from there the
        velocity motors, which resolve contacts and saturation consistently, take the rest of the step.

        Returns the substeps done, the exact joint state after them (our joint order) and whether
        a contact stopped them.
        """
        cid, arm = self._cid, self._arm_id
        if not self._torque_mode:
            zero = [0.0] * len(self._joints)
            pybullet.setJointMotorControlArray(
                arm, self._joints, pybullet.VELOCITY_CONTROL, targetVelocities=zero, forces=zero, physicsClientId=cid
            )
            self._torque_mode = True
        self._regularize(False)
        # PyBullet's inverse dynamics takes every joint in index order: ours are pairwise swapped.
        reorder = self._reorder
        target, limit = reorder(targets), reorder(forces)
        indices = self._indices
        rate = 1.0 / self.physics_dt
        state = self._state
        if state is None:
            q, v = self._joint_lists(indices)
        else:
            q, v = list(reorder(state[0])), list(reorder(state[1]))
        obstacles = bool(self._obstacle_ids)
        self._touching = set()
        within = kernels.pick("all_within", _all_within)  # chosen once per step: it runs every substep
        for done in range(self.substeps):
            accelerations = [(t - x) * rate for t, x in zip(target, v, strict=True)]
            torques = pybullet.calculateInverseDynamics(arm, q, v, accelerations, physicsClientId=cid)
            if not within(torques, limit):  # |torque| <= limit, every joint (this runs every substep)
                # A motor would saturate: clipping its torque alone would leave the others' torques,
                # planned with it, to fling the light gimbal links.
                return done, (list(reorder(q)), list(reorder(v))), False
            pybullet.setJointMotorControlArray(
                arm, indices, pybullet.TORQUE_CONTROL, forces=torques, physicsClientId=cid
            )
            pybullet.stepSimulation(physicsClientId=cid)
            if obstacles and pybullet.getContactPoints(bodyA=arm, physicsClientId=cid):
                pybullet.resetJointStatesMultiDof(
                    arm, indices, targetValues=[[x] for x in q], targetVelocities=[[x] for x in v], physicsClientId=cid
                )
                return done, (list(reorder(q)), list(reorder(v))), True
            q, v = self._joint_lists(indices)
        self._state = (list(reorder(q)), list(reorder(v)))
        return self.substeps, self._state, False

    def _regularize(self, on: bool) -> None:
        """Run the solver with or without :data:`GLOBAL_CFM` (a call only when it changes)."""
        if on != self._regularized:
            pybullet.setPhysicsEngineParameter(globalCFM=GLOBAL_CFM if on else 0.0, physicsClientId=self._cid)
            self._regularized = on

    def _motors(self, targets: list[float], forces: list[float]) -> None:
        pybullet.setJointMotorControlArray(
            self._arm_id,
            self._joints,
            pybullet.VELOCITY_CONTROL,
            targetVelocities=targets,
            forces=forces,
            physicsClientId=self._cid,
        )

    def _joint_lists(self, joints: list[int] | None = None) -> tuple[list[float], list[float]]:
        """Angles and velocities of ``joints`` (PyBullet indices; default ours, in (θx, θy) order)."""
        states = pybullet.getJointStates(
            self._arm_id, self._joints if joints is None else joints, physicsClientId=self._cid
        )
        return [s[0] for s in states], [s[1] for s in states]

    def _within_reach(self) -> bool:
        """Whether an obstacle is close enough that a link may touch it during the next control step."""
        reach = self._reach_per_step
        return any(
            pybullet.getClosestPoints(self._arm_id, body, reach, physicsClientId=self._cid)
            for body in self._obstacle_ids
        )

    def _velocity_bounds(self, q: list[float], held: list[bool]) -> tuple[list[float], list[float]]:
        """Joint velocity interval (rad/s) that keeps each joint within its speed and range limits."""
        dt = self.physics_dt
        low, high = [], []
        for angle, vmax, limit, h in zip(q, self._max_velocity, self._joint_limit, held, strict=True):
            if h:
                low.append(0.0)
                high.append(0.0)
                continue
            # A joint a rounding error past a stop is brought back onto it (at most at max_velocity).
            low.append(min(vmax, max(-vmax, (-limit - angle) / dt)))
            high.append(max(-vmax, min(vmax, (limit - angle) / dt)))
        return low, high

    def _within_limits(self, q: list[float], v: list[float], held: list[bool]) -> bool:
        """Whether every joint is within its speed and range limits (held joints: standing still)."""
        slack, angle_slack = _LIMIT_SLACK, _LIMIT_SLACK * self.physics_dt
        return all(
            abs(x) <= (slack if h else vmax + slack) and abs(a) <= limit + angle_slack
            for x, a, vmax, limit, h in zip(v, q, self._max_velocity, self._joint_limit, held, strict=True)
        )

    def _resolve_within_limits(
        self,
        before: tuple[list[float], list[float]],
        q1: list[float],
        v1: list[float],
        targets: list[float],
        forces: list[float],
        held: list[bool],
    ) -> tuple[list[float], list[float]]:
        """Take again the substep that ended at ``(q1, v1)`` past a limit, from joint state ``before``.

        A contact that drove joints past a limit is answered like a gearbox with end stops
        answers it: the substep is taken again from the same state with those joints held just
        inside the limit they broke (with the hold torque), until no joint breaks one (each pass
        holds at least one more joint, so at most ``2N + 1`` passes). Returns the new joint state.
        """
        cid = self._cid
        q, v = before
        low, high = self._velocity_bounds(q, held)
        hold_targets, hold_forces = list(targets), list(forces)
        held_now: set[int] = set()
        holding = False
        while True:
            broken = {
                j
                for j, (x, lo, hi) in enumerate(zip(v1, low, high, strict=True))
                if x < lo - _LIMIT_SLACK or x > hi + _LIMIT_SLACK
            }
            # Done when nothing broke, or when only joints already held did (by the solver's rounding).
            if broken <= held_now:
                break
            for j in broken:
                # Held a hair inside the limit it broke: the regularised solve may overshoot a held
                # target by ~1e-5 rad/s.
                if v1[j] < low[j]:
                    hold_targets[j] = min(low[j] + _HOLD_MARGIN, high[j])
                else:
                    hold_targets[j] = max(high[j] - _HOLD_MARGIN, low[j])
                hold_forces[j] = self._hold_torque
            held_now |= broken
            holding = True
            self.limit_resolves += 1
            pybullet.resetJointStatesMultiDof(
                self._arm_id,
                self._joints,
                targetValues=[[x] for x in q],
                targetVelocities=[[x] for x in v],
                physicsClientId=cid,
            )
            self._motors(hold_targets, hold_forces)
            pybullet.stepSimulation(physicsClientId=cid)
            q1, v1 = self._joint_lists()
        if holding:
            self._motors(targets, forces)
        return q1, v1

    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        self._require()
        if self._state is None:
            self._state = self._joint_lists()
        state = np.array(self._state).reshape(2, self._num_modules, 2)  # one conversion
        return state[0], state[1]  # (indexing: a third cheaper than unpacking the array)

    def _touching_pairs(self, points: tuple | None = None) -> set[tuple[int, int]]:
        """(module, obstacle body) pairs in contact now (from the arm's contact ``points``, if already queried)."""
        if points is None:
            points = pybullet.getContactPoints(bodyA=self._arm_id, physicsClientId=self._cid)
        return {(point[3] // 2, point[2]) for point in points if point[2] != self._arm_id and point[3] >= 0}

    def contacts(self) -> np.ndarray:
        """``(N,)`` obstacles each module touched at any physics substep of the last step."""
        self._require()
        counts = np.zeros(self._num_modules, dtype=np.int64)
        for module, _ in self._touching:
            counts[module] += 1
        return counts

    # -- pictures ---------------------------------------------------------------------
    def render(self, width: int, height: int, target: np.ndarray, distance: float) -> np.ndarray:
        p = self._require()
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=[float(x) for x in target],
            distance=distance,
            yaw=45.0,
            pitch=-25.0,
            roll=0.0,
            upAxisIndex=2,
        )
        projection = p.computeProjectionMatrixFOV(fov=60.0, aspect=width / height, nearVal=0.01, farVal=20.0)
        renderer = pybullet.ER_BULLET_HARDWARE_OPENGL if self.gui else pybullet.ER_TINY_RENDERER
        _, _, rgba, _, _ = p.getCameraImage(width, height, view, projection, renderer=renderer)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

"""Named scenarios: the paper's experiments and seeded random families.

A :class:`Scenario` fixes the arm, the episode length and the success tolerance,
and samples an :class:`Episode` (start pose, goal, obstacles, failures) from a
seeded generator. Every scenario accepts the same overrides (see
:func:`make_scenario`): module count, module specs, goal, obstacles, failures,
episode length and tolerance.

Positions are world metres (the paper's millimetres ÷ 1000); angles are radians.

================================  ==============================================================
name                              what it is
================================  ==============================================================
``paper_reach``                   fig. 4a: six 100 mm modules, EE (−600, 0, 0) mm → goal (300, 300, 350) mm
``paper_long_third_link``         fig. 4b: as ``paper_reach`` with module 2 (third from the base) 300 mm long
``paper_link_failure``            fig. 4c: as ``paper_reach``; the module nearest the EE fails at t = 2 s
``paper_two_bars``                fig. 5: bars at (x=−200, z=300) and (x=0, z=150) mm, −300 ≤ y ≤ 300 mm,
                                  EE from (450, 0, 386) mm to goal (150, 0, 500) mm; a searched start pose
                                  whose MDC path enters the lower bar's shell with links 2-3; 0.05 s
``paper_two_bars_clear``          fig. 5's bars, start and goal from the uniformly bent start pose, whose MDC
                                  path stays outside every shell (the old ``paper_two_bars``); 0.1 s
``random_reach``                  random start pose and a reachable random goal, no obstacles
``random_obstacles``              ``random_reach`` with 1–4 random bars and spheres clear of the start arm and the goal
``blocking_bars``                 random start and goal with 1–2 bars across the straight way to the goal (in the arm's way)
================================  ==============================================================
"""

from __future__ import annotations

import functools
import math
import numbers
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from mdc_env.arm import SIMULATION_MODULE, ArmSpec, ModuleSpec, replace_module, uniform_arm
from mdc_env.kinematics import closest_points_segments, forward_kinematics
from mdc_env.obstacles import Bar, Obstacle, Sphere, obstacle_arrays

__all__ = [
    "Episode",
    "Scenario",
    "SCENARIOS",
    "make_scenario",
    "validate_failures",
    "validate_goal",
    "validate_joint_angles",
    "validate_obstacles",
    "uniform_bend_pose",
    "PAPER_FAILURE_TIME",
    "OBSTACLE_CONTROL_DT",
    "blocking_bar_margins",
    "stopping_distances",
]

#: Time (s) at which ``paper_link_failure`` fails the module nearest the end effector.
#: The paper says only "some time into the goal-seeking routine".
PAPER_FAILURE_TIME = 2.0

Failure = tuple[int, float]


@dataclass(frozen=True)
class Episode:
    """One concrete episode: everything the env needs to start."""

    joint_angles: np.ndarray  # (N, 2) rad, columns (θx, θy)
    goal: np.ndarray  # (3,) world m
    obstacles: tuple[Obstacle, ...]
    failures: tuple[Failure, ...]


Drawn = tuple[np.ndarray, np.ndarray, tuple[Obstacle, ...]]  # start angles (N, 2) rad, goal (3,) m, obstacles
Sampler = Callable[[np.random.Generator, ArmSpec], Drawn]
#: Draws one episode from each generator at once; must draw what ``Sampler`` would from each.
BatchSampler = Callable[[Sequence[np.random.Generator], ArmSpec], list[Drawn]]


@dataclass(frozen=True)
class Scenario:
    """A named family of episodes on one arm.

    Episodes come from ``sampler`` (one generator) or ``batch_sampler`` (one episode per
    generator, computed in lockstep: the batched env resets many arms at once). A scenario
    with a batch sampler draws through it either way, a batch of one for :meth:`sample`.
    """

    name: str
    description: str
    arm: ArmSpec
    sampler: Sampler | None = field(default=None, repr=False)
    max_time_s: float = 30.0  # episode length (s); the env turns it into steps of its control period
    success_tolerance: float = 0.01  # m
    goal: np.ndarray | None = None  # fixed goal override (world m)
    obstacles: tuple[Obstacle, ...] | None = None  # fixed obstacle override
    failures: tuple[Failure, ...] = ()
    batch_sampler: BatchSampler | None = field(default=None, repr=False)
    control_dt: float = 0.1  # default control period (s) of envs running this scenario
    max_cycles: int | None = None  # explicit episode length in steps; None: derived from max_time_s

    def __post_init__(self) -> None:
        if self.sampler is None and self.batch_sampler is None:
            raise ValueError(f"scenario {self.name!r} needs a sampler or a batch_sampler")

    def episode_cycles(self, control_dt: float | None = None) -> int:
        """Steps before truncation at ``control_dt`` (s; default the scenario's): ``max_cycles`` if set,
        else ``max_time_s`` rounded to whole steps, so the same task lasts the same time at any rate."""
        if self.max_cycles is not None:
            return self.max_cycles
        dt = self.control_dt if control_dt is None else control_dt
        return max(1, round(self.max_time_s / dt))

    def sample(self, rng: np.random.Generator) -> Episode:
        return self.sample_many([rng])[0]

    def sample_many(self, rngs: Sequence[np.random.Generator]) -> list[Episode]:
        """One episode from each generator: the episodes ``sample`` would give one by one, and
        the generators left in the same states (the work is batched where the scenario can)."""
        if self.batch_sampler is not None:
            drawn = self.batch_sampler(list(rngs), self.arm)
        else:
            assert self.sampler is not None
            drawn = [self.sampler(rng, self.arm) for rng in rngs]
        return [self._episode(*d) for d in drawn]

    def _episode(self, angles: np.ndarray, goal: np.ndarray, obstacles: Sequence[Obstacle]) -> Episode:
        if self.goal is not None:
            goal = self.goal
        if self.obstacles is not None:
            obstacles = self.obstacles
        return Episode(
            joint_angles=validate_joint_angles(angles, self.arm),
            goal=np.array(goal, dtype=float),
            obstacles=tuple(obstacles),
            failures=self.failures,
        )


# -- validation shared by scenarios and reset options -------------------------------------
def validate_goal(goal: object) -> np.ndarray:
    arr = np.asarray(goal, dtype=float) if not isinstance(goal, str) else None
    if arr is None or arr.shape != (3,):
        shape = None if arr is None else arr.shape
        raise ValueError(f"goal must be a world position of shape (3,) in metres, got {goal!r} (shape {shape})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"goal must be finite, got {arr.tolist()}")
    return arr.copy()


def validate_joint_angles(angles: object, arm: ArmSpec) -> np.ndarray:
    n = arm.num_modules
    try:
        arr = np.asarray(angles, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"joint_angles must be a numeric array of shape ({n}, 2), got {angles!r}") from None
    if arr.shape != (n, 2):
        raise ValueError(
            f"joint_angles must have shape ({n}, 2) with columns (theta_x, theta_y) in rad, got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("joint_angles must be finite")
    limits = arm.column("joint_limit")[:, None]
    outside = np.abs(arr) > limits + 1e-12
    if outside.any():
        i, j = map(int, np.argwhere(outside)[0])
        raise ValueError(
            f"joint_angles[{i}, {j}] = {float(arr[i, j])!r} rad is outside module {i}'s limit ±{float(limits[i, 0])!r} rad"
        )
    return arr.copy()


def validate_failures(failures: object, num_modules: int) -> tuple[Failure, ...]:
    if failures is None:
        return ()
    if isinstance(failures, (str, bytes)) or not isinstance(failures, Iterable):
        raise TypeError(f"failures must be a list of (module_index, time_s) pairs, got {failures!r}")
    result = []
    for k, item in enumerate(failures):
        if not isinstance(item, Sequence) or isinstance(item, str) or len(item) != 2:
            raise ValueError(f"failures[{k}] must be a (module_index, time_s) pair, got {item!r}")
        index, time_s = item
        if isinstance(index, bool) or not isinstance(index, numbers.Integral):
            raise TypeError(f"failures[{k}] module_index must be an integer, got {index!r}")
        if not 0 <= int(index) < num_modules:
            raise ValueError(f"failures[{k}] module_index must be in [0, {num_modules - 1}], got {index}")
        if isinstance(time_s, bool) or not isinstance(time_s, numbers.Real) or not math.isfinite(time_s) or time_s < 0:
            raise ValueError(f"failures[{k}] time_s must be a finite time >= 0 in seconds, got {time_s!r}")
        result.append((int(index), float(time_s)))
    return tuple(result)


def validate_obstacles(obstacles: object) -> tuple[Obstacle, ...]:
    if isinstance(obstacles, (Bar, Sphere)) or isinstance(obstacles, str) or not isinstance(obstacles, Iterable):
        raise TypeError(f"obstacles must be a list of Bar or Sphere, got {obstacles!r}")
    obstacles = tuple(obstacles)
    obstacle_arrays(obstacles)  # type check of every item
    return obstacles


# -- start poses ---------------------------------------------------------------------------
def _straight_along_minus_x(arm: ArmSpec) -> np.ndarray:
    """Module 0 turned −90° about y, all others straight: the arm lies along −x (fig. 4 start)."""
    angles = np.zeros((arm.num_modules, 2))
    angles[0, 1] = -math.pi / 2
    return angles


def uniform_bend_pose(arm: ArmSpec, target: np.ndarray) -> np.ndarray:
    """A planar (x–z) pose with ``θy_0 = α`` and every other ``θy_i = β`` whose end effector is at ``target``.

    Solved by Newton's method from a straight pose towards the target, once per arm and target
    (the solve is most of a reset's cost otherwise).
    """
    alpha, beta = _uniform_bend_angles(arm, tuple(float(x) for x in np.asarray(target, dtype=float)))
    return _bend(arm.num_modules, np.array([alpha, beta]))


def _bend(n: int, params: np.ndarray) -> np.ndarray:
    angles = np.zeros((n, 2))
    angles[0, 1] = params[0]
    angles[1:, 1] = params[1]
    return angles


@functools.lru_cache(maxsize=64)
def _uniform_bend_angles(arm: ArmSpec, target_xyz: tuple[float, float, float]) -> tuple[float, float]:
    """``(α, β)`` (rad, each within its module's joint range) of :func:`uniform_bend_pose`.

    Newton's method from a straight pose towards the target finds the least bent pose of most arms;
    where it fails or lands outside the joint range, a scan of the bend ``β`` does: the base joint
    only turns the bent arm, so ``β`` must give the target's distance from the base and ``α`` then
    points the arm at it. Raises ``ValueError`` saying why when no such pose exists.
    """
    target = np.array(target_xyz)
    solved = _bend_by_newton(arm, target)
    if solved is None or not _bend_within_limits(arm, solved):
        solved = _bend_by_scan(arm, target)
    return solved


def _bend_end_effector(arm: ArmSpec, alpha: float, beta: float) -> np.ndarray:
    return forward_kinematics(
        _bend(arm.num_modules, np.array([alpha, beta])), arm.lengths, arm.base_rotation, np.array(arm.base_position)
    )[2]


def _bend_within_limits(arm: ArmSpec, params: tuple[float, float]) -> bool:
    limits = arm.column("joint_limit")
    return abs(params[0]) <= limits[0] and (arm.num_modules == 1 or abs(params[1]) <= limits[1:].min())


def _bend_by_newton(arm: ArmSpec, target: np.ndarray) -> tuple[float, float] | None:
    """Newton's method on the x-z residual, angles wrapped into (−π, π]; ``None`` if it does not converge."""

    def residual(params: np.ndarray) -> np.ndarray:
        return (_bend_end_effector(arm, params[0], params[1]) - target)[[0, 2]]

    params = np.array([math.atan2(target[0], target[2]), 0.01])
    for _ in range(100):
        r = residual(params)
        if np.linalg.norm(r) < 1e-12:
            break
        jac = np.empty((2, 2))
        for k in range(2):
            step = np.zeros(2)
            step[k] = 1e-7
            jac[:, k] = (residual(params + step) - r) / 1e-7
        params = params - np.linalg.lstsq(jac, r, rcond=None)[0]
    if not np.all(np.isfinite(params)) or np.linalg.norm(residual(params)) > 1e-9:
        return None
    return _wrap_to_pi(float(params[0])), _wrap_to_pi(float(params[1]))


def _wrap_to_pi(angle: float) -> float:
    """The same joint angle in (−π, π] (Newton may wander whole turns away)."""
    wrapped = math.remainder(angle, 2 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def _bend_by_scan(arm: ArmSpec, target: np.ndarray) -> tuple[float, float]:
    """The least bent ``(α, β)`` found by bracketing ``|EE(0, β) − base| = |target − base|`` on a grid of ``β``."""
    base = np.array(arm.base_position)
    local = arm.base_rotation.T @ (target - base)
    distance = float(np.linalg.norm(local))
    if abs(local[1]) > 1e-9 * max(1.0, distance):
        raise ValueError(f"no uniformly bent pose reaches {target.tolist()} m: it is not in the base's x-z plane")
    limits = arm.column("joint_limit")
    beta_limit = float(limits[1:].min()) if arm.num_modules > 1 else 0.0
    grid = np.linspace(-beta_limit, beta_limit, 2001)

    def excess(beta: float) -> float:
        return float(np.linalg.norm(_bend_end_effector(arm, 0.0, beta) - base)) - distance

    values = np.array([excess(b) for b in grid])
    roots = []
    for k in np.flatnonzero(np.sign(values[:-1]) != np.sign(values[1:])):
        lo, hi = float(grid[k]), float(grid[k + 1])
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            if np.sign(excess(mid)) == np.sign(values[k]):
                lo = mid
            else:
                hi = mid
        roots.append(0.5 * (lo + hi))
    for beta in sorted(roots, key=abs):
        tip = arm.base_rotation.T @ (_bend_end_effector(arm, 0.0, beta) - base)
        alpha = _wrap_to_pi(math.atan2(local[0], local[2]) - math.atan2(tip[0], tip[2]))
        if abs(alpha) <= limits[0] and np.linalg.norm(_bend_end_effector(arm, alpha, beta) - target) < 1e-9:
            return alpha, beta
    raise ValueError(
        f"no uniformly bent pose of this arm puts the end effector at {target.tolist()} m "
        f"(it is {distance:.3f} m from the base; the arm reaches {arm.reach:.3f} m, within joint limits "
        f"±{math.degrees(limits[0]):.0f}° and ±{math.degrees(beta_limit):.0f}°)"
    )


def _random_pose(rng: np.random.Generator, arm: ArmSpec, spread: float = math.pi / 3) -> np.ndarray:
    limits = np.minimum(arm.column("joint_limit"), spread)[:, None]
    return rng.uniform(-1.0, 1.0, size=(arm.num_modules, 2)) * limits


def _arm_axes(arm: ArmSpec, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rot, origins, ee = forward_kinematics(angles, arm.lengths, arm.base_rotation, np.array(arm.base_position))
    tips = origins + rot[..., :, 2] * arm.lengths[:, None]
    return origins, tips, ee


def _random_poses(rngs: Sequence[np.random.Generator], arm: ArmSpec) -> np.ndarray:
    """``(K, N, 2)``: one :func:`_random_pose` from each generator."""
    if not rngs:
        return np.zeros((0, arm.num_modules, 2))
    return np.stack([_random_pose(rng, arm) for rng in rngs])


def _random_goals(rngs: Sequence[np.random.Generator], arm: ArmSpec, start_ee: np.ndarray) -> np.ndarray:
    """``(K, 3)``: for each generator the end effector of another random pose, at least 10 % of the
    reach from its start ``start_ee[k]`` (drawn again, from that generator, until it is)."""
    goals = np.empty((len(rngs), 3))
    pending = list(range(len(rngs)))
    for _ in range(1000):
        if not pending:
            return goals
        ends = _arm_axes(arm, _random_poses([rngs[k] for k in pending], arm))[2]
        still = []
        for end, k in zip(ends, pending, strict=True):
            if np.linalg.norm(end - start_ee[k]) >= 0.1 * arm.reach:
                goals[k] = end
            else:
                still.append(k)
        pending = still
    if pending:
        raise RuntimeError("could not sample a goal away from the start pose")
    return goals


# -- samplers -------------------------------------------------------------------------------
PAPER_REACH_GOAL = np.array([0.300, 0.300, 0.350])
PAPER_TWO_BARS_GOAL = np.array([0.150, 0.000, 0.500])
PAPER_TWO_BARS_START = np.array([0.450, 0.000, 0.386])
#: Bar radius (m) for ``paper_two_bars``; the paper gives none.
PAPER_BAR_RADIUS = 0.01
PAPER_TWO_BARS = (
    Bar(start=(-0.200, -0.300, 0.300), end=(-0.200, 0.300, 0.300), radius=PAPER_BAR_RADIUS),
    Bar(start=(0.000, -0.300, 0.150), end=(0.000, 0.300, 0.150), radius=PAPER_BAR_RADIUS),
)


def _paper_reach_sampler(rng: np.random.Generator, arm: ArmSpec) -> Drawn:
    return _straight_along_minus_x(arm), PAPER_REACH_GOAL, ()


#: ``paper_two_bars``' start pose of the arm it was searched on (six 100 mm modules on the default base):
#: ``(θx, θy)`` rad per module from the base, the end effector at :data:`PAPER_TWO_BARS_START`, every link
#: axis outside both bars' shells. Found by ``python -m mdc_baselines.paper_two_bars_search --seed 0`` (candidate
#: 2490 of 2000 draws and 500 refinements): the best match to figs. 5-6's sensing it found. MDC's
#: avoidance-off path (0.05 s) reaches the goal in 0.85 s without contact, the lower bar sensed by exactly
#: module_1 and module_2 (links 2 and 3); no start found brings module_3-5 to the upper bar (see the
#: search's docs). module_2 and module_3 are turned half a turn (θx, θy ≈ ±180°): the same link directions
#: as a slight bend, with their frames rolled; no start without such a module entered any shell.
PAPER_TWO_BARS_SEARCHED_POSE = np.array(
    [
        (-0.0025309045251853957, 0.8335657739881277),
        (0.1780655110489461, -0.20902929209154023),
        (-3.0193149696648693, -2.719235608707593),
        (3.037671137248714, -3.030597749525003),
        (-0.02116208738361586, -0.02179883940341754),
        (-0.001494344005672494, -0.06726053135633178),
    ]
)


def _paper_two_bars_sampler(rng: np.random.Generator, arm: ArmSpec) -> Drawn:
    return _paper_two_bars_start(arm), PAPER_TWO_BARS_GOAL, PAPER_TWO_BARS


def _paper_two_bars_clear_sampler(rng: np.random.Generator, arm: ArmSpec) -> Drawn:
    return uniform_bend_pose(arm, PAPER_TWO_BARS_START), PAPER_TWO_BARS_GOAL, PAPER_TWO_BARS


def _paper_two_bars_start(arm: ArmSpec) -> np.ndarray:
    """The searched pose on the arm it was searched for; any other arm starts uniformly bent."""
    if _has_searched_geometry(arm):
        return PAPER_TWO_BARS_SEARCHED_POSE.copy()
    return uniform_bend_pose(arm, PAPER_TWO_BARS_START)


def _has_searched_geometry(arm: ArmSpec) -> bool:
    """Six 100 mm modules on the default base, with joint ranges that hold the searched pose (what puts its
    end effector at the start; radii, sensor ranges, masses and rates do not move it)."""
    pose = PAPER_TWO_BARS_SEARCHED_POSE
    return (
        arm.num_modules == len(pose)
        and bool(np.all(arm.lengths == 0.100))
        and arm.base_position == (0.0, 0.0, 0.0)
        and np.allclose(arm.base_rotation, np.eye(3), rtol=0.0, atol=1e-12)
        and bool(np.all(np.abs(pose) <= arm.column("joint_limit")[:, None]))
    )


def _random_reach(
    rngs: Sequence[np.random.Generator], arm: ArmSpec
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per generator a random start pose ``(K, N, 2)``, its link axes (origins, tips ``(K, N, 3)``)
    and a random goal ``(K, 3)`` away from its end effector."""
    angles = _random_poses(rngs, arm)
    origins, tips, start_ee = _arm_axes(arm, angles)
    return angles, origins, tips, _random_goals(rngs, arm, start_ee)


def _random_reach_sampler(rngs: Sequence[np.random.Generator], arm: ArmSpec) -> list[Drawn]:
    angles, _, _, goals = _random_reach(rngs, arm)
    return [(a.copy(), g, ()) for a, g in zip(angles, goals, strict=True)]


def random_obstacle(rng: np.random.Generator, arm: ArmSpec) -> Obstacle:
    """A bar (60 %) or a sphere somewhere inside the arm's reach."""
    centre = rng.normal(size=3)
    centre *= rng.uniform(0.2, 0.9) * arm.reach / np.linalg.norm(centre)
    centre += np.array(arm.base_position)
    if rng.random() < 0.6:
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        half = rng.uniform(0.1, 0.3) * arm.reach
        return Bar(start=centre - half * direction, end=centre + half * direction, radius=rng.uniform(0.01, 0.03))
    return Sphere(center=centre, radius=rng.uniform(0.03, 0.08))


def _clear_of_arms_and_goals(
    arm: ArmSpec,
    origins: np.ndarray,
    tips: np.ndarray,
    goals: np.ndarray,
    obstacles: Sequence[Obstacle],
    link_margins: np.ndarray | None = None,
) -> np.ndarray:
    """``(P,)``: whether obstacle ``p``'s surface stays more than ``link_margins`` (``(N,)`` m, default
    the sensor ranges) off every link axis of arm pose ``p`` (``origins``/``tips`` ``(P, N, 3)``)
    and 50 mm off its goal (``goals`` ``(P, 3)``).

    The goal is checked as one more, zero-length, segment, so one distance computation covers
    all; each (segment, obstacle) distance is the one :func:`link_obstacle_geometry` gives.
    """
    starts = np.concatenate([origins, goals[:, None]], axis=1)[:, :, None, :]  # (P, N + 1, 1, 3)
    ends = np.concatenate([tips, goals[:, None]], axis=1)[:, :, None, :]
    arrays = obstacle_arrays(obstacles)  # row p: obstacle p
    c1, c2 = closest_points_segments(starts, ends, arrays.starts[:, None, None, :], arrays.ends[:, None, None, :])
    delta = c1 - c2
    gap = np.sqrt(np.einsum("...i,...i->...", delta, delta)) - arrays.radii[:, None, None]
    links = arm.column("sensor_range") if link_margins is None else link_margins
    margin = np.append(links, 0.05)[:, None]  # (N + 1, 1)
    return np.all(gap > margin, axis=(1, 2))


def _random_obstacles_sampler(rngs: Sequence[np.random.Generator], arm: ArmSpec) -> list[Drawn]:
    """``random_reach`` with 1–4 random obstacles per arm, each drawn until it is clear of the
    start arm and the goal (at most 100 draws per obstacle wanted)."""
    angles, origins, tips, goals = _random_reach(rngs, arm)
    wanted = [int(rng.integers(1, 5)) for rng in rngs]
    found: list[list[Obstacle]] = [[] for _ in rngs]
    draws = [0] * len(rngs)
    active = list(range(len(rngs)))
    while active:  # one candidate per arm still short of obstacles, checked together
        candidates = [random_obstacle(rngs[k], arm) for k in active]
        clear = _clear_of_arms_and_goals(arm, origins[active], tips[active], goals[active], candidates)
        for k, candidate, ok in zip(active, candidates, clear.tolist(), strict=True):
            draws[k] += 1
            if ok:
                found[k].append(candidate)
        active = [k for k in active if len(found[k]) < wanted[k] and draws[k] < 100 * wanted[k]]
    return [(a.copy(), g, tuple(obs)) for a, g, obs in zip(angles, goals, found, strict=True)]


#: ``blocking_bars``: minimum start-to-goal distance of the end effector (fraction of the reach).
BLOCKING_MIN_TRAVEL = 0.35

#: Default control period (s) of the obstacle scenarios (``blocking_bars``, ``random_obstacles``,
#: ``paper_two_bars``). The proximity shell leaves 35 mm between its edge and a 15 mm casing; links
#: close on bars at a median 367 mm/s (MDC, first contacts), so at 0.1 s an approach crosses the
#: whole margin within one control step and the sensor cannot warn before the contact. At 0.05 s
#: it gets two readings, and braking from full speed (0.2 s) is covered by the stopping distance
#: the start keeps (:func:`stopping_distances`). Every controller runs these scenarios at this rate.
OBSTACLE_CONTROL_DT = 0.05


def stopping_distances(arm: ArmSpec, control_dt: float) -> np.ndarray:
    """``(N,)`` m: how far each link's farthest point travels while one joint, running at full speed,
    is noticed one control step late and then brakes at full deceleration.

    A joint's stopping angle is ``θ_stop = ω·dt + ω²/(2α)`` (``ω``, ``α`` its speed and acceleration
    limits); its lever on link ``i`` is the arm length from the joint to link ``i``'s tip. Link ``i``'s
    distance is the largest ``θ_stop · lever`` over the joints at or base-side of it. For the paper's
    simulation module (40°/s, 200°/s², 100 mm) at 0.05 s: ``θ_stop`` = 0.105 rad, 10.5 mm for the
    base link to 62.8 mm for the end-effector link (0.1 s: 0.140 rad, 14.0-83.8 mm).
    """
    speed = arm.column("max_velocity")
    stop_angle = speed * control_dt + speed**2 / (2.0 * arm.column("max_acceleration"))
    tips = np.cumsum(arm.lengths)
    joints = tips - arm.lengths  # arm length from the base to each module's joint
    lever = tips[:, None] - joints[None, :]  # (link i, joint j): joint j to link i's tip
    reach = np.where(np.tril(np.ones((arm.num_modules, arm.num_modules), dtype=bool)), lever * stop_angle, 0.0)
    return reach.max(axis=1)


def blocking_bar_margins(arm: ArmSpec, control_dt: float = OBSTACLE_CONTROL_DT) -> np.ndarray:
    """``(N,)`` m: how far ``blocking_bars`` keeps every bar's surface from each start link's axis:
    the sensor range, or the link's radius plus its :func:`stopping_distances`, whichever is larger."""
    return np.maximum(arm.column("sensor_range"), arm.column("radius") + stopping_distances(arm, control_dt))


def _bar_across(rng: np.random.Generator, a: np.ndarray, b: np.ndarray, fraction: float, half_length: float) -> Bar:
    """A paper-radius bar through ``a + fraction·(b − a)``, perpendicular to ``b − a``, random about it."""
    along = (b - a) / np.linalg.norm(b - a)
    direction = rng.normal(size=3)
    direction -= direction.dot(along) * along
    direction /= np.linalg.norm(direction)
    centre = a + fraction * (b - a)
    return Bar(start=centre - half_length * direction, end=centre + half_length * direction, radius=PAPER_BAR_RADIUS)


def _blocking_bars_sampler(rngs: Sequence[np.random.Generator], arm: ArmSpec) -> list[Drawn]:
    """1-2 bars in the arm's way: the first crosses the straight start→goal path of the end effector,
    the second (half the episodes) crosses the straight path from the arm's middle joint to the goal.

    Bars are kept clear of the start arm by :func:`blocking_bar_margins` (so a contact is never
    forced by the start: an arm that sets off at full speed can still stop) and of the goal by
    50 mm; a sample that cannot be placed is redrawn (all of it: pose, goal and bars).
    """
    middle = arm.num_modules // 2
    margins = blocking_bar_margins(arm)
    drawn: list[Drawn | None] = [None] * len(rngs)
    pending = list(range(len(rngs)))
    for _ in range(1000):
        if not pending:
            break
        rows = [rngs[k] for k in pending]
        angles = _random_poses(rows, arm)
        origins, tips, start_ee = _arm_axes(arm, angles)
        goals = _arm_axes(arm, _random_poses(rows, arm))[2]
        placed: list[tuple[int, int, list[Bar]]] = []  # (row, arm, bars) of the samples that travel far enough
        for j, k in enumerate(pending):
            if np.linalg.norm(goals[j] - start_ee[j]) < BLOCKING_MIN_TRAVEL * arm.reach:
                continue
            rng = rngs[k]
            paths = [(start_ee[j], goals[j])]
            if rng.random() < 0.5:
                paths.append((origins[j, middle], goals[j]))
            bars = [
                _bar_across(rng, a, b, rng.uniform(0.35, 0.65), rng.uniform(0.25, 0.5) * arm.reach) for a, b in paths
            ]
            placed.append((j, k, bars))
        pairs = [j for j, _, bars in placed for _ in bars]  # one check per (sample, bar)
        bars_drawn = [bar for _, _, bars in placed for bar in bars]
        clear = _clear_of_arms_and_goals(arm, origins[pairs], tips[pairs], goals[pairs], bars_drawn, margins).tolist()
        for j, k, bars in placed:
            if all(clear[: len(bars)]):
                drawn[k] = (angles[j].copy(), goals[j], tuple(bars))
            clear = clear[len(bars) :]
        pending = [k for k in pending if drawn[k] is None]
    if pending:
        raise RuntimeError("could not place blocking bars clear of the start arm and the goal")
    return drawn  # type: ignore[return-value]  # every entry is set once nothing is pending


# -- registry -------------------------------------------------------------------------------
def _paper_arm() -> ArmSpec:
    return uniform_arm(6, SIMULATION_MODULE)


def _paper_long_third_link_arm() -> ArmSpec:
    arm = _paper_arm()
    return replace_module(arm, 2, arm.modules[2].with_changes(length=0.300, name="long"))


_BASE: dict[str, Callable[[], Scenario]] = {
    "paper_reach": lambda: Scenario(
        "paper_reach",
        "Fig. 4a: six 100 mm modules reach from (-600, 0, 0) mm to (300, 300, 350) mm.",
        _paper_arm(),
        _paper_reach_sampler,
    ),
    "paper_long_third_link": lambda: Scenario(
        "paper_long_third_link",
        "Fig. 4b: the third module from the base is 300 mm long; no other module is told.",
        _paper_long_third_link_arm(),
        _paper_reach_sampler,
    ),
    "paper_link_failure": lambda: Scenario(
        "paper_link_failure",
        f"Fig. 4c: the module nearest the end effector fails at t = {PAPER_FAILURE_TIME} s.",
        _paper_arm(),
        _paper_reach_sampler,
        failures=((5, PAPER_FAILURE_TIME),),
    ),
    "paper_two_bars": lambda: Scenario(
        "paper_two_bars",
        "Fig. 5: two bars across y; the end effector goes from (450, 0, 386) mm to (150, 0, 500) mm, from a "
        "start pose searched so that MDC's avoidance-off path is sensed by links 2 and 3 on the lower bar "
        "(mdc_baselines.paper_two_bars_search; other arms start uniformly bent).",
        _paper_arm(),
        _paper_two_bars_sampler,
        control_dt=OBSTACLE_CONTROL_DT,
    ),
    "paper_two_bars_clear": lambda: Scenario(
        "paper_two_bars_clear",
        "Fig. 5's bars, start and goal from a uniformly bent start pose whose path stays outside every "
        "sensor shell (the project's paper_two_bars before its start pose was searched for).",
        _paper_arm(),
        _paper_two_bars_clear_sampler,
    ),
    "random_reach": lambda: Scenario(
        "random_reach",
        "Random start pose (|angle| <= 60 deg) and the end effector of another random pose as goal.",
        _paper_arm(),
        batch_sampler=_random_reach_sampler,
        max_time_s=20.0,
    ),
    "random_obstacles": lambda: Scenario(
        "random_obstacles",
        "random_reach with 1-4 random bars and spheres, clear of the start arm (by the sensor range) and the goal.",
        _paper_arm(),
        batch_sampler=_random_obstacles_sampler,
        control_dt=OBSTACLE_CONTROL_DT,
    ),
    "blocking_bars": lambda: Scenario(
        "blocking_bars",
        "Random start and goal >= 35 % of the reach apart, with 1-2 bars across the straight way to the goal; "
        "the start arm is clear of every bar by its stopping distance.",
        _paper_arm(),
        batch_sampler=_blocking_bars_sampler,
        control_dt=OBSTACLE_CONTROL_DT,
    ),
}

SCENARIOS: tuple[str, ...] = tuple(_BASE)
#: Scenarios whose fixed start pose is solved for the arm: an override without one is rejected at once.
_ARM_DEPENDENT_STARTS = ("paper_two_bars", "paper_two_bars_clear")


def make_scenario(
    name: str = "paper_reach",
    *,
    num_modules: int | None = None,
    module: ModuleSpec | None = None,
    modules: Sequence[ModuleSpec] | None = None,
    goal: object = None,
    obstacles: Iterable[Obstacle] | None = None,
    failures: Iterable[Failure] | None = None,
    max_cycles: int | None = None,
    max_time_s: float | None = None,
    success_tolerance: float | None = None,
) -> Scenario:
    """A named scenario with overrides.

    Args:
        name: one of :data:`SCENARIOS`.
        num_modules: replace the arm by this many copies of its first module (or of ``module``).
        module: use this spec for every module.
        modules: the exact modules, base to end effector (excludes ``num_modules``/``module``).
        goal: a fixed goal (world m, shape (3,)).
        obstacles: a fixed list of :class:`Bar`/:class:`Sphere` (``[]`` removes them).
        failures: ``[(module_index, time_s), ...]``.
        max_cycles: episode length in control steps (whatever the control period).
        max_time_s: episode length in seconds (steps follow from the env's control period).
        success_tolerance: success distance (m).
    """
    if not isinstance(name, str) or name not in _BASE:
        raise ValueError(f"scenario must be one of {SCENARIOS}, got {name!r}")
    scenario = _BASE[name]()
    arm = scenario.arm
    if modules is not None:
        if num_modules is not None or module is not None:
            raise ValueError("give either modules or num_modules/module, not both")
        arm = replace(arm, modules=tuple(modules))
    elif num_modules is not None or module is not None:
        arm = uniform_arm(arm.num_modules if num_modules is None else num_modules, module or arm.modules[0])
    changes: dict[str, object] = {"arm": arm}
    if arm.num_modules != scenario.arm.num_modules:
        # Scenario failures name module indices of the default arm; keep "nearest the end effector".
        changes["failures"] = tuple((arm.num_modules - 1, t) for _, t in scenario.failures)
    if goal is not None:
        changes["goal"] = validate_goal(goal)
    if obstacles is not None:
        changes["obstacles"] = validate_obstacles(obstacles)
    if failures is not None:
        changes["failures"] = validate_failures(failures, arm.num_modules)
    if max_cycles is not None:
        if isinstance(max_cycles, bool) or not isinstance(max_cycles, numbers.Integral) or max_cycles < 1:
            raise ValueError(f"max_cycles must be a positive integer, got {max_cycles!r}")
        changes["max_cycles"] = int(max_cycles)
    if max_time_s is not None:
        if max_cycles is not None:
            raise ValueError("give either max_cycles (steps) or max_time_s (seconds), not both")
        if isinstance(max_time_s, bool) or not isinstance(max_time_s, numbers.Real) or not 0 < max_time_s < math.inf:
            raise ValueError(f"max_time_s must be a positive time in seconds, got {max_time_s!r}")
        changes.update(max_time_s=float(max_time_s), max_cycles=None)
    if success_tolerance is not None:
        if (
            isinstance(success_tolerance, bool)
            or not isinstance(success_tolerance, numbers.Real)
            or not 0 < success_tolerance < math.inf
        ):
            raise ValueError(f"success_tolerance must be a positive distance in metres, got {success_tolerance!r}")
        changes["success_tolerance"] = float(success_tolerance)
    scenario = replace(scenario, **changes)
    if name in _ARM_DEPENDENT_STARTS:
        scenario.sample(np.random.default_rng(0))  # reject an arm that has no start pose now, not at reset
    return scenario

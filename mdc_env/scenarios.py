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
                                  EE from (450, 0, 386) mm to goal (150, 0, 500) mm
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
from mdc_env.kinematics import forward_kinematics
from mdc_env.obstacles import Bar, Obstacle, Sphere, link_obstacle_geometry, obstacle_arrays

__all__ = [
    "Episode",
    "Scenario",
    "SCENARIOS",
    "make_scenario",
    "validate_failures",
    "validate_goal",
    "validate_joint_angles",
    "PAPER_FAILURE_TIME",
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


Sampler = Callable[[np.random.Generator, ArmSpec], tuple[np.ndarray, np.ndarray, tuple[Obstacle, ...]]]


@dataclass(frozen=True)
class Scenario:
    """A named family of episodes on one arm."""

    name: str
    description: str
    arm: ArmSpec
    sampler: Sampler = field(repr=False)
    max_cycles: int = 300
    success_tolerance: float = 0.01  # m
    goal: np.ndarray | None = None  # fixed goal override (world m)
    obstacles: tuple[Obstacle, ...] | None = None  # fixed obstacle override
    failures: tuple[Failure, ...] = ()

    def sample(self, rng: np.random.Generator) -> Episode:
        angles, goal, obstacles = self.sampler(rng, self.arm)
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


def _validate_obstacles(obstacles: object) -> tuple[Obstacle, ...]:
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


def _uniform_bend_pose(arm: ArmSpec, target: np.ndarray) -> np.ndarray:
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
    """``(α, β)`` (rad) of :func:`_uniform_bend_pose`."""
    target = np.array(target_xyz)
    n = arm.num_modules

    def residual(params: np.ndarray) -> np.ndarray:
        ee = forward_kinematics(_bend(n, params), arm.lengths, arm.base_rotation, np.array(arm.base_position))[2]
        return (ee - target)[[0, 2]]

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
    if np.linalg.norm(residual(params)) > 1e-9:
        raise ValueError(f"no uniformly bent pose of this arm puts the end effector at {target.tolist()} m")
    return float(params[0]), float(params[1])


def _random_pose(rng: np.random.Generator, arm: ArmSpec, spread: float = math.pi / 3) -> np.ndarray:
    limits = np.minimum(arm.column("joint_limit"), spread)[:, None]
    return rng.uniform(-1.0, 1.0, size=(arm.num_modules, 2)) * limits


def _arm_axes(arm: ArmSpec, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rot, origins, ee = forward_kinematics(angles, arm.lengths, arm.base_rotation, np.array(arm.base_position))
    tips = origins + rot[..., :, 2] * arm.lengths[:, None]
    return origins, tips, ee


def _random_goal(rng: np.random.Generator, arm: ArmSpec, start_ee: np.ndarray) -> np.ndarray:
    """The end effector of another random pose, at least 10 % of the reach from the start."""
    for _ in range(1000):
        goal = _arm_axes(arm, _random_pose(rng, arm))[2]
        if np.linalg.norm(goal - start_ee) >= 0.1 * arm.reach:
            return goal
    raise RuntimeError("could not sample a goal away from the start pose")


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


def _paper_reach_sampler(rng: np.random.Generator, arm: ArmSpec):
    return _straight_along_minus_x(arm), PAPER_REACH_GOAL, ()


def _paper_two_bars_sampler(rng: np.random.Generator, arm: ArmSpec):
    return _uniform_bend_pose(arm, PAPER_TWO_BARS_START), PAPER_TWO_BARS_GOAL, PAPER_TWO_BARS


def _random_reach(rng: np.random.Generator, arm: ArmSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A random start pose, its link axes (origins, tips) and a random goal away from its end effector."""
    angles = _random_pose(rng, arm)
    origins, tips, start_ee = _arm_axes(arm, angles)
    return angles, origins, tips, _random_goal(rng, arm, start_ee)


def _random_reach_sampler(rng: np.random.Generator, arm: ArmSpec):
    angles, _, _, goal = _random_reach(rng, arm)
    return angles, goal, ()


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


def _clear_of_arm_and_goal(
    arm: ArmSpec, origins: np.ndarray, tips: np.ndarray, goal: np.ndarray, obstacles: Sequence[Obstacle]
) -> bool:
    """Whether ``obstacles`` stay a sensor range off every link axis and 50 mm off the goal.

    The goal is checked as one more (zero-length) segment, so one distance call covers both.
    """
    starts, ends = np.vstack([origins, goal]), np.vstack([tips, goal])
    margin = np.append(arm.column("sensor_range"), 0.05)[:, None]
    return bool(np.all(link_obstacle_geometry(starts, ends, obstacle_arrays(obstacles))[0] > margin))


def _random_obstacles_sampler(rng: np.random.Generator, arm: ArmSpec):
    angles, origins, tips, goal = _random_reach(rng, arm)
    wanted = int(rng.integers(1, 5))
    obstacles: list[Obstacle] = []
    for _ in range(100 * wanted):
        if len(obstacles) == wanted:
            break
        candidate = random_obstacle(rng, arm)
        if _clear_of_arm_and_goal(arm, origins, tips, goal, [candidate]):
            obstacles.append(candidate)
    return angles, goal, tuple(obstacles)


#: ``blocking_bars``: minimum start-to-goal distance of the end effector (fraction of the reach).
BLOCKING_MIN_TRAVEL = 0.35


def _bar_across(rng: np.random.Generator, a: np.ndarray, b: np.ndarray, fraction: float, half_length: float) -> Bar:
    """A paper-radius bar through ``a + fraction·(b − a)``, perpendicular to ``b − a``, random about it."""
    along = (b - a) / np.linalg.norm(b - a)
    direction = rng.normal(size=3)
    direction -= direction.dot(along) * along
    direction /= np.linalg.norm(direction)
    centre = a + fraction * (b - a)
    return Bar(start=centre - half_length * direction, end=centre + half_length * direction, radius=PAPER_BAR_RADIUS)


def _blocking_bars_sampler(rng: np.random.Generator, arm: ArmSpec):
    """1-2 bars in the arm's way: the first crosses the straight start→goal path of the end effector,
    the second (half the episodes) crosses the straight path from the arm's middle joint to the goal.

    Bars are kept clear of the start arm by the sensor range and of the goal by 50 mm; a
    sample that cannot be placed is redrawn.
    """
    middle = arm.num_modules // 2
    for _ in range(1000):
        angles = _random_pose(rng, arm)
        origins, tips, start_ee = _arm_axes(arm, angles)
        goal = _arm_axes(arm, _random_pose(rng, arm))[2]
        if np.linalg.norm(goal - start_ee) < BLOCKING_MIN_TRAVEL * arm.reach:
            continue
        paths = [(start_ee, goal)]
        if rng.random() < 0.5:
            paths.append((origins[middle], goal))
        bars = [_bar_across(rng, a, b, rng.uniform(0.35, 0.65), rng.uniform(0.25, 0.5) * arm.reach) for a, b in paths]
        if _clear_of_arm_and_goal(arm, origins, tips, goal, bars):
            return angles, goal, tuple(bars)
    raise RuntimeError("could not place blocking bars clear of the start arm and the goal")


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
        "Fig. 5: two bars across y; the end effector goes from (450, 0, 386) mm to (150, 0, 500) mm.",
        _paper_arm(),
        _paper_two_bars_sampler,
    ),
    "random_reach": lambda: Scenario(
        "random_reach",
        "Random start pose (|angle| <= 60 deg) and the end effector of another random pose as goal.",
        _paper_arm(),
        _random_reach_sampler,
        max_cycles=200,
    ),
    "random_obstacles": lambda: Scenario(
        "random_obstacles",
        "random_reach with 1-4 random bars and spheres, clear of the start arm (by the sensor range) and the goal.",
        _paper_arm(),
        _random_obstacles_sampler,
        max_cycles=300,
    ),
    "blocking_bars": lambda: Scenario(
        "blocking_bars",
        "Random start and goal >= 35 % of the reach apart, with 1-2 bars across the straight way to the goal.",
        _paper_arm(),
        _blocking_bars_sampler,
        max_cycles=300,
    ),
}

SCENARIOS: tuple[str, ...] = tuple(_BASE)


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
        max_cycles: episode length in control steps.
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
        changes["obstacles"] = _validate_obstacles(obstacles)
    if failures is not None:
        changes["failures"] = validate_failures(failures, arm.num_modules)
    if max_cycles is not None:
        if isinstance(max_cycles, bool) or not isinstance(max_cycles, numbers.Integral) or max_cycles < 1:
            raise ValueError(f"max_cycles must be a positive integer, got {max_cycles!r}")
        changes["max_cycles"] = int(max_cycles)
    if success_tolerance is not None:
        if (
            isinstance(success_tolerance, bool)
            or not isinstance(success_tolerance, numbers.Real)
            or not 0 < success_tolerance < math.inf
        ):
            raise ValueError(f"success_tolerance must be a positive distance in metres, got {success_tolerance!r}")
        changes["success_tolerance"] = float(success_tolerance)
    return replace(scenario, **changes)

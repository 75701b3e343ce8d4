"""Seeded search for a ``paper_two_bars`` start pose that reproduces the sensing of figs. 5-6.

The paper gives only the start end effector, (450, 0, 386) mm, 593 mm from the base of a
600 mm arm, and says the upper bar (x = −200, z = 300 mm) is avoided by links 4, 5 and 6
and the lower bar (x = 0, z = 150 mm) by links 2 and 3 (counted from 1 at the base). This
searches the nearly straight arms that put the end effector there for one whose
**avoidance-off** MDC path makes those modules' proximity sensors fire: ``module_3``-``module_5``
on the upper bar and ``module_1``-``module_2`` on the lower one (:data:`WANTED_SENSORS`,
indices from 0 at the base), so the avoiders have the paper's negotiation to do.

Candidates (:func:`search`): ``--draws`` random joint-angle guesses (half uniform over the
±180° range, so every branch of joints rolled by half a turn is tried, half the uniformly bent
pose plus Gaussian noise) pulled onto the start position by damped least squares (residual
< 1e-12 m), kept when every link axis is outside both bars' shells; then ``--refinements``
perturbations of the best so far. Each is scored by running MDC with avoidance off on the
kinematic backend at the obstacle control period (0.05 s) for its whole episode (to the goal
or 30 s) and comparing which modules sensed which bar with the wanted pattern; the order is
:attr:`Candidate.rank` (wrong pairs first). The chosen one is run again on PyBullet. The same
seed prints the same candidates and the same choice::

    python -m mdc_baselines.paper_two_bars_search --seed 0            # improvements and the choice
    python -m mdc_baselines.paper_two_bars_search --seed 0 --all      # every candidate

Seed 0 (about 7 min on one core) chose candidate 2490, now ``PAPER_TWO_BARS_SEARCHED_POSE``:
no upper bar, the lower bar sensed by exactly ``module_1`` and ``module_2``, contact-free, goal
at 0.85 s, the same on PyBullet. The upper bar is out of reach of clean paths: none of the 762
draws without a half-turned module (|θx| > 90°) entered any shell, and the 9 of 2000 that sensed
the upper bar (all with four or more half-turned modules, whose θy joints turn away from the
goal under eqs. 4-5) touched the bars, never reached the goal and had three to six modules on
the lower bar.
"""

from __future__ import annotations

import argparse
import math
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

import mdc_env
from mdc_baselines.mdc import MDCController
from mdc_env.arm import ArmSpec
from mdc_env.core import ArmConstants, BatchObstacles, geometry
from mdc_env.kinematics import forward_kinematics
from mdc_env.obstacles import Obstacle
from mdc_env.scenarios import (
    OBSTACLE_CONTROL_DT,
    PAPER_TWO_BARS,
    PAPER_TWO_BARS_START,
    make_scenario,
    uniform_bend_pose,
)

__all__ = [
    "WANTED_SENSORS",
    "Candidate",
    "Sensing",
    "clear_of_shells",
    "end_effector_jacobian",
    "pattern_text",
    "search",
    "sense_episode",
    "shortfall",
    "solve_start_pose",
    "start_poses",
]

#: Modules (0 at the base) whose sensors should fire on each of :data:`PAPER_TWO_BARS`, in order:
#: the upper bar by links 4-6 and the lower bar by links 2-3 of the paper's discussion of fig. 6.
WANTED_SENSORS: tuple[frozenset[int], ...] = (frozenset({3, 4, 5}), frozenset({1, 2}))
#: Residual (m) under which the start pose counts as placing the end effector exactly.
POSITION_TOLERANCE = 1e-12


# -- inverse kinematics --------------------------------------------------------------------------
def end_effector_jacobian(arm: ArmSpec, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End effector (3,) world m and its Jacobian (3, 2N) over the joints ``(θx_0, θy_0, θx_1, ...)``.

    Module ``i``'s frame is ``F_{i−1} · Trans · Ry(θy) · Rx(θx)``, so its θy joint turns about the
    parent frame's y axis and its θx joint about its own x axis, both through its joint origin.
    """
    rotations, origins, ee = forward_kinematics(angles, arm.lengths, arm.base_rotation, np.array(arm.base_position))
    parents = np.concatenate([arm.base_rotation[None], rotations[:-1]])
    levers = ee - origins
    jac = np.empty((3, 2 * arm.num_modules))
    jac[:, 0::2] = np.cross(rotations[:, :, 0], levers).T
    jac[:, 1::2] = np.cross(parents[:, :, 1], levers).T
    return ee, jac


def solve_start_pose(
    arm: ArmSpec, initial: np.ndarray, target: np.ndarray, damping: float = 0.05, iterations: int = 400
) -> np.ndarray | None:
    """Damped least squares from ``initial`` ``(N, 2)`` rad to a pose with the end effector at ``target``.

    Steps are clipped into the joint range; the damping is dropped near the target so the last
    steps are Gauss-Newton and the residual reaches :data:`POSITION_TOLERANCE`. ``None`` if not.
    """
    limits = arm.column("joint_limit")[:, None]
    angles = np.clip(np.asarray(initial, dtype=float), -limits, limits)
    for _ in range(iterations):
        ee, jac = end_effector_jacobian(arm, angles)
        residual = target - ee
        error = float(np.linalg.norm(residual))
        if error < POSITION_TOLERANCE:
            return angles
        lam = damping if error > 1e-4 else 1e-9
        step = jac.T @ np.linalg.solve(jac @ jac.T + lam**2 * np.eye(3), residual)
        angles = np.clip(angles + step.reshape(angles.shape), -limits, limits)
    return None


def clear_of_shells(arm: ArmSpec, angles: np.ndarray, obstacles: Sequence[Obstacle]) -> bool:
    """Whether every link axis is farther than its sensor range from every obstacle surface."""
    constants = ArmConstants.from_arm(arm)
    distance = geometry(angles[None], constants, BatchObstacles.from_lists([obstacles])).axis_distance[0]
    return bool(np.all(distance > constants.sensor_range[:, None]))


def _initial_guess(rng: np.random.Generator, arm: ArmSpec, bent: np.ndarray) -> np.ndarray:
    """Half the draws uniform over the joint range (every roll branch), half the bent pose plus noise."""
    limits = arm.column("joint_limit")[:, None]
    if rng.random() < 0.5:
        return rng.uniform(-1.0, 1.0, size=bent.shape) * limits
    spread = rng.choice([0.2, 0.5, 1.0])
    return bent + rng.normal(scale=spread, size=bent.shape)


def start_poses(seed: int, arm: ArmSpec, target: np.ndarray, obstacles: Sequence[Obstacle]) -> Iterator[np.ndarray]:
    """Valid start poses in a seeded order: end effector at ``target``, joints in range, clear of the shells."""
    rng = np.random.default_rng(seed)
    bent = uniform_bend_pose(arm, target)
    while True:
        pose = solve_start_pose(arm, _initial_guess(rng, arm, bent), target)
        if pose is not None and clear_of_shells(arm, pose, obstacles):
            yield pose


# -- the avoidance-off episode ---------------------------------------------------------------------
@dataclass(frozen=True)
class Sensing:
    """Which module sensed which obstacle over one episode.

    ``fired`` ``(T + 1, N, M)``: module ``i``'s axis within its sensor range of obstacle ``m`` at sample
    ``t`` (the reset state and every step); ``contact_step`` the first step with an arm-obstacle
    contact (``None`` without); ``contacts`` summed over steps; ``time_to_goal`` (s) or ``None``.
    """

    fired: np.ndarray
    axis_distance: np.ndarray  # (T + 1, N, M) m
    sensor_range: np.ndarray  # (N,) m
    contact_step: int | None
    contacts: int
    time_to_goal: float | None
    control_dt: float

    def sensed_by(self, until: int | None = None) -> tuple[frozenset[int], ...]:
        """Per obstacle, the modules whose sensor fired on it (in samples before ``until``)."""
        fired = self.fired[:until].any(axis=0)
        return tuple(frozenset(np.flatnonzero(fired[:, m]).tolist()) for m in range(fired.shape[1]))

    def wrong_pairs(self, wanted: Sequence[frozenset[int]] = WANTED_SENSORS, until: int | None = None) -> int:
        """(module, obstacle) pairs that sensed when not wanted or did not when wanted."""
        return sum(len(got ^ want) for got, want in zip(self.sensed_by(until), wanted, strict=True))

    def match_margin(self, wanted: Sequence[frozenset[int]] = WANTED_SENSORS) -> float:
        """How robust the match is (m): the smallest distance by which a (module, obstacle) pair that is on
        its wanted side of the shell edge stays there (a wanted pair's depth inside, an unwanted pair's
        clearance outside); 0 if none is. A pattern held by a fraction of a millimetre would change with
        the slightest difference in the path (another backend, another platform's rounding)."""
        closest = self.axis_distance.min(axis=0) - self.sensor_range[:, None]  # (N, M), <= 0 inside
        signed = np.where(_wanted_mask(self, wanted), -closest, closest)
        matched = signed[signed >= 0.0]
        return float(matched.min()) if matched.size else 0.0


def _wanted_mask(sensing: Sensing, wanted: Sequence[frozenset[int]]) -> np.ndarray:
    """``(N, M)``: whether module ``i`` should sense obstacle ``m``."""
    mask = np.zeros(sensing.axis_distance.shape[1:], dtype=bool)
    for m, modules in enumerate(wanted):
        mask[sorted(modules), m] = True
    return mask


def sense_episode(
    angles: np.ndarray,
    scenario: str = "paper_two_bars",
    backend: str = "kinematic",
    avoidance: str = "off",
    control_dt: float = OBSTACLE_CONTROL_DT,
) -> Sensing:
    """Run MDC (``avoidance``) from ``angles`` for a whole episode and record every module's sensing."""
    env = mdc_env.parallel_env(scenario=scenario, backend=backend, control_dt=control_dt)
    try:
        observations, infos = env.reset(seed=0, options={"joint_angles": angles})
        policy = MDCController(avoidance=avoidance)
        n = env.arm.num_modules
        poses = [env.state()[: 2 * n].reshape(n, 2).copy()]
        contact_step, contacts, time_to_goal, step = None, 0, None, 0
        while env.agents:
            observations, _, _, _, infos = env.step(policy.act(observations))
            step += 1
            info = infos[env.possible_agents[0]]
            contacts += int(info["collisions"])
            if contact_step is None and info["collisions"]:
                contact_step = step
            if time_to_goal is None and info["is_success"]:
                time_to_goal = float(info["time"])
            poses.append(env.state()[: 2 * n].reshape(n, 2).copy())
        constants = ArmConstants.from_arm(env.arm)
        obstacles = BatchObstacles.from_lists([env.episode.obstacles] * len(poses))
        distance = geometry(np.array(poses), constants, obstacles).axis_distance
    finally:
        env.close()
    return Sensing(
        fired=distance <= constants.sensor_range[None, :, None],
        axis_distance=distance,
        sensor_range=constants.sensor_range,
        contact_step=contact_step,
        contacts=contacts,
        time_to_goal=time_to_goal,
        control_dt=control_dt,
    )


# -- scoring and search ---------------------------------------------------------------------------
def shortfall(sensing: Sensing, wanted: Sequence[frozenset[int]] = WANTED_SENSORS) -> float:
    """Sum (m) over (module, obstacle) pairs on the wrong side of the shell edge of how far they are from it:
    0 exactly when the pattern is met; how far the misses are."""
    closest = sensing.axis_distance.min(axis=0) - sensing.sensor_range[:, None]  # (N, M), < 0 inside
    want = _wanted_mask(sensing, wanted)
    return float(np.sum(np.where(want, np.maximum(closest, 0.0), np.maximum(-closest, 0.0))))


@dataclass(frozen=True)
class Candidate:
    """One start pose and its avoidance-off sensing on the kinematic backend; ``stage`` "draw" or "refine"."""

    index: int
    stage: str
    angles: np.ndarray
    sensing: Sensing

    @property
    def rank(self) -> tuple[int, int, bool, float, float, int]:
        """Smaller is better, in order: wrong (module, bar) pairs over the episode; wrong pairs before the
        first contact; touching a bar at all (a contact-free path is simulated alike by both backends and
        by any contact model, so its pattern is not an artefact of one); the time to the goal (never:
        infinite), so that of equal patterns the one sensed on a single approach, as in fig. 5, wins
        over one the arm meets while wandering; minus the match margin (the most robust); the index."""
        s = self.sensing
        before = s.wrong_pairs(until=s.contact_step)
        time_to_goal = math.inf if s.time_to_goal is None else s.time_to_goal
        return s.wrong_pairs(), before, s.contact_step is not None, time_to_goal, -s.match_margin(), self.index


def _scored(index: int, stage: str, pose: np.ndarray) -> Candidate:
    return Candidate(index, stage, pose, sense_episode(pose))


def search(seed: int, draws: int, refinements: int) -> Iterator[Candidate]:
    """Every candidate scored, in order: ``draws`` start poses of :func:`start_poses`, then ``refinements``
    perturbations of the best so far (Gaussian, 0.005-0.1 rad, pulled back onto the start position by
    damped least squares; kept as the new best when it ranks better). Seeded: the same seed gives the
    same candidates. The arm is ``paper_two_bars``' default one."""
    arm = make_scenario("paper_two_bars").arm
    best: Candidate | None = None
    poses = start_poses(seed, arm, PAPER_TWO_BARS_START, PAPER_TWO_BARS)
    for index, pose in zip(range(draws), poses, strict=False):
        candidate = _scored(index, "draw", pose)
        best = candidate if best is None or candidate.rank < best.rank else best
        yield candidate
    rng = np.random.default_rng([seed, 1])  # its own stream: more draws do not shift the refinement's noise
    for index in range(draws, draws + refinements):
        if best is None:
            return
        spread = rng.choice([0.005, 0.02, 0.05, 0.1])
        pose = solve_start_pose(
            arm, best.angles + rng.normal(scale=spread, size=best.angles.shape), PAPER_TWO_BARS_START
        )
        if pose is None or not clear_of_shells(arm, pose, PAPER_TWO_BARS):
            continue
        candidate = _scored(index, "refine", pose)
        best = candidate if candidate.rank < best.rank else best
        yield candidate


def pattern_text(sensing: Sensing, until: int | None = None) -> str:
    upper, lower = (sorted(modules) for modules in sensing.sensed_by(until))
    return f"upper bar {upper}, lower bar {lower}"


def _outcome_text(sensing: Sensing) -> str:
    reached = "not reached" if sensing.time_to_goal is None else f"goal at {sensing.time_to_goal:.2f} s"
    first = "none" if sensing.contact_step is None else f"{sensing.contact_step * sensing.control_dt:.2f} s"
    return f"contacts {sensing.contacts} (first {first}), {reached}"


def _candidate_text(c: Candidate) -> str:
    s = c.sensing
    return (
        f"{c.index:5d} {c.stage:6s} {pattern_text(s)}; wrong {s.wrong_pairs()} "
        f"(before contact {s.wrong_pairs(until=s.contact_step)}), match margin {s.match_margin() * 1000:.1f} mm, "
        f"shortfall {shortfall(s) * 1000:.0f} mm; "
        f"{_outcome_text(s)}"
    )


def _pose_literal(angles: np.ndarray) -> str:
    rows = "\n".join(f"    ({float(x)!r}, {float(y)!r})," for x, y in angles)
    return f"(\n{rows}\n)"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mdc_baselines.paper_two_bars_search",
        description="Seeded search for a paper_two_bars start pose whose avoidance-off MDC path is sensed "
        "by module_3-5 on the upper bar and module_1-2 on the lower bar (figs. 5-6).",
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the candidate draws (default 0)")
    parser.add_argument("--draws", type=int, default=2000, help="random start poses scored (default 2000)")
    parser.add_argument("--refinements", type=int, default=500, help="perturbations of the best (default 500)")
    parser.add_argument("--all", action="store_true", help="print every candidate, not only the improvements")
    parser.add_argument(
        "--no-pybullet", action="store_true", help="skip running the chosen pose again on the PyBullet backend"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    wanted = ", ".join(f"{sorted(m)}" for m in WANTED_SENSORS)
    print(f"wanted (upper bar, lower bar): {wanted}; MDC avoidance off, kinematic backend, {OBSTACLE_CONTROL_DT} s")
    best: Candidate | None = None
    patterns: Counter[str] = Counter()
    for candidate in search(args.seed, args.draws, args.refinements):
        patterns[pattern_text(candidate.sensing)] += 1
        improved = best is None or candidate.rank < best.rank
        if improved:
            best = candidate
        if improved or args.all:
            print(("best " if improved else "     ") + _candidate_text(candidate), flush=True)
    if best is None:
        print("no valid start pose found")
        return 1
    print(f"patterns over {sum(patterns.values())} candidates (most common first):")
    for text, count in patterns.most_common(12):
        print(f"  {count:5d}  {text}")
    s = best.sensing
    print(f"chosen: {_candidate_text(best)}")
    print(f"  before the first contact: {pattern_text(s, until=s.contact_step)}")
    print(f"  start pose (rad):\n{_pose_literal(best.angles)}")
    print(f"  degrees:\n{np.array2string(np.degrees(best.angles), precision=2, suppress_small=True)}")
    if not args.no_pybullet:
        physical = sense_episode(best.angles, backend="pybullet")
        print(f"  on PyBullet: {pattern_text(physical)}; wrong {physical.wrong_pairs()}; {_outcome_text(physical)}")
        print(f"  on PyBullet before the first contact: {pattern_text(physical, until=physical.contact_step)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

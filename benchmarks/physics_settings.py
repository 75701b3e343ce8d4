"""Physics settings by measurement: tracking error, contact penetration and cost per env step.

For each PyBullet setting (solver, ``physics_dt`` i.e. substeps per 0.1 s control
step, solver iterations) the script runs, on the same action sequences:

* **tracking**: MDC on ``paper_reach`` and ``paper_two_bars_clear`` plus a seeded random
  command sequence on ``random_reach``; the reference is the kinematic backend, which
  integrates the actuator-limited commanded velocity exactly, so ``tracking error =
  max |q_pybullet − q_kinematic|`` over every joint and step (rad) and the end
  effector's largest deviation (mm);
* **contact**: the straight arm swung by one joint into an obstacle and kept pushing
  for 3 s (:data:`CONTACT_CASES`: the base joint into a bar at full and 30 % speed, a
  middle joint into a sphere); ``penetration`` is the deepest the arm surface went
  into an obstacle (mm, from the env's ``min_clearance``), ``contact steps`` how many
  of the 90 steps reported a collision;
* **cost**: wall time per env step (µs) on ``paper_two_bars_clear`` under MDC, measured
  all settings interleaved, so the ratios to 0.01 s / 50 iterations are load-independent.

Run: ``python -m benchmarks.physics_settings`` (about a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass

import numpy as np

import mdc_env
from benchmarks._timing import interleaved, per_unit, print_machine
from mdc_env.infos import point
from mdc_env.obstacles import Bar, Sphere
from mdc_env.sim.pybullet import PyBulletSim, quiet_stdout

CONTROL_DT = 0.1
#: The setting the cost ratios are relative to: (solver, physics_dt, solver_iterations).
DEFAULT = ("dantzig", 0.01, 50)


class _SequentialImpulseSim(PyBulletSim):
    """PyBulletSim with Bullet's default sequential-impulse solver instead of Dantzig (for comparison only)."""

    def build(self, arm, obstacles) -> None:
        super().build(arm, obstacles)
        import pybullet

        with quiet_stdout():  # PyBullet prints "switched solver" on every switch
            self._client.setPhysicsEngineParameter(constraintSolverType=pybullet.CONSTRAINT_SOLVER_LCP_SI)


def _make_env(solver: str = "dantzig", **kwargs):
    env = mdc_env.parallel_env(**kwargs)
    if solver == "si":
        # The env has no solver argument; swap its (not yet built) backend for the SI variant.
        env._sim = _SequentialImpulseSim(
            control_dt=env.control_dt,
            physics_dt=kwargs.get("physics_dt", 0.01),
            solver_iterations=kwargs.get("solver_iterations", 50),
        )
    return env


def _controller():
    try:
        from mdc_baselines.mdc import MDCController
    except ImportError:  # pragma: no cover - the benchmark also runs without the baselines package
        return None
    return MDCController()


def _mdc_actions(scenario: str, steps: int) -> list[dict[str, np.ndarray]]:
    """MDC's action sequence on the kinematic backend (replayed open-loop on every setting)."""
    controller = _controller()
    env = mdc_env.parallel_env(scenario=scenario, backend="kinematic", max_cycles=steps, terminate_on_success=False)
    obs, _ = env.reset(seed=0)
    actions = []
    while env.agents:
        act = controller.act(obs) if controller is not None else {a: np.full(2, 0.5) for a in env.agents}
        actions.append(act)
        obs, *_ = env.step(act)
    env.close()
    return actions


def _random_actions(steps: int, num_modules: int = 6, seed: int = 0) -> list[dict[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [{f"module_{i}": rng.uniform(-1, 1, 2) for i in range(num_modules)} for _ in range(steps)]


def _joint_path(scenario: str, actions, **env_kwargs) -> tuple[np.ndarray, np.ndarray]:
    env = _make_env(scenario=scenario, max_cycles=len(actions), terminate_on_success=False, **env_kwargs)
    env.reset(seed=0)
    angles, ee = [], []
    for act in actions:
        _, _, _, _, info = env.step(act)
        angles.append(env.state()[: 2 * env.arm.num_modules].astype(float))
        ee.append(point(info["module_0"], "end_effector"))
    env.close()
    return np.array(angles), np.array(ee)


#: Contact cases: (obstacle, module, joint column, command fraction). The straight arm (along +z)
#: is swung by one joint into the obstacle and kept pushing for 3 s.
CONTACT_CASES = (
    (Bar(start=(0.16, -0.2, 0.25), end=(0.16, 0.2, 0.25), radius=0.02), 0, 1, 1.0),
    (Bar(start=(0.16, -0.2, 0.25), end=(0.16, 0.2, 0.25), radius=0.02), 0, 1, 0.3),
    (Sphere(center=(0.0, -0.12, 0.45), radius=0.04), 2, 0, 1.0),
)


def _contact_case(**env_kwargs) -> tuple[float, int]:
    """Deepest penetration of the arm surface into an obstacle (mm) and contact steps, over :data:`CONTACT_CASES`."""
    deepest, touching = math.inf, 0
    for obstacle, module, column, fraction in CONTACT_CASES:
        env = _make_env(
            scenario="paper_reach", obstacles=[obstacle], max_cycles=30, terminate_on_success=False, **env_kwargs
        )
        env.reset(seed=0, options={"joint_angles": np.zeros((6, 2))})
        push = {a: np.zeros(2) for a in env.possible_agents}
        push[f"module_{module}"][column] = fraction
        while env.agents:
            _, _, _, _, info = env.step(push)
            deepest = min(deepest, info["module_0"]["min_clearance"])
            touching += info["module_0"]["collisions"] > 0
        env.close()
    return max(0.0, -deepest) * 1000.0, touching


def _cost_case(actions, **env_kwargs):
    """A timing case (see :func:`benchmarks._timing.interleaved`): seconds per env step replaying ``actions``."""
    env = _make_env(scenario="paper_two_bars_clear", max_cycles=len(actions), terminate_on_success=False, **env_kwargs)

    def run() -> float:
        env.reset(seed=0)

        def work() -> int:
            for act in actions:
                env.step(act)
            return len(actions)

        return per_unit(work)

    return run


@dataclass
class Row:
    solver: str
    physics_dt: float
    iterations: int
    tracking_rad: float
    ee_mm: float
    penetration_mm: float
    contact_steps: int
    cost_us: float
    ratio: float


def measure(settings, steps: int, rounds: int) -> list[Row]:
    cases = {
        "paper_reach": _mdc_actions("paper_reach", steps),
        "paper_two_bars_clear": _mdc_actions("paper_two_bars_clear", steps),
        "random_reach": _random_actions(steps),
    }
    references = {name: _joint_path(name, acts, backend="kinematic") for name, acts in cases.items()}
    kinematic_penetration, kinematic_contacts = _contact_case(backend="kinematic")
    rows, timing = [], {}
    for solver, physics_dt, iterations in settings:
        kwargs = dict(physics_dt=physics_dt, solver_iterations=iterations, solver=solver)
        tracking, ee = 0.0, 0.0
        for name, acts in cases.items():
            angles, path = _joint_path(name, acts, **kwargs)
            ref_angles, ref_path = references[name]
            tracking = max(tracking, float(np.abs(angles - ref_angles).max()))
            ee = max(ee, float(np.linalg.norm(path - ref_path, axis=1).max()) * 1000.0)
        penetration, touching = _contact_case(**kwargs)
        rows.append(Row(solver, physics_dt, iterations, tracking, ee, penetration, touching, math.nan, math.nan))
        timing[len(rows) - 1] = _cost_case(cases["paper_two_bars_clear"], **kwargs)
    # All settings timed in interleaved rounds, so their ratios are load-independent.
    seconds = interleaved(timing, rounds=rounds)
    default = next(i for i, (solver, dt, it) in enumerate(settings) if (solver, dt, it) == DEFAULT)
    for i, row in enumerate(rows):
        row.cost_us = seconds[i] * 1e6
        row.ratio = seconds[i] / seconds[default]
    rows.append(
        Row("kinematic", CONTROL_DT, 0, 0.0, 0.0, kinematic_penetration, kinematic_contacts, math.nan, math.nan)
    )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60, help="control steps per tracking case")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds (median kept)")
    args = parser.parse_args()
    print_machine()
    settings = [
        ("si", 0.01, 50),
        ("dantzig", 0.005, 50),
        ("dantzig", 0.01, 50),
        ("dantzig", 0.01, 20),
        ("dantzig", 0.01, 10),
        ("dantzig", 0.01, 1),
        ("dantzig", 0.02, 50),
        ("dantzig", 0.02, 20),
        ("dantzig", 0.05, 50),
        ("dantzig", 0.1, 50),
    ]
    rows = measure(settings, args.steps, args.rounds)
    print(
        "| solver | physics_dt (s) | substeps | iterations | tracking error (rad) | EE deviation (mm) "
        "| contact: deepest penetration (mm) | contact steps / 90 | µs per env step | × 0.01 s / 50 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        substeps = round(CONTROL_DT / r.physics_dt)
        cost = "—" if math.isnan(r.cost_us) else f"{r.cost_us:.0f}"
        ratio = "—" if math.isnan(r.ratio) else f"{r.ratio:.2f}"
        print(
            f"| {r.solver} | {r.physics_dt:g} | {substeps} | {r.iterations} | {r.tracking_rad:.1e} | {r.ee_mm:.3f} "
            f"| {r.penetration_mm:.2f} | {r.contact_steps} | {cost} | {ratio} |"
        )


if __name__ == "__main__":
    main()

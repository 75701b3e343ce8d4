"""Module-steps per second: the batched kinematic env at batch 256 against the PyBullet env (goal: ≥ 100×).

Both run the same scenario under seeded uniform random actions (the worst case for
the kinematic backend: random pushing makes arms hit obstacles, and every blocked arm
costs a bisection). The PyBullet figure is one ``ModularArmEnv`` in one process at its
default settings; the kinematic one is :class:`mdc_env.vector.BatchedArmEnv` with
``B`` arms in one process, autoreset included. ``kinematic ×1`` is
``ModularArmEnv(backend="kinematic")``, one arm, for reference.

It also prints how far apart the two backends' MDC end-effector paths are on the four paper
scenarios (the cross-validation ``tests/test_kinematic.py`` asserts).

Run: ``python -m benchmarks.kinematic_vs_pybullet`` (≈ 30 s).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

import mdc_env
from benchmarks._timing import interleaved, per_unit, print_machine
from mdc_env.infos import point
from mdc_env.vector import BatchedArmEnv


def single_case(scenario: str, backend: str, steps: int):
    # At 0.1 s for every scenario, the period every figure in docs/performance.md was measured at.
    env = mdc_env.parallel_env(
        scenario=scenario, backend=backend, max_cycles=10**9, terminate_on_success=False, control_dt=0.1
    )
    n = env.arm.num_modules
    rng = np.random.default_rng(0)
    actions = [{a: rng.uniform(-1, 1, 2) for a in env.possible_agents} for _ in range(steps)]
    env.reset(seed=0)

    def run() -> float:
        env.reset(seed=0)

        def work() -> int:
            for act in actions:
                env.step(act)
            return steps * n

        return per_unit(work)

    return run


def batch_case(scenario: str, batch: int, steps: int, **options: Any):
    """Seconds per module-step of a :class:`BatchedArmEnv` of ``batch`` arms with the env ``options``."""
    env = BatchedArmEnv(batch, scenario, seed=0, control_dt=0.1, **options)
    env.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps, batch, env.num_modules, 2))

    def run() -> float:
        def work() -> int:
            for act in actions:
                env.step(act)
            return steps * batch * env.num_modules

        return per_unit(work)

    return run


def mdc_path(scenario: str, backend: str) -> np.ndarray:
    """End-effector path (m) of MDC on ``scenario`` (reset seed 0), one row per step."""
    from mdc_baselines.mdc import MDCController

    env = mdc_env.parallel_env(scenario=scenario, backend=backend)
    controller = MDCController()
    observations, infos = env.reset(seed=0)
    path = [point(infos["module_0"], "end_effector")]
    while env.agents:
        observations, _, _, _, infos = env.step(controller.act(observations))
        path.append(point(infos["module_0"], "end_effector"))
    env.close()
    return np.array(path)


def print_path_agreement() -> None:
    """How far apart the two backends' MDC end-effector paths are on the four paper scenarios."""
    print("\nMDC end-effector paths, PyBullet vs kinematic (tests/test_kinematic.py asserts 1e-6 m)")
    print("| scenario | steps (PyBullet, kinematic) | largest distance (m) |")
    print("|---|---|---|")
    for scenario in ("paper_reach", "paper_long_third_link", "paper_link_failure", "paper_two_bars_clear"):
        a, b = mdc_path(scenario, "pybullet"), mdc_path(scenario, "kinematic")
        gap = np.linalg.norm(a - b, axis=1).max() if a.shape == b.shape else float("nan")
        print(f"| {scenario} | {len(a) - 1}, {len(b) - 1} | {gap:.1e} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    print_machine()
    print(f"module-steps per second, median of {args.rounds} interleaved rounds; random actions")
    print(f"| scenario | PyBullet env | kinematic ×1 | kinematic batch {args.batch} | batch ÷ PyBullet |")
    print("|---|---|---|---|---|")
    for scenario in ("random_reach", "paper_two_bars_clear", "random_obstacles"):
        figures = interleaved(
            {
                "pybullet": single_case(scenario, "pybullet", 60),
                "kinematic": single_case(scenario, "kinematic", 60),
                "batch": batch_case(scenario, args.batch, 10),
            },
            rounds=args.rounds,
        )
        rate = {name: 1.0 / seconds for name, seconds in figures.items()}
        print(
            f"| {scenario} | {rate['pybullet']:,.0f} | {rate['kinematic']:,.0f} | {rate['batch']:,.0f} "
            f"| {rate['batch'] / rate['pybullet']:.0f}× |"
        )
    print_path_agreement()


if __name__ == "__main__":
    main()

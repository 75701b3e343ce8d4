"""Simulated seconds per wall second: our env against panda-gym's ``PandaReach-v3`` (goal: ≥ 2×).

panda-gym is an optional dependency (``pip install panda-gym``); without it the script
prints a message and exits 0. Both envs take seeded random actions and are reset when
an episode ends (resets are timed too: both are part of collecting experience).

Physical fidelity, side by side: panda-gym steps Bullet at 2 ms with its default
sequential-impulse solver and position-controlled joints (its own choice for a
7-DoF arm without obstacles); our env steps it at 10 ms with the Dantzig LCP solver,
whose velocity motors track the commanded joint trajectory to 1e-16 rad
(``benchmarks/physics_settings.py``), and keeps contact penetration under 0.1 mm.

Run: ``python -m benchmarks.panda_gym_compare`` (≈ 20 s).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

import mdc_env
from benchmarks._timing import interleaved, per_unit, print_machine


def ours_case(scenario: str, steps: int):
    env = mdc_env.parallel_env(scenario=scenario)
    rng = np.random.default_rng(0)
    actions = [{a: rng.uniform(-1, 1, 2) for a in env.possible_agents} for _ in range(steps)]
    env.reset(seed=0)

    def run() -> float:
        def work() -> int:
            for act in actions:
                if not env.agents:
                    env.reset()
                env.step(act)
            return steps

        return per_unit(work) / env.control_dt

    return run


def panda_case(steps: int):
    import gymnasium as gym
    import panda_gym  # noqa: F401  (registers the ids)

    env = gym.make("PandaReach-v3")
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(steps)]
    dt = env.unwrapped.sim.dt  # simulated seconds per env step

    def run() -> float:
        def work() -> int:
            for act in actions:
                _, _, terminated, truncated, _ = env.step(act)
                if terminated or truncated:
                    env.reset()
            return steps

        return per_unit(work) / dt

    return run, env.unwrapped.sim


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    print_machine()
    try:
        import panda_gym  # noqa: F401
    except ImportError:
        print("panda-gym is not installed (pip install panda-gym); skipping the comparison.")
        sys.exit(0)
    panda, sim = panda_case(args.steps)
    cases = {"panda": panda}
    for scenario in ("paper_reach", "paper_two_bars_clear"):
        cases[scenario] = ours_case(scenario, args.steps)
    figures = interleaved(cases, rounds=args.rounds)
    rate = {name: 1.0 / seconds for name, seconds in figures.items()}
    print(f"simulated seconds per wall second, median of {args.rounds} interleaved rounds")
    print("| env | physics step | substeps per env step | sim s / wall s | ÷ PandaReach-v3 |")
    print("|---|---|---|---|---|")
    print(f"| panda-gym PandaReach-v3 | {sim.timestep * 1000:g} ms | {sim.n_substeps} | {rate['panda']:.1f} | 1.00× |")
    for scenario in ("paper_reach", "paper_two_bars_clear"):
        print(f"| mdc-env {scenario} | 10 ms | 10 | {rate[scenario]:.1f} | {rate[scenario] / rate['panda']:.2f}× |")


if __name__ == "__main__":
    main()

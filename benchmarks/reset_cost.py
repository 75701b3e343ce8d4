"""Cost of a PyBullet env reset: as the env does it, with visual shapes, and rebuilding the world every time.

A reset into the world built last time (same arm, same obstacles) restores PyBullet's
snapshot of it; a new world is built from scratch, and envs made with a ``render_mode``
also give it visual shapes. This prints ms per reset for each case, interleaved over
seeds ``0 … resets − 1`` (the start-pose and goal sampling included), and then the sampling
alone: episodes drawn one by one (``Scenario.sample``) and in lockstep for many arms at once
(``Scenario.sample_many``, as the batched kinematic env resets them).

Run: ``python -m benchmarks.reset_cost`` (≈ 15 s).
"""

from __future__ import annotations

import argparse

import numpy as np

import mdc_env
from benchmarks._timing import interleaved, per_unit, print_machine
from mdc_env.scenarios import make_scenario

SCENARIOS = ("paper_reach", "paper_two_bars_clear", "random_reach", "random_obstacles")


def reset_case(scenario: str, resets: int, render_mode: str | None = None, rebuild: bool = False):
    env = mdc_env.parallel_env(scenario=scenario, render_mode=render_mode)
    env.reset(seed=0)

    def run() -> float:
        def work() -> int:
            for seed in range(resets):
                if rebuild:
                    env._sim._built = None  # forget the last world: build from scratch
                env.reset(seed=seed)
            return resets

        return per_unit(work)

    return run


def sampling_case(scenario: str, arms: int, together: bool):
    """ms per episode drawn from ``arms`` generators, one by one or in lockstep."""
    scene = make_scenario(scenario)
    rngs = [np.random.default_rng(seed) for seed in range(arms)]

    def run() -> float:
        def work() -> int:
            if together:
                scene.sample_many(rngs)
            else:
                for rng in rngs:
                    scene.sample(rng)
            return arms

        return per_unit(work)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resets", type=int, default=50, help="resets per timed block")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds (median kept)")
    args = parser.parse_args()
    print_machine()
    print(f"ms per reset (PyBullet), median of {args.rounds} interleaved rounds of {args.resets} resets")
    print("| scenario | as the env resets | world rebuilt every reset | rebuilt, with visual shapes (rgb_array) |")
    print("|---|---|---|---|")
    for scenario in SCENARIOS:
        figures = interleaved(
            {
                "env": reset_case(scenario, args.resets),
                "rebuilt": reset_case(scenario, args.resets, rebuild=True),
                "visual": reset_case(scenario, args.resets, render_mode="rgb_array", rebuild=True),
            },
            rounds=args.rounds,
        )
        env, rebuilt, visual = (figures[k] * 1e3 for k in ("env", "rebuilt", "visual"))
        print(f"| {scenario} | {env:.2f} | {rebuilt:.2f} | {visual:.2f} |")
    arms = 256
    print(f"\nms per sampled episode, {arms} generators, median of {args.rounds} interleaved rounds")
    print("| scenario | one by one | in lockstep | lockstep ÷ one by one |")
    print("|---|---|---|---|")
    for scenario in ("random_reach", "random_obstacles", "blocking_bars"):
        figures = interleaved(
            {"one": sampling_case(scenario, arms, False), "lockstep": sampling_case(scenario, arms, True)},
            rounds=args.rounds,
        )
        one, lockstep = (figures[k] * 1e3 for k in ("one", "lockstep"))
        print(f"| {scenario} | {one:.3f} | {lockstep:.3f} | {lockstep / one:.2f}× |")


if __name__ == "__main__":
    main()

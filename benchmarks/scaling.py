"""Cost per env step against module count (2 → 32) and obstacle count (0 → 16), with fitted slopes.

Module sweep: ``random_reach`` with ``num_modules`` identical 100 mm modules, no
obstacles; for PyBullet also with one sphere 80 mm beyond the arm's full reach (never
touched, but within the bound on how far a step can move the arm, where the env used to
switch to velocity motors). Obstacle sweep: the 6-module arm with ``k`` spheres on a ring outside its
reach (so they are sensed and queried every step but never touched: the figure is the
per-obstacle query cost, not contact dynamics). Both take a fixed smooth command
(sinusoids). Each sweep is timed interleaved; a least-squares line is fitted to µs
per step and printed with its r² (near 1 = linear growth).

Besides the linear fit it prints the log-log slope, the growth exponent (1 = linear),
and the physics part of each step (the backend's ``step``: motor command and substeps).
For PyBullet the module sweep runs twice: as the env runs it (free-space joints driven by
computed torques) and with velocity motors everywhere (one LCP over all motors per substep).

Run: ``python -m benchmarks.scaling`` (≈ 1 min); ``--backend kinematic`` for the
kinematic backend.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import numpy as np

import mdc_env
from benchmarks._timing import interleaved, linear_fit, per_unit, print_machine
from mdc_env.obstacles import Sphere


def _case(steps: int, motors: bool = False, **env_kwargs) -> tuple[Callable[[], float], list[float]]:
    """A timing case and the list it appends the physics share (backend ``step`` seconds per step) to.

    ``motors``: the PyBullet backend drives free-space joints by velocity motors (its LCP) instead of
    computed torques, the reference the default replaced.
    """
    env = mdc_env.parallel_env(max_cycles=10**9, terminate_on_success=False, **env_kwargs)
    if motors:
        env._sim.computed_torque = False
    n = env.arm.num_modules
    t = np.arange(steps)[:, None, None] * 0.1
    rates = 0.5 * np.sin(0.7 * t + np.arange(2 * n).reshape(1, n, 2))
    actions = [{f"module_{i}": rates[s, i] for i in range(n)} for s in range(steps)]
    physics: list[float] = []
    spent = [0.0]
    backend_step = env._sim.step

    def timed_step(*args, **kwargs):
        start = time.perf_counter()
        backend_step(*args, **kwargs)
        spent[0] += time.perf_counter() - start

    env._sim.step = timed_step  # the physics part of the env step, timed inside the same run

    def run() -> float:
        env.reset(seed=0)
        spent[0] = 0.0

        def work() -> int:
            for act in actions:
                env.step(act)
            return steps

        seconds = per_unit(work)
        physics.append(spent[0] / steps)
        return seconds

    return run, physics


def _ring(count: int, radius: float = 0.8) -> list[Sphere]:
    return [
        Sphere(
            center=(radius * math.cos(2 * math.pi * k / count), radius * math.sin(2 * math.pi * k / count), 0.3),
            radius=0.03,
        )
        for k in range(count)
    ]


def _sweep(title: str, unit: str, values: list[int], cases: dict, rounds: int) -> None:
    figures = interleaved({str(v): cases[v][0] for v in values}, rounds=rounds)
    us = [figures[str(v)] * 1e6 for v in values]
    physics = [statistics.median(cases[v][1]) * 1e6 for v in values]
    slope, intercept, r2 = linear_fit([float(v) for v in values], us)
    print(f"\n{title}")
    print(f"| {unit} | " + " | ".join(str(v) for v in values) + " |")
    print("|---|" + "---|" * len(values))
    print("| µs per step | " + " | ".join(f"{u:.0f}" for u in us) + " |")
    print("| of which physics | " + " | ".join(f"{u:.0f}" for u in physics) + " |")
    print(f"linear fit: {slope:.1f} µs per {unit[:-1]} + {intercept:.0f} µs, r² = {r2:.3f}")
    positive = [(v, u) for v, u in zip(values, us, strict=True) if v > 0]
    if len(positive) >= 2:
        # Growth exponent: slope of log(cost) against log(count); 1 = linear, 2 = quadratic.
        exponent = linear_fit([math.log(v) for v, _ in positive], [math.log(u) for _, u in positive])[0]
        print(f"log-log slope (growth exponent): {exponent:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="pybullet")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    print_machine()
    print(f"backend {args.backend}; median of {args.rounds} interleaved rounds of {args.steps} steps")
    modules = [2, 4, 8, 16, 32]
    _sweep(
        "module count (random_reach, no obstacles)",
        "modules",
        modules,
        {n: _case(args.steps, scenario="random_reach", num_modules=n, backend=args.backend) for n in modules},
        args.rounds,
    )
    if args.backend == "pybullet":
        _sweep(
            "module count, velocity motors in free space too (the LCP the computed torques replace)",
            "modules",
            modules,
            {n: _case(args.steps, motors=True, scenario="random_reach", num_modules=n) for n in modules},
            args.rounds,
        )
        _sweep(
            "module count, one sphere beyond the reach but within a step's reach bound (velocity motors before)",
            "modules",
            modules,
            {
                n: _case(args.steps, scenario="random_reach", num_modules=n, obstacles=_ring(1, radius=0.1 * n + 0.08))
                for n in modules
            },
            args.rounds,
        )
    obstacles = [0, 1, 2, 4, 8, 16]
    _sweep(
        "obstacle count (6 modules, spheres outside the reach)",
        "obstacles",
        obstacles,
        {
            k: _case(args.steps, scenario="random_reach", obstacles=_ring(k) if k else [], backend=args.backend)
            for k in obstacles
        },
        args.rounds,
    )


if __name__ == "__main__":
    main()

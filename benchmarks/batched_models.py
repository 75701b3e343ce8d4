"""Module-steps per second with the link and sensor models on: the batched kinematic env against the
single-arm env with the same options, on both backends (goal: ≥ 100× the PyBullet env at 256 arms).

Every case runs ``random_obstacles`` at 0.1 s under seeded uniform random actions, with
``neighbour_hops=1``, the comms model (one control step of latency per hop, 10 % dropout, 1 mm
quantisation, ages observed) and every sensor model (the D405 camera, 4096-count encoders, proximity
sensors with misses and phantoms) on. The single-arm figures are one ``ModularArmEnv`` in one process
(PyBullet at its default settings, and ``backend="kinematic"``); the batched ones are
:class:`mdc_env.vector.BatchedArmEnv` with ``B`` arms in one process, autoreset included. For
reference the same cases run with the models off. All ratios come from this one run.

Run: ``python -m benchmarks.batched_models`` (≈ 1 min; ``--rounds`` and ``--batches`` to change it).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

import mdc_env
from benchmarks._timing import interleaved, per_unit, print_machine
from benchmarks.kinematic_vs_pybullet import batch_case

SCENARIO = "random_obstacles"
#: The models and options every "models on" case runs with.
MODELS: dict[str, Any] = {
    "neighbour_hops": 1,
    "comms": {"latency_steps": 1, "dropout": 0.1, "quantisation_m": 0.001},
    "sensors": {"camera": True, "encoders": True, "proximity": True},
}


def single_case(backend: str, options: dict[str, Any], steps: int):
    """Seconds per module-step of one ``ModularArmEnv`` (episodes restart when they end)."""
    env = mdc_env.parallel_env(scenario=SCENARIO, backend=backend, control_dt=0.1, **options)
    n = env.arm.num_modules
    rng = np.random.default_rng(0)
    actions = [{a: rng.uniform(-1, 1, 2) for a in env.possible_agents} for _ in range(steps)]
    env.reset(seed=0)

    def run() -> float:
        env.reset(seed=0)

        def work() -> int:
            for act in actions:
                env.step(act)
                if not env.agents:
                    env.reset()
            return steps * n

        return per_unit(work)

    return run


def measure(options: dict[str, Any], batches: list[int], rounds: int) -> dict[str, float]:
    """Module-steps per second of every case with ``options``, interleaved."""
    cases = {"pybullet": single_case("pybullet", options, 40), "kinematic": single_case("kinematic", options, 40)}
    for b in batches:
        cases[f"batch {b}"] = batch_case(SCENARIO, b, max(4, 2048 // b), **options)
    return {name: 1.0 / seconds for name, seconds in interleaved(cases, rounds=rounds).items()}


def print_table(title: str, rate: dict[str, float], batches: list[int]) -> None:
    print(f"\n{title}")
    print("| env | module-steps/s | ÷ PyBullet env | ÷ kinematic env |")
    print("|---|---|---|---|")
    names = ["pybullet", "kinematic", *(f"batch {b}" for b in batches)]
    labels = {"pybullet": "PyBullet, one arm", "kinematic": "kinematic, one arm"}
    labels.update({f"batch {b}": f"batched kinematic, {b} arms" for b in batches})
    for name in names:
        label = labels[name]
        value = rate[name]
        print(f"| {label} | {value:,.0f} | {value / rate['pybullet']:.1f}× | {value / rate['kinematic']:.1f}× |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 16, 64, 256])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    print_machine()
    print(f"{SCENARIO}, control_dt 0.1 s, random actions; median of {args.rounds} interleaved rounds")
    models_on = measure(MODELS, args.batches, args.rounds)
    print_table(f"models on: {MODELS}", models_on, args.batches)
    models_off = measure({}, args.batches, args.rounds)
    print_table("models off (for reference)", models_off, args.batches)
    largest = f"batch {max(args.batches)}"
    print(
        f"\nbatch {max(args.batches)} with the models on: {models_on[largest] / models_on['pybullet']:.0f}× the PyBullet "
        f"env with them (goal ≥ 100×), {models_on[largest] / models_off['pybullet']:.0f}× the PyBullet env without them"
    )


if __name__ == "__main__":
    main()

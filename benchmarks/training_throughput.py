"""End-to-end training throughput (module-samples per second) with 1 and 2 processes.

One job is a short stable-baselines3 PPO run (rollouts *and* gradient updates, one
torch thread) with parameter sharing: every module of every arm is one sample per
step. Two back ends:

* ``kinematic``: :func:`mdc_training.bridge.make_vec_env` (16 arms of ``random_reach``, 96 slots);
* ``pybullet``: ``mdc_training.bridge.ModuleVecEnv`` over the PyBullet env (2 arms, 12 slots),
  if ``training/`` is importable.

The 2-process figure runs two identical jobs at once (``spawn``), and counts both
jobs' samples over the wall time of the pair; 1 and 2 processes alternate for
``--rounds`` rounds and the medians are printed. PyBullet never releases the GIL, so
threads would not scale; processes do, as far as free cores allow (the ratio is at
most 2 on this 2-core machine, less when other work shares it).

Run: ``python -m benchmarks.training_throughput`` (≈ 1 min; needs stable-baselines3).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import statistics
import sys
import time

from benchmarks._timing import print_machine


def _job(backend: str, samples: int) -> int:
    """One PPO run; returns the module-samples it collected."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    torch.set_num_threads(1)
    if backend == "kinematic":
        from mdc_training.bridge import make_vec_env

        venv = make_vec_env(num_arms=16, scenario="random_reach", seed=0)
        n_steps = 32
    else:
        from mdc_training.bridge import ModuleVecEnv

        venv = ModuleVecEnv({"scenario": "random_reach"}, num_arms=2)
        n_steps = 64
    model = PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=256, n_epochs=2, seed=0, device="cpu", verbose=0)
    model.set_logger(Logger(folder=None, output_formats=[]))  # SB3 would make an empty /tmp/SB3-<date> folder
    model.learn(total_timesteps=samples)
    venv.close()
    return int(model.num_timesteps)


def _timed(backend: str, samples: int, processes: int, pool) -> float:
    """Module-samples per second of ``processes`` concurrent jobs."""
    start = time.perf_counter()
    done = pool.starmap(_job, [(backend, samples)] * processes)
    return sum(done) / (time.perf_counter() - start)


def _available(backend: str) -> bool:
    try:
        import stable_baselines3  # noqa: F401

        if backend == "pybullet":
            import mdc_training.bridge  # noqa: F401
    except ImportError as exc:
        print(f"{backend}: skipped ({exc})")
        return False
    return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    print_machine()
    budgets = {"kinematic": 96 * 32 * 6, "pybullet": 12 * 64 * 3}
    backends = [b for b in budgets if _available(b)]
    if not backends:
        sys.exit(0)
    ctx = mp.get_context("spawn")
    rows = []
    with ctx.Pool(2) as pool:
        pool.starmap(_job, [(backends[0], 512)] * 2)  # warm both workers (imports, torch)
        for backend in backends:
            one, two = [], []
            for _ in range(args.rounds):
                one.append(_timed(backend, budgets[backend], 1, pool))
                two.append(_timed(backend, budgets[backend], 2, pool))
            rows.append((backend, statistics.median(one), statistics.median(two)))
    print(f"PPO module-samples per second (rollout + updates), median of {args.rounds} alternating rounds")
    print("| back end | 1 process | 2 processes | 2 ÷ 1 |")
    print("|---|---|---|---|")
    for backend, one, two in rows:
        print(f"| {backend} | {one:,.0f} | {two:,.0f} | {two / one:.2f}× |")


if __name__ == "__main__":
    main()

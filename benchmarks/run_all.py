"""Run every performance benchmark in turn and print their tables (what docs/performance.md shows).

Run: ``python -m benchmarks.run_all`` (several minutes on 2 cores, most of them the contact
agreement's MDC episodes on both backends and training_speed's PPO runs, ≈ 4 min). Each benchmark
is a separate process (``python -m benchmarks.<name>``); PyBullet's own console
chatter is filtered out.
"""

from __future__ import annotations

import subprocess
import sys

BENCHMARKS = (
    "env_vs_bare",
    "panda_gym_compare",
    "mdc_cost",
    "scaling",
    "training_throughput",
    "training_speed",
    "kinematic_vs_pybullet",
    "batched_models",
    "physics_settings",
    "reset_cost",
    "contact_agreement",
)
_CHATTER = ("argv[", "PyBullet: Constraint Solver", "switched solver", "pybullet build time", "Warning: ")


def main() -> int:
    failed = 0
    for name in BENCHMARKS:
        print(f"\n## benchmarks/{name}.py", flush=True)
        result = subprocess.run(
            [sys.executable, "-m", f"benchmarks.{name}"], capture_output=True, text=True, check=False
        )
        lines = (result.stdout + result.stderr if result.returncode else result.stdout).splitlines()
        print("\n".join(line for line in lines if not line.startswith(_CHATTER)), flush=True)
        failed += result.returncode != 0
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

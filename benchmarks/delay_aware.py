"""The delay-aware MDC against its goals: a latency × dropout grid and other module counts, on the
robustness sweep's machinery (``mdc_training.robustness``: the same cells, controllers and families).

::

    python -m benchmarks.delay_aware --out docs/robustness/delay_aware          # the committed tables
    python -m benchmarks.delay_aware --out /tmp/delay --episodes 5              # a quick look

Two sweeps, each resumable (``--out/grid/robustness.json``, ``--out/modules/robustness.json``):

* **grid**: every latency of 0-5 control steps per hop with every dropout of 0-30 % on ``random_reach``,
  for the best hand-coded law under latency (MDC delay-aware) and the best learned one
  (``ppo_shared_random_reach_dr``);
* **modules**: latency 0-5 on ``random_reach`` and with random failures at 4, 9 and 12 modules, for MDC,
  MDC delay-aware and ``ppo_shared_random_reach_dr`` (trained on six: zero-shot there); and latency 0-3 on
  ``blocking_bars`` at those counts for the chain avoider and its delay-aware law (``--out/obstacles/``).

``--out/delay_aware.md`` has both tables and, per row, the share of the controller's ideal success at
every point, against the goal of 90 %. ``--candidates`` measures the candidate laws tried on the way (on the tuning seeds 7000-7039, not the
held-out ones) at 1, 3 and 5 steps per hop; ``--figure PATH`` draws one delayed episode instead (distance to
the goal against time, MDC and its delay-aware law at 1 and 3 control steps per hop; the figure of
``docs/baselines.md``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from mdc_baselines.delay import DelayAwareConfig
from mdc_baselines.evaluate import aggregate, make_env, run_episode
from mdc_baselines.mdc import MDCConfig, MDCController, time_constant
from mdc_baselines.shipped import ROOT
from mdc_env.comms import split_ages
from mdc_env.core import OBS
from mdc_training.report import Family
from mdc_training.report import default_families as report_families
from mdc_training.robustness import (
    DEGRADED_SHARE,
    MDC,
    MDC_CHAIN,
    MDC_CHAIN_DELAY_AWARE,
    MDC_DELAY_AWARE,
    Condition,
    RobustController,
    default_families,
    grid_conditions,
    model_controller,
    sweep,
)

LATENCIES = (0, 1, 2, 3, 4, 5)
DROPOUTS = (0.0, 0.1, 0.2, 0.3)
MODULE_COUNTS = (4, 9, 12)
#: Latencies of the obstacle rows: the goal there is stated up to three steps per hop.
OBSTACLE_LATENCIES = (0, 1, 2, 3)
#: The share of its ideal contact-free success the chain avoider should keep there.
OBSTACLE_GOAL = 0.8


def controllers(families: Sequence[str]) -> list[RobustController]:
    """MDC, MDC delay-aware (the sweep's) and the randomised-trained policy on ``families``."""
    families = tuple(families)
    policy = model_controller(
        "ppo_shared_random_reach_dr", ROOT / "models" / "ppo_shared_random_reach_dr.zip", families
    )
    return [replace(MDC, families=families), replace(MDC_DELAY_AWARE, families=families), policy]


def module_families(base: str, episodes: int) -> list[Family]:
    """The comparison report's family ``base`` (its held-out seeds; ``random_failure`` with its failures)
    with each of :data:`MODULE_COUNTS` modules."""
    family = next(f for f in report_families(episodes) if f.key == base)
    return [
        replace(family, key=f"{base}_{n}_modules", title=f"{family.title}, {n} modules", env_kwargs={"num_modules": n})
        for n in MODULE_COUNTS
    ]


def chain_controllers(families: Sequence[str]) -> list[RobustController]:
    """The sweep's chain avoider and its delay-aware law on ``families``."""
    return [replace(c, families=tuple(families)) for c in (MDC_CHAIN, MDC_CHAIN_DELAY_AWARE)]


def _rate(
    cells: Mapping[str, Any], family: str, controller: str, point: Condition, metric: str = "success_rate"
) -> float | None:
    cell = cells.get(f"{family}|{controller}|{point.key}")
    return None if cell is None else cell[metric]


def _cell_text(rate: float | None, ideal: float | None, goal: float = DEGRADED_SHARE) -> str:
    if rate is None:
        return "—"
    text = f"{100 * rate:.0f} %"
    if ideal:
        share = rate / ideal
        text += f" ({100 * share:.0f} %{'' if share >= goal else ' ✗'})"
    return text


def grid_table(cells: Mapping[str, Any], names: Sequence[str]) -> str:
    """Success on ``random_reach`` per latency (rows) and dropout (columns), with its share of the ideal."""
    out = []
    for name in names:
        ideal = _rate(cells, "random_reach", name, Condition("latency", 0))
        lines = [f"**{name}**", "", "| latency \\ dropout | " + " | ".join(f"{100 * p:.0f} %" for p in DROPOUTS) + " |"]
        lines.append("|---" * (len(DROPOUTS) + 1) + "|")
        for latency in LATENCIES:
            row = [_cell_text(_rate(cells, "random_reach", name, Condition("latency", latency, p)), ideal)
                   for p in DROPOUTS]  # fmt: skip
            lines.append(f"| {latency} | " + " | ".join(row) + " |")
        out.append("\n".join(lines))
    return "\n\n".join(out)


def modules_table(
    cells: Mapping[str, Any],
    families: Sequence[Family],
    names: Sequence[str],
    latencies: Sequence[int] = LATENCIES,
    metric: str = "success_rate",
    goal: float = DEGRADED_SHARE,
) -> str:
    """``metric`` per module count and controller (rows) at each latency (columns), with its share of the ideal."""
    lines = ["| modules | controller | " + " | ".join(f"latency {latency}" for latency in latencies) + " |"]
    lines.append("|---|---" + "|---" * len(latencies) + "|")
    for family in families:
        count = family.env_kwargs["num_modules"]
        for name in names:
            ideal = _rate(cells, family.key, name, Condition("latency", 0), metric)
            row = [_cell_text(_rate(cells, family.key, name, Condition("latency", latency), metric), ideal, goal)
                   for latency in latencies]  # fmt: skip
            lines.append(f"| {count} | {name} | " + " | ".join(row) + " |")
    return "\n".join(lines)


# -- the candidates ----------------------------------------------------------------------------------------
#: Seeds the delay-aware law was tuned on (the sweep's held-out seeds start at 2 000 000).
TUNING_SEEDS = range(7000, 7040)


class AgeScaledGains(MDCController):
    """Candidate: each module's gain bounded by what the age of its information allows, ``k ≤ c / age``
    (τ_h stretched to ``age / c``), nothing else."""

    def __init__(self, c: float = 0.2) -> None:
        super().__init__(MDCConfig(delay_aware=DelayAwareConfig(predict_own_motion=False, damping=0.0)))
        self.c = c

    def delay_corrected(self, observations):
        observations, scales = super().delay_corrected(observations)
        for agent, raw in observations.items():
            obs, ages = split_ages(np.asarray(raw))
            age = 0.0 if ages is None else float(ages[0])
            if age > 0.0:
                tau = time_constant(obs[OBS["hops_to_end_effector"]][0], self.config.tau_end_effector)
                scales[agent] = min(1.0, self.c * float(tau) / age)
        return observations, scales


class MoveAndWait(MDCController):
    """Candidate: with own-motion prediction, a module moves one control step, then holds until the
    information that shows that move has reached it (its information's age)."""

    def __init__(self) -> None:
        super().__init__(MDCConfig(delay_aware=DelayAwareConfig(predict_own_motion=True, damping=0.0)))

    def reset(self, env=None, seed=None) -> None:
        super().reset(env, seed)
        self._steps = 0

    def delay_corrected(self, observations):
        observations, scales = super().delay_corrected(observations)
        for agent, raw in observations.items():
            ages = split_ages(np.asarray(raw))[1]
            lag = 0 if ages is None else int(round(float(ages[0]) / self._control_dt))
            if lag > 0 and self._steps % (lag + 1):
                scales[agent] = 0.0
        self._steps += 1
        return observations, scales


class SharedBudget(MDCController):
    """Candidate: the delay-aware law with one rate budget for the whole chain, every module moving at the
    slowest module's scale. Shared instantly, which a budget passed along the chain could not be: an upper
    bound on that candidate."""

    def __init__(self) -> None:
        super().__init__(MDCConfig(delay_aware=True))

    def delay_corrected(self, observations):
        observations, scales = super().delay_corrected(observations)
        slowest = min(scales.values())
        return observations, dict.fromkeys(scales, slowest)


CANDIDATES: dict[str, Any] = {
    "MDC (the paper's law)": lambda: MDCController(),
    "own-motion prediction": lambda: MDCController(
        MDCConfig(delay_aware=DelayAwareConfig(predict_own_motion=True, damping=0.0))
    ),
    "age-scaled gains (k ≤ 0.2 / age)": AgeScaledGains,
    "move-and-wait (with prediction)": MoveAndWait,
    "age-scaled damping (the delay-aware law)": lambda: MDCController(MDCConfig(delay_aware=True)),
    "age-scaled damping + own-motion prediction": lambda: MDCController(
        MDCConfig(delay_aware=DelayAwareConfig(predict_own_motion=True))
    ),
    "age-scaled damping, one chain-wide budget": SharedBudget,
}


def candidates_table(latencies: Sequence[int] = (1, 3, 5), seeds: Sequence[int] = TUNING_SEEDS) -> str:
    """Success and median time to goal of every candidate on ``random_reach`` (kinematic, six modules)."""
    header = "| candidate | " + " | ".join(f"latency {latency}" for latency in latencies) + " |"
    lines = [header, "|---" + "|---" * len(latencies) + "|"]
    for name, build in CANDIDATES.items():
        row = []
        for latency in latencies:
            env = make_env("random_reach", {"backend": "kinematic", "comms": {"latency_steps": latency}})
            try:
                summary = aggregate([run_episode(env, build(), seed) for seed in seeds])
            finally:
                env.close()
            median = summary["time_to_goal_s_median"]
            row.append(f"{100 * summary['success_rate']:.0f} %, " + ("—" if median is None else f"{median:.1f} s"))
        lines.append(f"| {name} | " + " | ".join(row) + " |")
    return "\n".join(lines)


#: The episode of the figure: the first held-out random_reach seed of the sweep.
FIGURE_SEED = 2_000_000


def distance_curve(config: MDCConfig, latency: int, seed: int = FIGURE_SEED) -> tuple[list[float], list[float]]:
    """Times (s) and end-effector-to-goal distances (mm) of one ``random_reach`` episode (kinematic)."""
    env = make_env("random_reach", {"backend": "kinematic", "comms": {"latency_steps": latency}})
    try:
        result = run_episode(env, MDCController(config), seed, record=True)
    finally:
        env.close()
    traj = result.trajectory
    distances = [1000.0 * float(d) for d in ((traj.end_effector - traj.goal) ** 2).sum(axis=1) ** 0.5]
    return [float(t) for t in traj.times], distances


def write_figure(path: Path, seed: int = FIGURE_SEED) -> Path:
    """MDC and MDC delay-aware on one episode at 1 and 3 control steps of latency per hop."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), sharey=True)
    for ax, latency in zip(axes, (1, 3), strict=True):
        for label, config, style in (("MDC", MDCConfig(), "-"), ("MDC delay-aware", MDCConfig(delay_aware=True), "-")):
            times, distances = distance_curve(config, latency, seed)
            ax.plot(times, distances, style, label=label)
        ax.axhline(10.0, color="0.5", lw=0.8, ls=":", label="success tolerance (10 mm)")
        ax.set_title(f"latency {latency} control step{'s' if latency > 1 else ''} (0.1 s) per hop")
        ax.set_xlabel("time (s)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("end effector to goal (mm)")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"random_reach, seed {seed}, six modules: distance to the goal")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.delay_aware", description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, help="output folder (a sweep there resumes)")
    parser.add_argument("--figure", type=Path, help="draw the one-episode figure to this PNG instead")
    parser.add_argument(
        "--candidates", action="store_true", help="print the candidate laws' table (tuning seeds) instead"
    )
    parser.add_argument("--episodes", type=int, default=30, help="episodes per point")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    args = parser.parse_args(argv)
    if args.candidates:
        print(
            f"random_reach, six modules, seeds {TUNING_SEEDS.start}-{TUNING_SEEDS.stop - 1}: success, median time to goal"
        )
        print(candidates_table())
        return 0
    if args.figure is not None:
        print(f"wrote {write_figure(args.figure)}")
        return 0
    if args.out is None:
        parser.error("give --out (the sweeps), --candidates or --figure (the one-episode figure)")
    if args.episodes < 1 or args.jobs < 1:
        parser.error("--episodes and --jobs must be positive")
    for folder in ("grid", "modules", "obstacles"):
        (args.out / folder).mkdir(parents=True, exist_ok=True)
    reach = [f for f in default_families(args.episodes) if f.key == "random_reach"]
    grid_controllers = controllers(["random_reach"])[1:]
    grid = sweep(reach, grid_controllers, grid_conditions(LATENCIES, DROPOUTS), "kinematic", args.out / "grid",
                 jobs=args.jobs)  # fmt: skip
    reach_families = module_families("random_reach", args.episodes)
    failure_families = module_families("random_failure", args.episodes)
    obstacle_families = module_families("blocking_bars", args.episodes)
    module_controllers = controllers([f.key for f in reach_families + failure_families])
    obstacle_controllers = chain_controllers([f.key for f in obstacle_families])
    latency_points = [Condition("latency", latency) for latency in LATENCIES]
    modules = sweep(reach_families + failure_families, module_controllers, latency_points, "kinematic",
                    args.out / "modules", jobs=args.jobs)  # fmt: skip
    obstacle_points = [Condition("latency", latency) for latency in OBSTACLE_LATENCIES]
    obstacles = sweep(obstacle_families, obstacle_controllers, obstacle_points, "kinematic", args.out / "obstacles",
                      jobs=args.jobs)  # fmt: skip
    command = "python -m benchmarks.delay_aware " + " ".join(sys.argv[1:] if argv is None else argv)
    text = (
        "# The delay-aware MDC: latency × dropout, and other module counts\n\n"
        f"Made by `{command.strip()}` on kinematic arms, {args.episodes} episodes of `random_reach` "
        "(the robustness sweep's held-out seeds) per point. Each cell: success, and in brackets its share "
        f"of the controller's own ideal success (latency 0, no dropout); ✗ where it is below "
        f"{DEGRADED_SHARE:.0%}, the goal.\n\n## Latency (control steps per hop) × dropout, 6 modules\n\n"
        + grid_table(grid, [c.label for c in grid_controllers])
        + "\n\n## Other module counts (no dropout)\n\n### random_reach\n\n"
        + modules_table(modules, reach_families, [c.label for c in module_controllers])
        + "\n\n### random_reach, one random module fails at 0-5 s\n\n"
        + modules_table(modules, failure_families, [c.label for c in module_controllers])
        + "\n\n### blocking_bars, success without contact (0.05 s steps; not planner-verified at these counts)\n\n"
        + f"Here ✗ marks a share below {OBSTACLE_GOAL:.0%}, the goal on obstacles.\n\n"
        + modules_table(
            obstacles,
            obstacle_families,
            [c.label for c in obstacle_controllers],
            OBSTACLE_LATENCIES,
            "success_without_contact_rate",
            OBSTACLE_GOAL,
        )
        + "\n"
    )
    (args.out / "delay_aware.md").write_text(text)
    print(f"wrote {args.out / 'delay_aware.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

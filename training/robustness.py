"""Robustness benchmark: how MDC, the chain avoider, DLS and the shipped learned policies degrade when
the chain of module processors is real (message latency, dropout) and the camera is noisy.

::

    python -m mdc_training.robustness --out docs/robustness          # the committed figures and table
    python -m mdc_training.robustness --episodes 5 --out /tmp/robust  # a quick look

Each **factor** is swept alone from the ideal arm (every model off, level 0, shared by the three):

==================  ===========================  ==================================================
factor              levels                       env argument
==================  ===========================  ==================================================
``latency``         0-5 control steps per hop    ``comms={"latency_steps": L}``
``dropout``         0-30 % of messages per hop   ``comms={"dropout": p}``
``camera_noise``    0-20 mm RMS range at 0.5 m   ``sensors={"camera": StereoCamera.with_range_error(σ)}``
==================  ===========================  ==================================================

on three **families** of the comparison report (:mod:`mdc_training.report`): ``random_reach``
(held-out seeds), ``random_failure`` (one random module fails at 0-5 s) and the planner-verified
``blocking_bars`` episodes, the first ``--episodes`` of each. Every controller receives what the
modules measured and were sent, nothing better: MDC and the learned policies read their own
observation; the chain avoider's constraint messages travel as neighbour messages over the same
links (``neighbour_hops = 5``); DLS, centralized, acts on the base module's view of the end effector
and goal (``DLSController(inputs="observations")``). The learned policies were trained without the
models, so they run with ``observe_age=False`` (the observation layout they know).

Outputs in ``--out``: ``robustness.json`` (every cell's summary: success, success without contact,
median time to goal; kept between runs, so an interrupted sweep resumes), one figure per family
(``robustness_<family>.png``: the family's headline rate and the median time to goal against each
factor, a line per controller) and ``robustness.md``, the table of the level at which each
controller's headline rate first falls below :data:`DEGRADED_SHARE` of its ideal value.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mdc_baselines.cli import HelpFormatter
from mdc_baselines.evaluate import aggregate, make_policy
from mdc_baselines.mdc import MDCConfig
from mdc_baselines.reference import DLSController
from mdc_baselines.shipped import ROOT
from mdc_training import report
from mdc_training.randomisation import camera_with_noise
from mdc_training.report import Family, model_env_kwargs, run_family

__all__ = [
    "DEGRADED_SHARE",
    "FACTORS",
    "MDC",
    "MDC_CHAIN",
    "MDC_CHAIN_DELAY_AWARE",
    "MDC_DELAY_AWARE",
    "Condition",
    "RobustController",
    "conditions",
    "grid_conditions",
    "model_controller",
    "default_controllers",
    "default_families",
    "degradation_level",
    "main",
    "sweep",
]

#: A controller counts as degraded at the first level where its headline rate is below this share of its ideal.
DEGRADED_SHARE = 0.9
#: Levels of each factor; level 0 is the ideal arm (every model off).
FACTORS: dict[str, tuple[float, ...]] = {
    "latency": (0, 1, 2, 3, 4, 5),
    "dropout": (0.0, 0.05, 0.1, 0.2, 0.3),
    "camera_noise": (0.0, 5.0, 10.0, 20.0),
}
#: Axis labels of the factors, with units.
FACTOR_LABELS = {
    "latency": "message latency (control steps per hop)",
    "dropout": "message dropout per hop (%)",
    "camera_noise": "camera range noise at 0.5 m (mm RMS)",
}
HEADLINE = {"random_reach": "success_rate", "random_failure": "success_rate"}  # others: without contact
DEFAULT_EPISODES = 30


@dataclass(frozen=True)
class Condition:
    """One sweep point: ``factor`` at ``level`` (``latency`` in steps, ``dropout`` a probability, ``camera_noise`` mm)."""

    factor: str
    level: float
    with_dropout: float = 0.0  # a second factor at the same point (the latency × dropout grid)

    @property
    def ideal(self) -> bool:
        return self.level == 0 and self.with_dropout == 0

    @property
    def key(self) -> str:
        if self.ideal:
            return "ideal"
        own = f"{self.factor}={self.level:g}"
        return own if self.with_dropout == 0 else f"{own},dropout={self.with_dropout:g}"

    def env_kwargs(self, observe_age: bool) -> dict[str, Any]:
        """The env arguments of this point. The ideal arm has every model off, except for a controller
        that observes message ages (``observe_age``): it gets the ideal link (no latency, no loss), which
        gives the exact observation plus ages of 0."""
        link: dict[str, Any] = {"observe_age": True} if observe_age else {}
        if self.factor == "latency" and not self.ideal:
            link = {**link, "latency_steps": int(self.level), "observe_age": observe_age}
        elif self.factor == "dropout" and not self.ideal:
            link = {**link, "dropout": float(self.level), "observe_age": observe_age}
        elif self.factor not in FACTORS:
            raise ValueError(f"unknown factor {self.factor!r} (known: {', '.join(FACTORS)})")
        if self.with_dropout:
            link = {**link, "dropout": float(self.with_dropout), "observe_age": observe_age}
        kwargs: dict[str, Any] = {"comms": link} if link else {}
        if self.factor == "camera_noise" and not self.ideal:
            kwargs["sensors"] = {"camera": camera_with_noise(self.level)}
        return kwargs


def grid_conditions(latencies: Sequence[int], dropouts: Sequence[float]) -> list[Condition]:
    """Every (latency, dropout) pair as one sweep point each, the ideal arm once."""
    return [Condition("latency", latency, with_dropout=p) for latency in latencies for p in dropouts]


def conditions(factors: Mapping[str, Sequence[float]] = FACTORS) -> list[Condition]:
    """Every sweep point, the ideal arm once."""
    points = [Condition(next(iter(factors)), 0)]
    points += [Condition(f, level) for f, levels in factors.items() for level in levels if level != 0]
    return points


@dataclass(frozen=True)
class RobustController:
    """A controller of the sweep: how to build it, the env arguments it needs, the families it runs on."""

    label: str
    policy: str  # a make_policy name or a model path; "dls-observations" for DLS on the modules' information
    mdc: MDCConfig | None = None
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    families: tuple[str, ...] = ("random_reach", "random_failure", "blocking_bars_verified")
    observe_age: bool = False  # the observation with message ages (a policy trained with them)

    def build(self) -> Any:
        if self.policy == "dls-observations":
            return DLSController(inputs="observations")
        return make_policy(self.policy, self.mdc)


def _median_seed_model(group: Path) -> Path:
    """The seed of a shipped group whose final evaluation (success without contact) is the median."""
    card = json.loads((group / "group.json").read_text())
    ranked = sorted(card["models"], key=lambda m: (m["final_eval"]["success_without_contact"], m["seed"]))
    return group / ranked[len(ranked) // 2]["model"]


REACH_FAMILIES = ("random_reach", "random_failure")
ALL_FAMILIES = (*REACH_FAMILIES, "blocking_bars_verified")

#: MDC and the chain avoider (its constraints over the env's links), each with its delay-aware law, which
#: reads the ages of its information and so observes them. Other sweeps take them with other families
#: (``dataclasses.replace(MDC, families=…)``).
MDC = RobustController("MDC", "mdc", families=ALL_FAMILIES)
MDC_DELAY_AWARE = RobustController(
    "MDC delay-aware", "mdc", MDCConfig(delay_aware=True), families=ALL_FAMILIES, observe_age=True
)
MDC_CHAIN = RobustController(
    "MDC chain", "mdc", MDCConfig(avoidance="chain"), {"neighbour_hops": 5}, families=("blocking_bars_verified",)
)
MDC_CHAIN_DELAY_AWARE = RobustController(
    "MDC chain delay-aware",
    "mdc",
    MDCConfig(avoidance="chain", delay_aware=True),
    {"neighbour_hops": 5},
    families=("blocking_bars_verified",),
    observe_age=True,
)


def model_controller(label: str, model: Path, families: tuple[str, ...]) -> RobustController:
    """A shipped model with its card's env arguments; it observes ages if it was trained with them."""
    env_kwargs = model_env_kwargs(model)
    comms = env_kwargs.get("comms")
    observe_age = isinstance(comms, Mapping) and bool(comms.get("observe_age", True))
    return RobustController(label, str(model), env_kwargs=env_kwargs, families=families, observe_age=observe_age)


def default_controllers(root: Path = ROOT) -> list[RobustController]:
    """MDC and DLS on every family; the chain avoider and the avoidance policy on the obstacle family
    only, the reaching policies on the reaching families only (without obstacles in training they
    reach ``blocking_bars`` goals without contact in about 5 % of the episodes: nothing to degrade).
    The randomised-trained policy (``models/ppo_shared_random_reach_dr.zip``) when it is shipped."""
    models = root / "models"
    if not (models / "ppo_shared_avoid" / "group.json").is_file():
        raise SystemExit(f"mdc_training.robustness evaluates the models of a checkout; {models} has none")
    controllers = [
        MDC,
        MDC_CHAIN,
        MDC_DELAY_AWARE,
        MDC_CHAIN_DELAY_AWARE,
        RobustController("DLS", "dls-observations", families=ALL_FAMILIES),
        model_controller("ppo_shared_random_reach", models / "ppo_shared_random_reach.zip", REACH_FAMILIES),
    ]
    randomised = models / "ppo_shared_random_reach_dr.zip"
    if randomised.is_file():
        controllers.append(model_controller("ppo_shared_random_reach_dr", randomised, REACH_FAMILIES))
    avoid = _median_seed_model(models / "ppo_shared_avoid")
    controllers.append(model_controller(f"ppo_shared_avoid/{avoid.stem}", avoid, ("blocking_bars_verified",)))
    return controllers


def default_families(episodes: int = DEFAULT_EPISODES) -> list[Family]:
    """The comparison report's families of :data:`ALL_FAMILIES`, ``episodes`` each (at most the verified set)."""
    return report.select_families(report.default_families(episodes), ALL_FAMILIES)


def headline(family: str) -> str:
    return HEADLINE.get(family, "success_without_contact_rate")


# -- running -------------------------------------------------------------------------------------------
def _cell_key(family: Family, controller: RobustController, condition: Condition) -> str:
    return f"{family.key}|{controller.label}|{condition.key}"


def _merged(base: Mapping[str, Any], point: Mapping[str, Any]) -> dict[str, Any]:
    """The controller's env arguments with the sweep point's; ``comms`` mappings merge field by field."""
    merged = {**base, **point}
    if isinstance(base.get("comms"), Mapping) and isinstance(point.get("comms"), Mapping):
        merged["comms"] = {**base["comms"], **point["comms"]}
    return merged


def _run_cell(family: Family, controller: RobustController, condition: Condition, backend: str) -> dict[str, Any]:
    """One controller on one family at one sweep point, in a process of its own if asked."""
    import torch

    torch.set_num_threads(1)
    started = time.perf_counter()
    env_kwargs = _merged(controller.env_kwargs, condition.env_kwargs(controller.observe_age))
    results = run_family(controller.build(), family, backend, label=controller.label, env_kwargs=env_kwargs)
    summary = aggregate(results)
    return {
        "family": family.key,
        "controller": controller.label,
        "factor": condition.factor,
        "level": condition.level,
        "episodes": summary["episodes"],
        "success_rate": summary["success_rate"],
        "success_without_contact_rate": summary["success_without_contact_rate"],
        "median_time_to_goal_s": summary["time_to_goal_s_median"],
        "seconds": round(time.perf_counter() - started, 2),
    }


def _load(path: Path, backend: str, episodes: int) -> dict[str, dict[str, Any]]:
    """Cells of an earlier run with the same backend and episode count (an interrupted sweep resumes)."""
    if not path.is_file():
        return {}
    stored = json.loads(path.read_text())
    if stored.get("backend") != backend or stored.get("episodes") != episodes:
        return {}
    return dict(stored.get("cells", {}))


def _save(path: Path, backend: str, episodes: int, cells: Mapping[str, Any]) -> None:
    staged = path.with_suffix(".json.tmp")
    staged.write_text(json.dumps({"backend": backend, "episodes": episodes, "cells": cells}, indent=1) + "\n")
    staged.replace(path)


def sweep(
    families: Sequence[Family],
    controllers: Sequence[RobustController],
    points: Sequence[Condition],
    backend: str,
    out: Path,
    jobs: int = 1,
    log: Callable[[str], None] = print,
) -> dict[str, dict[str, Any]]:
    """Run every missing cell, saving ``out/robustness.json`` after each; returns all cells by key."""
    store = out / "robustness.json"
    episodes = max(f.episodes for f in families)
    cells = _load(store, backend, episodes)
    todo = [
        (f, c, p)
        for f in families
        for c in controllers
        if f.key in c.families
        for p in points
        if _cell_key(f, c, p) not in cells
    ]
    log(f"{len(todo)} cells to run ({len(cells)} kept from {store})" if cells else f"{len(todo)} cells to run")
    started = time.perf_counter()

    def keep(job: tuple[Family, RobustController, Condition], cell: dict[str, Any]) -> None:
        cells[_cell_key(*job)] = cell
        _save(store, backend, episodes, cells)
        log(f"[{len(cells)}] {job[0].key} {job[1].label} {job[2].key}: {headline(job[0].key)} "
            f"{_fmt_rate(cell[headline(job[0].key)])} ({cell['seconds']:.0f} s)")  # fmt: skip

    if jobs <= 1:
        for job in todo:
            keep(job, _run_cell(*job, backend))
    else:
        context = multiprocessing.get_context("forkserver")
        with ProcessPoolExecutor(jobs, mp_context=context) as pool:
            futures = [(job, pool.submit(_run_cell, *job, backend)) for job in todo]
            for job, future in futures:
                keep(job, future.result())
    log(f"sweep: {time.perf_counter() - started:.0f} s")
    return cells


# -- reading the cells ------------------------------------------------------------------------------------
def _fmt_rate(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.0f} %"


def curve(cells: Mapping[str, Any], family: str, controller: str, factor: str, metric: str) -> list[tuple[float, Any]]:
    """``[(level, value)]`` of ``metric`` along ``factor`` (the ideal cell at level 0)."""
    points = []
    for level in FACTORS[factor]:
        key = f"{family}|{controller}|{Condition(factor, level).key}"
        if key in cells:
            points.append((level, cells[key][metric]))
    return points


def degradation_level(points: Sequence[tuple[float, float | None]], share: float = DEGRADED_SHARE) -> float | None:
    """The first level whose rate is below ``share`` of the rate at level 0; ``None`` if none is (or no ideal)."""
    if not points or points[0][0] != 0 or points[0][1] is None:
        return None
    ideal = points[0][1]
    for level, value in points[1:]:
        if value is not None and value < share * ideal:
            return level
    return None


def _level_text(factor: str, level: float | None) -> str:
    if level is None:
        top = FACTORS[factor][-1]
        return f"> {_level_value(factor, top)}"
    return _level_value(factor, level)


def _level_value(factor: str, level: float) -> str:
    if factor == "latency":
        return f"{level:g} steps"
    if factor == "dropout":
        return f"{100 * level:g} %"
    return f"{level:g} mm"


def table(cells: Mapping[str, Any], families: Sequence[Family], controllers: Sequence[RobustController]) -> str:
    """The markdown table: per family and controller, the ideal headline rate and each factor's degradation level."""
    lines = [
        f"| family | controller | ideal | below {DEGRADED_SHARE:.0%} of ideal at: latency | dropout | camera noise |",
        "|---|---|---|---|---|---|",
    ]
    for family in families:
        metric = headline(family.key)
        for controller in controllers:
            if family.key not in controller.families:
                continue
            levels = [degradation_level(curve(cells, family.key, controller.label, f, metric)) for f in FACTORS]
            ideal = curve(cells, family.key, controller.label, "latency", metric)
            ideal_rate = ideal[0][1] if ideal else None
            if not ideal_rate:  # nothing to lose: no level is a degradation
                level_texts = ["—"] * len(FACTORS)
            else:
                level_texts = [_level_text(f, v) for f, v in zip(FACTORS, levels, strict=True)]
            row = [family.key, controller.label, _fmt_rate(ideal_rate), *level_texts]
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def versus_mdc(
    cells: Mapping[str, Any], family: str, controller: str, metric: str = "success_rate", reference: str = "MDC"
) -> str:
    """A markdown table of ``controller`` against ``reference`` (MDC unless told) at every sweep point of
    ``family``, each point marked where ``controller`` is worse; empty when either has no cells there."""
    rows = []
    for point in conditions():
        ours = cells.get(f"{family}|{controller}|{point.key}")
        theirs = cells.get(f"{family}|{reference}|{point.key}")
        if ours is None or theirs is None or ours[metric] is None or theirs[metric] is None:
            continue
        verdict = "**worse**" if ours[metric] < theirs[metric] else "at least as good"
        rows.append(f"| {point.key} | {_fmt_rate(ours[metric])} | {_fmt_rate(theirs[metric])} | {verdict} |")
    if not rows:
        return ""
    return "\n".join([f"| point | {controller} | {reference} | |", "|---|---|---|---|", *rows])


def plot_family(cells: Mapping[str, Any], family: Family, controllers: Sequence[RobustController], path: Path) -> Path:
    """Headline rate (top) and median time to goal (bottom) against each factor, a line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = headline(family.key)
    fig, axes = plt.subplots(2, len(FACTORS), figsize=(4.2 * len(FACTORS), 6.4), sharex="col", squeeze=False)
    for column, factor in enumerate(FACTORS):
        scale = 100.0 if factor == "dropout" else 1.0
        for controller in controllers:
            if family.key not in controller.families:
                continue
            for row, name in enumerate((metric, "median_time_to_goal_s")):
                points = curve(cells, family.key, controller.label, factor, name)
                xs = [level * scale for level, _ in points]
                ys = [math.nan if v is None else (100 * v if row == 0 else v) for _, v in points]
                axes[row][column].plot(xs, ys, marker="o", label=controller.label)
        axes[0][column].set_ylim(-3, 103)
        axes[0][column].set_ylabel(("success without contact" if "contact" in metric else "success") + " (%)")
        axes[1][column].set_ylabel("median time to goal (s)")
        axes[1][column].set_xlabel(FACTOR_LABELS[factor])
        for row in range(2):
            axes[row][column].grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(f"{family.title}: {family.episodes} episodes per point")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_outputs(
    cells: Mapping[str, Any], families: Sequence[Family], controllers: Sequence[RobustController], out: Path,
    command: str,
) -> list[Path]:  # fmt: skip
    written = [plot_family(cells, f, controllers, out / f"robustness_{f.key}.png") for f in families]
    seconds = sum(float(c["seconds"]) for c in cells.values())
    text = (
        "# Robustness: latency, dropout and camera noise\n\n"
        f"Made by `{command}` ({len(cells)} cells, {seconds / 60:.0f} min of episode time). Each cell: the "
        f"first {max(f.episodes for f in families)} episodes of the family; headline rate: success on "
        "`random_reach` and `random_failure`, success without contact on `blocking_bars_verified`. A level "
        f"is the first at which the rate falls below {DEGRADED_SHARE:.0%} of the controller's ideal rate; "
        "'> x' means it never does up to the sweep's largest level x; '—' that the ideal rate is 0 already.\n\n"
        + table(cells, families, controllers)
        + "\n"
    )
    for controller in controllers:
        if not controller.observe_age:
            continue
        # Made for the real chain: is it at least as good as MDC everywhere, and the hand-coded law as good
        # as the best learned policy for it?
        references = ["MDC"] + (["ppo_shared_random_reach_dr"] if controller.policy == "mdc" else [])
        for reference in references:
            comparison = versus_mdc(cells, "random_reach", controller.label, reference=reference)
            if comparison:
                text += f"\n## {controller.label} against {reference} on random_reach, point by point\n\n{comparison}\n"
    (out / "robustness.md").write_text(text)
    return [*written, out / "robustness.md"]


# -- command line ------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m mdc_training.robustness",
        description="Sweep message latency, dropout and camera noise; evaluate MDC, the chain avoider, DLS and "
        "the shipped learned policies; write a JSON of every cell, one figure per family and a table.",
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--out", type=Path, required=True, help="output folder (created; a sweep there resumes)")
    parser.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per family and point")
    parser.add_argument("--backend", default="kinematic", choices=("kinematic", "pybullet"), help="physics")
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    parser.add_argument(
        "--controllers", nargs="+", default=None, metavar="LABEL", help="only these controllers (default: all)"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.jobs < 1:
        parser.error("--episodes and --jobs must be positive")
    controllers = default_controllers()
    if args.controllers:
        known = {c.label for c in controllers}
        unknown = [name for name in args.controllers if name not in known]
        if unknown:
            parser.error(f"--controllers: unknown {unknown[0]!r} (known: {', '.join(sorted(known))})")
        controllers = [c for c in controllers if c.label in args.controllers]
    args.out.mkdir(parents=True, exist_ok=True)
    families = default_families(args.episodes)
    cells = sweep(families, controllers, conditions(), args.backend, args.out, jobs=args.jobs)
    command = "python -m mdc_training.robustness " + " ".join(sys.argv[1:] if argv is None else argv)
    for path in write_outputs(cells, families, controllers, args.out, command.strip()):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

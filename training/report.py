"""The learned-vs-MDC comparison report: one command writes ``report.md``, ``report.json`` and the training curves.

    python -m mdc_training.report --out docs/comparison

Every row runs through ``mdc_baselines.evaluate.run_episode`` (what ``mdc-eval`` runs) and is
summarized by ``mdc_baselines.evaluate.aggregate`` and ``mdc_training.compare.paired_summary``, so
the numbers mean what they mean everywhere else. Episode ``k`` of a family uses reset seed
``seed + k`` for every controller: all controllers face the same episodes. Families:

* ``random_reach`` on held-out seeds from 2 000 000 (training evaluates on 1 000 000+);
* the four paper scenarios (deterministic start and goal: only the random policy varies by seed);
* ``blocking_bars``;
* link failure at random times: ``random_reach`` episodes in which one module, drawn per seed,
  fails at a time drawn uniformly in 0–5 s (``reset(options={"failures": …})``, see
  :class:`RandomFailureEnv`);
* zero-shot morphology: ``random_reach`` with 4, 8 and 12 modules, and with every module's
  length drawn in [0.07, 0.13] m per episode (the env is rebuilt for each episode's arm).

* the planner-verified obstacle sets (``blocking_bars_verified``, ``random_obstacles_verified``):
  the seeds of ``docs/obstacles/*_verified.json`` that :mod:`mdc_baselines.obstacle_benchmark`
  runs, at the scenario's default control period; MDC with the chain avoider and the
  centralized planner (the upper bound) run there too.

Seed groups: one configuration trained with several seeds (``models/<group>/seed_<s>.zip``
with ``group.json``, written by ``python -m mdc_training.ship --group``; every such folder of
``--models-dir`` is found, ``--group NAME=DIR_OR_GLOB`` adds others). Each seed is evaluated
on every family like a shipped model, in the env its card's ``env_kwargs`` ask for (e.g.
``{"neighbour_hops": 2}``), and :mod:`mdc_training.statistics` turns the seeds into IQMs with
95 % bootstrap intervals, performance profiles and probabilities of improvement over MDC;
two groups ``X`` and ``X_nomsg`` (or ``--ablation A B``) get a messages-ablation section.

    python -m mdc_training.report --out docs/comparison --jobs 2
    python -m mdc_training.report --out /tmp/r --episodes 2 --families random_reach blocking_bars_verified

``--jobs N`` runs the (family, controller) jobs in N processes; each job builds its own env
and policy and every episode depends on its seed only, so the numbers equal ``--jobs 1``'s.

The training curves come from the ``*_eval.csv`` copies of the runs' ``eval.csv`` kept in
``models/`` (``runs/`` is not committed).
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import math
import multiprocessing
import re
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mdc_baselines.evaluate import EpisodeResult, SB3Policy, aggregate, make_policy, run_episode
from mdc_baselines.mdc import MDCConfig
from mdc_baselines.obstacle_benchmark import VERIFIED_SETS, verified_seeds
from mdc_env.arm import SIMULATION_MODULE
from mdc_env.core import OBS_DIM
from mdc_env.env import ModularArmEnv
from mdc_training import statistics
from mdc_training.compare import paired_summary
from mdc_training.ship import GROUP_CARD

__all__ = [
    "FAILURE_WINDOW_S",
    "Controller",
    "Family",
    "LENGTH_RANGE_M",
    "ModelEnvMismatch",
    "RandomFailureEnv",
    "SeedGroup",
    "build_report",
    "default_families",
    "discover_groups",
    "load_group",
    "main",
    "parse_group_option",
    "plot_training_curves",
    "random_failure",
    "random_lengths",
    "run_family",
    "seed_statistics",
    "select_families",
]

#: Held-out seeds: training's periodic evaluation uses 1 000 000 + k, the report 2 000 000 + k.
HELD_OUT_SEED = 2_000_000
#: A random module fails at a time drawn uniformly in this window (s).
FAILURE_WINDOW_S = (0.0, 5.0)
#: Randomized morphology: each module's length drawn uniformly in this range (m), per episode.
LENGTH_RANGE_M = (0.07, 0.13)
#: Salts so the failure and length draws are streams of their own, independent of the episode sampler's.
_FAILURE_STREAM = 0xFA11
_LENGTH_STREAM = 0x1E46

DEFAULT_MODELS = ("models/ppo_shared_random_reach.zip", "models/ppo_shared_mixed_4_12.zip")
BASELINES = ("mdc", "dls", "random")
#: Suffix of a group trained without neighbour messages: ``X`` and ``X_nomsg`` form a messages ablation.
NO_MESSAGES_SUFFIX = "_nomsg"


# -- perturbed episodes ------------------------------------------------------------------------------
def random_failure(seed: int, num_modules: int) -> list[tuple[int, float]]:
    """The ``[(module_index, time_s)]`` failure of episode ``seed``: one module, a time in :data:`FAILURE_WINDOW_S`."""
    rng = np.random.default_rng([_FAILURE_STREAM, int(seed)])
    return [(int(rng.integers(num_modules)), float(rng.uniform(*FAILURE_WINDOW_S)))]


class RandomFailureEnv(ModularArmEnv):
    """A :class:`ModularArmEnv` whose every ``reset(seed)`` adds :func:`random_failure` of that seed.

    The failure depends on the seed only, so every controller meets the same failure in the
    same episode; explicit ``options["failures"]`` still win.
    """

    def reset(self, seed: int | None = None, options: Mapping[str, Any] | None = None):
        merged = dict(options or {})
        if seed is not None and merged.get("failures") is None:
            merged["failures"] = random_failure(seed, self.arm.num_modules)
        return super().reset(seed=seed, options=merged)


def random_lengths(seed: int, num_modules: int = 6) -> dict[str, Any]:
    """Env overrides of episode ``seed``: ``num_modules`` simulation modules, lengths in :data:`LENGTH_RANGE_M` (m)."""
    rng = np.random.default_rng([_LENGTH_STREAM, int(seed)])
    lengths = rng.uniform(*LENGTH_RANGE_M, size=num_modules)
    return {"modules": tuple(SIMULATION_MODULE.with_changes(length=float(v)) for v in lengths)}


# -- families ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Family:
    """One block of the report: a scenario, its seeds, and how the env of an episode is built.

    ``per_seed`` (if given) maps an episode seed to extra env overrides (the env is rebuilt
    whenever they change); ``env_class`` lets a family perturb ``reset`` (:class:`RandomFailureEnv`).
    ``seed_list`` (if given) names the episodes' seeds instead of ``seed, seed + 1, …`` (the first
    ``episodes`` of them); ``obstacle_benchmark`` families also run MDC's chain avoider and the
    planner; ``obstacles`` makes success without contact the family's headline metric.
    """

    key: str
    title: str
    scenario: str
    episodes: int
    seed: int = HELD_OUT_SEED
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    per_seed: Callable[[int], dict[str, Any]] | None = None
    env_class: type[ModularArmEnv] = ModularArmEnv
    zero_shot: bool = False
    seed_list: tuple[int, ...] = ()
    obstacle_benchmark: bool = False
    obstacles: bool = False

    @property
    def seeds(self) -> Sequence[int]:
        if self.seed_list:
            return self.seed_list[: self.episodes]
        return range(self.seed, self.seed + self.episodes)

    @property
    def headline(self) -> str:
        """The :data:`mdc_training.statistics.METRICS` entry a verdict on this family is about."""
        return "success_without_contact" if self.obstacles else "success"


def verified_family(scenario: str) -> Family:
    """The planner-verified episodes of ``scenario`` (:data:`mdc_baselines.obstacle_benchmark.VERIFIED_SETS`)."""
    seeds = tuple(verified_seeds(scenario))
    return Family(
        f"{scenario}_verified",
        f"{scenario} (planner-verified seeds)",
        scenario,
        len(seeds),
        seed=seeds[0],
        seed_list=seeds,
        obstacle_benchmark=True,
        obstacles=True,
    )


def default_families(episodes: int | None = None) -> list[Family]:
    """The report's families; ``episodes`` (if given) replaces every family's episode count."""
    families = [Family("random_reach", "random_reach (held-out seeds)", "random_reach", 100)]
    for name in ("paper_reach", "paper_long_third_link", "paper_link_failure", "paper_two_bars"):
        # Deterministic start and goal: 10 seeds only tell the random policy's spread.
        families.append(Family(name, f"{name} (paper)", name, 10, obstacles=name == "paper_two_bars"))
    families.append(Family("blocking_bars", "blocking_bars", "blocking_bars", 100, obstacles=True))
    families.append(
        Family(
            "random_failure",
            "random_reach, one random module fails at 0-5 s",
            "random_reach",
            100,
            env_class=RandomFailureEnv,
        )
    )
    for n in (4, 8, 12):
        families.append(
            Family(
                f"modules_{n}",
                f"random_reach, {n} modules",
                "random_reach",
                50,
                env_kwargs={"num_modules": n},
                zero_shot=True,
            )
        )
    families.append(
        Family(
            "random_lengths",
            "random_reach, module lengths in [70, 130] mm per episode",
            "random_reach",
            50,
            per_seed=random_lengths,
            zero_shot=True,
        )
    )
    families += [verified_family(scenario) for scenario in VERIFIED_SETS]
    if episodes is not None:
        families = [replace(f, episodes=min(episodes, len(f.seed_list)) if f.seed_list else episodes) for f in families]
    return families


def select_families(families: Sequence[Family], keys: Iterable[str] | None) -> list[Family]:
    """The ``families`` named by ``keys`` (all for ``None``), in the report's order; ``ValueError`` for an unknown key."""
    if keys is None:
        return list(families)
    wanted = list(dict.fromkeys(keys))
    known = [f.key for f in families]
    unknown = [k for k in wanted if k not in known]
    if unknown:
        raise ValueError(f"--families: unknown family {unknown[0]!r} (known: {', '.join(known)})")
    if not wanted:
        raise ValueError("--families: name at least one family")
    return [f for f in families if f.key in wanted]


class ModelEnvMismatch(ValueError):
    """A saved model's observation does not fit the env its card's ``env_kwargs`` build."""


def _fit_policy(policy: Any, env: ModularArmEnv, label: str, env_kwargs: Mapping[str, Any]) -> None:
    """Run a saved model as its observation size says, or say plainly that the env does not fit it.

    ``SB3Policy`` runs a model decentralized only for the 18-entry module observation (22 with
    the error features it adds itself); a model trained with more (neighbour messages) observes
    what the env's ``observation_space(agent)`` gives when built with its card's ``env_kwargs``.
    """
    if not isinstance(policy, SB3Policy):
        return
    model_shape = tuple(policy.model.observation_space.shape)
    module_shape = tuple(env.observation_space(env.possible_agents[0]).shape)
    if model_shape == module_shape:
        policy.decentralized = True
        return
    if policy.decentralized and module_shape == (OBS_DIM,):
        return
    if not policy.decentralized and model_shape == tuple(env.state_space.shape):
        return
    raise ModelEnvMismatch(
        f"{label} observes {model_shape[0]} entries but the env built with env_kwargs {dict(env_kwargs)} gives "
        f"{module_shape[0]} per module: its card's env_kwargs must name what it was trained with"
    )


def run_family(
    policy: Any,
    family: Family,
    backend: str,
    label: str | None = None,
    env_kwargs: Mapping[str, Any] | None = None,
) -> list[EpisodeResult]:
    """Run ``policy`` on every seed of ``family`` with ``mdc_baselines.evaluate.run_episode``.

    ``env_kwargs`` are the env arguments the policy needs (its card's), added to the family's.
    """
    needed = dict(env_kwargs or {})
    name = label or getattr(policy, "name", type(policy).__name__)
    clash = sorted(set(needed) & {*family.env_kwargs, "backend"})
    if clash:
        raise ValueError(f"{name}: env_kwargs {clash[0]!r} is set by family {family.key} or the report")
    results: list[EpisodeResult] = []
    env: ModularArmEnv | None = None
    built_for: dict[str, Any] | None = None
    try:
        for seed in family.seeds:
            kwargs = {
                **family.env_kwargs,
                **needed,
                "backend": backend,
                **(family.per_seed(seed) if family.per_seed else {}),
            }
            if env is None or kwargs != built_for:
                # A new morphology needs a new env (and a new physics world).
                if env is not None:
                    env.close()
                env, built_for = family.env_class(family.scenario, **kwargs), kwargs
                _fit_policy(policy, env, name, needed)
            results.append(run_episode(env, policy, seed, label=label))
    finally:
        if env is not None:
            env.close()
    return results


# -- controllers and seed groups ---------------------------------------------------------------------
@dataclass(frozen=True)
class Controller:
    """One row of the report: a label, a ``make_policy`` name (or model path), an MDC config, the env kwargs it needs.

    ``group`` names the seed group of a training seed's model; ``obstacle_benchmark_only``
    rows (the chain avoider, the planner) run on the planner-verified families only.
    """

    label: str
    policy: str
    mdc: MDCConfig | None = None
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    group: str | None = None
    obstacle_benchmark_only: bool = False

    def runs_on(self, family: Family) -> bool:
        return family.obstacle_benchmark or not self.obstacle_benchmark_only


MDC = Controller("MDC", "mdc")
MDC_CHAIN = Controller("MDC chain", "mdc", MDCConfig(avoidance="chain"), obstacle_benchmark_only=True)
#: The delay-aware law (``--delay-aware``): MDC bitwise on the ideal link, for families with latency. It reads
#: the ages of its information, so it observes them.
MDC_DELAY_AWARE = Controller("MDC delay-aware", "mdc", MDCConfig(delay_aware=True), {"comms": {"observe_age": True}})
PLANNER = Controller("planner", "planner", obstacle_benchmark_only=True)
DLS = Controller("DLS", "dls")
RANDOM = Controller("random", "random")


@dataclass(frozen=True)
class SeedGroup:
    """Models of one configuration trained with different seeds: ``runs[k]`` labels ``models[k]``."""

    name: str
    models: tuple[str, ...]
    runs: tuple[str, ...]
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    source: str = ""

    def controllers(self) -> list[Controller]:
        return [
            Controller(f"{self.name}/{run}", model, env_kwargs=dict(self.env_kwargs), group=self.name)
            for run, model in zip(self.runs, self.models, strict=True)
        ]

    @property
    def labels(self) -> list[str]:
        return [c.label for c in self.controllers()]


def _read_card(path: Path) -> dict[str, Any]:
    """A JSON card (``{}`` if there is none); ``ValueError`` for one that is not a JSON object."""
    if not path.is_file():
        return {}
    try:
        card = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise ValueError(f"{path} is not JSON ({err.msg})") from err
    if not isinstance(card, dict):
        raise ValueError(f"{path} must hold a JSON object")
    return card


def _card_env_kwargs(card: Mapping[str, Any], where: Path) -> dict[str, Any]:
    env_kwargs = card.get("env_kwargs", {})
    if not isinstance(env_kwargs, dict) or not all(isinstance(k, str) for k in env_kwargs):
        raise ValueError(f"{where}: env_kwargs must be an object of env arguments, got {env_kwargs!r}")
    return env_kwargs


def model_env_kwargs(model: str | Path) -> dict[str, Any]:
    """The ``env_kwargs`` in a model's card (``<model>.json`` beside it), ``{}`` without a card or the field."""
    card_path = Path(model).with_suffix(".json")
    return _card_env_kwargs(_read_card(card_path), card_path)


def _natural_key(path: Path) -> tuple:
    """``seed_2`` before ``seed_10``."""
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", str(path)))


def _group_members(name: str, spec: str) -> tuple[list[Path], dict[str, Any]]:
    """The model files of ``spec`` (a folder, with or without ``group.json``, or a glob) and its group card."""
    folder = Path(spec)
    if folder.is_dir():
        card = _read_card(folder / GROUP_CARD)
        if card:
            models = [folder / str(entry["model"]) for entry in card.get("models", [])]
            missing = [m for m in models if not m.is_file()]
            if missing:
                raise ValueError(f"group {name}: {folder / GROUP_CARD} lists {missing[0].name}, which is missing")
        else:
            models = sorted(folder.glob("*.zip"), key=_natural_key)
        if not models:
            raise ValueError(f"group {name}: {folder} holds no model (.zip)")
        return models, card
    models = sorted((Path(p) for p in glob.glob(spec) if p.endswith(".zip")), key=_natural_key)
    if not models:
        raise ValueError(f"group {name}: {spec!r} matches no model (.zip)")
    return models, {}


def _run_labels(name: str, models: Sequence[Path]) -> list[str]:
    """``seed_<s>`` from each model's card, else the file's stem, else its folder's name."""
    labels = []
    for model in models:
        seed = _read_card(model.with_suffix(".json")).get("seed")
        labels.append(f"seed_{seed}" if isinstance(seed, int) and not isinstance(seed, bool) else model.stem)
    if len(set(labels)) < len(labels):
        labels = [m.parent.name for m in models]
    if len(set(labels)) < len(labels):
        raise ValueError(f"group {name}: its models cannot be told apart ({', '.join(map(str, models))})")
    return labels


def load_group(name: str, spec: str | Path) -> SeedGroup:
    """The seed group ``name`` of ``spec``: a folder (its ``group.json`` or every ``*.zip``) or a glob of models.

    Its ``env_kwargs`` come from ``group.json``, else from the models' own cards, which must agree.
    """
    if not name or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise ValueError(f"group name must be letters, digits, '_', '.' or '-', got {name!r}")
    models, card = _group_members(name, str(spec))
    if card:
        env_kwargs = _card_env_kwargs(card, Path(spec) / GROUP_CARD)
    else:
        per_model = [model_env_kwargs(m) for m in models]
        if any(kw != per_model[0] for kw in per_model):
            raise ValueError(f"group {name}: its models' cards name different env_kwargs: {per_model}")
        env_kwargs = per_model[0]
    return SeedGroup(name, tuple(str(m) for m in models), tuple(_run_labels(name, models)), env_kwargs, str(spec))


def discover_groups(models_dir: Path) -> list[SeedGroup]:
    """Every subfolder of ``models_dir`` with a ``group.json``, as a group named after the folder."""
    if not models_dir.is_dir():
        return []
    folders = sorted(p for p in models_dir.iterdir() if (p / GROUP_CARD).is_file())
    return [load_group(folder.name, folder) for folder in folders]


def parse_group_option(text: str) -> SeedGroup:
    """``--group NAME=DIR_OR_GLOB`` → :class:`SeedGroup`; ``ValueError`` saying what is wrong."""
    name, sep, spec = text.partition("=")
    if not sep or not name.strip() or not spec.strip():
        raise ValueError(f"--group expects NAME=DIR_OR_GLOB, got {text!r}")
    return load_group(name.strip(), spec.strip())


def _controllers(
    models: Sequence[str], groups: Sequence[SeedGroup], extra: Sequence[Controller] = ()
) -> list[Controller]:
    """Every controller, MDC first (the reference of every row), the chain and the planner next, then
    ``extra`` (e.g. :data:`MDC_DELAY_AWARE`), groups last."""
    shipped = [Controller(Path(m).stem, m, env_kwargs=model_env_kwargs(m)) for m in models]
    runs = [c for group in groups for c in group.controllers()]
    controllers = [MDC, MDC_CHAIN, PLANNER, *extra, *shipped, DLS, RANDOM, *runs]
    labels = [c.label for c in controllers]
    repeated = sorted({label for label in labels if labels.count(label) > 1})
    if repeated:
        raise ValueError(f"two controllers are labelled {repeated[0]!r}")
    return controllers


# -- jobs --------------------------------------------------------------------------------------------
def _run_job(family: Family, controller: Controller, backend: str) -> tuple[list[EpisodeResult], float]:
    """One controller on one family, with a policy and env of its own (the same in any process)."""
    started = time.perf_counter()
    policy = make_policy(controller.policy, controller.mdc)
    results = run_family(policy, family, backend, label=controller.label, env_kwargs=controller.env_kwargs)
    return results, time.perf_counter() - started


def _job_cost(family: Family, controller: Controller) -> float:
    """A rough relative cost, so the pool starts the longest jobs first (random and the planner run full episodes)."""
    slow = controller.policy in ("random", "planner") or family.obstacles
    return len(family.seeds) * (3.0 if slow else 1.0)


def _run_jobs(
    families: Sequence[Family],
    controllers: Sequence[Controller],
    backend: str,
    pool: ProcessPoolExecutor | None,
    log: Callable[[str], None],
) -> dict[str, dict[str, list[EpisodeResult]]]:
    """``results[family][label]`` of every controller on every family it runs on."""
    jobs = [(f, c) for f in families for c in controllers if c.runs_on(f)]
    results: dict[str, dict[str, list[EpisodeResult]]] = {f.key: {} for f in families}
    seconds = {f.key: 0.0 for f in families}

    def done(family: Family, controller: Controller, outcome: tuple[list[EpisodeResult], float]) -> None:
        results[family.key][controller.label], spent = outcome
        seconds[family.key] += spent
        count = sum(c.runs_on(family) for c in controllers)
        if len(results[family.key]) == count:
            log(f"{family.key}: {len(family.seeds)} episodes x {count} controllers in {seconds[family.key]:.1f} s")

    if pool is None:
        for family, controller in jobs:
            done(family, controller, _run_job(family, controller, backend))
    else:
        futures: list[tuple[Family, Controller, Future]] = [
            (f, c, pool.submit(_run_job, f, c, backend)) for f, c in sorted(jobs, key=lambda j: -_job_cost(*j))
        ]
        for family, controller, future in futures:
            done(family, controller, future.result())
    return {key: {c.label: rows[c.label] for c in controllers if c.label in rows} for key, rows in results.items()}


# -- summaries ---------------------------------------------------------------------------------------
def summarize_row(ours: Sequence[EpisodeResult], mdc: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Success, median time to goal (s), final distance (mm), contacts, and the paired count vs MDC."""
    paired = paired_summary(ours, mdc)
    summary = aggregate(ours)
    return {
        "episodes": paired["episodes"],
        "seeds": [ours[0].seed, ours[-1].seed],
        "success_rate": paired["success_rate"],
        "median_time_to_goal_s": paired["median_time_to_goal_s"],
        "median_final_distance_mm": float(np.median([r.final_distance_mm for r in ours])),
        "mean_final_distance_mm": paired["mean_final_distance_mm"],
        "mean_contacts": paired["mean_contacts"],
        "collision_episode_rate": summary["collision_episode_rate"],
        "episodes_faster_than_mdc": paired["episodes_faster_than_other"],
        "success_without_contact_rate": summary["success_without_contact_rate"],
        "mean_contact_time_s": summary["contact_time_s_mean"],
        "mean_contact_events": summary["contact_events_mean"],
    }


def _num(value: float | None, digits: int) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _markdown_row(label: str, s: Mapping[str, Any], is_mdc: bool) -> str:
    return (
        f"| {label} | {s['episodes']} ({s['seeds'][0]}..{s['seeds'][1]}) | {100 * s['success_rate']:.0f} % | "
        f"{_num(s['median_time_to_goal_s'], 2)} | {_num(s['median_final_distance_mm'], 1)} | "
        f"{_num(s['mean_contacts'], 2)} | {100 * s['collision_episode_rate']:.0f} % | "
        f"{'—' if is_mdc else s['episodes_faster_than_mdc']} |"
    )


TABLE_HEADER = (
    "| controller | episodes (seeds) | success | median time to goal (s) | median final distance (mm) | "
    "contacts / episode | episodes with contact | reached sooner than MDC |\n|---|---|---|---|---|---|---|---|"
)
OBSTACLE_TABLE_HEADER = (
    "| controller | episodes | success | success w/o contact | episodes with contact | contact time / episode (s) "
    "| median time to goal (s) | reached sooner than MDC |\n|---|---|---|---|---|---|---|---|"
)


def _obstacle_row(label: str, s: Mapping[str, Any], is_mdc: bool) -> str:
    return (
        f"| {label} | {s['episodes']} | {100 * s['success_rate']:.0f} % | "
        f"{100 * s['success_without_contact_rate']:.0f} % | {100 * s['collision_episode_rate']:.0f} % | "
        f"{_num(s['mean_contact_time_s'], 2)} | {_num(s['median_time_to_goal_s'], 2)} | "
        f"{'—' if is_mdc else s['episodes_faster_than_mdc']} |"
    )


def verdict(label: str, ours: Mapping[str, Any], mdc: Mapping[str, Any]) -> str:
    """One plain sentence: does ``label`` beat MDC here on success, on median time, on contacts?"""
    parts = []
    s, m = ours["success_rate"], mdc["success_rate"]
    parts.append(
        f"success {100 * s:.0f} % vs MDC {100 * m:.0f} % ({'better' if s > m else 'equal' if s == m else 'WORSE'})"
    )
    t, mt = ours["median_time_to_goal_s"], mdc["median_time_to_goal_s"]
    if t is not None and mt is not None:
        parts.append(
            f"median time {t:.2f} s vs {mt:.2f} s ({'faster' if t < mt else 'equal' if t == mt else 'SLOWER'})"
        )
    c, mc = ours["mean_contacts"], mdc["mean_contacts"]
    if c > 0 or mc > 0:
        parts.append(f"contacts/episode {c:.2f} vs {mc:.2f} ({'fewer' if c < mc else 'equal' if c == mc else 'MORE'})")
    return f"**{label} {'beats' if beats_mdc(ours, mdc) else 'does not beat'} MDC**: " + "; ".join(parts) + "."


def beats_mdc(ours: Mapping[str, Any], mdc: Mapping[str, Any]) -> bool:
    """No worse than MDC on success, median time and contacts, and strictly better on success or time."""
    s, m = ours["success_rate"], mdc["success_rate"]
    t, mt = ours["median_time_to_goal_s"], mdc["median_time_to_goal_s"]
    time_known = t is not None and mt is not None
    no_worse = s >= m and (not time_known or t <= mt) and ours["mean_contacts"] <= mdc["mean_contacts"]
    return no_worse and (s > m or (time_known and t < mt))


# -- training curves -----------------------------------------------------------------------------------
def read_eval_csv(path: Path) -> dict[str, np.ndarray]:
    """A run's ``eval.csv`` (written by ``mdc-train``) as columns of floats (empty cells → NaN)."""
    with path.open() as handle:
        rows = list(csv.DictReader(handle))
    return {key: np.array([float(r[key]) if r[key] not in ("", "None") else math.nan for r in rows]) for key in rows[0]}


def plot_training_curves(curves: Mapping[str, Path], out: Path) -> Path:
    """Success rate and median time to goal (s) vs module-samples, learned (solid) vs MDC (dashed), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, (label, path) in enumerate(curves.items()):
        data = read_eval_csv(path)
        x = data["timesteps"] / 1e6
        color = f"C{k}"
        ax_s.plot(x, 100 * data["success_rate"], "-o", color=color, label=label)
        ax_s.plot(x, 100 * data["mdc_success_rate"], "--", color=color, alpha=0.6, label=f"MDC (same seeds as {label})")
        ax_t.plot(x, data["median_time_to_goal"], "-o", color=color, label=label)
        ax_t.plot(x, data["mdc_median_time_to_goal"], "--", color=color, alpha=0.6, label="MDC")
    ax_s.set(xlabel="module-samples (millions)", ylabel="eval success rate (%)", title="success (training eval)")
    ax_t.set(xlabel="module-samples (millions)", ylabel="median time to goal (s)", title="time to goal (training eval)")
    ax_s.legend(fontsize=7)
    for ax in (ax_s, ax_t):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# -- statistics over training seeds ------------------------------------------------------------------
METRIC_TITLES = {"success": "success", "success_without_contact": "success without contact"}
#: Deterministic references in the statistics (one run each), where they ran.
REFERENCES = ("MDC", "MDC chain", "planner", "DLS")


def _columns(matrix: np.ndarray, tasks_of: Sequence[str], tasks: Sequence[str]) -> np.ndarray:
    return matrix[:, [list(tasks_of).index(t) for t in tasks]]


def _estimate(requests: Mapping[Any, tuple[Callable, tuple]], pool: ProcessPoolExecutor | None) -> dict[Any, Any]:
    """Every ``key: (function, args)`` request evaluated, in ``pool`` if given (each seeds its own bootstrap)."""
    if pool is None:
        return {key: function(*args) for key, (function, args) in requests.items()}
    futures = {key: pool.submit(function, *args) for key, (function, args) in requests.items()}
    return {key: future.result() for key, future in futures.items()}


@dataclass(frozen=True)
class _Scores:
    """The score matrices of every controller in the statistics, and which families each covers."""

    task_sets: dict[str, list[str]]  # "all", and "obstacle_benchmark" when a verified family ran
    runs: dict[str, list[str]]  # controller → row labels (a group's seeds, or the reference itself)
    tasks_of: dict[str, list[str]]  # controller → the families it ran on, in the report's order
    matrices: dict[str, dict[str, np.ndarray]]  # metric → controller → (runs, len(tasks_of)) rates

    def members(self, key: str) -> list[str]:
        """Controllers that ran on every family of task set ``key``."""
        return [name for name in self.runs if set(self.task_sets[key]) <= set(self.tasks_of[name])]

    def matrix(self, metric: str, name: str, key: str) -> np.ndarray:
        """``name``'s scores on the families of task set ``key`` (columns in the set's order)."""
        return _columns(self.matrices[metric][name], self.tasks_of[name], self.task_sets[key])


def _seed_scores(
    results: Mapping[str, Mapping[str, Sequence[EpisodeResult]]],
    families: Sequence[Family],
    groups: Sequence[SeedGroup],
) -> _Scores:
    task_sets = {"all": [f.key for f in families]}
    verified = [f.key for f in families if f.obstacle_benchmark]
    if verified:
        task_sets["obstacle_benchmark"] = verified
    runs = {g.name: g.labels for g in groups}
    runs.update({ref: [ref] for ref in REFERENCES if any(ref in results[key] for key in task_sets["all"])})
    tasks_of = {
        name: [key for key in task_sets["all"] if all(label in results[key] for label in labels)]
        for name, labels in runs.items()
    }
    matrices = {
        metric: {
            name: statistics.score_matrix(
                [{t: results[t][label] for t in tasks_of[name]} for label in labels], tasks_of[name], metric
            )
            for name, labels in runs.items()
        }
        for metric in statistics.METRICS
    }
    return _Scores(task_sets, runs, tasks_of, matrices)


def _requests(
    scores: _Scores, comparisons: Sequence[tuple[str, str, str]], reps: int, seed: int
) -> dict[tuple, tuple[Callable, tuple]]:
    """Every bootstrap estimate of the statistics, as ``key: (mdc_training.statistics function, arguments)``."""
    requests: dict[tuple, tuple[Callable, tuple]] = {}
    for metric in statistics.METRICS:
        for key in scores.task_sets:
            for name in scores.members(key):
                for kind in ("iqm", "mean"):
                    args = ({name: scores.matrix(metric, name, key)}, kind, reps, seed)
                    requests[("aggregate", key, metric, name, kind)] = (statistics.aggregate_intervals, args)
        for name in scores.runs:
            args = ({name: scores.matrices[metric][name]}, reps, seed)
            requests[("per_family", metric, name)] = (statistics.per_task_intervals, args)
        profile_scores = {name: scores.matrix(metric, name, "all") for name in scores.members("all")}
        requests[("profiles", metric)] = (
            statistics.performance_profiles,
            (profile_scores, statistics.PROFILE_TAUS, reps, seed),
        )
        for x, y, key in comparisons:
            args = (scores.matrix(metric, x, key), scores.matrix(metric, y, key), reps, seed)
            requests[("improvement", metric, x, y, key)] = (statistics.improvement_probability, args)
    return requests


def _versus_mdc(
    per_family: Mapping[str, Mapping[str, Mapping[str, statistics.Interval]]],
    families: Sequence[Family],
    groups: Sequence[SeedGroup],
) -> list[dict[str, Any]]:
    """Per group and family: its IQM interval on the family's headline metric against MDC's, and the outcome.

    On the planner-verified families a second entry compares it with the best MDC variant there,
    the chain avoider (``reference`` names what ``mdc`` holds).
    """
    versus = []
    for group in groups:
        for family in families:
            ours = per_family[family.headline][group.name][family.key]
            for reference in ("MDC", "MDC chain"):
                theirs = per_family[family.headline].get(reference, {}).get(family.key)
                if theirs is None:
                    continue
                outcome = "beats" if ours.above(theirs) else "worse" if ours.below(theirs) else "overlaps"
                versus.append(
                    {
                        "group": group.name,
                        "family": family.key,
                        "metric": family.headline,
                        "reference": reference,
                        "group_iqm": ours,
                        "mdc": theirs,
                        "outcome": outcome,
                    }
                )
    return versus


def seed_statistics(
    results: Mapping[str, Mapping[str, Sequence[EpisodeResult]]],
    families: Sequence[Family],
    groups: Sequence[SeedGroup],
    pairs: Sequence[tuple[str, str]] = (),
    pool: ProcessPoolExecutor | None = None,
    reps: int = statistics.DEFAULT_REPS,
    seed: int = statistics.DEFAULT_SEED,
) -> dict[str, Any]:
    """Score matrices (runs = training seeds, tasks = families) of the groups and references, and their estimates.

    Per metric of :data:`mdc_training.statistics.METRICS`: IQM and mean over all families (groups,
    MDC, DLS) and over the planner-verified ones (also the chain and the planner), IQM per
    family, performance profiles, P(group > MDC) (and > MDC chain on the verified families),
    P(with > without) of every ablation pair, and each group's verdict against MDC per family.
    """
    scores = _seed_scores(results, families, groups)
    comparisons = [(g.name, "MDC", "all") for g in groups]
    if "obstacle_benchmark" in scores.task_sets and "MDC chain" in scores.runs:
        comparisons += [(g.name, "MDC chain", "obstacle_benchmark") for g in groups]
    comparisons += [(a, b, "all") for a, b in pairs]
    estimates = _estimate(_requests(scores, comparisons, reps, seed), pool)
    metrics = list(statistics.METRICS)
    per_family = {
        metric: {
            name: dict(zip(scores.tasks_of[name], estimates[("per_family", metric, name)][name], strict=True))
            for name in scores.runs
        }
        for metric in metrics
    }
    aggregates = {
        key: {
            metric: {
                name: {kind: estimates[("aggregate", key, metric, name, kind)][name] for kind in ("iqm", "mean")}
                for name in scores.members(key)
            }
            for metric in metrics
        }
        for key in scores.task_sets
    }
    profiles = {}
    for metric in metrics:
        curves, bounds = estimates[("profiles", metric)]
        profiles[metric] = {"taus": statistics.PROFILE_TAUS, "profiles": curves, "bounds": bounds}
    improvement = [
        {
            "x": x,
            "y": y,
            "task_set": key,
            "metric": metric,
            "probability": estimates[("improvement", metric, x, y, key)],
        }
        for x, y, key in comparisons
        for metric in metrics
    ]
    return {
        "metrics": metrics,
        "reps": reps,
        "seed": seed,
        "confidence": statistics.CONFIDENCE,
        "task_sets": scores.task_sets,
        "members": {key: scores.members(key) for key in scores.task_sets},
        "runs": scores.runs,
        "tasks_of": scores.tasks_of,
        "scores": {m: {name: s.tolist() for name, s in by_name.items()} for m, by_name in scores.matrices.items()},
        "aggregates": aggregates,
        "per_family": per_family,
        "profiles": profiles,
        "improvement": improvement,
        "versus_mdc": _versus_mdc(per_family, families, groups),
        "ablation": [{"with": a, "without": b} for a, b in pairs],
    }


def _json_statistics(value: Any) -> Any:
    """``seed_statistics``'s result as plain JSON (intervals as ``{point, low, high}``, profiles as lists)."""
    if isinstance(value, statistics.Interval):
        return value.as_dict()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): _json_statistics(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_statistics(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _versus_sentence(
    name: str, title: str, metric: str, ours: statistics.Interval, theirs: statistics.Interval, other: str = "MDC"
) -> str:
    """One sentence: does ``name`` beat ``other`` on this family, with intervals that do not overlap, or how far short?"""
    what = f"{METRIC_TITLES[metric]} IQM {ours.text()} against {other}'s {theirs.text()}"
    if ours.above(theirs):
        return f"**{name} beats {other}** on {title}: {what}; the intervals do not overlap."
    if ours.below(theirs):
        return (
            f"**{name} is worse than {other}** on {title}: {what}; its interval ends {theirs.low - ours.high:.2f} "
            f"below {other}'s."
        )
    if ours.low == ours.high == theirs.low == theirs.high:
        return f"**{name} ties {other}** on {title}: {what}."
    return (
        f"**{name} does not beat {other}** on {title}: {what}; the intervals overlap (IQM {ours.point - theirs.point:+.2f}; "
        f"its lower end is {theirs.high - ours.low:.2f} short of {other}'s upper end)."
    )


def _aggregate_table(stats: Mapping[str, Any], key: str) -> list[str]:
    metrics = stats["metrics"]
    head = (
        "| controller | runs | "
        + " | ".join(f"IQM {METRIC_TITLES[m]} | mean {METRIC_TITLES[m]}" for m in metrics)
        + " |"
    )
    lines = [head, "|" + "---|" * (2 + 2 * len(metrics))]
    for name in stats["members"][key]:
        cells = []
        for metric in metrics:
            entry = stats["aggregates"][key][metric][name]
            cells += [entry["iqm"].text(), entry["mean"].text()]
        lines.append(f"| {name} | {len(stats['runs'][name])} | " + " | ".join(cells) + " |")
    return lines


def _per_family_table(
    stats: Mapping[str, Any], metric: str, names: Sequence[str], titles: Mapping[str, str]
) -> list[str]:
    lines = ["| family | " + " | ".join(names) + " |", "|" + "---|" * (1 + len(names))]
    for key in stats["task_sets"]["all"]:
        cells = [
            stats["per_family"][metric][n][key].text() if key in stats["per_family"][metric][n] else "—" for n in names
        ]
        lines.append(f"| {titles[key]} | " + " | ".join(cells) + " |")
    return lines


def _seeds_table(group: SeedGroup, stats: Mapping[str, Any], titles: Mapping[str, str]) -> list[str]:
    """Every seed's success / success without contact (%) on every family."""
    lines = ["| family | " + " | ".join(group.runs) + " |", "|" + "---|" * (1 + len(group.runs))]
    success = stats["scores"]["success"][group.name]
    clean = stats["scores"]["success_without_contact"][group.name]
    for k, key in enumerate(stats["tasks_of"][group.name]):
        cells = [f"{100 * success[r][k]:.0f} / {100 * clean[r][k]:.0f}" for r in range(len(group.runs))]
        lines.append(f"| {titles[key]} | " + " | ".join(cells) + " |")
    return lines


def _statistics_markdown(
    stats: Mapping[str, Any], families: Sequence[Family], groups: Sequence[SeedGroup], png: Path | None
) -> list[str]:
    titles = {f.key: f.title for f in families}
    names = [g.name for g in groups]
    references = [r for r in REFERENCES if r in stats["runs"]]
    lines = [
        "## Over training seeds",
        "",
        "How to read this: [docs/training.md, *How to read the statistics*](../training.md#how-to-read-the-statistics). "
        "A run is one training seed of a group (MDC, DLS, the chain avoider and the planner are deterministic: one run, "
        "no interval); a task is one family; a run's score on a task is its success rate (or its success rate without "
        "contact) over the family's episodes. IQM: mean of the middle 50 % of the runs × families scores. Intervals: "
        f"{100 * stats['confidence']:.0f} % percentile bootstrap over runs, stratified by family "
        f"(`mdc_training.statistics`, rliable; {stats['reps']} resamples, NumPy seed {stats['seed']}). Intervals that do "
        "not overlap are the only difference worth a claim here.",
        "",
    ]
    for key, tasks in stats["task_sets"].items():
        if key == "all":
            lines += [f"### Aggregate over the {len(tasks)} families", ""]
        else:
            lines += [f"### Aggregate over the planner-verified families ({', '.join(tasks)})", ""]
        lines += _aggregate_table(stats, key) + [""]
    lines += ["### Per family: IQM over seeds (95 % CI)", ""]
    for metric in stats["metrics"]:
        lines += (
            [f"**{METRIC_TITLES[metric]}**", ""] + _per_family_table(stats, metric, names + references, titles) + [""]
        )
    lines += [
        "### Probability of improvement",
        "",
        "P(X > Y): the chance that a run of X scores above a run of Y on a family (ties count one half), averaged over "
        "the families; 0.5 is no difference.",
        "",
        "| X | Y | families | " + " | ".join(f"P(X > Y), {METRIC_TITLES[m]}" for m in stats["metrics"]) + " |",
        "|" + "---|" * (3 + len(stats["metrics"])),
    ]
    seen: dict[tuple[str, str, str], list[str]] = {}
    for entry in stats["improvement"]:
        seen.setdefault((entry["x"], entry["y"], entry["task_set"]), []).append(entry["probability"].text())
    for (x, y, key), cells in seen.items():
        where = "all" if key == "all" else "planner-verified"
        lines.append(f"| {x} | {y} | {where} | " + " | ".join(cells) + " |")
    lines.append("")
    if png is not None:
        lines += [
            "### Performance profiles",
            "",
            f"![performance profiles]({png.name})",
            "",
            "Share of runs × families whose rate exceeds τ, over all families, with 95 % bands: a curve above another "
            "everywhere dominates it.",
            "",
        ]
    lines += ["### Against MDC (and the chain avoider on the planner-verified families), family by family", ""]
    for entry in stats["versus_mdc"]:
        other = entry.get("reference", "MDC")
        sentence = _versus_sentence(
            entry["group"], titles[entry["family"]], entry["metric"], entry["group_iqm"], entry["mdc"], other
        )
        lines.append("- " + sentence)
    lines.append("")
    for group in groups:
        lines += [f"### Seeds of `{group.name}`: success / success without contact (%)", ""]
        lines += _seeds_table(group, stats, titles) + [""]
    for pair in stats["ablation"]:
        lines += _ablation_markdown(stats, pair["with"], pair["without"], families)
    return lines


def _ablation_markdown(stats: Mapping[str, Any], with_: str, without: str, families: Sequence[Family]) -> list[str]:
    """The messages ablation: ``with_`` against ``without`` on every family."""
    lines = [
        f"## Messages ablation: `{with_}` vs `{without}`",
        "",
        "The same configuration with and without neighbour messages. P(with > without) over all families; IQM and "
        "mean with 95 % intervals over seeds.",
        "",
        "| metric | IQM with | IQM without | mean with | mean without | P(with > without) |",
        "|---|---|---|---|---|---|",
    ]
    for metric in stats["metrics"]:
        agg = stats["aggregates"]["all"][metric]
        probability = next(
            e["probability"]
            for e in stats["improvement"]
            if (e["x"], e["y"], e["task_set"], e["metric"]) == (with_, without, "all", metric)
        )
        lines.append(
            f"| {METRIC_TITLES[metric]} | {agg[with_]['iqm'].text()} | {agg[without]['iqm'].text()} | "
            f"{agg[with_]['mean'].text()} | {agg[without]['mean'].text()} | {probability.text()} |"
        )
    lines.append("")
    for family in families:
        ours = stats["per_family"][family.headline][with_][family.key]
        theirs = stats["per_family"][family.headline][without][family.key]
        lines.append("- " + _versus_sentence(with_, family.title, family.headline, ours, theirs, other=without))
    lines.append("")
    return lines


# -- the report ----------------------------------------------------------------------------------------
def _pool(jobs: int) -> ProcessPoolExecutor | None:
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
    # forkserver: workers start from a clean process, not from a parent that may hold torch's threads.
    return ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("forkserver")) if jobs > 1 else None


def ablation_pairs(groups: Sequence[SeedGroup], named: Sequence[str] | None = None) -> list[tuple[str, str]]:
    """``(with, without)`` group pairs: ``named`` if given, else every ``X`` with an ``X_nomsg``."""
    names = [g.name for g in groups]
    if named is not None:
        if len(named) != 2 or named[0] == named[1]:
            raise ValueError(f"--ablation needs two different groups, got {list(named)}")
        missing = [n for n in named if n not in names]
        if missing:
            raise ValueError(f"--ablation: no group {missing[0]!r} (groups: {', '.join(names) or 'none'})")
        return [(named[0], named[1])]
    return [(n, n + NO_MESSAGES_SUFFIX) for n in names if n + NO_MESSAGES_SUFFIX in names]


def build_report(
    out: Path,
    models: Sequence[str] = DEFAULT_MODELS,
    families: Sequence[Family] | None = None,
    backend: str = "pybullet",
    curves: Mapping[str, Path] | None = None,
    command: str = "python -m mdc_training.report",
    log: Callable[[str], None] | None = None,
    *,
    groups: Sequence[SeedGroup] = (),
    jobs: int = 1,
    ablation: Sequence[str] | None = None,
    bootstrap_reps: int = statistics.DEFAULT_REPS,
    bootstrap_seed: int = statistics.DEFAULT_SEED,
    extra_controllers: Sequence[Controller] = (),
) -> dict[str, Any]:
    """Run every controller on every family, write ``report.md``, ``report.json`` and the figures into ``out``.

    With seed ``groups``: their statistics over seeds (:func:`seed_statistics`) and
    ``report_profiles.png``. ``jobs`` processes run the (family, controller) jobs and the
    bootstrap estimates; the numbers do not depend on it.
    """
    families = list(families if families is not None else default_families())
    if not families:
        raise ValueError("no families to evaluate")
    names = [g.name for g in groups]
    if len(set(names)) < len(names):
        raise ValueError(f"two groups are named {next(n for n in names if names.count(n) > 1)!r}")
    pairs = ablation_pairs(groups, ablation)
    log = log or (lambda line: print(line, flush=True))
    controllers = _controllers(models, groups, extra_controllers)
    start = time.perf_counter()
    pool = _pool(jobs)
    try:
        results = _run_jobs(families, controllers, backend, pool, log)
        wall = time.perf_counter() - start
        stats = None
        if groups:
            stats = seed_statistics(results, families, groups, pairs, pool, bootstrap_reps, bootstrap_seed)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    blocks = []
    for family in families:
        rows = {label: summarize_row(res, results[family.key]["MDC"]) for label, res in results[family.key].items()}
        block = {"family": family.key, "title": family.title, "zero_shot": family.zero_shot, "rows": rows}
        if family.seed_list:
            block["seeds"] = list(family.seeds)
        blocks.append(block)
    out.mkdir(parents=True, exist_ok=True)
    curve_png = None
    if curves:
        curve_png = plot_training_curves(curves, out / "training_curves.png")
    profiles_png = None
    if stats is not None:
        profiles_png = statistics.plot_performance_profiles(
            {
                METRIC_TITLES[m]: (stats["profiles"][m]["profiles"], stats["profiles"][m]["bounds"])
                for m in statistics.METRICS
            },
            out / "report_profiles.png",
        )
    meta = {"command": command, "backend": backend, "models": list(models), "wall_seconds": wall}
    if groups:
        meta["groups"] = {
            g.name: {
                "source": g.source,
                "models": list(g.models),
                "runs": list(g.runs),
                "env_kwargs": dict(g.env_kwargs),
            }
            for g in groups
        }
    report = {"meta": meta, "families": blocks}
    if stats is not None:
        report["statistics"] = _json_statistics(stats)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    markdown = _markdown(report, families, list(models), curve_png, curves or {}, groups, stats, profiles_png)
    (out / "report.md").write_text(markdown)
    log(f"wrote {out / 'report.md'} and {out / 'report.json'} ({wall:.0f} s of episodes)")
    return report


def _markdown(
    report: Mapping[str, Any],
    families: Sequence[Family],
    models: Sequence[str],
    png: Path | None,
    curves: Mapping,
    groups: Sequence[SeedGroup] = (),
    stats: Mapping[str, Any] | None = None,
    profiles_png: Path | None = None,
) -> str:
    meta = report["meta"]
    learned = [Path(m).stem for m in models]
    group_labels = {label for g in groups for label in g.labels}
    lines = [
        "# Learned shared policy vs MDC, DLS and random",
        "",
        f"Generated by `{meta['command']}` (backend **{meta['backend']}**, {meta['wall_seconds']:.0f} s of episodes"
        " on the project's 2-core machine). Do not edit by hand: re-run the command.",
        "",
        "Every controller runs the same episodes (reset seed `seed + k`) through `mdc_baselines.evaluate.run_episode`. "
        "Success: the end effector within the scenario's tolerance of the goal before the time limit. Median time "
        "to goal: over the controller's successful episodes. Contacts: arm-obstacle contacts summed over the steps "
        "of an episode, averaged over episodes. *Reached sooner than MDC*: episodes in which the controller reached "
        "the goal strictly sooner than MDC did (MDC failing counts as never).",
        "",
        "Controllers: "
        + (
            ", ".join(f"`{m}`" for m in models) + " (one PPO policy shared by every module, local "
            "observations only; see [`docs/training.md`](../training.md)), "
            if models
            else ""
        )
        + "MDC (the paper's decentralized controller), "
        "DLS (centralized damped least squares, no obstacle avoidance) and uniform random actions.",
        "",
    ]
    if "ppo_shared_mixed_4_12" in learned:
        lines += [
            "`ppo_shared_mixed_4_12` was trained on 4, 6, 8 and 12-module arms, so its rows on 4, 8 and 12 modules "
            "are *not* zero-shot; `ppo_shared_random_reach` saw only 6 modules of 100 mm.",
            "",
        ]
    if any(f.obstacle_benchmark for f in families):
        lines += [
            "On the planner-verified families two more rows: `MDC chain` (MDC with the chain avoider, "
            "`--avoidance chain`, the best MDC variant on obstacles; `MDC` is the default repel) and `planner` "
            "(the centralized planner, `--policy planner`: it sees the whole arm and every obstacle, the upper "
            "bound). *Success w/o contact*: reached the goal and never touched an obstacle; contact time: steps "
            "in contact times the control period.",
            "",
        ]
    if groups:
        lines += [
            "Seed groups (one configuration, several training seeds; each seed evaluated like a model above, "
            "summarized in [Over training seeds](#over-training-seeds)): "
            + "; ".join(
                f"`{g.name}` ({len(g.runs)} seeds from `{g.source}`"
                + (f", env_kwargs `{json.dumps(dict(g.env_kwargs))}`" if g.env_kwargs else "")
                + ")"
                for g in groups
            )
            + ".",
            "",
        ]
    lines += _summary_table(report["families"], learned)
    by_key = {f.key: f for f in families}
    for block in report["families"]:
        family = by_key[block["family"]]
        rows = {label: row for label, row in block["rows"].items() if label not in group_labels}
        lines += [f"## {block['title']}", ""]
        lines += [_family_note(family), ""] if _family_note(family) else []
        if family.obstacle_benchmark:
            lines.append(OBSTACLE_TABLE_HEADER)
            lines += [_obstacle_row(label, s, label == "MDC") for label, s in rows.items()]
        else:
            lines.append(TABLE_HEADER)
            lines += [_markdown_row(label, s, label == "MDC") for label, s in rows.items()]
        lines.append("")
        lines += [f"- {verdict(name, rows[name], rows['MDC'])}" for name in learned if name in rows]
        lines.append("")
    if stats is not None:
        lines += _statistics_markdown(stats, families, groups, profiles_png)
    if png is not None:
        sources = ", ".join(f"`{p}`" for p in curves.values())
        lines += [
            "## Training curves",
            "",
            f"![training curves]({png.name})",
            "",
            "Periodic evaluation during training (50 episodes from seed 1 000 000 on `random_reach`, on the training "
            f"env's kinematic backend), learned (solid) vs MDC on the same seeds (dashed), from {sources} "
            "(copies of the runs' `eval.csv`). Median times there are over each controller's own successful "
            "episodes, so MDC's excludes the episodes it fails.",
            "",
        ]
        for label, path in curves.items():
            last = {k: v[-1] for k, v in read_eval_csv(Path(path)).items()}
            lines.append(
                f"- `{label}` at {last['timesteps'] / 1e6:.1f}M module-samples: {100 * last['success_rate']:.0f} % "
                f"success, median {last['median_time_to_goal']:.2f} s; MDC on the same seeds "
                f"{100 * last['mdc_success_rate']:.0f} %, {last['mdc_median_time_to_goal']:.2f} s."
            )
        lines.append("")
    return "\n".join(lines)


def _summary_table(blocks: Sequence[Mapping[str, Any]], learned: Sequence[str]) -> list[str]:
    """Per family and learned policy: success and median time next to MDC's, and whether it beats MDC."""
    head = "| family | MDC success, median time | " + " | ".join(learned) + " |"
    lines = ["## Summary", "", head, "|" + "---|" * (2 + len(learned))]
    for block in blocks:
        rows = block["rows"]

        def cell(s: Mapping[str, Any]) -> str:
            return f"{100 * s['success_rate']:.0f} %, {_num(s['median_time_to_goal_s'], 2)} s"

        verdicts = [
            f"{cell(rows[n])}: {'**beats MDC**' if beats_mdc(rows[n], rows['MDC']) else 'does not beat MDC'}"
            for n in learned
            if n in rows
        ]
        lines.append(f"| {block['title']} | {cell(rows['MDC'])} | " + " | ".join(verdicts) + " |")
    lines += [
        "",
        "*Beats MDC* means: no worse on success rate, median time to goal and contacts per episode, and strictly "
        "better on success rate or median time. Episode counts differ per family (see each table).",
        "",
    ]
    return lines


def _family_note(family: Family) -> str:
    if family.obstacle_benchmark:
        path = VERIFIED_SETS[family.scenario].relative_to(VERIFIED_SETS[family.scenario].parents[2])
        count = len(family.seeds)
        which = (
            f"The {count} seeds"
            if count == len(family.seed_list)
            else f"The first {count} of the {len(family.seed_list)} seeds"
        )
        return (
            f"{which} of `{path}`: episodes the centralized planner solved and drove to "
            "the goal without contact on PyBullet (the sets `python -m mdc_baselines.obstacle_benchmark` runs), at the "
            "scenario's default control period. Every one is solvable, so *success w/o contact* is the share of "
            "solvable episodes finished without touching an obstacle."
        )
    if family.key == "random_failure":
        lo, hi = FAILURE_WINDOW_S
        return (
            f"Per episode, one module drawn uniformly (base to end effector) fails at a time drawn uniformly in "
            f"[{lo:.0f}, {hi:.0f}] s, from a generator seeded by the episode seed "
            '(`mdc_training.report.random_failure`), passed as `reset(options={"failures": ...})`. A failure of a '
            "base-side module early on can make the goal unreachable for every controller."
        )
    if family.key == "random_lengths":
        lo, hi = LENGTH_RANGE_M
        return (
            f"Per episode, each of the 6 modules gets a length drawn uniformly in [{lo * 1000:.0f}, {hi * 1000:.0f}] "
            "mm from a generator seeded by the episode seed (`mdc_training.report.random_lengths`); the env is built "
            "anew for each episode's arm. Zero-shot for both learned policies (trained on 100 mm modules only)."
        )
    if family.key.startswith("paper_"):
        return "Deterministic start and goal: MDC, DLS and the learned policies run the same episode every seed."
    if family.key.startswith("modules_"):
        return "Uniform arm of 100 mm simulation modules; zero-shot for `ppo_shared_random_reach` (trained on 6)."
    return ""


PROG = "mdc_training.report"


def _positive(name: str, value: int | None) -> None:
    if value is not None and value < 1:
        raise ValueError(f"{name} must be at least 1, got {value}")


def _groups(models_dir: Path, options: Sequence[str]) -> list[SeedGroup]:
    """Groups found in ``models_dir``, then the ``--group`` ones (which replace a found group of the same name)."""
    explicit = [parse_group_option(text) for text in options]
    names = [g.name for g in explicit]
    repeated = [n for n in names if names.count(n) > 1]
    if repeated:
        raise ValueError(f"--group {repeated[0]} is given twice")
    found = {g.name: g for g in discover_groups(models_dir)}
    found.update({g.name: g for g in explicit})
    return list(found.values())


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mdc_training.report", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/comparison"))
    parser.add_argument("--models", nargs="*", default=list(DEFAULT_MODELS), help="saved SB3 models (.zip)")
    parser.add_argument("--episodes", type=int, default=None, help="episodes of every family (default: per family)")
    parser.add_argument("--backend", default="pybullet", choices=("pybullet", "kinematic"))
    parser.add_argument(
        "--group", action="append", default=[], metavar="NAME=DIR_OR_GLOB", help="a seed group (repeatable)"
    )
    parser.add_argument(
        "--models-dir", type=Path, default=Path("models"), help=f"its subfolders with a {GROUP_CARD} are groups"
    )
    parser.add_argument("--families", nargs="+", metavar="KEY", help="evaluate only these families")
    parser.add_argument("--jobs", type=int, default=1, help="processes running the (family, controller) jobs")
    parser.add_argument("--ablation", nargs=2, metavar=("WITH", "WITHOUT"), help="groups of the messages ablation")
    parser.add_argument("--bootstrap-reps", type=int, default=statistics.DEFAULT_REPS, help="resamples per interval")
    parser.add_argument("--bootstrap-seed", type=int, default=statistics.DEFAULT_SEED, help="seed of the bootstrap")
    parser.add_argument(
        "--delay-aware", action="store_true", help="also evaluate MDC's delay-aware law (mdc_baselines.delay)"
    )
    args = parser.parse_args(argv)
    try:
        for name in ("episodes", "jobs", "bootstrap_reps"):
            _positive("--" + name.replace("_", "-"), getattr(args, name))
        if args.bootstrap_seed < 0:
            raise ValueError(f"--bootstrap-seed must be non-negative, got {args.bootstrap_seed}")
        missing = [m for m in args.models if not Path(m).is_file()]
        if missing:
            raise ValueError(f"--models: no such model file {missing[0]}")
        families = select_families(default_families(args.episodes), args.families)
        groups = _groups(args.models_dir, args.group)
        ablation_pairs(groups, args.ablation)
    except ValueError as err:
        raise SystemExit(f"{PROG}: {err}") from None
    curves = {}
    for model in args.models:
        csv_path = Path(model).with_name(Path(model).stem + "_eval.csv")
        if csv_path.exists():
            curves[Path(model).stem] = csv_path
    command = "python -m mdc_training.report " + " ".join(argv if argv is not None else sys.argv[1:])
    try:
        _build_from_args(args, families, groups, curves, command.strip())
    except ModelEnvMismatch as err:
        raise SystemExit(f"{PROG}: {err}") from None
    return 0


def _build_from_args(
    args: argparse.Namespace, families: list[Family], groups: list[SeedGroup], curves: dict[str, Path], command: str
) -> None:
    build_report(
        args.out,
        args.models,
        families,
        args.backend,
        curves,
        command,
        groups=groups,
        jobs=args.jobs,
        ablation=args.ablation,
        bootstrap_reps=args.bootstrap_reps,
        bootstrap_seed=args.bootstrap_seed,
        extra_controllers=[MDC_DELAY_AWARE] if args.delay_aware else [],
    )


if __name__ == "__main__":
    # Through the imported module, so the jobs' classes pickle as mdc_training.report.*, not __main__.*.
    from mdc_training.report import main as _main

    raise SystemExit(_main())

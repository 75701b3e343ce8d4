"""Evaluate any policy on any scenario: per-episode metrics, tables, JSON/CSV, figures and video.

``mdc-eval`` with no arguments runs MDC on ``paper_reach`` (one episode, seed 0), prints a
result line and writes ``mdc_paper_reach.png``. Episode ``k`` of a run uses reset seed
``seed + k``, so two policies run with the same ``--seed`` face identical episodes;
``--seeds-file`` runs exactly the seeds listed in a JSON file instead.

    mdc-eval --policy mdc --scenario random_reach --episodes 100 --json out.json
    mdc-eval --policy dls --scenario blocking_bars --episodes 100 --csv dls.csv
    mdc-eval --policy model.zip --scenario random_reach --episodes 10      # a saved SB3 model
    mdc-eval --scenario blocking_bars --env-kwargs control_dt=0.05 sensor_range=0.1 --episodes 20
    mdc-eval --policy planner --scenario random_obstacles --seeds-file docs/obstacles/verified.json
    mdc-eval --plots figs --video run.gif                                   # figures and a GIF
    mdc-eval reproduce                                                      # into results/ (git-ignored)

Policies: ``mdc`` (options ``--avoidance``, ``--broadcast``, ``--tau-ee`` …), ``random``,
``zero``, ``dls`` (centralized), ``planner`` (``mdc_baselines.planner``, ``--planner-time-budget``),
a path to a stable-baselines3 ``.zip`` or an ``mdc-train --engine rllib`` checkpoint directory
(``mdc_training.rllib_engine.RLlibPolicy``). A model whose observation space is one module's
18-entry observation is run as a shared decentralized policy (every module's own observation
fed to it); one whose observation is the global ``state()`` is run centrally.

``--env-kwargs KEY=VALUE …`` passes any :class:`~mdc_env.env.ModularArmEnv` argument (values
are Python literals, else strings), plus module conveniences: any :class:`~mdc_env.arm.ModuleSpec`
field (``sensor_range=0.1``: every module's) and ``lengths=[0.1, 0.3, …]`` (one link length per
module; the module count follows).

A policy may define ``episode_info() -> dict`` of flat scalars; they are stored per episode
(:attr:`EpisodeResult.extra`) and appear as extra columns of the JSON and CSV rows.

JSON and CSV files are replaced atomically. A run that fails or is interrupted writes its JSON
with ``"complete": false`` and the error (and no CSV), says so on stderr and exits non-zero.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import csv
import io
import json
import math
import os
import sys
import tempfile
import traceback
import zipfile
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from mdc_baselines.cli import HelpFormatter
from mdc_baselines.delay import DelayAwareConfig
from mdc_baselines.legacy_names import legacy_custom_objects
from mdc_baselines.mdc import AVOIDANCE_MODES, MDCConfig, MDCController
from mdc_baselines.plotting import (
    DEFAULT_VIDEO_SIZE,
    Trajectory,
    plot_angles,
    plot_end_effector,
    plot_path,
    plot_proximity,
    plot_summary,
    sensor_distances,
    write_trajectory_video,
)
from mdc_baselines.reference import DLSController, RandomPolicy, ZeroPolicy
from mdc_env.arguments import MODULE_FIELDS as MODULE_FIELDS
from mdc_env.arguments import env_arguments
from mdc_env.env import OBS_DIM, ModularArmEnv
from mdc_env.infos import point
from mdc_env.scenarios import SCENARIOS
from mdc_env.sim import BACKENDS

__all__ = [
    "EpisodeResult",
    "SB3Policy",
    "aggregate",
    "env_arguments",
    "format_table",
    "iter_episodes",
    "load_sb3_model",
    "main",
    "make_policy",
    "model_card_env_kwargs",
    "parse_env_kwargs",
    "read_seeds_file",
    "run_episode",
    "run_episodes",
]

POLICY_NAMES = ("mdc", "random", "zero", "dls", "planner")

#: Seconds the planner may search per episode unless ``--planner-time-budget`` says otherwise.
DEFAULT_PLANNER_TIME_BUDGET_S = 5.0
#: Smallest and largest video frame side (pixels) ``--size`` accepts: below, the text is unreadable.
MIN_FRAME_SIDE, MAX_FRAME_SIDE = 64, 4096


# -- policies ------------------------------------------------------------------------------------
class SB3Policy:
    """A saved stable-baselines3 model behind the common ``reset``/``act``/``predict`` interface.

    Decentralized (observation space of shape ``(18,)``, ``(18 + 18k,)`` with the env's
    ``neighbour_hops=k``, or ``(22,)`` for a model trained on
    :func:`mdc_training.features.with_error_features`): all modules' observations are stacked
    and fed to the one shared policy in a single batched ``predict``. Centralized
    (observation of the global ``state()``): one ``(2N,)`` action split across modules.
    ``reset(env)`` settles which, from the env's spaces (an ``18 + 18k`` module observation
    and an ``8N + 6`` global state can have the same size).
    """

    def __init__(self, model: Any, name: str = "sb3") -> None:
        self.model = model
        self.name = name
        self._env: ModularArmEnv | None = None
        shape = tuple(model.observation_space.shape)
        self._features = _feature_fn(shape)
        self.decentralized = shape == (OBS_DIM,) or self._features is not None

    def reset(self, env: Any = None, seed: int | None = None) -> None:
        self._env = getattr(env, "parallel", env)
        if self._env is None or self._features is not None:
            return
        shape = tuple(self.model.observation_space.shape)
        module = tuple(self._env.observation_space(self._env.possible_agents[0]).shape)
        if shape == module:
            self.decentralized = True
            return
        expected = tuple(self._env.state_space.shape)
        joints = (2 * len(self._env.possible_agents),)
        if shape != expected or tuple(self.model.action_space.shape) != joints:
            raise ValueError(
                f"model observation shape {shape} is neither one module's {module} nor, with {joints[0]} actions, "
                f"this arm's global state {expected} (a model trained with neighbour messages needs the env's neighbour_hops: "
                "--env-kwargs neighbour_hops=k, or its card's env_kwargs)"
            )
        self.decentralized = False

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic=True):
        return self.model.predict(observation, state=state, episode_start=episode_start, deterministic=deterministic)

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = list(observations)
        if self.decentralized:
            batch = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
            if self._features is not None:
                batch = self._features(batch)
            actions, _ = self.model.predict(batch, deterministic=True)
            return {a: np.asarray(actions[k], dtype=np.float32).reshape(2) for k, a in enumerate(agents)}
        if self._env is None:
            raise RuntimeError("a centralized SB3 policy needs reset(env) before act()")
        action, _ = self.model.predict(self._env.state(), deterministic=True)
        rows = np.asarray(action, dtype=np.float32).reshape(-1, 2)
        order = self._env.possible_agents
        return {a: rows[order.index(a)] for a in agents}


def model_card_env_kwargs(policy: str) -> dict[str, Any]:
    """The env arguments a saved model's card (``<model>.json`` beside the ``.zip`` or the RLlib checkpoint
    directory) says the policy needs to observe what it was trained on (e.g. ``{"neighbour_hops": 5}``);
    ``{}`` without one."""
    if not (policy.endswith(".zip") or Path(policy).is_dir()):
        return {}
    card = Path(policy).with_suffix(".json")
    try:
        data = json.loads(card.read_text())
    except (OSError, ValueError):
        return {}
    kwargs = data.get("env_kwargs") if isinstance(data, dict) else None
    return dict(kwargs) if isinstance(kwargs, dict) else {}


def _feature_fn(shape: tuple[int, ...]) -> Callable[[np.ndarray], np.ndarray] | None:
    """For a model trained on ``mdc_training.features.with_error_features`` observations, that function."""
    try:
        from mdc_training.features import ERROR_FEATURE_DIM, with_error_features
    except ImportError:
        return None
    return with_error_features if shape == (OBS_DIM + ERROR_FEATURE_DIM,) else None


def _algorithm_from_zip(path: Path) -> str | None:
    """The SB3 algorithm module named by a saved model's policy class (``"sac"``, ``"td3"`` …), if any."""
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    module = str(data.get("policy_class", {}).get("__module__", ""))
    parts = module.split(".")
    return parts[1] if len(parts) > 2 and parts[0] == "stable_baselines3" and parts[1] != "common" else None


#: Why a saved model cannot be evaluated in an install without the ``train`` extra.
NEEDS_TRAIN_EXTRA = (
    "loading a saved model needs the train extra (torch, stable-baselines3): "
    "pip install 'mdc-env[train]' (in a checkout: pip install -e '.[train]')"
)


def load_sb3_model(path: str | Path) -> Any:
    """Load a saved SB3 model (PPO, A2C, SAC, TD3, DDPG) on the CPU, picking the class from the file."""
    path = Path(path)
    if not path.exists():
        raise SystemExit(f"no such model file: {path}")
    try:
        import stable_baselines3 as sb3
    except ImportError as err:
        raise SystemExit(NEEDS_TRAIN_EXTRA) from err
    classes = {"ppo": sb3.PPO, "a2c": sb3.A2C, "sac": sb3.SAC, "td3": sb3.TD3, "ddpg": sb3.DDPG}
    named = _algorithm_from_zip(path)
    order = [classes[named]] if named in classes else [sb3.PPO, sb3.A2C, sb3.SAC, sb3.TD3]
    errors = []
    for cls in order:
        try:
            return cls.load(path, device="cpu", custom_objects=legacy_custom_objects(path))
        except Exception as err:  # noqa: BLE001 - SB3 raises many types for a class mismatch
            errors.append(f"{cls.__name__}: {err}")
    raise SystemExit(f"could not load {path} as an SB3 model:\n  " + "\n  ".join(errors))


def make_policy(
    name: str,
    mdc_config: MDCConfig | None = None,
    *,
    torch_threads: int | None = 1,
    planner_time_budget_s: float = DEFAULT_PLANNER_TIME_BUDGET_S,
) -> Any:
    """``mdc``/``random``/``zero``/``dls``/``planner``, a path to an SB3 ``.zip`` or an RLlib checkpoint directory.

    A saved model is loaded after ``torch.set_num_threads(torch_threads)`` (``None``: torch's
    default): one thread is much faster for these small networks on a busy machine (a
    6-module predict took 5.6 ms with one thread against 87 ms with torch's default on two
    loaded cores).
    """
    if name == "mdc":
        return MDCController(mdc_config)
    if name == "random":
        return RandomPolicy()
    if name == "zero":
        return ZeroPolicy()
    if name == "dls":
        return DLSController()
    if name == "planner":
        return _planner(planner_time_budget_s)
    if Path(name).is_dir():
        return _rllib_policy(Path(name), torch_threads)
    if name.endswith(".zip") or Path(name).exists():
        if not Path(name).exists():  # before torch: a wrong path is the likelier mistake
            raise SystemExit(f"no such model file: {name}")
        if torch_threads is not None:
            _set_torch_threads(torch_threads)
        return SB3Policy(load_sb3_model(name), name=Path(name).stem)
    raise SystemExit(
        f"--policy must be one of {POLICY_NAMES}, a path to a saved SB3 model (.zip) or an RLlib checkpoint "
        f"directory, got {name!r}"
    )


def _rllib_policy(path: Path, torch_threads: int | None) -> Any:
    """An ``mdc-train --engine rllib`` checkpoint (``mdc_training.rllib_engine.RLlibPolicy``)."""
    try:
        from mdc_training.rllib_engine import is_rllib_checkpoint, load_policy
    except ImportError as err:
        raise SystemExit(
            f"{path} is a directory; evaluating an RLlib checkpoint needs the rllib extra ({err})"
        ) from err
    if not is_rllib_checkpoint(path):
        raise SystemExit(f"{path} is a directory but not an RLlib checkpoint (no rllib_checkpoint.json in it)")
    return load_policy(path, torch_threads)


def _planner(time_budget_s: float) -> Any:
    """``mdc_baselines.planner.PlannerController``, imported only when asked for (it is optional)."""
    try:
        from mdc_baselines.planner import PlannerController
    except ModuleNotFoundError as err:
        if err.name not in ("mdc_baselines.planner", "mdc_baselines"):
            raise  # the planner exists but one of its own imports is missing: a real error
        raise SystemExit("--policy planner needs baselines/planner.py, which this install does not have") from err
    return PlannerController(time_budget_s=time_budget_s)


def _set_torch_threads(count: int) -> None:
    try:
        import torch
    except ImportError as err:
        raise SystemExit(NEEDS_TRAIN_EXTRA) from err

    torch.set_num_threads(count)


# -- env arguments -----------------------------------------------------------------------------------
def parse_env_kwargs(items: Sequence[str]) -> dict[str, Any]:
    """``["control_dt=0.05", "lengths=[0.1, 0.3]"]`` → ``{"control_dt": 0.05, "lengths": [0.1, 0.3]}``.

    Values are Python literals (``ast.literal_eval``), anything else a plain string
    (``backend=kinematic``). Raises ``ValueError`` for a pair without ``=``, a key that is
    not a name, or a key given twice.
    """
    parsed: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ValueError(f"expected KEY=VALUE, got {item!r}")
        if key in parsed:
            raise ValueError(f"{key} is given twice")
        parsed[key] = _literal(raw.strip())
    return parsed


def _literal(raw: str) -> Any:
    try:
        return ast.literal_eval(raw)
    except (ValueError, TypeError, SyntaxError, MemoryError, RecursionError):
        return raw


def make_env(scenario: str, env_kwargs: Mapping[str, Any] | None = None, **extra: Any) -> ModularArmEnv:
    """The env of ``scenario`` with ``env_kwargs`` (conveniences resolved) and ``extra`` arguments."""
    return ModularArmEnv(scenario, **{**env_arguments(scenario, env_kwargs or {}), **extra})


# -- episodes -------------------------------------------------------------------------------------
@dataclass
class EpisodeResult:
    """Metrics of one episode (lengths in mm, times in s).

    ``time_to_goal_s`` is ``None`` when the goal was not reached; ``min_clearance_mm`` (arm
    surface to the nearest obstacle surface over the episode) is ``None`` without obstacles;
    ``peak_speed_mm_s`` is the end effector's largest displacement in one step over the step time;
    ``goal_reach_fraction`` is the goal's distance from the arm's base over the arm's reach;
    ``contacts`` sums the arm-obstacle contacts of every step and ``contact_steps`` counts
    steps with any; both grow with the control rate, so ``contact_events`` (contacts that
    start: a step with contact after one without) and ``contact_time_s`` (steps with contact
    times the control period) are the ones to compare across rates;
    ``success_without_contact``: reached the goal and touched nothing in the whole episode;
    ``saturations`` sums joints at their range limit over steps; ``failed_modules`` is the
    count at the end; ``extra`` holds the policy's ``episode_info()`` (flat scalars).
    """

    scenario: str
    policy: str
    seed: int
    success: bool
    success_without_contact: bool
    time_to_goal_s: float | None
    final_distance_mm: float
    path_length_mm: float
    peak_speed_mm_s: float
    goal_reach_fraction: float
    min_clearance_mm: float | None
    contacts: int
    contact_steps: int
    contact_events: int
    contact_time_s: float
    saturations: int
    failed_modules: int
    steps: int
    episode_return: float
    extra: dict[str, Any] = field(default_factory=dict)
    trajectory: Trajectory | None = field(default=None, repr=False)

    def row(self) -> dict[str, Any]:
        """The metrics as a flat dict (no trajectory; ``extra``'s keys as columns), for JSON and CSV."""
        data = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("extra", "trajectory")}
        data.update(self.extra)
        return data


#: Names a policy's ``episode_info()`` may not use: they are the metrics' own columns.
_RESULT_FIELDS = frozenset(f.name for f in fields(EpisodeResult))


def _episode_info(policy: Any) -> dict[str, Any]:
    """The policy's ``episode_info()`` as plain Python scalars (``{}`` if it has none)."""
    hook = getattr(policy, "episode_info", None)
    if hook is None:
        return {}
    info: dict[str, Any] = {}
    owner = f"{type(policy).__name__}.episode_info()"
    for key, value in dict(hook()).items():
        if not isinstance(key, str) or key in _RESULT_FIELDS:
            raise ValueError(f"{owner} key {key!r} must be a str that is not a metric name")
        if isinstance(value, np.generic):
            value = value.item()
        if value is not None and not isinstance(value, (bool, int, float, str)):
            raise TypeError(f"{owner}[{key!r}] must be a flat scalar, got {type(value).__name__}")
        info[key] = value
    return info


def run_episode(
    env: ModularArmEnv,
    policy: Any,
    seed: int,
    *,
    label: str | None = None,
    record: bool = False,
    frames: list[np.ndarray] | None = None,
    frame_every: int = 1,
) -> EpisodeResult:
    """Run one episode from ``env.reset(seed=seed)``; ``frames`` (if a list) collects ``rgb_array`` pictures."""
    observations, infos = env.reset(seed=seed)
    policy.reset(env, seed)
    agent = env.possible_agents[0]
    n = env.arm.num_modules
    info = infos[agent]
    ee = [point(info, "end_effector")]
    angles = [env.state()[: 2 * n].reshape(n, 2).astype(float)]
    times = [0.0]
    proximity = [[bool(infos[a]["proximity"]) for a in env.possible_agents]]
    clearance = float(info["min_clearance"])
    contacts = contact_steps = contact_events = saturations = steps = 0
    touching = False  # the start pose is checked free of obstacles
    total = 0.0
    time_to_goal = 0.0 if info["is_success"] else None
    if frames is not None:
        frames.append(env.render())
    while env.agents:
        observations, rewards, _, _, infos = env.step(policy.act(observations))
        info = infos[agent]
        steps += 1
        total += float(rewards[agent])
        contacts += int(info["collisions"])
        contact_events += int(info["collisions"] > 0 and not touching)
        touching = info["collisions"] > 0
        contact_steps += int(touching)
        saturations += int(info["saturated_joints"])
        clearance = min(clearance, float(info["min_clearance"]))
        ee.append(point(info, "end_effector"))
        if record:
            angles.append(env.state()[: 2 * n].reshape(n, 2).astype(float))
            times.append(float(info["time"]))
            proximity.append([bool(infos[a]["proximity"]) for a in env.possible_agents])
        if time_to_goal is None and info["is_success"]:
            time_to_goal = float(info["time"])
        if frames is not None and steps % frame_every == 0:
            frames.append(env.render())
    path = np.asarray(ee)
    step_lengths = np.linalg.norm(np.diff(path, axis=0), axis=1)
    name = label or getattr(policy, "name", type(policy).__name__)
    trajectory = None
    if record:
        trajectory = Trajectory(
            times=np.asarray(times),
            angles=np.asarray(angles),
            end_effector=path,
            goal=point(info, "goal"),
            arm=env.arm,
            obstacles=tuple(env.episode.obstacles),
            title=f"{name} on {env.scenario.name} (seed {seed})",
            proximity=np.asarray(proximity, dtype=bool),
            obstacle_distance=sensor_distances(env.arm, env.episode.obstacles, np.asarray(angles)),
        )
    success = time_to_goal is not None
    return EpisodeResult(
        scenario=env.scenario.name,
        policy=name,
        seed=int(seed),
        success=success,
        success_without_contact=success and contact_steps == 0,
        time_to_goal_s=time_to_goal,
        final_distance_mm=float(info["distance"]) * 1000.0,
        path_length_mm=float(np.sum(step_lengths)) * 1000.0,
        peak_speed_mm_s=float(np.max(step_lengths, initial=0.0)) * 1000.0 / env.control_dt,
        goal_reach_fraction=float(np.linalg.norm(point(info, "goal") - env.arm.base_position)) / env.arm.reach,
        min_clearance_mm=clearance * 1000.0 if math.isfinite(clearance) else None,
        contacts=contacts,
        contact_steps=contact_steps,
        contact_events=contact_events,
        contact_time_s=contact_steps * env.control_dt,
        saturations=saturations,
        failed_modules=int(info["failed_modules"]),
        steps=steps,
        episode_return=total,
        extra=_episode_info(policy),
        trajectory=trajectory,
    )


def iter_episodes(
    env: ModularArmEnv,
    policy: Any,
    seeds: Sequence[int],
    *,
    label: str | None = None,
    record_first: bool = False,
    progress: bool = False,
) -> Iterator[EpisodeResult]:
    """One episode per seed on ``env``, yielded as each ends (a caller keeps the finished ones if one fails)."""
    from tqdm import tqdm

    desc = f"{label or getattr(policy, 'name', type(policy).__name__)} on {env.scenario.name}"
    with tqdm(seeds, desc=desc, disable=not progress, leave=False) as bar:
        for k, seed in enumerate(bar):
            yield run_episode(env, policy, seed, label=label, record=record_first and k == 0)


def run_episodes(
    policy: Any,
    scenario: str,
    episodes: int,
    seed: int = 0,
    *,
    label: str | None = None,
    record_first: bool = False,
    progress: bool = False,
    env_kwargs: Mapping[str, Any] | None = None,
    seeds: Sequence[int] | None = None,
) -> list[EpisodeResult]:
    """``episodes`` episodes with seeds ``seed, seed + 1, …`` (or exactly ``seeds``) on one env.

    ``env_kwargs`` may use the module conveniences of :func:`env_arguments`; the first
    episode is recorded if asked.
    """
    env = make_env(scenario, env_kwargs)
    try:
        chosen = range(seed, seed + episodes) if seeds is None else seeds
        return list(iter_episodes(env, policy, chosen, label=label, record_first=record_first, progress=progress))
    finally:
        env.close()


def read_seeds_file(path: str | Path, scenario: str | None = None) -> list[int]:
    """The seeds of a verified-set JSON (``{"verified_seeds": [...], …}``) or of a plain JSON list.

    A file that names its ``scenario`` must name ``scenario`` (when given): its seeds were
    verified on that scenario only. Raises ``ValueError`` saying what is wrong.
    """
    try:
        data = json.loads(Path(path).read_text())
    except OSError as err:
        raise ValueError(err.strerror or str(err)) from err
    except json.JSONDecodeError as err:
        raise ValueError(f"not JSON ({err})") from err
    if isinstance(data, dict):
        if "verified_seeds" not in data:
            raise ValueError("has no top-level 'verified_seeds' list")
        named = data.get("scenario")
        if scenario is not None and isinstance(named, str) and named != scenario:
            raise ValueError(f"lists seeds of scenario {named!r}, not {scenario!r}")
        data = data["verified_seeds"]
    if not isinstance(data, list) or not data:
        raise ValueError("must hold a non-empty list of seeds")
    bad = [s for s in data if isinstance(s, bool) or not isinstance(s, int) or s < 0]
    if bad:
        raise ValueError(f"seeds must be non-negative integers, got {bad[0]!r}")
    repeated = [s for s, count in Counter(data).items() if count > 1]
    if repeated:
        raise ValueError(f"seed {repeated[0]} is listed more than once")
    return list(data)


# -- summaries -------------------------------------------------------------------------------------
#: Per-episode metrics summarized by mean, std and median (``None`` values, e.g. no time to goal, skipped).
_NUMERIC = (
    "time_to_goal_s",
    "final_distance_mm",
    "path_length_mm",
    "peak_speed_mm_s",
    "goal_reach_fraction",
    "min_clearance_mm",
    "contacts",
    "contact_steps",
    "contact_events",
    "contact_time_s",
    "saturations",
    "failed_modules",
    "steps",
    "episode_return",
)


def _mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    arr = np.asarray(values, dtype=float)
    return float(arr.mean()), float(arr.std())


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(np.asarray(values, dtype=float))) if values else None


def _rate(flags: Sequence[bool]) -> float | None:
    return sum(bool(f) for f in flags) / len(flags) if flags else None


def aggregate(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Rates, and mean ± std and median of every metric (``time_to_goal_s`` over successful episodes only).

    ``collision_free_success_rate`` is the older name of ``success_without_contact_rate``
    (same value). The policy's ``episode_info()`` keys are summarized too: numbers by
    mean/std/median, flags by ``<key>_rate``, strings by ``<key>_counts``.
    """
    clean = _rate([r.success_without_contact for r in results])
    summary: dict[str, Any] = {
        "episodes": len(results),
        "success_rate": _rate([r.success for r in results]),
        "success_without_contact_rate": clean,
        "collision_free_success_rate": clean,
        "collision_episode_rate": _rate([r.contacts > 0 for r in results]),
    }
    for key in _NUMERIC:
        values = [getattr(r, key) for r in results if getattr(r, key) is not None]
        summary[f"{key}_mean"], summary[f"{key}_std"] = _mean_std(values)
        summary[f"{key}_median"] = _median(values)
    for key, value in _aggregate_extra(results).items():
        summary.setdefault(key, value)
    return summary


def _aggregate_extra(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Summaries of the policies' ``episode_info()`` values, key by key (``None`` values skipped)."""
    keys = list(dict.fromkeys(key for r in results for key in r.extra))
    summary: dict[str, Any] = {}
    for key in keys:
        values = [r.extra[key] for r in results if r.extra.get(key) is not None]
        if values and all(isinstance(v, bool) for v in values):
            summary[f"{key}_rate"] = _rate(values)
        elif values and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            summary[f"{key}_mean"], summary[f"{key}_std"] = _mean_std(values)
            summary[f"{key}_median"] = _median(values)
        elif values and all(isinstance(v, str) for v in values):
            summary[f"{key}_counts"] = dict(Counter(values))
    return summary


def _pm(mean: float | None, std: float | None, digits: int = 1) -> str:
    return "—" if mean is None else f"{mean:.{digits}f} ± {std:.{digits}f}"


def _num(value: float | None, digits: int = 1) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.0f} %"


TABLE_COLUMNS = (
    ("policy", "policy"),
    ("scenario", "scenario"),
    ("episodes", "episodes"),
    ("success", "success"),
    ("clean", "success w/o contact"),
    ("collided", "episodes with contact"),
    ("contact_time", "contact time (s)"),
    ("time", "time to goal (s)"),
    ("time_median", "median time to goal (s)"),
    ("distance", "final distance (mm)"),
    ("path", "EE path (mm)"),
    ("speed", "peak EE speed (mm/s)"),
    ("clearance", "min clearance (mm)"),
)


def table_row(label: str, scenario: str, summary: Mapping[str, Any]) -> dict[str, str]:
    """One row of the results table as strings, keyed like :data:`TABLE_COLUMNS`.

    Summaries written before a metric existed (no ``contact_time_s_mean`` …) show ``—`` there.
    """
    clean = summary.get("success_without_contact_rate", summary.get("collision_free_success_rate"))
    return {
        "policy": label,
        "scenario": scenario,
        "episodes": str(summary["episodes"]),
        "success": _pct(summary["success_rate"]),
        "clean": _pct(clean),
        "collided": _pct(summary["collision_episode_rate"]),
        "contact_time": _pm(summary.get("contact_time_s_mean"), summary.get("contact_time_s_std"), 2),
        "time": _pm(summary["time_to_goal_s_mean"], summary["time_to_goal_s_std"]),
        "time_median": _num(summary.get("time_to_goal_s_median")),
        "distance": _pm(summary["final_distance_mm_mean"], summary["final_distance_mm_std"]),
        "path": _pm(summary["path_length_mm_mean"], summary["path_length_mm_std"], 0),
        "speed": _pm(summary["peak_speed_mm_s_mean"], summary["peak_speed_mm_s_std"], 0),
        "clearance": _pm(summary["min_clearance_mm_mean"], summary["min_clearance_mm_std"]),
    }


def format_table(rows: Sequence[Mapping[str, str]], markdown: bool = False) -> str:
    """Rows from :func:`table_row` as an aligned console table, or a Markdown table."""
    keys = [k for k, _ in TABLE_COLUMNS]
    heads = [h for _, h in TABLE_COLUMNS]
    if markdown:
        lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
        lines += ["| " + " | ".join(row[k] for k in keys) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(row[k]) for row in rows)) for k, h in zip(keys, heads, strict=False)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(heads, widths, strict=False))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(row[k].ljust(w) for k, w in zip(keys, widths, strict=False)) for row in rows]
    return "\n".join(lines)


def result_line(result: EpisodeResult) -> str:
    """One episode in one line: success, time to goal (s), final distance (mm), and the rest."""
    reached = f"reached the goal in {result.time_to_goal_s:.1f} s" if result.success else "did not reach the goal"
    clearance = "" if result.min_clearance_mm is None else f", min clearance {result.min_clearance_mm:.1f} mm"
    return (
        f"{result.policy} on {result.scenario} (seed {result.seed}): success={'yes' if result.success else 'no'}, "
        f"{reached}, final distance {result.final_distance_mm:.1f} mm, path {result.path_length_mm:.0f} mm"
        f"{clearance}, contacts {result.contacts} ({result.contact_events} events, {result.contact_time_s:.2f} s), "
        f"failed modules {result.failed_modules}{_planner_note(result)}"
    )


def _planner_note(result: EpisodeResult) -> str:
    """Why the planner did not move, when it did not: the goal (or start) it could not plan for."""
    status = result.extra.get("planner_status")
    if status in (None, "solved"):
        return ""
    reasons = {
        "unreachable": "no collision-free pose puts the end effector at the goal "
        f"({100 * result.goal_reach_fraction:.0f} % of the arm's reach from its base)",
        "timeout": "no path found within the time budget",
        "start_too_close": "the start pose is already inside the planner's safety margin",
    }
    return f"; planner: {status}, {reasons.get(status, 'no plan')}"


# -- files ----------------------------------------------------------------------------------------------
def _json_ready(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_ready(v) for v in value]
    return value


def _replace_atomically(path: str | Path, text: str) -> Path:
    """Write ``text`` to a temporary file beside ``path``, then rename it over ``path``.

    A reader never sees a half-written file, and an interrupted write leaves the old one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w", newline="") as stream:
            stream.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)  # mkstemp makes it private; a plain open would not
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    return path


def write_json(
    path: str | Path,
    meta: Mapping[str, Any],
    results: Sequence[EpisodeResult],
    *,
    error: str | None = None,
    details: Mapping[str, Any] | None = None,
) -> Path:
    """``{"complete": …, "meta": …, "summary": …, "episodes": [per-episode rows]}``, replaced atomically.

    With ``error`` the run did not finish: ``"complete": false``, the error, ``details`` and
    the episodes that did finish (the summary covers those only).
    """
    data: dict[str, Any] = {"complete": error is None}
    if error is not None:
        data.update(error=error, **dict(details or {}))
    data.update(meta=dict(meta), summary=aggregate(results), episodes=[r.row() for r in results])
    # default=str: a literal such as a set in --env-kwargs is recorded rather than failing the write
    return _replace_atomically(path, json.dumps(_json_ready(data), indent=2, default=str) + "\n")


def write_csv(path: str | Path, results: Sequence[EpisodeResult]) -> Path:
    """One row per episode (empty cells for ``None``; policy info columns after the metrics), replaced atomically."""
    rows = [r.row() for r in results]
    names = [f.name for f in fields(EpisodeResult) if f.name not in ("extra", "trajectory")]
    names += list(dict.fromkeys(key for r in results for key in r.extra))
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=names, restval="")
    writer.writeheader()
    writer.writerows(rows)
    return _replace_atomically(path, buffer.getvalue())


def write_figures(traj: Trajectory, directory: str | Path, stem: str) -> list[Path]:
    """The three paper-style figures and the summary picture of one trajectory, as PNGs in ``directory``,
    and ``<stem>_proximity.png`` (which sensors fired, when) if it recorded sensors near obstacles."""
    directory = Path(directory)
    paths = [
        plot_summary(traj, directory / f"{stem}.png"),
        plot_path(traj, directory / f"{stem}_path.png"),
        plot_angles(traj, directory / f"{stem}_angles.png"),
        plot_end_effector(traj, directory / f"{stem}_end_effector.png"),
    ]
    if traj.obstacle_distance is not None and traj.obstacles:
        paths.append(plot_proximity(traj, directory / f"{stem}_proximity.png"))
    return paths


# -- command line ----------------------------------------------------------------------------------
#: MDC flags: (argparse dest, MDCConfig field, flag).
_MDC_OPTIONS = (
    ("avoidance", "avoidance", "--avoidance"),
    ("broadcast", "broadcast", "--broadcast"),
    ("broadcast_depth", "broadcast_depth", "--broadcast-depth"),
    ("tau_ee", "tau_end_effector", "--tau-ee"),
    ("tau_growth", "tau_growth", "--tau-growth"),
    ("delay_aware", "delay_aware", "--delay-aware"),
)


def _add_mdc_options(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("MDC options (--policy mdc only)")
    defaults = MDCConfig()
    group.add_argument(
        "--avoidance",
        choices=AVOIDANCE_MODES,
        help="how a module whose proximity sensor fires steers away: off, literal (the paper's eq. 10), "
        f"repel or chain; see docs/baselines.md (default: {defaults.avoidance})",
    )
    group.add_argument(
        "--broadcast", action="store_true", default=None, help="relay avoidance requests to base-side modules"
    )
    group.add_argument(
        "--broadcast-depth",
        type=int,
        metavar="HOPS",
        help=f"hops a request travels (--broadcast; default: {defaults.broadcast_depth})",
    )
    group.add_argument(
        "--tau-ee",
        type=float,
        metavar="SECONDS",
        help=f"end-effector module's time constant τ (default: {defaults.tau_end_effector})",
    )
    group.add_argument(
        "--tau-growth",
        type=float,
        metavar="FACTOR",
        help=f"τ factor per hop towards the base (default: {defaults.tau_growth})",
    )
    group.add_argument(
        "--delay-aware",
        action="store_true",
        default=None,
        help="the delay-aware module law for a chain with latency (mdc_baselines.delay; with any --avoidance "
        "and --broadcast); with fresh information it is the paper's MDC",
    )


def _mdc_config(parser: argparse.ArgumentParser, args: argparse.Namespace) -> MDCConfig | None:
    """The MDC options given on the command line as a config (``None`` for other policies)."""
    given = {name: getattr(args, dest) for dest, name, _ in _MDC_OPTIONS if getattr(args, dest) is not None}
    if args.policy != "mdc":
        if given:
            flag = next(flag for dest, _, flag in _MDC_OPTIONS if getattr(args, dest) is not None)
            parser.error(f"{flag} is an MDC option; it does nothing with --policy {args.policy}")
        return None
    try:
        return MDCConfig(**given)
    except (TypeError, ValueError) as err:
        parser.error(f"{_flag_named_first(str(err))}: {err}")


def _flag_named_first(message: str) -> str:
    """The MDC flag whose config field the message names first (the longest name at a tie: broadcast_depth)."""
    named = [(message.find(name), -len(name), flag) for _, name, flag in _MDC_OPTIONS if name in message]
    return min(named)[2] if named else "MDC options"


def mdc_label(config: MDCConfig) -> str:
    """A short name of an MDC variant, e.g. ``mdc`` or ``mdc[avoidance=off]``."""
    default = MDCConfig()
    # Field by field, not asdict: a nested config (chain) compares as itself, not as a dict.
    values = {f.name: getattr(config, f.name) for f in fields(config)}
    changed = [
        "delay_aware" if k == "delay_aware" and v == DelayAwareConfig() else f"{k}={v}"
        for k, v in values.items()
        if v != getattr(default, k) and not (k.startswith("broadcast_") and not config.broadcast)
    ]
    return "mdc" + (f"[{', '.join(changed)}]" if changed else "")


#: The usage lines of ``mdc-eval``: the run command and its ``reproduce`` subcommand.
USAGE = """%(prog)s [options]             evaluate a policy (the options below)
       %(prog)s reproduce [options]   the paper's experiments and the benchmark (%(prog)s reproduce --help)"""

DESCRIPTION = """Run a policy on a modular-arm scenario and report, per episode, success, time to goal,
final distance and contacts, with optional JSON/CSV rows, figures and a video.
Without arguments: MDC on paper_reach, one episode, seed 0, and the summary picture
mdc_paper_reach.png."""

EPILOG = """examples:
  mdc-eval --policy dls --scenario blocking_bars --episodes 100 --csv dls.csv
  mdc-eval --policy model.zip --scenario random_reach --episodes 10
  mdc-eval --scenario blocking_bars --env-kwargs control_dt=0.05 sensor_range=0.1 --episodes 20
  mdc-eval --scenario paper_two_bars --plots figs --video run.gif --size 800x600
  mdc-eval reproduce --out my_results"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mdc-eval",
        usage=USAGE,
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=HelpFormatter,
    )
    parser.add_argument(
        "--policy",
        default="mdc",
        help=f"one of {', '.join(POLICY_NAMES)}, the path of a saved SB3 model .zip or of an RLlib checkpoint directory",
    )
    parser.add_argument(
        "--scenario",
        default="paper_reach",
        choices=SCENARIOS,
        metavar="NAME",
        help=f"scenario to run: {', '.join(SCENARIOS)}",
    )
    parser.add_argument("--episodes", type=int, help="episodes to run (default: 1, or every seed of --seeds-file)")
    parser.add_argument(
        "--seed", type=int, help="reset seed of the first episode; episode k uses seed + k (default: 0)"
    )
    parser.add_argument(
        "--seeds-file",
        type=Path,
        help="run exactly these seeds: a JSON list, or a verified set with a 'verified_seeds' list "
        "(with --episodes N, its first N; default: the seeds of --seed)",
    )
    parser.add_argument(
        "--max-cycles", type=int, help="episode length in control steps (default: the scenario's episode length)"
    )
    parser.add_argument(
        "--backend", choices=BACKENDS, help=f"physics backend of the env: {', '.join(BACKENDS)} (default: pybullet)"
    )
    parser.add_argument(
        "--env-kwargs",
        action="append",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="env arguments, values as Python literals: control_dt=0.05, num_modules=8, physics_dt=0.005, "
        "max_cycles=..., success_tolerance=..., any module field for every module (sensor_range=0.1, "
        "radius=0.02 …) or lengths=[0.1, 0.1, 0.3, 0.1, 0.1, 0.1] (one per module) (default: none, the "
        "scenario's, plus a saved model's card)",
    )
    parser.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch threads for a saved SB3 model; one is fastest for these small networks",
    )
    parser.add_argument(
        "--planner-time-budget",
        type=float,
        metavar="SECONDS",
        help=f"seconds the planner may search per episode (--policy planner; default: {DEFAULT_PLANNER_TIME_BUDGET_S})",
    )
    parser.add_argument("--json", type=Path, help="write per-episode rows and the summary as JSON (default: none)")
    parser.add_argument("--csv", type=Path, help="write per-episode rows as CSV (default: none)")
    parser.add_argument(
        "--plots",
        "--out",
        dest="plots",
        type=Path,
        metavar="DIR",
        help="write the first episode's figures (path, angles, end effector, sensors, summary) into DIR "
        "(default: none)",
    )
    parser.add_argument(
        "--picture",
        type=Path,
        help="summary picture of the first episode (default: <policy>_<scenario>.png in the current directory "
        "for a single-episode run, which git ignores in the repository's root; none otherwise)",
    )
    parser.add_argument("--no-picture", action="store_true", help="write no picture for a single-episode run")
    parser.add_argument(
        "--video", type=Path, help="write a GIF (or MP4 with imageio-ffmpeg) of the first episode (default: none)"
    )
    parser.add_argument(
        "--size",
        type=parse_size,
        metavar="WxH",
        help=f"video frame size in pixels, {MIN_FRAME_SIDE} to {MAX_FRAME_SIDE} a side "
        f"(default: {DEFAULT_VIDEO_SIZE[0]}x{DEFAULT_VIDEO_SIZE[1]})",
    )
    parser.add_argument(
        "--frame-every", type=int, default=1, metavar="K", help="keep every K-th step's frame in the video"
    )
    parser.add_argument(
        "--no-progress", action="store_true", help="hide the progress bar of runs of more than one episode"
    )
    _add_mdc_options(parser)
    return parser


def parse_size(text: str) -> tuple[int, int]:
    """``"640x480"`` → ``(640, 480)``: a video frame's width and height in pixels (``argparse`` type)."""
    width, sep, height = text.strip().lower().partition("x")
    if not (sep and width.isdigit() and height.isdigit()):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels such as 640x480, got {text!r}")
    size = (int(width), int(height))
    if not all(MIN_FRAME_SIDE <= side <= MAX_FRAME_SIDE for side in size):
        raise argparse.ArgumentTypeError(
            f"each side must be {MIN_FRAME_SIDE} to {MAX_FRAME_SIDE} pixels, got {size[0]}x{size[1]}"
        )
    return size


def _check_counts(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    for flag, value in (("--episodes", args.episodes), ("--frame-every", args.frame_every)):
        if value is not None and value < 1:
            parser.error(f"{flag} must be at least 1, got {value}")
    if args.torch_threads < 1:
        parser.error(f"--torch-threads must be at least 1, got {args.torch_threads}")
    budget = args.planner_time_budget
    if budget is not None and not 0 < budget < math.inf:
        parser.error(f"--planner-time-budget must be a positive time in seconds, got {budget}")
    if budget is not None and args.policy != "planner":
        parser.error(f"--planner-time-budget does nothing with --policy {args.policy}")
    if args.size is not None and args.video is None:
        parser.error("--size sets the video frame size; it does nothing without --video")


def _seeds(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[int]:
    """The reset seeds of the run: ``seed, seed + 1, …`` or those of ``--seeds-file``."""
    if args.seeds_file is None:
        first = 0 if args.seed is None else args.seed
        return list(range(first, first + (args.episodes or 1)))
    if args.seed is not None:
        parser.error("--seed and --seeds-file exclude each other (the file lists the seeds)")
    try:
        seeds = read_seeds_file(args.seeds_file, args.scenario)
    except ValueError as err:
        parser.error(f"--seeds-file {args.seeds_file}: {err}")
    if args.episodes is not None and args.episodes > len(seeds):
        parser.error(f"--episodes {args.episodes} but --seeds-file {args.seeds_file} lists {len(seeds)} seeds")
    return seeds[: args.episodes]


def _recorded_fingerprints(path: Path) -> dict[int, str]:
    """``{seed: fingerprint}`` of a verified set's ``episodes`` records (``{}`` for a plain list)."""
    data = json.loads(path.read_text())
    records = data.get("episodes") if isinstance(data, dict) else None
    if not isinstance(records, list):
        return {}
    return {
        int(r["seed"]): str(r["fingerprint"])
        for r in records
        if isinstance(r, dict) and isinstance(r.get("seed"), int) and "fingerprint" in r
    }


def _changed_episodes(
    scenario: str, env_kwargs: Mapping[str, Any], fingerprints: Mapping[int, str], seeds: Sequence[int]
) -> list[int] | None:
    """Seeds whose episode (start pose, goal, obstacles) is no longer the one the verified set recorded.

    Env arguments (a control period, a module radius) or a changed scenario can draw other
    episodes from the same seeds, and those were never verified. ``None`` when the
    fingerprint function (``mdc_baselines.solvable``) is not available.
    """
    drawn = episode_fingerprints(scenario, env_kwargs, [seed for seed in seeds if seed in fingerprints])
    if drawn is None:
        return None
    return [seed for seed, fingerprint in drawn if fingerprint != fingerprints[seed]]


def episode_fingerprints(
    scenario: str, env_kwargs: Mapping[str, Any], seeds: Sequence[int]
) -> Iterator[tuple[int, str]] | None:
    """``(seed, fingerprint)`` of the episode (start pose, goal, obstacles) each seed draws, lazily; ``None``
    when the fingerprint function (``mdc_baselines.solvable``) is not available."""
    try:
        from mdc_baselines.solvable import episode_fingerprint
    except ImportError:
        return None

    def draw() -> Iterator[tuple[int, str]]:
        # Sampling does not depend on the physics: a kinematic env draws the same episodes, cheaply.
        kwargs = {k: v for k, v in env_kwargs.items() if k != "render_mode"}
        probe = make_env(scenario, {**kwargs, "backend": "kinematic"})
        try:
            for seed in seeds:
                probe.reset(seed=seed)
                yield seed, episode_fingerprint(probe.episode)
        finally:
            probe.close()

    return draw()


def same_episode_note(scenario: str, env_kwargs: Mapping[str, Any], seeds: Sequence[int]) -> str | None:
    """A note when every seed of a run draws one and the same episode (the paper's scenarios are fixed): a
    deterministic policy then repeats it, and the episodes' figures are alike. None otherwise."""
    drawn = episode_fingerprints(scenario, env_kwargs, seeds) if len(seeds) > 1 else None
    if drawn is None:
        return None
    first = None
    for _, fingerprint in drawn:
        first = fingerprint if first is None else first
        if fingerprint != first:
            drawn.close()
            return None
    return (
        f"note: {scenario} draws the same episode (start pose, goal, obstacles) for every seed, so a "
        f"deterministic policy runs it {len(seeds)} times alike; random_reach, random_obstacles and "
        "blocking_bars draw a new one per seed"
    )


def _check_seeds_file_episodes(
    parser: argparse.ArgumentParser, args: argparse.Namespace, env_kwargs: Mapping[str, Any], seeds: Sequence[int]
) -> int:
    """Refuse a verified set whose seeds now draw other episodes; returns how many seeds were checked."""
    if args.seeds_file is None:
        return 0
    fingerprints = _recorded_fingerprints(args.seeds_file)
    changed = _changed_episodes(args.scenario, env_kwargs, fingerprints, seeds) if fingerprints else None
    if changed:
        shown = ", ".join(map(str, changed[:5])) + (", …" if len(changed) > 5 else "")
        parser.error(
            f"--seeds-file {args.seeds_file}: {len(changed)} of {len(seeds)} seeds draw other episodes than the "
            f"verified ones (seeds {shown}; env arguments or the scenario changed): verify them again, "
            "or pass a plain JSON list to run these seeds anyway"
        )
    return 0 if changed is None else sum(seed in fingerprints for seed in seeds)


def _policy(parser: argparse.ArgumentParser, args: argparse.Namespace, config: MDCConfig | None) -> tuple[Any, str]:
    """The policy and its label in tables and rows."""
    budget = DEFAULT_PLANNER_TIME_BUDGET_S if args.planner_time_budget is None else args.planner_time_budget
    try:
        policy = make_policy(args.policy, config, torch_threads=args.torch_threads, planner_time_budget_s=budget)
    except SystemExit as err:  # make_policy's messages for its other callers; here an argparse error
        if not isinstance(err.code, str):
            raise
        parser.error(err.code.replace("\n", " "))
    except (TypeError, ValueError) as err:
        parser.error(f"--policy {args.policy}: {err}")
    if args.policy == "mdc":
        return policy, mdc_label(config or MDCConfig())
    if args.policy == "planner" and budget != DEFAULT_PLANNER_TIME_BUDGET_S:
        return policy, f"planner[time_budget_s={budget:g}]"
    return policy, getattr(policy, "name", args.policy)


def _check_outputs(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Fail before the run, not after it, when ``--json``/``--csv`` cannot be written."""
    given = {flag: path for flag, path in (("--json", args.json), ("--csv", args.csv)) if path is not None}
    if len(given) == 2 and given["--json"].resolve() == given["--csv"].resolve():
        parser.error("--json and --csv name the same file")
    for flag, path in given.items():
        if path.is_dir():
            parser.error(f"{flag} {path} is a directory")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            parser.error(f"{flag} {path}: cannot create {path.parent} ({err.strerror or err})")
        if not os.access(path.parent, os.W_OK):
            parser.error(f"{flag} {path}: {path.parent} is not writable")


def _env_kwargs(parser: argparse.ArgumentParser, args: argparse.Namespace) -> dict[str, Any]:
    """``--env-kwargs`` pairs with ``--backend`` and ``--max-cycles`` folded in (they must agree)."""
    try:
        kwargs = parse_env_kwargs([item for group in args.env_kwargs for item in group])
    except ValueError as err:
        parser.error(f"--env-kwargs: {err}")
    for flag, key in (("--backend", "backend"), ("--max-cycles", "max_cycles")):
        value = getattr(args, key)
        if value is None:
            continue
        if key in kwargs and kwargs[key] != value:
            parser.error(f"{flag} {value} and --env-kwargs {key}={kwargs[key]!r} disagree")
        kwargs[key] = value
    if "scenario" in kwargs:
        parser.error("--env-kwargs: give the scenario with --scenario")
    return kwargs


def _make_checked_env(parser: argparse.ArgumentParser, scenario: str, kwargs: Mapping[str, Any]) -> ModularArmEnv:
    """The run's env, built before any episode so a bad argument is a usage error, not a crash mid-run."""
    try:
        return make_env(scenario, kwargs)
    except (TypeError, ValueError) as err:
        parser.error(f"--env-kwargs: {' '.join(str(err).split())}")


def _abandon(
    args: argparse.Namespace,
    meta: Mapping[str, Any],
    results: Sequence[EpisodeResult],
    seeds: Sequence[int],
    error: str,
    details: Mapping[str, Any],
    code: int,
) -> None:
    """Record a run that did not finish (JSON marked incomplete, no CSV), say so on stderr, exit ``code``."""
    done = len(results)
    what = [f"{error} in episode {done + 1} of {len(seeds)} (seed {seeds[done]}); {done} finished"]
    if args.json is not None:
        write_json(args.json, meta, results, error=error, details=details)
        what.append(f'wrote {args.json} marked incomplete ("complete": false)')
    if args.csv is not None:
        stale = " (the file already there is from an earlier run)" if args.csv.exists() else ""
        what.append(f"no CSV written to {args.csv}{stale}")
    print(f"mdc-eval: error: {'; '.join(what)}", file=sys.stderr)
    raise SystemExit(code)


def _wants_picture(args: argparse.Namespace, episodes: int) -> bool:
    """Whether the run writes figures or the summary picture (by default for a single episode)."""
    return args.plots is not None or args.picture is not None or (episodes == 1 and not args.no_picture)


def _run(
    args: argparse.Namespace, env: ModularArmEnv, policy: Any, label: str, seeds: list[int], meta: Mapping[str, Any]
) -> list[EpisodeResult]:
    """Every episode, or a recorded incomplete run and a non-zero exit if one raises or the user interrupts."""
    results: list[EpisodeResult] = []
    episodes = iter_episodes(
        env,
        policy,
        seeds,
        label=label,
        record_first=_wants_picture(args, len(seeds)) or args.video is not None,
        progress=not args.no_progress and len(seeds) > 1,
    )
    try:
        for result in episodes:
            results.append(result)
    except KeyboardInterrupt:
        _abandon(args, meta, results, seeds, "interrupted", {"failed_seed": seeds[len(results)]}, 130)
    except Exception as err:  # noqa: BLE001 - any failure of a policy or the env ends the run the same way
        message = f"{type(err).__name__}: {' '.join(str(err).split())}"
        details = {"failed_seed": seeds[len(results)], "traceback": traceback.format_exc()}
        _abandon(args, meta, results, seeds, message, details, 1)
    finally:
        episodes.close()
        env.close()
    return results


def _meta(
    argv: Sequence[str] | None,
    args: argparse.Namespace,
    label: str,
    seeds: Sequence[int],
    env: ModularArmEnv,
    env_kwargs: Mapping[str, Any],
) -> dict[str, Any]:
    """What the JSON records about the run, enough to repeat it."""
    meta: dict[str, Any] = {
        "command": "mdc-eval " + " ".join(argv if argv is not None else sys.argv[1:]),
        "policy": label,
        "scenario": args.scenario,
        "episodes": len(seeds),
        "seed": None if args.seeds_file is not None else seeds[0],
        "backend": env.backend_name,
        "control_dt": env.control_dt,
        "max_cycles": env.max_cycles,
        "env_kwargs": dict(env_kwargs),
    }
    if args.seeds_file is not None:
        meta.update(seeds_file=str(args.seeds_file), seeds=list(seeds))
    if args.policy not in POLICY_NAMES:
        meta["torch_threads"] = args.torch_threads
    if args.policy == "planner":
        budget = args.planner_time_budget
        meta["planner_time_budget_s"] = DEFAULT_PLANNER_TIME_BUDGET_S if budget is None else budget
    return meta


def evaluate_command(argv: Sequence[str] | None = None, out: Callable[[str], None] = print) -> list[EpisodeResult]:
    """The ``mdc-eval`` run command; returns the episode results.

    Every argument is checked (the env built once) before the first episode: bad input is an
    argparse error (exit code 2). A run that fails or is interrupted exits non-zero (1, or 130
    on Ctrl-C) after writing its JSON marked incomplete.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    _check_counts(parser, args)
    seeds = _seeds(parser, args)
    policy, label = _policy(parser, args, _mdc_config(parser, args))
    _check_outputs(parser, args)
    env_kwargs = {**model_card_env_kwargs(args.policy), **_env_kwargs(parser, args)}
    env = _make_checked_env(parser, args.scenario, env_kwargs)
    try:
        checked = _check_seeds_file_episodes(parser, args, env_kwargs, seeds)
    except BaseException:
        env.close()
        raise
    meta = _meta(argv, args, label, seeds, env, env_kwargs)
    if args.seeds_file is not None:
        meta["seeds_file_episodes_checked"] = checked
    note = same_episode_note(args.scenario, env_kwargs, seeds)
    if note is not None:
        out(note)
    results = _run(args, env, policy, label, seeds, meta)
    if len(results) <= 10:
        for result in results:
            out(result_line(result))
    if len(results) > 1:
        if args.seeds_file is not None:
            out(f"seeds: the {len(seeds)} listed in {args.seeds_file}")
        out(format_table([table_row(label, args.scenario, aggregate(results))]))
    if args.json is not None:
        out(f"wrote {write_json(args.json, meta, results)}")
    if args.csv is not None:
        out(f"wrote {write_csv(args.csv, results)}")
    traj = results[0].trajectory
    if traj is not None and _wants_picture(args, len(results)):
        _write_pictures(args, policy, traj, out)
    if traj is not None and args.video is not None:
        size = DEFAULT_VIDEO_SIZE if args.size is None else args.size
        path, count = write_trajectory_video(traj, args.video, args.frame_every, size)
        out(f"wrote {path} ({count} frames, {size[0]}x{size[1]})")
    return results


def _write_pictures(args: argparse.Namespace, policy: Any, traj: Trajectory, out: Callable[[str], None]) -> None:
    """The first episode's figures (``--plots``) and summary picture (``--picture``, or by default for one episode)."""
    stem = f"{args.policy if args.policy in POLICY_NAMES else policy.name}_{args.scenario}"
    if args.plots is not None:
        for path in write_figures(traj, args.plots, stem):
            out(f"wrote {path}")
    if args.picture is not None or args.plots is None:
        picture = args.picture or Path(f"{stem}.png")
        out(f"wrote {plot_summary(traj, picture)}")


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: ``mdc-eval [options]`` or ``mdc-eval reproduce [options]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "reproduce":
        from mdc_baselines.reproduce import reproduce_command

        reproduce_command(argv[1:])
    else:
        evaluate_command(argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())

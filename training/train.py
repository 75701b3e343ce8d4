"""``mdc-train``: train a policy with stable-baselines3 and record everything about the run.

Examples::

    mdc-train --algo ppo --scenario random_reach --timesteps 2e6 --seed 0      # shared local policy
    mdc-train --algo ppo --env centralized --scenario random_reach            # mdc_env/ModularArm-v0
    mdc-train --algo sac --env goal --scenario random_reach                   # SAC + HER, ModularArmGoal-v0
    mdc-train --resume runs/ppo/random_reach_1 --timesteps 4e6                # continue to 4M in total
    mdc-train --scenario blocking_bars --init-from models/ppo_shared_random_reach.zip --init-log-std -1.0
    mdc-train --seeds 0-4 --jobs 2                                              # one run per seed

``--env shared`` (default) trains one policy shared by every module through
:class:`mdc_training.bridge.ModuleVecEnv`; timesteps then count **module-samples** (one
step of a 6-module arm is 6). Hyperparameters come from
``training/hyperparams/<algo>[_<env>].yml``: the ``default`` block, then the
scenario's block, then ``--params key=value`` overrides (values parsed as YAML).

Every run writes ``runs/<algo>[_<env>]/<scenario>_<n>/``: ``config.yml`` (resolved
settings and versions), ``command.txt`` (the exact command lines, one per session),
``tb/`` (TensorBoard), ``progress*.csv``, ``checkpoints/``, ``eval.csv`` (learned vs
MDC on the same seeds), ``best_model.zip``, ``final_model.zip`` and ``summary.json``
(wall time, timesteps, throughput, final evaluation). ``--init-from`` starts a run from a
saved model's weights, the ``curriculum`` key trains on scenario mixtures that change
during the run (:mod:`mdc_training.curriculum`), ``normalize_reward`` wraps the env in
``VecNormalize`` and ``--seeds`` trains one run per seed (:mod:`mdc_training.sweep`).
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import inspect
import json
import math
import platform
import re
import shlex
import sys
import time
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
import yaml
from stable_baselines3 import PPO, SAC, HerReplayBuffer
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import CSVOutputFormat, Logger, TensorBoardOutputFormat
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

import mdc_env
from mdc_baselines.cli import HelpFormatter
from mdc_baselines.legacy_names import legacy_custom_objects
from mdc_baselines.legacy_spaces import space_overrides
from mdc_env.arguments import env_arguments
from mdc_training import callbacks as training_callbacks
from mdc_training import curriculum, randomisation, sweep
from mdc_training.bridge import ModuleVecEnv, default_start_method
from mdc_training.bridge import make_vec_env as make_batched_vec_env
from mdc_training.callbacks import ComparisonEvalCallback, TimeEstimateCallback, TqdmProgressCallback, mdc_evaluator
from mdc_training.cli import ENGINES
from mdc_training.evaluation import run_gym_episodes, run_module_episodes, shared_actor
from mdc_training.features import ErrorFeaturesExtractor
from mdc_training.mixed import ConcatVecEnv
from mdc_training.wrappers import StepPenalty

__all__ = ["ALGOS", "ENV_IDS", "build_env", "load_hyperparams", "main", "make_model", "train"]

ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}
#: ``--env`` choices: the shared-policy bridge or a Gymnasium id.
ENV_IDS: dict[str, str | None] = {
    "shared": None,
    "centralized": "mdc_env/ModularArm-v0",
    "goal": "mdc_env/ModularArmGoal-v0",
}
HYPERPARAMS_DIR = Path(__file__).with_name("hyperparams")
#: Hyperparameter keys read by this script; every other key goes to the algorithm's constructor.
RUN_KEYS = (
    "policy",
    "n_timesteps",
    "n_arms",
    "n_envs",
    "n_workers",
    "start_method",
    "features",
    "vec",
    "env_kwargs",
    "eval_env_kwargs",
    "eval_freq",
    "eval_episodes",
    "eval_seed",
    "save_freq",
    "mdc_kwargs",
    "save_replay_buffer",
    "step_penalty",
    "mixed_modules",
    "domain_randomisation",
    "curriculum",
    "normalize_reward",
    "normalize_kwargs",
    "init_from",
    "init_log_std",
)
_ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU, "leaky_relu": torch.nn.LeakyReLU}
_GYM_ONLY_KWARGS = ("reward_type",)  # GoalArmEnv arguments the parallel env (MDC) does not take
VECNORMALIZE_FILE = "vecnormalize.pkl"


# -- hyperparameters --------------------------------------------------------------------------
def hyperparams_path(algo: str, env: str) -> Path:
    """``training/hyperparams/<algo>.yml`` for the shared env, ``<algo>_<env>.yml`` otherwise."""
    return HYPERPARAMS_DIR / (f"{algo}.yml" if env == "shared" else f"{algo}_{env}.yml")


def _merge(base: dict[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """Recursive dict merge: ``top`` wins; nested dicts (``env_kwargs``, ``policy_kwargs``) merge key by key."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = _merge(dict(out[key]), value)
        else:
            out[key] = value
    return out


_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")


def _numbers(value: Any) -> Any:
    """YAML 1.1 reads ``1e-3`` (no dot) as a string; turn such strings into floats, recursively."""
    if isinstance(value, str) and _NUMBER.fullmatch(value):
        return float(value)
    if isinstance(value, Mapping):
        return {k: _numbers(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_numbers(v) for v in value]
    return value


def load_hyperparams(path: Path, scenario: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``default`` block of ``path``, then the ``scenario`` block, then ``overrides``."""
    with open(path) as f:
        blocks = yaml.safe_load(f) or {}
    if "default" not in blocks:
        raise ValueError(f"{path} has no 'default' block")
    params = _merge({}, blocks["default"])
    params = _merge(params, blocks.get(scenario) or {})
    return _numbers(_merge(params, overrides or {}))


def parse_assignments(items: Sequence[str]) -> dict[str, Any]:
    """``["a=1", "b.c=[64, 64]"]`` → ``{"a": 1, "b": {"c": [64, 64]}}``; values are parsed as YAML."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise argparse.ArgumentTypeError(f"expected key=value, got {item!r}")
        key, raw = item.split("=", 1)
        value = yaml.safe_load(raw)
        node = out
        *parents, leaf = key.strip().split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def _schedule(value: Any) -> Any:
    """zoo-style ``lin_3e-4``: linear decay from 3e-4 to 0 over training; numbers pass through."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress_remaining: progress_remaining * start
    return value


def algo_kwargs(params: Mapping[str, Any]) -> dict[str, Any]:
    """The algorithm-constructor part of ``params``, with names turned into objects."""
    kwargs = {k: v for k, v in params.items() if k not in RUN_KEYS}
    for key in ("learning_rate", "clip_range"):
        if key in kwargs:
            kwargs[key] = _schedule(kwargs[key])
    policy_kwargs = dict(kwargs.get("policy_kwargs") or {})
    if isinstance(policy_kwargs.get("activation_fn"), str):
        name = policy_kwargs["activation_fn"]
        if name not in _ACTIVATIONS:
            raise ValueError(f"activation_fn must be one of {sorted(_ACTIVATIONS)}, got {name!r}")
        policy_kwargs["activation_fn"] = _ACTIVATIONS[name]
    features = params.get("features", "none")
    if features == "error":
        policy_kwargs["features_extractor_class"] = ErrorFeaturesExtractor
    elif features not in ("none", None):
        raise ValueError(f"features must be 'error' or 'none', got {features!r}")
    kwargs["policy_kwargs"] = policy_kwargs
    if kwargs.get("replay_buffer_class") == "HerReplayBuffer":
        kwargs["replay_buffer_class"] = HerReplayBuffer
    for key in ("n_timesteps", "batch_size", "n_steps", "n_epochs", "buffer_size", "learning_starts"):
        if key in kwargs and isinstance(kwargs[key], float):
            kwargs[key] = int(kwargs[key])
    return kwargs


# -- environments ------------------------------------------------------------------------------
def env_kwargs_for(scenario: str, params: Mapping[str, Any], evaluation: bool = False) -> dict[str, Any]:
    """Keyword arguments of one env: the scenario plus ``env_kwargs`` (and ``eval_env_kwargs`` for evaluation).

    The module conveniences of :func:`mdc_env.arguments.env_arguments` (``sensor_range=0.1``,
    ``lengths=[…]``) stay as given here; :func:`resolved` turns them into ``modules``.
    """
    kwargs = {"scenario": scenario, **dict(params.get("env_kwargs") or {})}
    if evaluation:
        kwargs.update(params.get("eval_env_kwargs") or {})
    return kwargs


def resolved(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``kwargs`` (with ``scenario``) with the module conveniences turned into ``modules``; others unchanged."""
    try:
        return env_arguments(kwargs["scenario"], kwargs)
    except (TypeError, ValueError) as exc:
        raise SystemExit(f"mdc-train: env_kwargs: {exc}") from exc


def _batched_vec_env(kwargs: Mapping[str, Any], num_arms: int) -> VecEnv:
    """The numpy-batched kinematic VecEnv (:func:`mdc_training.bridge.make_vec_env`)."""
    return make_batched_vec_env(num_arms=num_arms, **resolved(kwargs))


def build_env(env: str, scenario: str, params: Mapping[str, Any], stage: curriculum.Stage | None = None) -> VecEnv:
    """The training VecEnv for ``--env`` (``shared``, ``centralized`` or ``goal``), with ``step_penalty`` if set.

    ``stage`` (shared env only) replaces ``scenario`` by that curriculum stage's mixture.
    """
    venv = _base_env(env, scenario, params, stage)
    penalty = float(params.get("step_penalty", 0.0))
    return StepPenalty(venv, penalty) if penalty > 0 else venv


def _base_env(env: str, scenario: str, params: Mapping[str, Any], stage: curriculum.Stage | None) -> VecEnv:
    kwargs = env_kwargs_for(scenario, params)
    workers = int(params.get("n_workers", 0))
    start_method = params.get("start_method") or default_start_method()
    if env == "shared":
        arms = int(params.get("n_arms", 1))
        mixed = params.get("mixed_modules")
        if stage is not None:
            parts = [
                ({**kwargs, "scenario": name}, n) for name, n in curriculum.split_arms(stage.scenarios, arms).items()
            ]
        elif mixed:
            # n_arms arms of every listed module count: one policy for several morphologies.
            parts = [({**kwargs, "num_modules": int(n)}, arms) for n in mixed]
        else:
            parts = [(kwargs, arms)]
        randomise = params.get("domain_randomisation")
        batched = params.get("vec", "arms") == "batched"
        if randomise and batched:
            raise SystemExit("mdc-train: domain_randomisation needs --vec arms (it draws each arm its own models)")
        return _shared_env(parts, batched, workers, start_method, randomise)
    env_id = ENV_IDS[env]
    n_envs = int(params.get("n_envs", 1))
    kwargs = resolved(kwargs)
    if workers > 0:
        return make_vec_env(
            env_id,
            n_envs=n_envs,
            env_kwargs=kwargs,
            vec_env_cls=SubprocVecEnv,
            vec_env_kwargs={"start_method": start_method},
        )
    return make_vec_env(env_id, n_envs=n_envs, env_kwargs=kwargs, vec_env_cls=DummyVecEnv)


def _shared_env(
    parts: Sequence[tuple[dict[str, Any], int]],
    batched: bool,
    workers: int,
    start_method: str,
    randomise: Mapping[str, Any] | None = None,
) -> VecEnv:
    """One slot per module of ``arms`` arms of each ``(env kwargs, arms)`` part, parts side by side;
    ``randomise``: the ``domain_randomisation`` ranges of every arm (:mod:`mdc_training.randomisation`)."""
    if batched:
        venvs = [_batched_vec_env(kw, arms) for kw, arms in parts]
        return venvs[0] if len(venvs) == 1 else ConcatVecEnv(venvs)
    factory, extra = None, {}
    if randomise:
        try:
            randomisation.parse_ranges(randomise)  # a one-line error here, not in a worker
        except ValueError as exc:
            raise SystemExit(f"mdc-train: {exc}") from exc
        factory, extra = randomisation.randomised_env, {"domain_randomisation": dict(randomise)}
    if len(parts) == 1:
        kw, arms = parts[0]
        return ModuleVecEnv(
            {**resolved(kw), **extra},
            num_arms=arms,
            num_workers=workers,
            start_method=start_method,
            env_factory=factory,
        )
    per_arm = [{**resolved(kw), **extra} for kw, arms in parts for _ in range(arms)]
    return ModuleVecEnv(per_arm, num_workers=workers, start_method=start_method, env_factory=factory)


def _module_count(kwargs: Mapping[str, Any]) -> int:
    """Modules of the arm ``kwargs`` (with ``scenario``) builds."""
    arguments = resolved(kwargs)
    if arguments.get("modules") is not None:
        return len(arguments["modules"])
    if arguments.get("num_modules") is not None:
        return int(arguments["num_modules"])
    return mdc_env.make_scenario(arguments["scenario"]).arm.num_modules


def parse_stages(env: str, params: Mapping[str, Any]) -> tuple[curriculum.Stage, ...] | None:
    """The run's curriculum (None without the key), checked; ``SystemExit`` naming the stage and field."""
    raw = params.get("curriculum")
    if raw is None:
        return None
    if env != "shared":
        raise SystemExit("mdc-train: curriculum works with the shared env only (--env shared)")
    if params.get("mixed_modules"):
        raise SystemExit("mdc-train: curriculum cannot be combined with mixed_modules")
    arms = int(params.get("n_arms", 1))
    try:
        stages = curriculum.parse_curriculum(raw, mdc_env.SCENARIOS, arms)
    except ValueError as exc:
        raise SystemExit(f"mdc-train: {exc}") from exc
    # SB3's set_env keeps the number of slots: every stage must have as many (arms x modules).
    kwargs = dict(params.get("env_kwargs") or {})
    slots = [
        sum(
            n * _module_count({**kwargs, "scenario": name})
            for name, n in curriculum.split_arms(s.scenarios, arms).items()
        )
        for s in stages
    ]
    for i, count in enumerate(slots):
        if count != slots[0]:
            raise SystemExit(
                f"mdc-train: curriculum[{i}].scenarios: {count} slots (arms x modules) but stage 0 has {slots[0]}; "
                "every stage needs the same number"
            )
    return stages


def _normalize_kwargs(algo: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """``VecNormalize`` arguments for ``normalize_reward``: rewards only, discounted with the algorithm's gamma."""
    extra = params.get("normalize_kwargs") or {}
    if not isinstance(extra, Mapping):
        raise SystemExit(f"mdc-train: normalize_kwargs must be a mapping, got {extra!r}")
    for key in ("norm_obs", "norm_reward", "training"):
        if key in extra:
            raise SystemExit(f"mdc-train: normalize_kwargs.{key} is fixed (observations stay raw, rewards normalized)")
    gamma = params.get("gamma", inspect.signature(ALGOS[algo]).parameters["gamma"].default)
    return {"gamma": float(gamma), **extra, "norm_obs": False, "norm_reward": True}


def _normalized(venv: VecEnv, algo: str, params: Mapping[str, Any], statistics: Path | None = None) -> VecEnv:
    """``venv`` in ``VecNormalize`` when ``normalize_reward`` is on (with saved ``statistics`` if given)."""
    if not params.get("normalize_reward", False):
        return venv
    kwargs = _normalize_kwargs(algo, params)
    if statistics is not None:
        normalizer = VecNormalize.load(str(statistics), venv)
        normalizer.training = True
        return normalizer
    try:
        return VecNormalize(venv, **kwargs)
    except TypeError as exc:
        raise SystemExit(f"mdc-train: normalize_kwargs: {exc}") from exc


def _stage_builder(env: str, scenario: str, algo: str, params: Mapping[str, Any], stages: Sequence[curriculum.Stage]):
    """``(stage, previous env) → VecEnv`` for :class:`mdc_training.curriculum.CurriculumCallback`."""

    def build(index: int, previous: VecEnv) -> VecEnv:
        venv = _normalized(build_env(env, scenario, params, stages[index]), algo, params)
        if isinstance(venv, VecNormalize) and isinstance(previous, VecNormalize):
            venv.ret_rms = previous.ret_rms  # the reward scale carries over to the next stage
        return venv

    return build


# -- models -------------------------------------------------------------------------------------
def make_model(algo: str, venv: VecEnv, params: Mapping[str, Any], seed: int) -> BaseAlgorithm:
    """A fresh ``algo`` model on ``venv`` seeded with ``seed`` (CPU).

    With ``init_from`` (a saved model of the same algorithm) its policy weights replace the
    fresh ones; ``init_log_std`` then sets the action distribution's log std (PPO).
    """
    source = _load_source(algo, params["init_from"], venv) if params.get("init_from") else None
    model = ALGOS[algo](params.get("policy", "MlpPolicy"), venv, seed=seed, device="cpu", **algo_kwargs(params))
    if source is not None:
        try:
            model.policy.load_state_dict(source.policy.state_dict())
        except RuntimeError as exc:
            first = str(exc).splitlines()[0]
            raise SystemExit(
                f"mdc-train: init_from {params['init_from']}: its policy differs from the run's ({first})"
            ) from exc
    if params.get("init_log_std") is not None:
        set_log_std(model, float(params["init_log_std"]))
    return model


def _load_source(algo: str, path: str | Path, venv: VecEnv) -> BaseAlgorithm:
    """The ``init_from`` model, after checking its spaces against ``venv``'s."""
    path = Path(path)
    if not path.is_file():
        raise SystemExit(f"mdc-train: init_from {path}: no such file")
    try:
        source = ALGOS[algo].load(path, device="cpu", custom_objects=legacy_custom_objects(path))
    except Exception as exc:  # a zip of another algorithm or no model at all
        raise SystemExit(f"mdc-train: init_from {path}: cannot load it as {algo} ({type(exc).__name__})") from exc
    theirs = (source.observation_space.shape, source.action_space.shape)
    ours = (venv.observation_space.shape, venv.action_space.shape)
    if theirs != ours:
        raise SystemExit(
            f"mdc-train: init_from {path}: the model's observation/action shapes {theirs[0]}/{theirs[1]} "
            f"do not match the env's {ours[0]}/{ours[1]}"
        )
    return source


def set_log_std(model: BaseAlgorithm, value: float) -> None:
    """Set every entry of the policy's state-independent log std (PPO's ``policy.log_std``) to ``value``."""
    log_std = getattr(model.policy, "log_std", None)
    if not isinstance(log_std, torch.nn.Parameter):
        raise SystemExit("mdc-train: init_log_std needs a policy with a log_std parameter (PPO)")
    with torch.no_grad():
        log_std.fill_(value)


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _rollout_timesteps(model: BaseAlgorithm) -> int | None:
    """Timesteps ``learn`` adds per collection: ``n_steps`` per slot (PPO), ``train_freq`` steps (SAC)."""
    if hasattr(model, "n_steps"):
        return int(model.n_steps) * model.n_envs
    train_freq = getattr(model, "train_freq", None)
    if train_freq is not None and getattr(train_freq.unit, "value", "") == "step":
        return int(train_freq.frequency) * model.n_envs
    return None


def training_end(model: BaseAlgorithm, total: int) -> int:
    """The timestep at which ``learn`` stops for ``total``: SB3 collects whole rollouts, so the first one past it."""
    chunk = _rollout_timesteps(model)
    remaining = total - model.num_timesteps
    if chunk is None or remaining <= 0:
        return max(total, model.num_timesteps)
    return model.num_timesteps + math.ceil(remaining / chunk) * chunk


def _announce_rounding(model: BaseAlgorithm, total: int, end: int) -> None:
    """One line of information (nothing is wrong) when training will end past ``total``, at ``end``."""
    chunk = _rollout_timesteps(model)
    if chunk is not None and end > total:
        print(f"mdc-train: training to {end} timesteps, the first whole rollout of {chunk} past {total}")


# -- evaluation ---------------------------------------------------------------------------------
class _Evaluators:
    """Learned-policy and MDC evaluators for one run; owns the learned policy's eval env."""

    def __init__(self, env: str, scenario: str, params: Mapping[str, Any]) -> None:
        self.kind = env
        self.kwargs = resolved(env_kwargs_for(scenario, params, evaluation=True))
        self.parallel_kwargs = {k: v for k, v in self.kwargs.items() if k not in _GYM_ONLY_KWARGS}
        self.mdc_kwargs = dict(params.get("mdc_kwargs") or {})
        if env == "shared":
            self.env = mdc_env.parallel_env(**self.parallel_kwargs)
        else:
            self.env = gym.make(ENV_IDS[env], **self.kwargs)

    def learned(self, model: BaseAlgorithm, seeds: Sequence[int]):
        if self.kind == "shared":
            return run_module_episodes(self.env, shared_actor(model), seeds)
        return run_gym_episodes(self.env, lambda obs: model.predict(obs, deterministic=True)[0], seeds)

    def mdc(self):
        """MDC on the same episodes, or None (with a message) when ``mdc_baselines.mdc`` cannot be imported."""
        try:
            return mdc_evaluator(lambda: mdc_env.parallel_env(**self.parallel_kwargs), **self.mdc_kwargs)
        except ImportError as exc:
            print(f"mdc-train: MDC comparison disabled ({exc})", file=sys.stderr)
            return None

    def close(self) -> None:
        self.env.close()


# -- run directories ------------------------------------------------------------------------------
def new_run_dir(log_folder: Path, algo: str, env: str, scenario: str) -> Path:
    """``<log_folder>/<algo>[_<env>]/<scenario>_<n>`` with ``n`` one more than any existing run."""
    parent = log_folder / (algo if env == "shared" else f"{algo}_{env}")
    parent.mkdir(parents=True, exist_ok=True)
    taken = [int(m.group(1)) for p in parent.iterdir() if (m := re.fullmatch(rf"{re.escape(scenario)}_(\d+)", p.name))]
    run_dir = parent / f"{scenario}_{max(taken, default=0) + 1}"
    run_dir.mkdir()
    return run_dir


def saved_models(run_dir: Path) -> dict[Path, int]:
    """Every saved model of a run with its timesteps: checkpoints, and ``final_model.zip`` once summarized."""
    steps = {}
    for path in (run_dir / "checkpoints").glob("model_*_steps.zip"):
        match = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
        if match:
            steps[path] = int(match.group(1))
    summary = run_dir / "summary.json"
    final = run_dir / "final_model.zip"
    if final.exists() and summary.exists():
        steps[final] = int(json.loads(summary.read_text())["num_timesteps"])
    return steps


def latest_checkpoint(run_dir: Path) -> Path:
    """The most advanced saved model of a run: the last checkpoint, or ``final_model.zip`` if at least as far."""
    steps = saved_models(run_dir)
    if not steps:
        raise SystemExit(f"mdc-train: nothing to resume in {run_dir} (no checkpoints or final model)")
    return max(steps, key=lambda p: (steps[p], p.name == "final_model.zip"))


def _companion(checkpoint: Path, kind: str, extension: str) -> Path:
    """The file SB3's ``CheckpointCallback`` saves next to ``model_<t>_steps.zip`` (``model_<kind>_<t>_steps``)."""
    return checkpoint.with_name(checkpoint.name.replace("model_", f"model_{kind}_")).with_suffix(extension)


def _vecnormalize_of(checkpoint: Path) -> Path:
    """Reward-normalization statistics saved with ``checkpoint``."""
    if checkpoint.name == "final_model.zip":
        return checkpoint.with_name(VECNORMALIZE_FILE)
    return _companion(checkpoint, "vecnormalize", ".pkl")


def _has_eval_row(run_dir: Path, timesteps: int) -> bool:
    path = run_dir / "eval.csv"
    if not path.exists():
        return False
    with open(path, newline="") as f:
        return any(float(row["timesteps"]) == timesteps for row in csv.DictReader(f))


def _logger(run_dir: Path, session: int) -> Logger:
    csv_name = "progress.csv" if session == 1 else f"progress_{session}.csv"
    return Logger(
        str(run_dir), [CSVOutputFormat(str(run_dir / csv_name)), TensorBoardOutputFormat(str(run_dir / "tb"))]
    )


def _versions() -> dict[str, str]:
    return {
        "python": platform.python_version(),
        "mdc_env": mdc_env.__version__,
        "stable_baselines3": stable_baselines3.__version__,
        "torch": str(torch.__version__),
        "numpy": str(np.__version__),
        "gymnasium": gym.__version__,
    }


# -- training -------------------------------------------------------------------------------------
def train(
    run_dir: Path,
    config: dict[str, Any],
    command: str,
    resume: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Build the env and model from ``config``, learn up to ``config["timesteps"]``, save and evaluate.

    Returns the summary written to ``summary.json``.
    """
    algo, env, scenario, seed = config["algo"], config["env"], config["scenario"], int(config["seed"])
    params = config["hyperparams"]
    total = int(config["timesteps"])
    stages = parse_stages(env, params)
    with open(run_dir / "command.txt", "a") as f:
        f.write(command + "\n")
    session = len((run_dir / "command.txt").read_text().splitlines())
    checkpoint = latest_checkpoint(run_dir) if resume else None
    start = saved_models(run_dir)[checkpoint] if checkpoint is not None else 0
    stage = curriculum.begin(stages, run_dir / curriculum.CURRICULUM_CSV, start) if stages else None
    venv = build_env(env, scenario, params, stages[stage] if stages else None)
    venv = _normalized(venv, algo, params, _saved_statistics(checkpoint, params))
    evaluators = _Evaluators(env, scenario, params)
    model: BaseAlgorithm | None = None
    try:
        if checkpoint is not None:
            # A checkpoint saved with the earlier ±inf observation bounds takes the env's finite ones.
            custom = legacy_custom_objects(checkpoint) | space_overrides(checkpoint, venv.observation_space)
            model = ALGOS[algo].load(checkpoint, env=venv, device="cpu", custom_objects=custom)
            replay = _companion(checkpoint, "replay_buffer", ".pkl")
            if hasattr(model, "load_replay_buffer") and replay.exists():
                model.load_replay_buffer(replay)
            # New episodes after resuming, still a function of the seed.
            venv.seed(seed + model.num_timesteps)
            print(f"mdc-train: resuming {checkpoint} at {model.num_timesteps} timesteps")
        else:
            model = make_model(algo, venv, params, seed)
        model.set_logger(_logger(run_dir, session))
        # A resumed or warm-started run is evaluated where it starts, so eval.csv shows that point.
        warm_start = checkpoint is None and bool(params.get("init_from"))
        resumed_unevaluated = checkpoint is not None and not _has_eval_row(run_dir, model.num_timesteps)
        end = training_end(model, total)
        callbacks = _callbacks(run_dir, params, venv, evaluators, end, progress, warm_start or resumed_unevaluated)
        if stages:
            builder = _stage_builder(env, scenario, algo, params, stages)
            callbacks.append(
                curriculum.CurriculumCallback(stages, stage, builder, seed, run_dir / curriculum.CURRICULUM_CSV)
            )
        _announce_rounding(model, total, end)
        remaining = max(total - model.num_timesteps, 0)
        start_steps = model.num_timesteps
        started = time.perf_counter()
        model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=not resume)
        wall = time.perf_counter() - started
        model.save(run_dir / "final_model.zip")
        normalizer = model.get_vec_normalize_env()
        if normalizer is not None:
            normalizer.save(str(run_dir / VECNORMALIZE_FILE))
        final_eval = _final_eval(callbacks, model, int(params.get("eval_episodes", 0)))
        summary = _summary(run_dir, model, start_steps, wall, final_eval)
    finally:
        evaluators.close()
        # After a curriculum switch the model holds the current env; the first one is closed already.
        current = model.get_env() if model is not None else None
        (current if current is not None else venv).close()
    return summary


def _saved_statistics(checkpoint: Path | None, params: Mapping[str, Any]) -> Path | None:
    """The reward-normalization statistics to resume with, or None (new run, option off, or not saved)."""
    if checkpoint is None or not params.get("normalize_reward", False):
        return None
    path = _vecnormalize_of(checkpoint)
    if not path.exists():
        print(f"mdc-train: {path} not found; reward normalization starts from fresh statistics", file=sys.stderr)
        return None
    return path


class _EvaluateAtStart(BaseCallback):
    """One evaluation before the first rollout (after ``evaluation`` has seen the starting timestep)."""

    def __init__(self, evaluation: ComparisonEvalCallback) -> None:
        super().__init__()
        self.evaluation = evaluation

    def _on_training_start(self) -> None:
        self.evaluation.evaluate_now()

    def _on_step(self) -> bool:
        return True


def _callbacks(
    run_dir: Path,
    params: Mapping[str, Any],
    venv: VecEnv,
    evaluators: _Evaluators,
    total: int,
    progress: bool,
    evaluate_at_start: bool = False,
) -> list[BaseCallback]:
    eval_episodes = int(params.get("eval_episodes", 0))
    seeds = range(int(params.get("eval_seed", 1_000_000)), int(params.get("eval_seed", 1_000_000)) + eval_episodes)
    evaluation = ComparisonEvalCallback(
        evaluators.learned,
        evaluators.mdc() if eval_episodes > 0 else None,
        seeds,
        eval_freq=int(params.get("eval_freq", 0)) if eval_episodes > 0 else 0,
        run_dir=run_dir,
    )
    callbacks: list[BaseCallback] = [
        CheckpointCallback(
            save_freq=max(int(params.get("save_freq", 100_000)) // venv.num_envs, 1),
            save_path=str(run_dir / "checkpoints"),
            name_prefix="model",
            save_replay_buffer=bool(params.get("save_replay_buffer", False)),
            save_vecnormalize=bool(params.get("normalize_reward", False)),
        ),
        evaluation,
    ]
    if evaluate_at_start and eval_episodes > 0:
        callbacks.append(_EvaluateAtStart(evaluation))
    reward_terms = getattr(training_callbacks, "RewardTermsCallback", None)
    if reward_terms is not None:
        callbacks.append(reward_terms())
    if progress:
        callbacks.append(TqdmProgressCallback(total))
    else:  # the progress bar shows an ETA; without it, one line says how long the run will take
        callbacks.append(TimeEstimateCallback(total))
    return callbacks


def _final_eval(callbacks: Sequence[BaseCallback], model: BaseAlgorithm, episodes: int) -> dict[str, float] | None:
    """The evaluation of the final model: the last periodic one if it was at the final step, else a new one."""
    if episodes <= 0:
        return None
    eval_cb = next(c for c in callbacks if isinstance(c, ComparisonEvalCallback))
    if eval_cb.history and eval_cb.history[-1]["timesteps"] == model.num_timesteps:
        return eval_cb.history[-1]
    return eval_cb.evaluate_now()


def _json_safe(value: Any) -> Any:
    """NaN/inf → None, recursively, so summary.json is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _json_safe(v) for k, v in value.items()}
    return value


def _summary(
    run_dir: Path, model: BaseAlgorithm, start_steps: int, wall: float, final_eval: dict[str, float] | None
) -> dict[str, Any]:
    path = run_dir / "summary.json"
    previous = json.loads(path.read_text()) if path.exists() else {}
    steps = model.num_timesteps - start_steps
    summary = {
        "num_timesteps": int(model.num_timesteps),
        "wall_seconds": float(previous.get("wall_seconds", 0.0)) + wall,
        "sessions": int(previous.get("sessions", 0)) + 1,
        "last_session_timesteps_per_second": steps / wall if wall > 0 else math.nan,
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "final_eval": final_eval,
    }
    path.write_text(json.dumps(_json_safe(summary), indent=2, allow_nan=False) + "\n")
    return summary


# -- command line ---------------------------------------------------------------------------------
#: Where options without a value of their own take it from.
_FROM_YAML = "default: the hyperparameter file's blocks"

DESCRIPTION = """Train a policy for the modular arm, with stable-baselines3 on this machine (--engine sb3, the
default) or Ray RLlib on a local Ray or a cluster (--engine rllib), and record the run in
<log-folder>/<algo>[_<env>]/<scenario>_<n>/ (ppo_rllib/<scenario>_<n>/ for rllib: config, command,
TensorBoard, checkpoints, evaluations against MDC, models, summary). Hyperparameters: the default block
of the YAML file, then the scenario's block, then --params and the options below. See docs/training.md."""

EPILOG = """examples:
  mdc-train --algo ppo --scenario random_reach --timesteps 2e6 --seed 0
  mdc-train --algo sac --env goal --scenario random_reach
  mdc-train --resume runs/ppo/random_reach_1 --timesteps 4e6     # continue to 4M in total
  mdc-train --seeds 0-4 --jobs 2                                 # one run per seed
  mdc-train --engine rllib --address HEAD_IP:6379 --workers 24   # RLlib on a Ray cluster"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mdc-train", description=DESCRIPTION, epilog=EPILOG, formatter_class=HelpFormatter
    )
    parser.add_argument(
        "--engine",
        choices=ENGINES,
        default="sb3",
        help="sb3 (stable-baselines3, this machine) or rllib (Ray RLlib multi-agent PPO, a local Ray or a "
        "cluster: --address; the rllib extra; hyperparameters training/hyperparams/ppo_rllib.yml)",
    )
    parser.add_argument(
        "--address",
        metavar="HOST:PORT",
        help="--engine rllib: join the Ray cluster whose head is at HOST:PORT (`ray start --head`) "
        "(default: an embedded local Ray)",
    )
    parser.add_argument("--algo", choices=sorted(ALGOS), default="ppo", help="stable-baselines3 algorithm")
    parser.add_argument(
        "--env",
        default="shared",
        help="shared (one policy for every module), centralized (mdc_env/ModularArm-v0) "
        "or goal (mdc_env/ModularArmGoal-v0, e.g. SAC+HER); the Gymnasium ids are accepted too",
    )
    parser.add_argument(
        "--scenario",
        default="random_reach",
        choices=mdc_env.SCENARIOS,
        metavar="NAME",
        help=f"scenario to train on: {', '.join(mdc_env.SCENARIOS)}",
    )
    parser.add_argument(
        "--timesteps",
        type=float,
        help="total timesteps, module-samples for --env shared (default: n_timesteps of the hyperparameter "
        "file's blocks, else 1e6; with --resume the run's recorded total)",
    )
    seeds = parser.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=int, help="random seed of the run (default: 0)")
    seeds.add_argument(
        "--seeds",
        metavar="LIST",
        help="one run per seed, e.g. 0-4 or 0,2,5, in <run>/seed_<s>/, see --jobs (default: one run, --seed)",
    )
    parser.add_argument("--jobs", type=int, default=1, help="--seeds: runs trained at once, in subprocesses")
    parser.add_argument(
        "--hyperparams",
        type=Path,
        metavar="YAML",
        help="hyperparameter file (default: training/hyperparams/<algo>[_<env>].yml)",
    )
    parser.add_argument(
        "--params",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="override hyperparameters, values parsed as YAML, dots for nested keys (policy_kwargs.net_arch=[64]; "
        f"{_FROM_YAML})",
    )
    parser.add_argument(
        "--env-kwargs",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help=f"override env keyword arguments (env_kwargs), values parsed as YAML ({_FROM_YAML})",
    )
    parser.add_argument(
        "--workers", type=int, metavar="N", help=f"subprocess workers, n_workers; 0 runs in-process ({_FROM_YAML})"
    )
    parser.add_argument("--arms", type=int, metavar="N", help=f"arms in the shared VecEnv, n_arms ({_FROM_YAML})")
    parser.add_argument(
        "--vec",
        choices=("arms", "batched"),
        help=f"shared env: arms (ModuleVecEnv) or batched (mdc_env.vector, kinematic) ({_FROM_YAML}, else arms)",
    )
    parser.add_argument(
        "--eval-freq",
        type=int,
        metavar="STEPS",
        help=f"timesteps between evaluations, 0: only at the end ({_FROM_YAML}, else 0)",
    )
    parser.add_argument(
        "--eval-episodes",
        type=int,
        metavar="N",
        help=f"episodes per evaluation, 0: no evaluation ({_FROM_YAML}, else 0)",
    )
    parser.add_argument(
        "--log-folder", type=Path, default=Path("runs"), metavar="DIR", help="where new run directories go"
    )
    parser.add_argument(
        "--resume",
        type=Path,
        metavar="RUN_DIR",
        help="continue a run (or a --seeds sweep) from its latest checkpoint with its recorded settings; only "
        "--timesteps, --no-progress and, for a sweep, --jobs may be given with it (default: a new run)",
    )
    parser.add_argument(
        "--init-from",
        type=Path,
        metavar="MODEL_ZIP",
        help=f"start a new run from a saved model's weights, init_from ({_FROM_YAML}, else random weights)",
    )
    parser.add_argument(
        "--init-log-std",
        type=float,
        metavar="X",
        help=f"set the policy's action log std to X at the start, PPO only, init_log_std ({_FROM_YAML})",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _normalise_env(name: str) -> str:
    for key, env_id in ENV_IDS.items():
        if name in (key, env_id):
            return key
    raise SystemExit(f"mdc-train: --env must be one of {list(ENV_IDS)} or {[i for i in ENV_IDS.values() if i]}")


#: The options that stand for hyperparameter keys (option attribute, key) with the SB3 engine.
SB3_OPTION_KEYS = (
    ("workers", "n_workers"),
    ("arms", "n_arms"),
    ("vec", "vec"),
    ("eval_freq", "eval_freq"),
    ("eval_episodes", "eval_episodes"),
    ("init_log_std", "init_log_std"),
)


def cli_overrides(args: argparse.Namespace, option_keys: Sequence[tuple[str, str]]) -> dict[str, Any]:
    """``--params``, then the options given that stand for keys (``option_keys``: an engine's names for
    them) and ``--env-kwargs``: what overrides the hyperparameter file's blocks."""
    overrides = parse_assignments(args.params)
    for attr, key in option_keys:
        if getattr(args, attr) is not None:
            overrides[key] = getattr(args, attr)
    if args.env_kwargs:
        overrides["env_kwargs"] = parse_assignments(args.env_kwargs)
    return overrides


def _cli_overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides = cli_overrides(args, SB3_OPTION_KEYS)
    if args.init_from is not None:
        overrides["init_from"] = str(args.init_from)
    return overrides


def _new_config(args: argparse.Namespace) -> dict[str, Any]:
    env = _normalise_env(args.env)
    if args.algo == "ppo" and env == "goal":
        raise SystemExit("mdc-train: --env goal is for off-policy HER (use --algo sac)")
    path = args.hyperparams or hyperparams_path(args.algo, env)
    if not path.exists():
        raise SystemExit(f"mdc-train: no hyperparameter file {path}")
    params = load_hyperparams(path, args.scenario, _cli_overrides(args))
    _check_params(args.algo, env, params)
    timesteps = args.timesteps if args.timesteps is not None else params.get("n_timesteps", 1e6)
    config = {
        "algo": args.algo,
        "env": env,
        "env_id": ENV_IDS[env],
        "scenario": args.scenario,
        "seed": 0 if args.seed is None else args.seed,
        "timesteps": int(float(timesteps)),
        "hyperparams_file": str(path),
        "hyperparams": params,
        "versions": _versions(),
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if params.get("init_from"):
        source = Path(params["init_from"])
        config["init_from"] = {"path": str(source), "sha256": file_sha256(source)}
    if params.get("init_log_std") is not None:
        config["init_log_std"] = float(params["init_log_std"])
    return config


def _check_params(algo: str, env: str, params: Mapping[str, Any]) -> None:
    """The new options' inputs, checked before a run directory is made (one-line ``SystemExit`` naming the key)."""
    parse_stages(env, params)
    if params.get("normalize_reward", False):
        _normalize_kwargs(algo, params)
    if params.get("init_from") and not Path(params["init_from"]).is_file():
        raise SystemExit(f"mdc-train: init_from {params['init_from']}: no such file")
    log_std = params.get("init_log_std")
    if log_std is not None and (isinstance(log_std, bool) or not isinstance(log_std, (int, float))):
        raise SystemExit(f"mdc-train: init_log_std must be a number, got {log_std!r}")
    if log_std is not None and algo != "ppo":
        raise SystemExit("mdc-train: init_log_std needs --algo ppo (SAC's log std is an output of its actor)")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mdc-train``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    if args.engine == "rllib" or (args.resume is not None and recorded_engine(args.resume) == "rllib"):
        from mdc_training import rllib_engine

        return rllib_engine.main(argv)
    if args.address is not None:
        raise SystemExit("mdc-train: --address joins a Ray cluster, which only --engine rllib uses")
    # One thread: small MLPs gain nothing from more, and the machine's cores belong to the env workers.
    torch.set_num_threads(1)
    command = shlex.join(["mdc-train", *argv])
    if args.jobs < 1:
        raise SystemExit(f"mdc-train: --jobs must be at least 1, got {args.jobs}")
    if args.resume is not None:
        _refuse_unapplied_resume_options(argv, sweep.is_sweep(args.resume))
        if sweep.is_sweep(args.resume):
            return _resume_sweep(args, command)
        run_dir = args.resume
        config_path = run_dir / "config.yml"
        if not config_path.exists():
            raise SystemExit(f"mdc-train: {config_path} not found; --resume takes a run directory")
        config = yaml.safe_load(config_path.read_text())
        if args.timesteps is not None:
            config["timesteps"] = int(args.timesteps)
            config_path.write_text(yaml.safe_dump(config, sort_keys=False))
    else:
        seeds = _parse_seeds(args.seeds) if args.seeds is not None else None
        config = _new_config(args)
        run_dir = new_run_dir(args.log_folder, config["algo"], config["env"], config["scenario"])
        if seeds is not None:
            sweep.write_sweep_file(run_dir, seeds, config)
            return _run_sweep(run_dir, command, args)
        (run_dir / "config.yml").write_text(yaml.safe_dump(config, sort_keys=False))
    print(f"mdc-train: run directory {run_dir}")
    summary = train(run_dir, config, command, resume=args.resume is not None, progress=not args.no_progress)
    print(summary_line(summary, f"model {run_dir / 'final_model.zip'}"))
    return 0


def summary_line(summary: Mapping[str, Any], where: str) -> str:
    """mdc-train's last line: timesteps, wall time, the final evaluation (and MDC's) and ``where`` the model is."""
    final = summary.get("final_eval") or {}
    line = f"mdc-train: {summary['num_timesteps']} timesteps in {summary['wall_seconds']:.0f} s"
    if final:
        line += f"; eval success {final['success_rate']:.2f}"
        if "mdc_success_rate" in final:
            line += f" (MDC {final['mdc_success_rate']:.2f})"
    return f"{line}; {where}"


def recorded_engine(run_dir: Path) -> str:
    """The engine that made the run at ``run_dir`` (its ``config.yml``'s ``engine``; runs without one are SB3's)."""
    path = run_dir / "config.yml"
    if not path.is_file():
        return "sb3"
    config = yaml.safe_load(path.read_text()) or {}
    return str(config.get("engine", "sb3")) if isinstance(config, dict) else "sb3"


#: What ``--resume`` applies: everything else comes from the run's (or sweep's) recorded configuration.
_RESUME_OPTIONS = ("resume", "timesteps", "no_progress", "engine")
#: A sweep's resume also trains several seeds at once.
_RESUME_SWEEP_OPTIONS = (*_RESUME_OPTIONS, "jobs")


def _given_options(argv: Sequence[str]) -> dict[str, str]:
    """``{dest: flag}`` of the options on the command line ``argv``, whatever their values."""
    parser = build_parser()
    for action in parser._actions:
        action.default = argparse.SUPPRESS  # so only what argv sets lands in the namespace
    given = vars(parser.parse_args(argv))
    flags = {action.dest: action.option_strings[0] for action in parser._actions if action.option_strings}
    return {dest: flags[dest] for dest in given}


def _refuse_unapplied_resume_options(argv: Sequence[str], is_sweep: bool) -> None:
    """Stop with one line naming the options given with ``--resume`` that it would silently ignore."""
    applied = _RESUME_SWEEP_OPTIONS if is_sweep else _RESUME_OPTIONS
    ignored = [flag for dest, flag in _given_options(argv).items() if dest not in applied]
    if ignored:
        kept = "--timesteps, --no-progress and --jobs" if is_sweep else "--timesteps and --no-progress"
        what = "sweep" if is_sweep else "run"
        raise SystemExit(
            f"mdc-train: --resume continues a {what} with its recorded settings, so {', '.join(ignored)} would "
            f"not apply; only {kept} do with --resume (start a new run to change the others)"
        )


def _parse_seeds(text: str) -> list[int]:
    try:
        return sweep.parse_seeds(text)
    except ValueError as exc:
        raise SystemExit(f"mdc-train: {exc}") from exc


def _resume_sweep(args: argparse.Namespace, command: str) -> int:
    """``--resume <sweep dir>``: the unfinished seeds, with ``--timesteps`` as the new total if given."""
    if args.timesteps is not None:
        seeds, config = sweep.read_sweep_file(args.resume)
        sweep.write_sweep_file(args.resume, seeds, {**config, "timesteps": int(args.timesteps)})
    return _run_sweep(args.resume, command, args)


def _run_sweep(sweep_dir: Path, command: str, args: argparse.Namespace) -> int:
    print(f"mdc-train: sweep directory {sweep_dir}")
    summary = sweep.run_sweep(
        train, sweep_dir, command, jobs=args.jobs, progress=not args.no_progress, start_method=default_start_method()
    )
    for line in sweep.summary_lines(summary):
        print(line)
    print(f"mdc-train: {sweep_dir / sweep.SWEEP_SUMMARY_FILE}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

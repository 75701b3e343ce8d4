"""``mdc-train``: train a policy with stable-baselines3 and record everything about the run.

Examples::

    mdc-train --algo ppo --scenario random_reach --timesteps 2e6 --seed 0      # shared local policy
    mdc-train --algo ppo --env centralized --scenario random_reach            # mdc_env/ModularArm-v0
    mdc-train --algo sac --env goal --scenario random_reach                   # SAC + HER, ModularArmGoal-v0
    mdc-train --resume runs/ppo/random_reach_1 --timesteps 4e6                # continue to 4M in total

``--env shared`` (default) trains one policy shared by every module through
:class:`training.bridge.ModuleVecEnv`; timesteps then count **module-samples** (one
step of a 6-module arm is 6). Hyperparameters come from
``training/hyperparams/<algo>[_<env>].yml``: the ``default`` block, then the
scenario's block, then ``--params key=value`` overrides (values parsed as YAML).

Every run writes ``runs/<algo>[_<env>]/<scenario>_<n>/``: ``config.yml`` (resolved
settings and versions), ``command.txt`` (the exact command lines, one per session),
``tb/`` (TensorBoard), ``progress*.csv``, ``checkpoints/``, ``eval.csv`` (learned vs
MDC on the same seeds), ``best_model.zip``, ``final_model.zip`` and ``summary.json``
(wall time, timesteps, throughput, final evaluation).
"""

from __future__ import annotations

import argparse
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
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

import mdc_env
from training.bridge import ModuleVecEnv, default_start_method
from training.callbacks import ComparisonEvalCallback, TqdmProgressCallback, mdc_evaluator
from training.evaluation import run_gym_episodes, run_module_episodes, shared_actor
from training.features import ErrorFeaturesExtractor
from training.mixed import ConcatVecEnv
from training.wrappers import StepPenalty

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
)
_ACTIVATIONS = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU, "elu": torch.nn.ELU, "leaky_relu": torch.nn.LeakyReLU}
_GYM_ONLY_KWARGS = ("reward_type",)  # GoalArmEnv arguments the parallel env (MDC) does not take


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
    """Keyword arguments of one env: the scenario plus ``env_kwargs`` (and ``eval_env_kwargs`` for evaluation)."""
    kwargs = {"scenario": scenario, **dict(params.get("env_kwargs") or {})}
    if evaluation:
        kwargs.update(params.get("eval_env_kwargs") or {})
    return kwargs


def _batched_vec_env(kwargs: Mapping[str, Any], num_arms: int) -> VecEnv:
    """The numpy-batched kinematic VecEnv of :mod:`mdc_env.vector`, if that module exists."""
    try:
        from mdc_env import vector
    except ImportError as exc:
        raise SystemExit("--vec batched needs mdc_env/vector.py (the batched kinematic backend)") from exc
    return vector.make_vec_env(num_arms=num_arms, **kwargs)


def build_env(env: str, scenario: str, params: Mapping[str, Any]) -> VecEnv:
    """The training VecEnv for ``--env`` (``shared``, ``centralized`` or ``goal``), with ``step_penalty`` if set."""
    venv = _base_env(env, scenario, params)
    penalty = float(params.get("step_penalty", 0.0))
    return StepPenalty(venv, penalty) if penalty > 0 else venv


def _base_env(env: str, scenario: str, params: Mapping[str, Any]) -> VecEnv:
    kwargs = env_kwargs_for(scenario, params)
    workers = int(params.get("n_workers", 0))
    start_method = params.get("start_method") or default_start_method()
    if env == "shared":
        arms = int(params.get("n_arms", 1))
        mixed = params.get("mixed_modules")
        batched = params.get("vec", "arms") == "batched"
        if mixed:
            # n_arms arms of every listed module count: one policy for several morphologies.
            per_size = [{**kwargs, "num_modules": int(n)} for n in mixed]
            if batched:
                return ConcatVecEnv([_batched_vec_env(kw, arms) for kw in per_size])
            per_arm = [kw for kw in per_size for _ in range(arms)]
            return ModuleVecEnv(per_arm, num_workers=workers, start_method=start_method)
        if batched:
            return _batched_vec_env(kwargs, arms)
        return ModuleVecEnv(kwargs, num_arms=arms, num_workers=workers, start_method=start_method)
    env_id = ENV_IDS[env]
    n_envs = int(params.get("n_envs", 1))
    if workers > 0:
        return make_vec_env(
            env_id,
            n_envs=n_envs,
            env_kwargs=kwargs,
            vec_env_cls=SubprocVecEnv,
            vec_env_kwargs={"start_method": start_method},
        )
    return make_vec_env(env_id, n_envs=n_envs, env_kwargs=kwargs, vec_env_cls=DummyVecEnv)


def make_model(algo: str, venv: VecEnv, params: Mapping[str, Any], seed: int) -> BaseAlgorithm:
    """A fresh ``algo`` model on ``venv`` seeded with ``seed`` (CPU)."""
    return ALGOS[algo](params.get("policy", "MlpPolicy"), venv, seed=seed, device="cpu", **algo_kwargs(params))


# -- evaluation ---------------------------------------------------------------------------------
class _Evaluators:
    """Learned-policy and MDC evaluators for one run; owns the learned policy's eval env."""

    def __init__(self, env: str, scenario: str, params: Mapping[str, Any]) -> None:
        self.kind = env
        self.kwargs = env_kwargs_for(scenario, params, evaluation=True)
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
        """MDC on the same episodes, or None (with a message) when ``baselines.mdc`` cannot be imported."""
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


def latest_checkpoint(run_dir: Path) -> Path:
    """The most advanced saved model of a run: the last checkpoint, or ``final_model.zip`` if at least as far."""
    steps = {}
    for path in (run_dir / "checkpoints").glob("model_*_steps.zip"):
        match = re.fullmatch(r"model_(\d+)_steps\.zip", path.name)
        if match:
            steps[path] = int(match.group(1))
    summary = run_dir / "summary.json"
    final = run_dir / "final_model.zip"
    if final.exists() and summary.exists():
        steps[final] = int(json.loads(summary.read_text())["num_timesteps"])
    if not steps:
        raise SystemExit(f"mdc-train: nothing to resume in {run_dir} (no checkpoints or final model)")
    return max(steps, key=lambda p: (steps[p], p.name == "final_model.zip"))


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
    with open(run_dir / "command.txt", "a") as f:
        f.write(command + "\n")
    session = len((run_dir / "command.txt").read_text().splitlines())
    venv = build_env(env, scenario, params)
    evaluators = _Evaluators(env, scenario, params)
    try:
        if resume:
            checkpoint = latest_checkpoint(run_dir)
            model = ALGOS[algo].load(checkpoint, env=venv, device="cpu")
            replay = checkpoint.with_name(checkpoint.name.replace("model_", "model_replay_buffer_")).with_suffix(".pkl")
            if hasattr(model, "load_replay_buffer") and replay.exists():
                model.load_replay_buffer(replay)
            # New episodes after resuming, still a function of the seed.
            venv.seed(seed + model.num_timesteps)
            print(f"mdc-train: resuming {checkpoint} at {model.num_timesteps} timesteps")
        else:
            model = make_model(algo, venv, params, seed)
        model.set_logger(_logger(run_dir, session))
        callbacks = _callbacks(run_dir, params, venv, evaluators, total, progress)
        remaining = max(total - model.num_timesteps, 0)
        start_steps = model.num_timesteps
        started = time.perf_counter()
        model.learn(remaining, callback=CallbackList(callbacks), reset_num_timesteps=not resume)
        wall = time.perf_counter() - started
        model.save(run_dir / "final_model.zip")
        final_eval = _final_eval(callbacks, model, int(params.get("eval_episodes", 0)))
        summary = _summary(run_dir, model, start_steps, wall, final_eval)
    finally:
        evaluators.close()
        venv.close()
    return summary


def _callbacks(
    run_dir: Path,
    params: Mapping[str, Any],
    venv: VecEnv,
    evaluators: _Evaluators,
    total: int,
    progress: bool,
) -> list[BaseCallback]:
    eval_episodes = int(params.get("eval_episodes", 0))
    seeds = range(int(params.get("eval_seed", 1_000_000)), int(params.get("eval_seed", 1_000_000)) + eval_episodes)
    callbacks: list[BaseCallback] = [
        CheckpointCallback(
            save_freq=max(int(params.get("save_freq", 100_000)) // venv.num_envs, 1),
            save_path=str(run_dir / "checkpoints"),
            name_prefix="model",
            save_replay_buffer=bool(params.get("save_replay_buffer", False)),
        ),
        ComparisonEvalCallback(
            evaluators.learned,
            evaluators.mdc() if eval_episodes > 0 else None,
            seeds,
            eval_freq=int(params.get("eval_freq", 0)) if eval_episodes > 0 else 0,
            run_dir=run_dir,
        ),
    ]
    if progress:
        callbacks.append(TqdmProgressCallback(total))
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
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mdc-train",
        description="Train a policy for the modular arm with stable-baselines3 (see docs/training.md).",
    )
    parser.add_argument("--algo", choices=sorted(ALGOS), default="ppo")
    parser.add_argument(
        "--env",
        default="shared",
        help="shared (one policy for every module, default), centralized (mdc_env/ModularArm-v0) "
        "or goal (mdc_env/ModularArmGoal-v0, e.g. SAC+HER); the Gymnasium ids are accepted too",
    )
    parser.add_argument("--scenario", default="random_reach", choices=mdc_env.SCENARIOS)
    parser.add_argument("--timesteps", type=float, help="total timesteps (module-samples for --env shared)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hyperparams", type=Path, help="YAML file (default training/hyperparams/<algo>[_<env>].yml)")
    parser.add_argument("--params", nargs="+", default=[], metavar="KEY=VALUE", help="override hyperparameters")
    parser.add_argument(
        "--env-kwargs", nargs="+", default=[], metavar="KEY=VALUE", help="override env keyword arguments"
    )
    parser.add_argument("--workers", type=int, help="subprocess workers (overrides n_workers)")
    parser.add_argument("--arms", type=int, help="arms in the shared VecEnv (overrides n_arms)")
    parser.add_argument("--vec", choices=("arms", "batched"), help="shared env: ModuleVecEnv or mdc_env.vector")
    parser.add_argument("--eval-freq", type=int, help="timesteps between evaluations (0: only at the end)")
    parser.add_argument("--eval-episodes", type=int, help="episodes per evaluation (0: no evaluation)")
    parser.add_argument("--log-folder", type=Path, default=Path("runs"))
    parser.add_argument("--resume", type=Path, metavar="RUN_DIR", help="continue a run from its latest checkpoint")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _normalise_env(name: str) -> str:
    for key, env_id in ENV_IDS.items():
        if name in (key, env_id):
            return key
    raise SystemExit(f"mdc-train: --env must be one of {list(ENV_IDS)} or {[i for i in ENV_IDS.values() if i]}")


def _cli_overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides = parse_assignments(args.params)
    for attr, key in (
        ("workers", "n_workers"),
        ("arms", "n_arms"),
        ("vec", "vec"),
        ("eval_freq", "eval_freq"),
        ("eval_episodes", "eval_episodes"),
    ):
        if getattr(args, attr) is not None:
            overrides[key] = getattr(args, attr)
    if args.env_kwargs:
        overrides["env_kwargs"] = parse_assignments(args.env_kwargs)
    return overrides


def _new_config(args: argparse.Namespace) -> dict[str, Any]:
    env = _normalise_env(args.env)
    if args.algo == "ppo" and env == "goal":
        raise SystemExit("mdc-train: --env goal is for off-policy HER (use --algo sac)")
    path = args.hyperparams or hyperparams_path(args.algo, env)
    if not path.exists():
        raise SystemExit(f"mdc-train: no hyperparameter file {path}")
    params = load_hyperparams(path, args.scenario, _cli_overrides(args))
    timesteps = args.timesteps if args.timesteps is not None else params.get("n_timesteps", 1e6)
    return {
        "algo": args.algo,
        "env": env,
        "env_id": ENV_IDS[env],
        "scenario": args.scenario,
        "seed": args.seed,
        "timesteps": int(float(timesteps)),
        "hyperparams_file": str(path),
        "hyperparams": params,
        "versions": _versions(),
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mdc-train``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    # One thread: small MLPs gain nothing from more, and the machine's cores belong to the env workers.
    torch.set_num_threads(1)
    command = shlex.join(["mdc-train", *argv])
    if args.resume is not None:
        run_dir = args.resume
        config_path = run_dir / "config.yml"
        if not config_path.exists():
            raise SystemExit(f"mdc-train: {config_path} not found; --resume takes a run directory")
        config = yaml.safe_load(config_path.read_text())
        if args.timesteps is not None:
            config["timesteps"] = int(args.timesteps)
            config_path.write_text(yaml.safe_dump(config, sort_keys=False))
    else:
        config = _new_config(args)
        run_dir = new_run_dir(args.log_folder, config["algo"], config["env"], config["scenario"])
        (run_dir / "config.yml").write_text(yaml.safe_dump(config, sort_keys=False))
    print(f"mdc-train: run directory {run_dir}")
    summary = train(run_dir, config, command, resume=args.resume is not None, progress=not args.no_progress)
    final = summary.get("final_eval") or {}
    line = f"mdc-train: {summary['num_timesteps']} timesteps in {summary['wall_seconds']:.0f} s"
    if final:
        line += f"; eval success {final['success_rate']:.2f}"
        if "mdc_success_rate" in final:
            line += f" (MDC {final['mdc_success_rate']:.2f})"
    print(line + f"; model {run_dir / 'final_model.zip'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

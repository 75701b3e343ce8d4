"""``mdc-train --engine rllib``: multi-agent PPO on Ray RLlib, the scale-out engine.

The env is used unchanged through RLlib's ``ParallelPettingZooEnv``: every module of the arm is
an RLlib agent, and all agents map to one shared policy (``policies: shared``, the default) or
each module index to its own (``policies: per_position``: ``module_i`` → ``position_i``). Ray
runs on this machine (an embedded local instance, ``ray.init(num_cpus=…)``, with its temporary
directory removed at the end) unless ``--address`` names a running cluster, which the same
command then uses with no other change: the env runners are Ray actors wherever Ray places them.

What the run directory holds is what the SB3 engine writes (``mdc_training.train``), in
``<log-folder>/ppo_rllib/<scenario>_<n>/``: ``config.yml`` (with ``engine: rllib``),
``command.txt``, ``progress.csv`` and ``tb/`` (one row per training iteration: the team return
once per arm, success rate, samples per second, the learner's losses), ``eval.csv`` (the
policy and MDC on the same seeds), ``summary.json``; the models are RLlib checkpoints
(directories): ``checkpoints/model_<t>_steps/``, ``best_model/`` and ``final_model/``.
``mdc-eval --policy <checkpoint>`` evaluates any of them (:class:`RLlibPolicy`).

Ray is imported here only, inside the functions that need it, so the rest of ``mdc_training``
(and this module's argument checks) work without the ``rllib`` extra.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import json
import logging
import math
import os
import shlex
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Mapping, MutableMapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import yaml

import mdc_env
from mdc_env.env import OBS_DIM
from mdc_training.cli import RLLIB_EXTRA_MODULES as ENGINE_MODULES
from mdc_training.cli import RLLIB_INSTALL_HINT as INSTALL_HINT

__all__ = [
    "ENGINE_MODULES",
    "RLlibPolicy",
    "build_config",
    "is_rllib_checkpoint",
    "main",
    "make_rllib_env",
    "train",
]

HYPERPARAMS_FILE = Path(__file__).with_name("hyperparams") / "ppo_rllib.yml"
#: The run folder's parent under ``--log-folder``: ``ppo_rllib/<scenario>_<n>``.
RUN_GROUP = "ppo_rllib"
ENV_NAME = "mdc_env_parallel"
SHARED_POLICY = "shared"
POLICY_LAYOUTS = ("shared", "per_position")
#: Hyperparameter keys read here; every other key is a ``PPOConfig.training()`` argument.
RUN_KEYS = (
    "n_timesteps",
    "policies",
    "num_env_runners",
    "num_envs_per_env_runner",
    "num_cpus_per_env_runner",
    "ray_num_cpus",
    "train_backend",
    "features",
    "step_penalty",
    "env_kwargs",
    "eval_env_kwargs",
    "eval_freq",
    "eval_episodes",
    "eval_seed",
    "save_freq",
    "mdc_kwargs",
    "model",
    "init_log_std",
    "sample_timeout_s",
)
#: mdc-train options that mean something with this engine; the others are refused in one line.
APPLIED_OPTIONS = (
    "engine",
    "address",
    "algo",
    "env",
    "scenario",
    "timesteps",
    "seed",
    "hyperparams",
    "params",
    "env_kwargs",
    "workers",
    "arms",
    "eval_freq",
    "eval_episodes",
    "log_folder",
    "resume",
    "no_progress",
)
#: What ``--resume`` applies (the run's recorded settings decide the rest); ``--address`` is where it runs.
RESUME_OPTIONS = ("engine", "address", "resume", "timesteps", "no_progress")
#: Seconds to wait for a Ray cluster named by ``--address`` before giving up.
CONNECT_TIMEOUT_S = 10.0
DEFAULT_RAY_PORT = 6379
#: Ray's token authentication (Ray >= 2.52; ``ray start --head`` turns it on where a token exists): the mode
#: variable, and where Ray reads the token, highest precedence first (Ray's "Token Sources and Precedence").
AUTH_MODE_VAR = "RAY_AUTH_MODE"
TOKEN_VAR = "RAY_AUTH_TOKEN"
TOKEN_PATH_VAR = "RAY_AUTH_TOKEN_PATH"
DEFAULT_TOKEN_FILE = "~/.ray/auth_token"
#: What to do on a client without a token.
NO_TOKEN_FIX = (
    f"copy the head's {DEFAULT_TOKEN_FILE} here, or set {TOKEN_VAR} to what `ray get-auth-token` prints on the head"
)
#: Ray's core logs this (as an error) whenever RLlib starts its env runners: RLlib puts its config in the
#: object store and lets env runners restart, and Ray notes that a restart would fail if that object were
#: lost (ray-project/ray#53727). The driver holds it for the whole run, so nothing is wrong and nothing is
#: the user's to do; the line is dropped.
RAY_NOTES_DROPPED = ("has constructor arguments in the object store and max_restarts > 0",)
#: What Ray's core logs when a cluster refuses a client's token (or its lack of one).
AUTH_FAILURE_MARKERS = ("InvalidAuthToken", "Unauthenticated")
#: Entries ``features: error`` appends to a module's observation (``mdc_training.features.ERROR_FEATURE_DIM``).
ERROR_FEATURES = 4


# -- the env, as RLlib builds it in every env runner -------------------------------------------------
class _StepPenaltyEnv:
    """A PettingZoo ``ParallelEnv`` whose rewards are the wrapped env's minus ``penalty`` at every step.

    ``info["env_reward"]`` keeps the env's own reward. The training counterpart of
    :class:`mdc_training.wrappers.StepPenalty` (an SB3 VecEnv wrapper): a constant cost per step
    makes arriving sooner worth something.
    """

    def __init__(self, env: Any, penalty: float) -> None:
        self.env = env
        self.penalty = float(penalty)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def reset(self, seed: int | None = None, options: Mapping[str, Any] | None = None):
        return self.env.reset(seed=seed, options=options)

    def step(self, actions: Mapping[str, Any]):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        penalized = {agent: float(reward) - self.penalty for agent, reward in rewards.items()}
        return obs, penalized, terminations, truncations, infos


class _ErrorFeaturesEnv:
    """A PettingZoo ``ParallelEnv`` whose module observations carry :func:`mdc_training.features.with_error_features`.

    The unit error direction and log error distance, computed from each module's own observation
    (local), appended to it: ``(18 + 18k,)`` → ``(22 + 18k,)``. :class:`RLlibPolicy` recognises such
    a module by its observation size and applies the same function.
    """

    def __init__(self, env: Any) -> None:
        from mdc_training.features import extend_observation_space

        self.env = env
        self._spaces = {agent: extend_observation_space(env.observation_space(agent)) for agent in env.possible_agents}

    def __getattr__(self, name: str) -> Any:
        return getattr(self.env, name)

    def observation_space(self, agent: str):
        return self._spaces[agent]

    def _extended(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        from mdc_training.features import with_error_features

        return {agent: with_error_features(obs) for agent, obs in observations.items()}

    def reset(self, seed: int | None = None, options: Mapping[str, Any] | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._extended(obs), infos

    def step(self, actions: Mapping[str, Any]):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        return self._extended(obs), rewards, terminations, truncations, infos


def make_rllib_env(config: Mapping[str, Any]) -> Any:
    """RLlib's env creator: ``ParallelPettingZooEnv(mdc_env.parallel_env(**config["env_kwargs"]))``.

    ``config`` (RLlib's ``env_config``) holds ``env_kwargs`` (resolved ``mdc_env.parallel_env``
    arguments), ``features`` (``error`` or ``none``) and ``step_penalty``.
    """
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    env: Any = mdc_env.parallel_env(**dict(config["env_kwargs"]))
    if config.get("features", "none") == "error":
        env = _ErrorFeaturesEnv(env)
    if float(config.get("step_penalty", 0.0)) > 0:
        env = _StepPenaltyEnv(env, float(config["step_penalty"]))
    return ParallelPettingZooEnv(env)


def shared_policy_mapping(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """Every module acts with the one shared policy."""
    return SHARED_POLICY


def per_position_mapping(agent_id: str, *args: Any, **kwargs: Any) -> str:
    """Module ``module_i`` acts with policy ``position_i``."""
    return agent_id.replace("module_", "position_", 1)


def log_episode_outcome(*, episode: Any, metrics_logger: Any = None, **kwargs: Any) -> None:
    """RLlib ``on_episode_end`` callback: the arm-episode's success (module 0's last info), logged once per arm."""
    if metrics_logger is None:
        return
    info = episode.get_infos(-1).get("module_0") or {}
    metrics_logger.log_value("success_rate", float(bool(info.get("is_success", False))), reduce="mean", window=100)


# -- configuration --------------------------------------------------------------------------------
def module_count(env_kwargs: Mapping[str, Any]) -> int:
    """Modules of the arm the resolved ``env_kwargs`` build."""
    if env_kwargs.get("modules") is not None:
        return len(env_kwargs["modules"])
    if env_kwargs.get("num_modules") is not None:
        return int(env_kwargs["num_modules"])
    return mdc_env.make_scenario(env_kwargs["scenario"]).arm.num_modules


def training_env_kwargs(scenario: str, params: Mapping[str, Any]) -> dict[str, Any]:
    """The training envs' resolved arguments: the scenario, ``env_kwargs`` and ``train_backend``."""
    from mdc_training.train import env_kwargs_for, resolved

    kwargs = env_kwargs_for(scenario, params)
    if params.get("train_backend"):
        kwargs["backend"] = params["train_backend"]
    return resolved(kwargs)


def policy_ids(params: Mapping[str, Any], modules: int) -> list[str]:
    """The RLlib policy (module) ids: ``["shared"]`` or ``["position_0", …]``."""
    layout = params.get("policies", "shared")
    if layout == "shared":
        return [SHARED_POLICY]
    return [per_position_mapping(f"module_{i}") for i in range(modules)]


def check_params(params: Mapping[str, Any]) -> None:
    """The engine's own keys, checked before a run directory is made (one-line ``SystemExit`` naming the key)."""
    layout = params.get("policies", "shared")
    if layout not in POLICY_LAYOUTS:
        raise SystemExit(f"mdc-train: policies must be one of {', '.join(POLICY_LAYOUTS)}, got {layout!r}")
    if params.get("features", "none") not in ("error", "none"):
        raise SystemExit(f"mdc-train: features must be 'error' or 'none', got {params.get('features')!r}")
    for key in ("num_env_runners", "num_envs_per_env_runner"):
        value = params.get(key, 0)
        if isinstance(value, bool) or not isinstance(value, int) or value < (0 if key == "num_env_runners" else 1):
            least = 0 if key == "num_env_runners" else 1
            raise SystemExit(f"mdc-train: {key} must be a whole number >= {least}, got {value!r}")
    penalty = params.get("step_penalty", 0.0)
    if isinstance(penalty, bool) or not isinstance(penalty, (int, float)) or not 0 <= penalty < math.inf:
        raise SystemExit(f"mdc-train: step_penalty must be a number >= 0, got {penalty!r}")
    if params.get("init_log_std") is not None and not (params.get("model") or {}).get("free_log_std", False):
        raise SystemExit("mdc-train: init_log_std needs model.free_log_std: true (a state-independent log std)")


def training_kwargs(params: Mapping[str, Any]) -> dict[str, Any]:
    """The ``PPOConfig.training()`` part of ``params``."""
    kwargs = {key: value for key, value in params.items() if key not in RUN_KEYS}
    for key in ("train_batch_size_per_learner", "minibatch_size", "num_epochs"):
        if isinstance(kwargs.get(key), float):
            kwargs[key] = int(kwargs[key])
    return kwargs


def build_config(scenario: str, params: Mapping[str, Any], seed: int) -> Any:
    """The ``PPOConfig`` of a run: the env, env runners, policies, model and PPO settings of ``params``."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    env_kwargs = training_env_kwargs(scenario, params)
    ids = policy_ids(params, module_count(env_kwargs))
    runners = int(params.get("num_env_runners", 0))
    env_config = {
        "env_kwargs": env_kwargs,
        "features": params.get("features", "none"),
        "step_penalty": float(params.get("step_penalty", 0.0)),
    }
    config = (
        PPOConfig()
        .environment(ENV_NAME, env_config=env_config, disable_env_checking=True)
        .env_runners(
            num_env_runners=runners,
            num_envs_per_env_runner=int(params.get("num_envs_per_env_runner", 1)),
            num_cpus_per_env_runner=float(params.get("num_cpus_per_env_runner", 1)) if runners else 0,
            sample_timeout_s=float(params.get("sample_timeout_s", 600.0)),
        )
        .multi_agent(
            policies=set(ids),
            policy_mapping_fn=shared_policy_mapping if ids == [SHARED_POLICY] else per_position_mapping,
            # Batch sizes count module-samples, as the SB3 engine's timesteps do.
            count_steps_by="agent_steps",
        )
        .rl_module(
            rl_module_spec=MultiRLModuleSpec(
                rl_module_specs={
                    pid: RLModuleSpec(model_config=DefaultModelConfig(**(params.get("model") or {}))) for pid in ids
                }
            )
        )
        .training(**training_kwargs(params))
        .learners(num_learners=0)  # the learner runs in the driver: small networks, CPU
        .callbacks(on_episode_end=log_episode_outcome)
        .debugging(seed=int(seed), log_level="ERROR")
        .reporting(metrics_num_episodes_for_smoothing=100)
    )
    return config


def register_env() -> None:
    """Make :func:`make_rllib_env` known to RLlib (and its env runners) as ``ENV_NAME``."""
    from ray.tune import registry

    registry.register_env(ENV_NAME, make_rllib_env)


def set_log_std(algo: Any, value: float) -> None:
    """Every policy's state-independent action log std (``pi.log_std``) to ``value``, synced to the env runners."""
    weights = algo.learner_group.get_weights()
    for state in weights.values():
        if "pi.log_std" not in state:
            raise SystemExit("mdc-train: init_log_std needs a policy with a log_std parameter (model.free_log_std)")
        state["pi.log_std"] = np.full_like(np.asarray(state["pi.log_std"]), value)
    algo.learner_group.set_weights(weights)
    algo.env_runner_group.sync_weights(from_worker_or_learner_group=algo.learner_group, inference_only=True)


# -- Ray ------------------------------------------------------------------------------------------
def quiet_rllib() -> None:
    """RLlib's log notes on its new API stack and Ray's deprecation notes (e.g. ``RLModule(config=…)``, which
    RLlib itself calls when loading a checkpoint; logged by ``ray._common.deprecation``) are not about the
    user's run and nothing the user can change: errors only. The Ray version is pinned (the rllib extra)."""
    for name in ("ray.rllib", "ray._common.deprecation"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _parse_address(address: str) -> tuple[str, int]:
    host, _, port = address.rpartition(":")
    if not host:
        return address, DEFAULT_RAY_PORT
    try:
        return host, int(port)
    except ValueError:
        raise SystemExit(f"mdc-train: --address {address}: expected HOST:PORT (e.g. 10.0.0.1:6379)") from None


def check_reachable(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """One-line ``SystemExit`` unless something accepts TCP connections at ``address`` within ``timeout_s``.

    ``ray.init(address=…)`` keeps retrying an unreachable cluster for minutes; this answers in
    ``timeout_s`` at most.
    """
    if address == "auto":
        return
    host, port = _parse_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return
    except OSError as exc:
        reason = f"timed out after {timeout_s:g} s" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise SystemExit(
            f"mdc-train: --address {address}: no Ray cluster reachable ({reason.lower()}); "
            "start one with `ray start --head` there, or leave --address out for a local Ray"
        ) from None


@contextlib.contextmanager
def ray_session(address: str | None, num_cpus: int, timeout_s: float = CONNECT_TIMEOUT_S) -> Iterator[None]:
    """Ray for one run: an embedded local instance (``num_cpus``, no dashboard, a temporary directory
    removed afterwards, shut down at the end), or the cluster at ``address`` (disconnected at the end;
    the cluster keeps running)."""
    import ray

    quiet_rllib()
    if ray.is_initialized():  # a caller's Ray (tests, notebooks): use it, leave it running
        yield
        return
    temp_dir = None
    previous_handler = _exit_on_sigterm()
    try:
        if address is None:
            temp_dir = tempfile.mkdtemp(prefix="mdc-ray-")
            ray.init(
                num_cpus=num_cpus,
                include_dashboard=False,
                _temp_dir=temp_dir,
                log_to_driver=False,
                logging_level=logging.ERROR,
            )
        else:
            check_reachable(address, timeout_s)
            _init_within(address, timeout_s, client_auth(address))
        yield
    finally:
        if ray.is_initialized():
            ray.shutdown()
        if temp_dir is not None:
            shutil.rmtree(temp_dir, ignore_errors=True)
        if previous_handler is not None:
            signal.signal(signal.SIGTERM, previous_handler)


def _exit_on_sigterm() -> Any:
    """SIGTERM (``kill``) raises ``SystemExit`` in the main thread, so Ray is shut down and its directory removed.

    Returns the previous handler, or None off the main thread (where handlers cannot be set).
    """
    if threading.current_thread() is not threading.main_thread():
        return None

    def stop(signum: int, frame: Any) -> None:
        raise SystemExit(f"mdc-train: stopped by signal {signum}")

    return signal.signal(signal.SIGTERM, stop)


def ray_token_source(environ: Mapping[str, str], home: Path) -> str | None:
    """Where Ray will read this client's token, in Ray's order (:data:`TOKEN_VAR`, the file named by
    :data:`TOKEN_PATH_VAR`, ``~/.ray/auth_token`` under ``home``), said as a user would look for it; None: no token."""
    if environ.get(TOKEN_VAR):
        return TOKEN_VAR
    if environ.get(TOKEN_PATH_VAR):
        return f"{TOKEN_PATH_VAR}={environ[TOKEN_PATH_VAR]}"
    default = home / ".ray" / "auth_token"
    if default.is_file() and default.stat().st_size > 0:
        return DEFAULT_TOKEN_FILE
    return None


@dataclasses.dataclass(frozen=True)
class ClientAuth:
    """How this process authenticates to a cluster: Ray's mode (None: unset, Ray's default) and the token's source."""

    mode: str | None
    source: str | None

    def failure(self, address: str) -> str:
        """The one line for a cluster that refused this client's authentication, with what to do."""
        head = f"mdc-train: --address {address}: the Ray cluster refused this client's authentication"
        if self.mode == "token":
            return (
                f"{head}: the token from {self.source} is not the cluster's; put the head's token "
                f"(`ray get-auth-token` on the head prints it) in {DEFAULT_TOKEN_FILE} or {TOKEN_VAR}"
            )
        if self.mode is not None:
            return (
                f"{head}: it requires token authentication, which {AUTH_MODE_VAR}={self.mode} turns off here; unset it"
            )
        return f"{head}: it requires a token and this machine has none; {NO_TOKEN_FIX}"


def client_auth(address: str, environ: MutableMapping[str, str] | None = None, home: Path | None = None) -> ClientAuth:
    """Token authentication for joining the cluster at ``address``, set in ``environ`` (``os.environ``) before Ray reads it.

    Ray turns token authentication on by itself only for a local cluster it finds (``address="auto"``);
    for an explicit address a client with a token would connect without it and be refused. So, as
    Ray does for ``"auto"``: with :data:`AUTH_MODE_VAR` unset and a token where Ray looks for one,
    the mode is set to ``token`` (a cluster without authentication accepts such a client too). A mode
    the user set is kept. ``RAY_AUTH_MODE=token`` without any token is a one-line ``SystemExit``.
    """
    environ = os.environ if environ is None else environ
    source = ray_token_source(environ, Path.home() if home is None else home)
    mode = environ.get(AUTH_MODE_VAR)
    if mode is None and source is not None:
        environ[AUTH_MODE_VAR] = mode = "token"
        if environ is os.environ:
            _refresh_ray_config()
    if mode == "token" and source is None:
        raise SystemExit(
            f"mdc-train: --address {address}: {AUTH_MODE_VAR}=token but this machine has no Ray token; {NO_TOKEN_FIX}"
        )
    return ClientAuth(mode, source)


def _refresh_ray_config() -> None:
    """Ray reads :data:`AUTH_MODE_VAR` into its configuration on import: refresh it if Ray is imported already
    (what Ray's own ``_enable_token_auth`` does)."""
    if "ray._raylet" in sys.modules:
        sys.modules["ray._raylet"].Config.initialize("")


def _init_within(address: str, timeout_s: float, auth: ClientAuth) -> None:
    """``ray.init(address=…)``, or one line and exit: when the cluster refuses the client's authentication
    (as soon as Ray's core logs it), or when it has not connected after ``3 * timeout_s``.

    A port that accepts connections but is not a Ray head makes Ray's core log a warning a second
    and retry for a long time (or for ever), and so does a cluster that refuses the client's token;
    its C-level stderr is captured during the attempt, read for the refusal, and the process exits
    (status 1) with one line instead.
    """
    import ray

    message = f"mdc-train: --address {address}: no Ray cluster answered"
    with _stderr_captured() as (original_stderr, captured):

        def refused() -> bool:
            return any(marker in captured.read_text(errors="replace") for marker in AUTH_FAILURE_MARKERS)

        def watch(done: threading.Event) -> None:
            deadline = time.monotonic() + 3 * timeout_s
            while not done.wait(0.2):
                if refused():
                    line = auth.failure(address)
                elif time.monotonic() > deadline:
                    line = f"{message} within {3 * timeout_s:g} s (`ray start --head` there?)"
                else:
                    continue
                os.write(original_stderr, f"{line}\n".encode())
                os._exit(1)  # ray.init cannot be interrupted from another thread

        done = threading.Event()
        threading.Thread(target=watch, args=(done,), daemon=True).start()
        try:
            ray.init(address=address, log_to_driver=False, logging_level=logging.ERROR)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            reason = auth.failure(address) if refused() else f"{message} ({str(exc).splitlines()[0]})"
            raise SystemExit(reason) from None
        finally:
            done.set()


@contextlib.contextmanager
def _stderr_captured() -> Iterator[tuple[int, Path]]:
    """File descriptor 2 sent to a temporary file inside the block (C libraries write there directly);
    yields the original descriptor and the file's path. The file is removed afterwards."""
    sys.stderr.flush()
    original = os.dup(2)
    with tempfile.TemporaryDirectory(prefix="mdc-ray-stderr-") as folder:
        captured = Path(folder) / "stderr.txt"
        try:
            with open(captured, "w") as sink:
                os.dup2(sink.fileno(), 2)
            yield original, captured
        finally:
            os.dup2(original, 2)
            os.close(original)


@contextlib.contextmanager
def _ray_notes_dropped() -> Iterator[None]:
    """Everything written to stderr inside the block (Python's and C libraries'), passed on when it ends,
    without the lines of :data:`RAY_NOTES_DROPPED`."""
    with _stderr_captured() as (original, captured):
        try:
            yield
        finally:
            sys.stderr.flush()
            lines = captured.read_text(errors="replace").splitlines(keepends=True)
            kept = [line for line in lines if not any(note in line for note in RAY_NOTES_DROPPED)]
            os.write(original, "".join(kept).encode())


def local_num_cpus(params: Mapping[str, Any]) -> int:
    """CPUs of the embedded Ray: ``ray_num_cpus``, else what the env runners reserve (at least 1)."""
    if params.get("ray_num_cpus") is not None:
        return int(params["ray_num_cpus"])
    runners = int(params.get("num_env_runners", 0))
    return max(1, math.ceil(runners * float(params.get("num_cpus_per_env_runner", 1))))


# -- the policy behind mdc-eval -------------------------------------------------------------------------
def is_rllib_checkpoint(path: str | Path) -> bool:
    """Whether ``path`` is a directory RLlib wrote a checkpoint into (an algorithm's or a module's)."""
    path = Path(path)
    return path.is_dir() and any(
        (path / name).is_file() for name in ("rllib_checkpoint.json", "class_and_ctor_args.pkl")
    )


def _module_dir(path: Path) -> Path:
    """The MultiRLModule inside an algorithm checkpoint, or ``path`` itself when it is one."""
    from ray.rllib.core import COMPONENT_LEARNER, COMPONENT_LEARNER_GROUP, COMPONENT_RL_MODULE

    inside = path / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER / COMPONENT_RL_MODULE
    return inside if inside.is_dir() else path


class RLlibPolicy:
    """An RLlib checkpoint (or live RLModules) behind ``mdc-eval``'s ``reset``/``act``/``predict`` interface.

    ``modules`` maps policy ids to RLModules: one ``shared`` module acts for every module of the
    arm, ``position_<i>`` modules each for module ``i``. Actions are deterministic (the mean of
    the action distribution, clipped to the env's bounds, as RLlib's env runners send them with
    ``explore=False``). A module whose observation is 4 entries longer than the env's (``features:
    error``) gets :func:`mdc_training.features.with_error_features` applied first.
    """

    def __init__(self, modules: Mapping[str, Any], name: str = "rllib") -> None:
        self.modules = dict(modules)
        self.name = name
        self.shared = SHARED_POLICY in self.modules
        any_module = next(iter(self.modules.values()))
        self._obs_shape = tuple(any_module.observation_space.shape or ())
        self._action_space = any_module.action_space
        self._features = len(self._obs_shape) == 1 and self._obs_shape[0] % OBS_DIM == ERROR_FEATURES

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> RLlibPolicy:
        """Load the policies of an ``mdc-train --engine rllib`` checkpoint; one-line ``SystemExit`` otherwise."""
        path = Path(path)
        from ray.rllib.core.rl_module.multi_rl_module import MultiRLModule

        quiet_rllib()
        try:
            # Absolute: RLlib reads checkpoints through pyarrow's file systems, which refuse relative paths.
            multi = MultiRLModule.from_checkpoint(_module_dir(path.resolve()))
        except Exception as exc:  # noqa: BLE001 - any unreadable checkpoint is the same user error
            raise SystemExit(f"{path}: not a readable RLlib checkpoint ({type(exc).__name__}: {exc})") from None
        modules = {pid: multi[pid] for pid in multi.keys()}
        if not modules:
            raise SystemExit(f"{path}: an RLlib checkpoint without policies")
        policy = cls(modules, name=path.name if path.name not in ("final_model", "best_model") else path.parent.name)
        policy.check_spaces(OBS_DIM, path)
        return policy

    def check_spaces(self, module_obs_dim: int, source: Any) -> None:
        """One-line ``SystemExit`` unless every module observes a Box of ``module_obs_dim`` (+ 18k, + 4)
        entries and acts with a 2-entry Box: the sign of a checkpoint trained on another env."""
        from gymnasium import spaces

        for pid, module in self.modules.items():
            obs, act = module.observation_space, module.action_space
            size = obs.shape[0] if isinstance(obs, spaces.Box) and len(obs.shape) == 1 else None
            fits_obs = size is not None and size % module_obs_dim in (0, ERROR_FEATURES) and size >= module_obs_dim
            fits_act = isinstance(act, spaces.Box) and act.shape == (2,)
            known_id = pid == SHARED_POLICY or pid.startswith("position_")
            if not (fits_obs and fits_act and known_id):
                raise SystemExit(
                    f"{source}: an RLlib checkpoint of another env: its policy {pid!r} observes {obs} and acts in "
                    f"{act}, while a module of mdc_env observes Box(({module_obs_dim} + {module_obs_dim}k,)) and acts "
                    "in Box((2,)) with policies 'shared' or 'position_<i>'"
                )

    def reset(self, env: Any = None, seed: int | None = None) -> None:
        env = getattr(env, "parallel", env)
        if env is None:
            return
        agent = env.possible_agents[0]
        own = tuple(env.observation_space(agent).shape)
        expected = (own[0] + ERROR_FEATURES,) if self._features else own
        if self._obs_shape != expected:
            raise ValueError(
                f"the checkpoint's policies observe {self._obs_shape} entries but this env's modules {own} "
                "(a policy trained with neighbour messages needs the env's neighbour_hops: --env-kwargs neighbour_hops=k)"
            )
        if not self.shared:
            missing = [a for a in env.possible_agents if per_position_mapping(a) not in self.modules]
            if missing:
                raise ValueError(
                    f"the checkpoint has per-position policies for {len(self.modules)} modules, "
                    f"this arm has {len(env.possible_agents)}"
                )

    def _actions(self, module: Any, batch: np.ndarray) -> np.ndarray:
        import torch
        from ray.rllib.core.columns import Columns

        if self._features:
            from mdc_training.features import with_error_features

            batch = with_error_features(batch)
        with torch.no_grad():
            out = module.forward_inference({Columns.OBS: torch.as_tensor(batch, dtype=torch.float32)})
            dist = module.get_inference_action_dist_cls().from_logits(out[Columns.ACTION_DIST_INPUTS])
            actions = dist.to_deterministic().sample().numpy()
        return np.clip(actions, self._action_space.low, self._action_space.high).astype(np.float32)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic=True):
        """SB3's form: ``(N, obs)`` stacked module observations (base first) → ``((N, 2) actions, None)``."""
        observation = np.asarray(observation, dtype=np.float32)
        if self.shared:
            return self._actions(self.modules[SHARED_POLICY], observation), None
        rows = [
            self._actions(self.modules[f"position_{i}"], observation[i : i + 1])[0] for i in range(len(observation))
        ]
        return np.stack(rows), None

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = list(observations)
        batch = np.stack([np.asarray(observations[a], dtype=np.float32) for a in agents])
        if self.shared:
            actions = self._actions(self.modules[SHARED_POLICY], batch)
            return {a: actions[k].reshape(2) for k, a in enumerate(agents)}
        return {
            a: self._actions(self.modules[per_position_mapping(a)], batch[k : k + 1])[0] for k, a in enumerate(agents)
        }


def load_policy(path: str | Path, torch_threads: int | None = 1) -> RLlibPolicy:
    """``mdc-eval --policy <checkpoint dir>``: the checkpoint's policies, after ``torch.set_num_threads``."""
    if importlib_missing := [m for m in ENGINE_MODULES if _missing(m)]:
        raise SystemExit(
            f"{path} is an RLlib checkpoint; loading it needs {', '.join(importlib_missing)}: {INSTALL_HINT}"
        )
    import torch

    if torch_threads is not None:
        torch.set_num_threads(torch_threads)
    return RLlibPolicy.from_checkpoint(path)


def _missing(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is None


# -- evaluation beside MDC during training ----------------------------------------------------------------
class _Evaluation:
    """Periodic seeded evaluation of the live policies next to MDC, into ``eval.csv`` and ``best_model/``."""

    def __init__(self, run_dir: Path, scenario: str, params: Mapping[str, Any]) -> None:
        from mdc_training.callbacks import mdc_evaluator
        from mdc_training.evaluation import eval_row_score
        from mdc_training.train import env_kwargs_for, resolved

        self.run_dir = run_dir
        self.episodes = int(params.get("eval_episodes", 0))
        start = int(params.get("eval_seed", 1_000_000))
        self.seeds = list(range(start, start + self.episodes))
        self.env_kwargs = resolved(env_kwargs_for(scenario, params, evaluation=True))
        self.env = mdc_env.parallel_env(**self.env_kwargs)
        try:
            self._mdc = mdc_evaluator(
                lambda: mdc_env.parallel_env(**self.env_kwargs), **(params.get("mdc_kwargs") or {})
            )
        except ImportError as exc:
            print(f"mdc-train: MDC comparison disabled ({exc})", file=sys.stderr)
            self._mdc = None
        self._mdc_summary = None
        self.best = (-math.inf, -math.inf, -math.inf)
        path = run_dir / "eval.csv"
        self.evaluated_at: set[int] = set()
        if path.exists():
            with open(path, newline="") as f:
                for row in csv.DictReader(f):
                    self.best = max(self.best, eval_row_score(row))
                    self.evaluated_at.add(int(float(row["timesteps"])))

    def evaluate(self, algo: Any, timesteps: int, writer: Any) -> dict[str, float]:
        from mdc_training.evaluation import append_eval_row, best_model_score, eval_line, run_module_episodes, summarize

        started = time.perf_counter()
        policy = live_policy(algo)
        policy.reset(self.env)
        learned = summarize(run_module_episodes(self.env, policy.act, self.seeds, dict_actor=True))
        row: dict[str, float] = {"timesteps": float(timesteps), **learned.as_dict()}
        if self._mdc is not None and self._mdc_summary is None:
            self._mdc_summary = summarize(self._mdc(self.seeds))
        if self._mdc_summary is not None:
            row.update({f"mdc_{k}": v for k, v in self._mdc_summary.as_dict().items() if k != "episodes"})
        row["eval_seconds"] = time.perf_counter() - started
        append_eval_row(self.run_dir / "eval.csv", row)
        self.evaluated_at.add(int(timesteps))
        for key, value in row.items():
            if key != "timesteps" and isinstance(value, float) and math.isfinite(value):
                writer.add_scalar(f"eval/{key}", value, timesteps)
        score = best_model_score(learned)
        if score > self.best:
            self.best = score
            save_checkpoint(algo, self.run_dir / "best_model", timesteps)
        print(eval_line(int(timesteps), learned, self._mdc_summary), flush=True)
        return row

    def close(self) -> None:
        self.env.close()


def live_policy(algo: Any) -> RLlibPolicy:
    """The algorithm's current policies: the driver's env runner's modules, which every training
    iteration (and a restore, and :func:`set_log_std`) syncs from the learner."""
    ids = sorted(algo.config.policies)
    return RLlibPolicy({pid: algo.get_module(pid) for pid in ids})


# -- checkpoints and the run directory ------------------------------------------------------------------
#: Written into every checkpoint directory: the run's timesteps there (RLlib's own counters are per agent).
STATE_FILE = "mdc_train_state.json"


def save_checkpoint(algo: Any, path: Path, timesteps: int) -> Path:
    """``algo`` as an RLlib checkpoint at ``path`` (replaced if it exists), with the run's timesteps."""
    if path.exists():
        shutil.rmtree(path)
    algo.save_to_path(str(path.resolve()))
    (path / STATE_FILE).write_text(json.dumps({"timesteps": int(timesteps)}) + "\n")
    return path


def saved_checkpoints(run_dir: Path) -> dict[Path, int]:
    """Every resumable checkpoint of a run with its timesteps: ``checkpoints/model_<t>_steps`` and ``final_model``."""
    found = {}
    candidates = [*sorted((run_dir / "checkpoints").glob("model_*_steps")), run_dir / "final_model"]
    for path in candidates:
        state = path / STATE_FILE
        if state.is_file():
            found[path] = int(json.loads(state.read_text())["timesteps"])
    return found


def latest_checkpoint(run_dir: Path) -> tuple[Path, int]:
    steps = saved_checkpoints(run_dir)
    if not steps:
        raise SystemExit(f"mdc-train: nothing to resume in {run_dir} (no checkpoints or final model)")
    path = max(steps, key=lambda p: (steps[p], p.name == "final_model"))
    return path, steps[path]


def _versions() -> dict[str, str]:
    """Versions of what the run depends on, read from the installed distributions (nothing imported)."""
    import platform
    from importlib import metadata

    def version(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "not installed"

    return {
        "python": platform.python_version(),
        "mdc_env": mdc_env.__version__,
        **{name: version(name) for name in ("ray", "torch", "numpy", "gymnasium", "pettingzoo")},
    }


def load_hyperparams_for(scenario: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``ppo_rllib.yml``'s ``default`` block, the scenario's block, then ``overrides`` (as ``--params``)."""
    from mdc_training.train import load_hyperparams

    return load_hyperparams(HYPERPARAMS_FILE, scenario, overrides)


def new_config(args: argparse.Namespace) -> dict[str, Any]:
    """The ``config.yml`` of a new run from the command line."""
    from mdc_training.train import load_hyperparams

    path = args.hyperparams or HYPERPARAMS_FILE
    if not Path(path).exists():
        raise SystemExit(f"mdc-train: no hyperparameter file {path}")
    params = load_hyperparams(Path(path), args.scenario, cli_overrides(args))
    check_params(params)
    timesteps = args.timesteps if args.timesteps is not None else params.get("n_timesteps", 1e6)
    return {
        "engine": "rllib",
        "algo": "ppo",
        "env": "shared",
        "scenario": args.scenario,
        "seed": 0 if args.seed is None else args.seed,
        "timesteps": int(float(timesteps)),
        "hyperparams_file": str(path),
        "hyperparams": params,
        "versions": _versions(),
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


#: The options that stand for hyperparameter keys (option attribute, RLlib's key).
RLLIB_OPTION_KEYS = (
    ("workers", "num_env_runners"),
    ("arms", "num_envs_per_env_runner"),
    ("eval_freq", "eval_freq"),
    ("eval_episodes", "eval_episodes"),
)


def cli_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """``--params`` with the options that stand for keys (``--workers``, ``--arms``, ``--eval-*``, ``--env-kwargs``)."""
    from mdc_training import train

    return train.cli_overrides(args, RLLIB_OPTION_KEYS)


# -- training ------------------------------------------------------------------------------------------
def _iteration_row(result: Mapping[str, Any], modules: int, penalty: float) -> dict[str, float]:
    """One ``progress.csv`` row from an RLlib result: the team return counted once per arm.

    RLlib's ``episode_return_mean`` sums the return over agents (every module receives the
    team reward), so the arm's return is it divided by the module count; the step penalty,
    paid by every module at every step, is added back so the figure is the env's own return
    (what the SB3 engine logs).
    """
    runners = result.get("env_runners", {})
    length = float(runners.get("episode_len_mean", math.nan))
    row = {
        "iteration": float(result.get("training_iteration", math.nan)),
        "ep_rew_mean": float(runners.get("episode_return_mean", math.nan)) / modules + penalty * length,
        "ep_len_mean": length,
        "success_rate": float(runners.get("success_rate", math.nan)),
        "episodes": float(runners.get("num_episodes", 0)),
    }
    # Where an iteration's wall time goes: the env runners' sampling and the learner's update (s).
    timers = result.get("timers", {})
    row["sample_seconds"] = float(timers.get("env_runner_sampling_timer", math.nan))
    row["update_seconds"] = float(timers.get("learner_update_timer", math.nan))
    learners = result.get("learners", {})
    for pid, stats in learners.items():
        if pid.startswith("__") or not isinstance(stats, Mapping):
            continue
        for key in ("policy_loss", "vf_loss", "entropy", "mean_kl_loss", "vf_explained_var"):
            if key in stats:
                row[f"{pid}/{key}"] = float(stats[key])
    return row


def sampled_module_steps(result: Mapping[str, Any]) -> int:
    """Module-samples (agent steps, summed over agents) collected in this iteration."""
    counts = result.get("env_runners", {}).get("num_agent_steps_sampled", {})
    return int(sum(counts.values())) if isinstance(counts, Mapping) else int(counts)


class _Progress:
    """``progress.csv`` (one row per iteration; ``progress_<k>.csv`` for session k), TensorBoard and a bar."""

    def __init__(self, run_dir: Path, session: int, start: int, total: int, bar: bool) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.path = run_dir / ("progress.csv" if session == 1 else f"progress_{session}.csv")
        self.writer = SummaryWriter(str(run_dir / "tb"))
        self.columns: list[str] | None = None
        self.bar = None
        if bar:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=start, unit="step", dynamic_ncols=True)

    def add(self, timesteps: int, row: dict[str, float]) -> None:
        row = {"timesteps": float(timesteps), **row}
        if self.columns is None:
            self.columns = list(row)
            with open(self.path, "w", newline="") as f:
                csv.DictWriter(f, fieldnames=self.columns).writeheader()
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore").writerow(row)
        for key, value in row.items():
            if key != "timesteps" and math.isfinite(value):
                timing = key in ("samples_per_second", "sample_seconds", "update_seconds", "time_elapsed_s")
                tag = f"train/{key}" if "/" in key or timing else f"rollout/{key}"
                self.writer.add_scalar(tag, value, timesteps)
        self.writer.flush()
        if self.bar is not None:
            self.bar.update(timesteps - self.bar.n)
            if math.isfinite(row["success_rate"]):
                from mdc_training.evaluation import training_postfix

                self.bar.set_postfix(
                    training_postfix(row.get("ep_rew_mean", math.nan), row["success_rate"]), refresh=False
                )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        self.writer.close()


def train(
    run_dir: Path,
    config: Mapping[str, Any],
    command: str,
    resume: bool = False,
    progress: bool = True,
    address: str | None = None,
) -> dict[str, Any]:
    """Train up to ``config["timesteps"]`` module-samples on Ray; save, evaluate, summarize. Returns the summary.

    Uses the Ray the caller started, else starts one for the run (:func:`ray_session`).
    """
    scenario, seed, params = config["scenario"], int(config["seed"]), config["hyperparams"]
    total = int(config["timesteps"])
    with open(run_dir / "command.txt", "a") as f:
        f.write(command + "\n")
    session = len((run_dir / "command.txt").read_text().splitlines())
    checkpoint, start = latest_checkpoint(run_dir) if resume else (None, 0)
    with ray_session(address, local_num_cpus(params)):
        register_env()
        # New episodes after resuming, still a function of the seed (as the SB3 engine does).
        with _ray_notes_dropped():
            algo = build_config(scenario, params, seed + start).build_algo()
        evaluation = _Evaluation(run_dir, scenario, params)
        logger = _Progress(run_dir, session, start, total, progress)
        try:
            if checkpoint is not None:
                algo.restore_from_path(str(checkpoint.resolve()))
                print(f"mdc-train: resuming {checkpoint} at {start} timesteps", flush=True)
            elif params.get("init_log_std") is not None:
                set_log_std(algo, float(params["init_log_std"]))
            summary = _learn(algo, run_dir, params, evaluation, logger, start, total)
        finally:
            logger.close()
            evaluation.close()
            algo.stop()
    return summary


def _learn(
    algo: Any,
    run_dir: Path,
    params: Mapping[str, Any],
    evaluation: _Evaluation,
    logger: _Progress,
    start: int,
    total: int,
) -> dict[str, Any]:
    modules = module_count(algo.config.env_config["env_kwargs"])
    penalty = float(params.get("step_penalty", 0.0))
    eval_freq = int(params.get("eval_freq", 0)) if evaluation.episodes > 0 else 0
    save_freq = int(params.get("save_freq", 0))
    timesteps = start
    if evaluation.episodes > 0 and start > 0 and start not in evaluation.evaluated_at:
        evaluation.evaluate(algo, timesteps, logger.writer)  # a resumed run is evaluated where it starts
    last_eval, last_save = start, start
    started = time.perf_counter()
    while timesteps < total:
        iteration_started = time.perf_counter()
        result = algo.train()
        sampled = sampled_module_steps(result)
        timesteps += sampled
        row = _iteration_row(result, modules, penalty)
        row["samples_per_second"] = sampled / max(time.perf_counter() - iteration_started, 1e-9)
        row["time_elapsed_s"] = time.perf_counter() - started  # this session's, evaluations included
        logger.add(timesteps, row)
        if save_freq > 0 and timesteps - last_save >= save_freq:
            last_save = timesteps
            save_checkpoint(algo, run_dir / "checkpoints" / f"model_{timesteps}_steps", timesteps)
        if eval_freq > 0 and timesteps - last_eval >= eval_freq and timesteps < total:
            last_eval = timesteps
            evaluation.evaluate(algo, timesteps, logger.writer)
    wall = time.perf_counter() - started
    save_checkpoint(algo, run_dir / "final_model", timesteps)
    final = None
    if evaluation.episodes > 0:
        final = (
            evaluation.evaluate(algo, timesteps, logger.writer) if timesteps not in evaluation.evaluated_at else None
        )
        final = final or _eval_row_at(run_dir, timesteps)
    return _summary(run_dir, timesteps, start, wall, final)


def _eval_row_at(run_dir: Path, timesteps: int) -> dict[str, float] | None:
    path = run_dir / "eval.csv"
    if not path.exists():
        return None
    with open(path, newline="") as f:
        rows = [row for row in csv.DictReader(f) if int(float(row["timesteps"])) == timesteps]
    return {k: float(v) for k, v in rows[-1].items() if v != ""} if rows else None


def _summary(run_dir: Path, timesteps: int, start: int, wall: float, final: dict[str, float] | None) -> dict[str, Any]:
    from mdc_training.train import _json_safe

    path = run_dir / "summary.json"
    previous = json.loads(path.read_text()) if path.exists() else {}
    summary = {
        "engine": "rllib",
        "num_timesteps": int(timesteps),
        "wall_seconds": float(previous.get("wall_seconds", 0.0)) + wall,
        "sessions": int(previous.get("sessions", 0)) + 1,
        "last_session_timesteps_per_second": (timesteps - start) / wall if wall > 0 else math.nan,
        "finished": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "final_eval": final,
    }
    path.write_text(json.dumps(_json_safe(summary), indent=2, allow_nan=False) + "\n")
    return summary


# -- command line ------------------------------------------------------------------------------------------
def _given(argv: Sequence[str]) -> dict[str, str]:
    from mdc_training.train import _given_options

    return _given_options(argv)


def refuse_unapplied_options(args: argparse.Namespace, argv: Sequence[str]) -> None:
    """Stop with one line naming options this engine would ignore (or, with ``--resume``, not apply)."""
    given = _given(argv)
    applied = RESUME_OPTIONS if args.resume is not None else APPLIED_OPTIONS
    ignored = [flag for dest, flag in given.items() if dest not in applied]
    if ignored:
        why = "--resume continues with the run's recorded settings" if args.resume is not None else "SB3 options"
        raise SystemExit(f"mdc-train --engine rllib: {', '.join(ignored)}: not used by this engine ({why})")
    if args.resume is None and args.algo != "ppo":
        raise SystemExit(f"mdc-train --engine rllib: --algo {args.algo} is not available (RLlib engine: ppo)")
    if args.resume is None and args.env not in ("shared",):
        raise SystemExit(f"mdc-train --engine rllib: --env {args.env} is not available (RLlib engine: shared)")


def _resumed_config(args: argparse.Namespace) -> dict[str, Any]:
    """The recorded ``config.yml`` of ``--resume RUN_DIR`` (a run of this engine), with ``--timesteps`` as the new total."""
    config_path = args.resume / "config.yml"
    if not config_path.exists():
        raise SystemExit(f"mdc-train: {config_path} not found; --resume takes a run directory")
    config = yaml.safe_load(config_path.read_text())
    if config.get("engine") != "rllib":
        raise SystemExit(f"mdc-train: {args.resume} was trained by the sb3 engine; resume it without --engine rllib")
    if args.timesteps is not None:
        config["timesteps"] = int(args.timesteps)
    return config


def main(argv: Sequence[str] | None = None) -> int:
    """``mdc-train --engine rllib …`` (or ``--resume`` of a run this engine made)."""
    from mdc_training.train import build_parser, new_run_dir, summary_line

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    refuse_unapplied_options(args, argv)
    # The settings first (pure YAML): a mistake in them is reported with or without Ray installed.
    config = _resumed_config(args) if args.resume is not None else new_config(args)
    missing = [m for m in ENGINE_MODULES if _missing(m)]
    if missing:
        raise SystemExit(
            f"mdc-train --engine rllib needs the rllib extra ({', '.join(missing)} not installed): {INSTALL_HINT}"
        )
    import torch

    torch.set_num_threads(1)
    command = shlex.join(["mdc-train", *argv])
    # Ray first: a cluster that cannot be joined leaves no run directory behind.
    with ray_session(args.address, local_num_cpus(config["hyperparams"])):
        if args.resume is not None:
            run_dir = args.resume
            if args.timesteps is not None:
                (run_dir / "config.yml").write_text(yaml.safe_dump(config, sort_keys=False))
        else:
            run_dir = new_run_dir(args.log_folder, RUN_GROUP, "shared", config["scenario"])
            (run_dir / "config.yml").write_text(yaml.safe_dump(config, sort_keys=False))
        print(f"mdc-train: run directory {run_dir}", flush=True)
        summary = train(run_dir, config, command, resume=args.resume is not None, progress=not args.no_progress)
    print(summary_line(summary, f"checkpoint {run_dir / 'final_model'}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

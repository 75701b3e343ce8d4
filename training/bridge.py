"""Multi-agent → stable-baselines3 bridge with parameter sharing.

:class:`ModuleVecEnv` is an SB3 ``VecEnv`` in which **every module of every arm is
one slot**. One SB3 policy therefore acts for all modules (parameter sharing), each
slot seeing only its own module's local observation and receiving the arm's team
reward. An arm with N modules occupies N consecutive slots, base module first; arms
may differ in module count (mixed-morphology training).

Properties (each has a test in ``tests/test_bridge.py``):

* **Seeding.** ``seed(s)`` (what ``PPO(seed=s)`` calls) makes the next ``reset()``
  seed arm ``k`` with ``s + first_slot(k)``; later episodes continue each arm's
  generator, so a run is a pure function of the seed.
* **Truncation.** When an arm's episode ends, each of its slots is ``done``, carries
  ``infos[i]["terminal_observation"]`` (its last observation) and
  ``infos[i]["TimeLimit.truncated"]`` (True when the episode hit ``max_cycles``
  without success), so PPO and SAC bootstrap the value of time-limited episodes.
* **Autoreset.** The arm is reset in the same step; the returned observation is the
  new episode's first one (``reset_infos`` holds its reset infos), as in SB3.
* **Several arms, several processes.** ``num_arms`` arms are split over
  ``num_workers`` subprocesses (``forkserver``/``spawn``; 0 = in this process).
* **Episode statistics.** At an arm's episode end its *reporting slot* (the base
  module, ``module_0``) carries ``infos[i]["episode"] = {"r": return, "l": steps,
  "t": seconds}`` — the team return of the arm, as SB3's ``Monitor`` would report —
  and ``infos[i]["is_success"]``; the arm's other slots drop ``is_success`` at that
  step. SB3's ``ep_info_buffer``/``ep_success_buffer`` (``rollout/ep_rew_mean``,
  ``rollout/success_rate``) thus count every arm-episode exactly once.

SuperSuit is not used: 3.11 crashes on ``PPO(seed=…)`` with SB3 2.9, drops the reset
seed and never marks truncation.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

__all__ = ["ArmGroup", "ModuleVecEnv", "ObservationFn", "default_start_method"]

#: ``(N, D) → (N, D')`` applied to every arm's observation matrix (e.g. :func:`training.features.with_error_features`).
ObservationFn = Callable[[np.ndarray], np.ndarray]
#: Builds one arm's ParallelEnv from keyword arguments (default :func:`mdc_env.parallel_env`).
EnvFactory = Callable[..., ParallelEnv]


def _default_factory(**kwargs: Any) -> ParallelEnv:
    # Imported here so that workers started by spawn import mdc_env themselves.
    from mdc_env import parallel_env

    return parallel_env(**kwargs)


class ArmGroup:
    """Several arms stepped in one process; the engine behind :class:`ModuleVecEnv` and its workers.

    Args:
        env_kwargs: one keyword dict per arm, passed to ``env_factory``.
        env_factory: builds a PettingZoo ParallelEnv from keyword arguments.
        observation_fn: optional ``(N, D) → (N, D')`` map applied to each arm's observations.
    """

    def __init__(
        self,
        env_kwargs: Sequence[Mapping[str, Any]],
        env_factory: EnvFactory | None = None,
        observation_fn: ObservationFn | None = None,
    ) -> None:
        factory = env_factory or _default_factory
        self.envs: list[ParallelEnv] = [factory(**dict(kw)) for kw in env_kwargs]
        self.observation_fn = observation_fn
        self.agents = [list(env.possible_agents) for env in self.envs]
        self.sizes = [len(a) for a in self.agents]
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)]).astype(int)
        self.num_slots = int(self.offsets[-1])
        self._returns = np.zeros(len(self.envs))
        self._lengths = np.zeros(len(self.envs), dtype=int)
        self._t_start = time.perf_counter()
        self._obs: list[np.ndarray] = [np.empty(0)] * len(self.envs)

    # -- spaces --------------------------------------------------------------------
    def spaces(self) -> tuple[spaces.Box, spaces.Box]:
        """The shared (observation, action) spaces, checked identical across all modules."""
        first = self.envs[0]
        agent = first.possible_agents[0]
        obs_space, act_space = first.observation_space(agent), first.action_space(agent)
        for env, agents in zip(self.envs, self.agents, strict=True):
            for a in agents:
                if env.observation_space(a) != obs_space or env.action_space(a) != act_space:
                    raise ValueError(f"parameter sharing needs identical spaces; {a} of {env} differs")
        if self.observation_fn is not None:
            sample = self.observation_fn(np.zeros((1, *obs_space.shape), dtype=obs_space.dtype))
            obs_space = spaces.Box(-np.inf, np.inf, sample.shape[1:], np.float32)
        return obs_space, act_space

    # -- stepping ------------------------------------------------------------------
    def _matrix(self, k: int, observations: Mapping[str, np.ndarray]) -> np.ndarray:
        obs = np.stack([observations[a] for a in self.agents[k]]).astype(np.float32, copy=False)
        return obs if self.observation_fn is None else self.observation_fn(obs)

    def _reset_arm(self, k: int, seed: int | None, options: Mapping[str, Any] | None) -> list[dict]:
        observations, infos = self.envs[k].reset(seed=seed, options=dict(options) if options else None)
        self._obs[k] = self._matrix(k, observations)
        self._returns[k] = 0.0
        self._lengths[k] = 0
        return [infos[a] for a in self.agents[k]]

    def reset(
        self, seeds: Sequence[int | None], options: Sequence[Mapping[str, Any] | None]
    ) -> tuple[np.ndarray, list[dict]]:
        """Reset every arm with the seed and options of its first slot.

        Args:
            seeds: one per slot (only each arm's first slot is used).
            options: one per slot (idem).
        """
        reset_infos: list[dict] = []
        for k in range(len(self.envs)):
            first = self.offsets[k]
            reset_infos.extend(self._reset_arm(k, seeds[first], options[first]))
        return np.concatenate(self._obs), reset_infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict], list[dict]]:
        """Step every arm; autoreset finished ones.

        Args:
            actions: ``(num_slots, 2)`` joint-rate fractions, base module first within each arm.

        Returns:
            observations ``(num_slots, D)``, rewards ``(num_slots,)``, dones ``(num_slots,)``,
            step infos and (for arms that were reset) reset infos, one dict per slot.
        """
        actions = np.asarray(actions)
        if actions.shape[0] != self.num_slots:
            raise ValueError(f"expected actions for {self.num_slots} slots, got shape {actions.shape}")
        rewards = np.zeros(self.num_slots, dtype=np.float32)
        dones = np.zeros(self.num_slots, dtype=bool)
        infos: list[dict] = []
        reset_infos: list[dict] = [{} for _ in range(self.num_slots)]
        for k, env in enumerate(self.envs):
            lo, hi = self.offsets[k], self.offsets[k + 1]
            agents = self.agents[k]
            observations, rew, term, trunc, arm_infos = env.step(dict(zip(agents, actions[lo:hi], strict=True)))
            obs = self._matrix(k, observations)
            team = float(rew[agents[0]])
            rewards[lo:hi] = team
            self._returns[k] += team
            self._lengths[k] += 1
            slot_infos = [arm_infos[a] for a in agents]
            terminated, truncated = bool(term[agents[0]]), bool(trunc[agents[0]])
            if terminated or truncated:
                dones[lo:hi] = True
                self._mark_episode_end(k, obs, slot_infos, truncated and not terminated)
                reset_infos[lo:hi] = self._reset_arm(k, None, None)
            else:
                self._obs[k] = obs
            infos.extend(slot_infos)
        return np.concatenate(self._obs), rewards, dones, infos, reset_infos

    def _mark_episode_end(self, k: int, terminal_obs: np.ndarray, slot_infos: list[dict], truncated: bool) -> None:
        for i, info in enumerate(slot_infos):
            info["terminal_observation"] = terminal_obs[i]
            info["TimeLimit.truncated"] = truncated
            if i > 0:
                # Counted once per arm, on the reporting slot (see the module docstring).
                info.pop("is_success", None)
        slot_infos[0]["episode"] = {
            "r": float(self._returns[k]),
            "l": int(self._lengths[k]),
            "t": round(time.perf_counter() - self._t_start, 6),
        }

    # -- attribute access, one value per arm ---------------------------------------------
    def get_attr(self, name: str, arms: Iterable[int]) -> list[Any]:
        return [getattr(self.envs[k], name) for k in arms]

    def set_attr(self, name: str, value: Any, arms: Iterable[int]) -> None:
        for k in arms:
            setattr(self.envs[k], name, value)

    def env_method(self, name: str, args: tuple, kwargs: dict, arms: Iterable[int]) -> list[Any]:
        return [getattr(self.envs[k], name)(*args, **kwargs) for k in arms]

    def render(self) -> list[np.ndarray | None]:
        return [env.render() for env in self.envs]

    def close(self) -> None:
        for env in self.envs:
            env.close()


# -- subprocess workers ---------------------------------------------------------------------
def _worker(remote: Connection, parent: Connection, group_args: tuple) -> None:
    """Own an :class:`ArmGroup` and serve the parent's commands until ``close``."""
    parent.close()
    import torch

    torch.set_num_threads(1)  # the parent owns the learning; a worker only steps physics
    group = ArmGroup(*group_args)
    try:
        while True:
            command, payload = remote.recv()
            if command == "step":
                remote.send(group.step(payload))
            elif command == "reset":
                remote.send(group.reset(*payload))
            elif command == "spaces":
                remote.send((group.spaces(), group.sizes))
            elif command == "get_attr":
                remote.send(group.get_attr(*payload))
            elif command == "set_attr":
                remote.send(group.set_attr(*payload))
            elif command == "env_method":
                remote.send(group.env_method(*payload))
            elif command == "render":
                remote.send(group.render())
            elif command == "close":
                group.close()
                remote.send(None)
                break
            else:
                raise ValueError(f"unknown command {command!r}")
    except (KeyboardInterrupt, EOFError):
        group.close()
    finally:
        remote.close()


class _LocalGroup:
    """An :class:`ArmGroup` in this process behind the same request/reply interface as a worker."""

    def __init__(self, group_args: tuple) -> None:
        self.group = ArmGroup(*group_args)
        self._reply: Any = None

    def send(self, command: str, payload: Any = None) -> None:
        if command == "spaces":
            self._reply = (self.group.spaces(), self.group.sizes)
        elif command == "close":
            self._reply = self.group.close()
        elif command == "render":
            self._reply = self.group.render()
        else:
            method = getattr(self.group, command)
            self._reply = method(payload) if command == "step" else method(*payload)

    def recv(self) -> Any:
        reply, self._reply = self._reply, None
        return reply


class _RemoteGroup:
    """An :class:`ArmGroup` in a subprocess."""

    def __init__(self, group_args: tuple, context: mp.context.BaseContext) -> None:
        self.remote, worker_end = context.Pipe()
        self.process = context.Process(target=_worker, args=(worker_end, self.remote, group_args), daemon=True)
        self.process.start()
        worker_end.close()

    def send(self, command: str, payload: Any = None) -> None:
        self.remote.send((command, payload))

    def recv(self) -> Any:
        return self.remote.recv()


def default_start_method() -> str:
    """``forkserver`` where available (fast, and safe with threads in the parent), else ``spawn``."""
    return "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"


class ModuleVecEnv(VecEnv):
    """An SB3 ``VecEnv`` whose slots are the modules of ``num_arms`` arms (parameter sharing).

    Args:
        env_kwargs: keyword arguments of one arm's env (e.g. ``{"scenario": "random_reach"}``,
            ``backend=...``), or a sequence of ``num_arms`` such dicts for different arms.
        num_arms: number of arms (ignored when ``env_kwargs`` is a sequence).
        num_workers: subprocesses to spread the arms over (at most ``num_arms``); 0 steps all
            arms in this process.
        start_method: ``multiprocessing`` start method for workers; ``forkserver`` or
            ``spawn`` (fork is refused: it copies the parent's torch threads and PyBullet state).
        observation_fn: optional ``(N, D) → (N, D')`` map of each arm's observation matrix;
            must be picklable with ``spawn`` (a module-level function).
        env_factory: builds one arm's ParallelEnv from its keyword dict (module-level callable).

    Attributes:
        arm_sizes: modules per arm; arm ``k`` owns slots ``arm_slices[k]``.
        reporting_slots: the slot of each arm that carries ``episode`` and ``is_success``.
    """

    def __init__(
        self,
        env_kwargs: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
        num_arms: int = 1,
        num_workers: int = 0,
        start_method: str | None = None,
        observation_fn: ObservationFn | None = None,
        env_factory: EnvFactory | None = None,
    ) -> None:
        per_arm = self._per_arm_kwargs(env_kwargs, num_arms)
        if num_workers < 0:
            raise ValueError(f"num_workers must be >= 0, got {num_workers}")
        self.num_arms = len(per_arm)
        self.num_workers = min(int(num_workers), self.num_arms)
        chunks = np.array_split(np.arange(self.num_arms), max(self.num_workers, 1))
        self._arm_chunks = [list(map(int, c)) for c in chunks if len(c)]
        if self.num_workers == 0:
            self._groups: list[_LocalGroup | _RemoteGroup] = [_LocalGroup((per_arm, env_factory, observation_fn))]
        else:
            method = start_method or default_start_method()
            if method == "fork":
                raise ValueError("start_method 'fork' is not supported; use 'forkserver' or 'spawn'")
            context = mp.get_context(method)
            self._groups = [
                _RemoteGroup(([per_arm[k] for k in chunk], env_factory, observation_fn), context)
                for chunk in self._arm_chunks
            ]
        self._closed = False
        for g in self._groups:
            g.send("spaces")
        replies = [g.recv() for g in self._groups]
        (obs_space, act_space), _ = replies[0]
        for spaces_k, _ in replies[1:]:
            if spaces_k != (obs_space, act_space):
                raise ValueError("parameter sharing needs identical spaces in every worker")
        self.arm_sizes = [n for _, sizes in replies for n in sizes]
        starts = np.concatenate([[0], np.cumsum(self.arm_sizes)]).astype(int)
        self.arm_slices = [slice(int(a), int(b)) for a, b in zip(starts[:-1], starts[1:], strict=True)]
        self.reporting_slots = [int(s) for s in starts[:-1]]
        self._slot_arm = np.repeat(np.arange(self.num_arms), self.arm_sizes)
        group_slots = [sum(self.arm_sizes[k] for k in chunk) for chunk in self._arm_chunks]
        self._group_bounds = np.concatenate([[0], np.cumsum(group_slots)]).astype(int)
        self._actions: np.ndarray | None = None
        super().__init__(int(starts[-1]), obs_space, act_space)

    @staticmethod
    def _per_arm_kwargs(
        env_kwargs: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None, num_arms: int
    ) -> list[dict[str, Any]]:
        if env_kwargs is None or isinstance(env_kwargs, Mapping):
            if isinstance(num_arms, bool) or not isinstance(num_arms, int) or num_arms < 1:
                raise ValueError(f"num_arms must be a positive integer, got {num_arms!r}")
            return [dict(env_kwargs or {}) for _ in range(num_arms)]
        per_arm = [dict(kw) for kw in env_kwargs]
        if not per_arm:
            raise ValueError("env_kwargs must name at least one arm")
        return per_arm

    # -- VecEnv API ----------------------------------------------------------------------
    def reset(self):
        for g, lo, hi in self._each_group():
            g.send("reset", (self._seeds[lo:hi], self._options[lo:hi]))
        results = [g.recv() for g in self._groups]
        self.reset_infos = [info for _, infos in results for info in infos]
        self._reset_seeds()
        self._reset_options()
        return np.concatenate([obs for obs, _ in results])

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)
        for g, lo, hi in self._each_group():
            g.send("step", actions[lo:hi])

    def step_wait(self) -> VecEnvStepReturn:
        results = [g.recv() for g in self._groups]
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        reset_infos = [info for r in results for info in r[4]]
        for i in np.flatnonzero(dones):
            self.reset_infos[i] = reset_infos[i]
        return obs, rewards, dones, infos

    def close(self) -> None:
        if self._closed:
            return
        for g in self._groups:
            g.send("close")
        for g in self._groups:
            g.recv()
            if isinstance(g, _RemoteGroup):
                g.process.join(timeout=10)
        self._closed = True

    def _each_group(self):
        for j, g in enumerate(self._groups):
            yield g, int(self._group_bounds[j]), int(self._group_bounds[j + 1])

    def _arms_by_group(self, indices: VecEnvIndices) -> list[tuple[int, list[int], list[int]]]:
        """For the slots in ``indices``: (group, that group's local arm indices, slot→position map)."""
        arms = sorted({int(self._slot_arm[i]) for i in self._get_indices(indices)})
        out = []
        for j, chunk in enumerate(self._arm_chunks):
            local = [chunk.index(k) for k in arms if k in chunk]
            if local:
                out.append((j, local, [chunk[i] for i in local]))
        return out

    def _per_arm_call(self, command: str, payload: Callable[[list[int]], tuple], indices: VecEnvIndices) -> list[Any]:
        """Run ``command`` once per arm touched by ``indices``; return one value per requested slot."""
        plan = self._arms_by_group(indices)
        for j, local, _ in plan:
            self._groups[j].send(command, payload(local))
        by_arm: dict[int, Any] = {}
        for j, _, global_arms in plan:
            by_arm.update(zip(global_arms, self._groups[j].recv(), strict=True))
        return [by_arm.get(int(self._slot_arm[i])) for i in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """An attribute of each slot's arm env (arms are queried once each)."""
        return self._per_arm_call("get_attr", lambda arms: (attr_name, arms), indices)

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute on the arm env of every slot in ``indices`` (once per arm)."""
        self._per_arm_call("set_attr", lambda arms: (attr_name, value, arms), indices)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call a method of each slot's arm env, **once per arm**; the result is repeated per slot."""
        return self._per_arm_call("env_method", lambda arms: (method_name, method_args, method_kwargs, arms), indices)

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """Arms are bare ParallelEnvs: never wrapped by a Gymnasium wrapper."""
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> list[np.ndarray | None]:
        """One frame per arm (not per slot), from envs made with ``render_mode="rgb_array"``."""
        for g in self._groups:
            g.send("render")
        return [frame for g in self._groups for frame in g.recv()]

    def arm_of(self, slot: int) -> int:
        """The arm that owns ``slot``."""
        return int(self._slot_arm[slot])

    def __del__(self) -> None:
        # Workers are daemons; closing here only tidies up when the user forgot close().
        try:
            self.close()
        except Exception:  # interpreter shutdown may have torn down the pipes already
            pass

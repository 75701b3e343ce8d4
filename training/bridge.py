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
* **Or one batch.** ``batched=True`` (or :func:`make_vec_env`) steps the arms together as one
  numpy-batched kinematic :class:`mdc_env.vector.BatchedArmEnv` (``comms=`` and ``sensors=``
  included), many times faster; the slots, rewards, dones and episode statistics are the same.
* **Episode statistics.** At an arm's episode end its *reporting slot* (the base
  module, ``module_0``) carries ``infos[i]["episode"] = {"r": return, "l": steps,
  "t": seconds, ...}`` — the team return of the arm, as SB3's ``Monitor`` would report —
  and ``infos[i]["is_success"]``; the arm's other slots drop ``is_success`` at that
  step. SB3's ``ep_info_buffer``/``ep_success_buffer`` (``rollout/ep_rew_mean``,
  ``rollout/success_rate``) thus count every arm-episode exactly once. The ``episode``
  dict also holds ``r_<term>``, the episode sum of each ``infos[agent]["reward_terms"]``
  entry (``r_progress``, ``r_success``, ``r_collision``, ``r_action``), ``contact_events``
  (contacts that start) and ``contact_time`` (s in contact), counted as ``mdc-eval`` does
  (:class:`mdc_training.evaluation.EpisodeTally`); ``mdc_training.callbacks.RewardTermsCallback``
  logs their means as ``rollout/ep_<key>_mean``.

SuperSuit is not used: 3.11 crashes on ``PPO(seed=…)`` with SB3 2.9, drops the reset
seed and never marks truncation.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from mdc_env.scenarios import Scenario
from mdc_env.vector import BatchedArmEnv
from mdc_training.arms import ArmGroup, BatchedGroup, EnvFactory, ObservationFn, serve, worker

__all__ = ["ArmGroup", "ModuleVecEnv", "ObservationFn", "default_start_method", "make_vec_env"]


class _LocalGroup:
    """An :class:`ArmGroup` or a :class:`BatchedGroup` in this process behind the same request/reply
    interface as a worker."""

    def __init__(self, group: ArmGroup | BatchedGroup) -> None:
        self.group = group
        self._reply: Any = None

    def send(self, command: str, payload: Any = None) -> None:
        self._reply = serve(self.group, command, payload)

    def recv(self) -> Any:
        reply, self._reply = self._reply, None
        return reply


class _RemoteGroup:
    """An :class:`ArmGroup` in a subprocess."""

    def __init__(self, group_args: tuple, context: mp.context.BaseContext) -> None:
        self.remote, worker_end = context.Pipe()
        self.process = context.Process(target=worker, args=(worker_end, self.remote, group_args), daemon=True)
        self.process.start()
        worker_end.close()

    def send(self, command: str, payload: Any = None) -> None:
        try:
            self.remote.send((command, payload))
        except (BrokenPipeError, ConnectionResetError):
            pass  # the worker has exited; recv() reports why

    def recv(self) -> Any:
        try:
            ok, result = self.remote.recv()
        except (EOFError, ConnectionResetError) as exc:
            raise RuntimeError(f"ModuleVecEnv worker (pid {self.process.pid}) exited unexpectedly") from exc
        if not ok:
            raise RuntimeError(f"ModuleVecEnv worker (pid {self.process.pid}) failed:\n{result}")
        return result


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
        batched: step the arms as one numpy-batched kinematic :class:`mdc_env.vector.BatchedArmEnv`
            (:class:`mdc_training.arms.BatchedGroup`; ``env_kwargs`` one dict of its keywords, ``seed``
            included; in this process) instead of one PettingZoo env each. Its slot infos are empty but
            at episode ends (then as above), and a reset seeds the whole batch from ``seed(s)``'s ``s``.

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
        batched: bool = False,
    ) -> None:
        per_arm = self._per_arm_kwargs(env_kwargs, num_arms)
        if num_workers < 0:
            raise ValueError(f"num_workers must be >= 0, got {num_workers}")
        self.num_arms = len(per_arm)
        self.num_workers = min(int(num_workers), self.num_arms)
        if batched and (self.num_workers or env_factory is not None or not isinstance(env_kwargs, Mapping | None)):
            raise ValueError(
                "batched=True runs one batch of identical arms in this process: one env_kwargs dict, "
                "no num_workers, no env_factory"
            )
        chunks = np.array_split(np.arange(self.num_arms), max(self.num_workers, 1))
        self._arm_chunks = [list(map(int, c)) for c in chunks if len(c)]
        self._groups: list[_LocalGroup | _RemoteGroup]
        if batched:
            self._groups = [_LocalGroup(BatchedGroup(per_arm[0], self.num_arms, observation_fn))]
        elif self.num_workers == 0:
            self._groups = [_LocalGroup(ArmGroup(per_arm, env_factory, observation_fn))]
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
        actions = np.asarray(actions, dtype=np.float32)
        if actions.shape[0] != self.num_envs:
            raise ValueError(f"expected actions for {self.num_envs} slots, got shape {actions.shape}")
        actions = actions.reshape(self.num_envs, -1)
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
        self._closed = True
        for g in self._groups:
            g.send("close")
        for g in self._groups:
            try:
                g.recv()
            except RuntimeError:
                pass  # a dead worker has nothing left to close
            if isinstance(g, _RemoteGroup):
                g.process.join(timeout=10)
                if g.process.is_alive():
                    g.process.terminate()
                g.remote.close()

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
            values = self._groups[j].recv()
            by_arm.update(zip(global_arms, values if values is not None else [None] * len(global_arms), strict=True))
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

    @property
    def batch(self) -> BatchedArmEnv:
        """The :class:`~mdc_env.vector.BatchedArmEnv` of a ``batched=True`` VecEnv."""
        group = self._groups[0]
        if not isinstance(group, _LocalGroup) or not isinstance(group.group, BatchedGroup):
            raise AttributeError("only a ModuleVecEnv made with batched=True has a batch")
        return group.group.batch

    def __del__(self) -> None:
        # Workers are daemons; closing here only tidies up when the user forgot close().
        try:
            self.close()
        except Exception:  # interpreter shutdown may have torn down the pipes already
            pass


def make_vec_env(num_arms: int, scenario: str | Scenario = "random_reach", **kwargs: Any) -> ModuleVecEnv:
    """A ``batched=True`` :class:`ModuleVecEnv` of ``num_arms`` kinematic arms (what ``--vec batched`` trains on).

    ``kwargs`` are :class:`~mdc_env.vector.BatchedArmEnv`'s (``seed``, ``control_dt``, ``reward_weights``,
    ``terminate_on_success``, ``terminate_on_contact``, ``neighbour_hops``, ``comms``, ``sensors``,
    ``backend="kinematic"``) and scenario overrides (``max_cycles``, …).
    """
    return ModuleVecEnv({"scenario": scenario, **kwargs}, num_arms=num_arms, batched=True)

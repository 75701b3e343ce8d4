"""The engines of :class:`mdc_training.bridge.ModuleVecEnv`: several arms stepped in one process.

:class:`ArmGroup` steps PettingZoo envs one by one (any backend; also in subprocess workers);
:class:`BatchedGroup` steps one numpy-batched :class:`mdc_env.vector.BatchedArmEnv` (kinematic).

Kept free of torch and stable-baselines3 so that subprocess workers (started with
``spawn``/``forkserver``) import only numpy, PettingZoo and the env.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from mdc_env.core import ALL_REWARD_TERMS
from mdc_env.infos import REWARD_KEYS
from mdc_env.vector import BatchedArmEnv
from mdc_training.evaluation import EpisodeTally

__all__ = ["ArmGroup", "BatchedGroup", "EnvFactory", "ObservationFn", "serve", "worker"]

#: ``(N, D) → (N, D')`` applied to every arm's observation matrix (e.g. :func:`mdc_training.features.with_error_features`).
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
        self._tallies = [EpisodeTally() for _ in self.envs]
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
        self._tallies[k] = EpisodeTally()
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
            self._tallies[k].add(slot_infos[0])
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
        tally = self._tallies[k]
        episode: dict[str, float | int] = {
            "r": float(self._returns[k]),
            "l": int(self._lengths[k]),
            "t": round(time.perf_counter() - self._t_start, 6),
        }
        episode.update({f"r_{name}": value for name, value in tally.term_returns.items()})
        episode["contact_events"] = tally.contact_events
        episode["contact_time"] = tally.contact_time_s
        slot_infos[0]["episode"] = episode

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


class BatchedGroup:
    """The arms of one :class:`mdc_env.vector.BatchedArmEnv` behind :class:`ArmGroup`'s interface:
    the engine of ``ModuleVecEnv(..., batched=True)`` (numpy-batched kinematic arms, in this process).

    Args:
        env_kwargs: the :class:`~mdc_env.vector.BatchedArmEnv` keywords of every arm (``scenario``,
            ``seed``, scenario overrides, ``comms``, ``sensors``, …); all arms share them.
        num_arms: ``B``.
        observation_fn: optional ``(N, D) → (N, D')`` map applied to each arm's observations.

    Slot ``k`` is module ``k % N`` of arm ``k // N``. A reset seeds the whole batch from its first
    slot's seed (later episodes continue each arm's generator). Slot infos are empty but at an arm's
    episode end: each of its slots then holds ``terminal_observation`` and ``TimeLimit.truncated``, its
    reporting slot (module 0) ``is_success`` and ``episode`` (``r``, ``l``, ``t``, ``r_<term>``,
    ``contact_events``, ``contact_time``), counted as :class:`ArmGroup` counts them.
    """

    def __init__(
        self, env_kwargs: Mapping[str, Any], num_arms: int, observation_fn: ObservationFn | None = None
    ) -> None:
        kwargs = dict(env_kwargs)
        scenario = kwargs.pop("scenario", "random_reach")
        self.batch = BatchedArmEnv(num_arms, scenario, **kwargs)
        self.observation_fn = observation_fn
        b, n = self.batch.num_arms, self.batch.num_modules
        self.sizes = [n] * b
        self.num_slots = b * n
        self._returns = np.zeros(b)
        self._lengths = np.zeros(b, dtype=np.int64)
        self._term_sums = np.zeros((len(ALL_REWARD_TERMS), b))  # episode sum of each term
        self._contact_events = np.zeros(b, dtype=np.int64)
        self._contact_steps = np.zeros(b, dtype=np.int64)
        self._in_contact = np.zeros(b, dtype=bool)  # at the last step (or reset) of each arm
        self._t_start = time.perf_counter()

    def spaces(self) -> tuple[spaces.Box, spaces.Box]:
        obs_space = self.batch.observation_space
        if self.observation_fn is not None:
            sample = self.observation_fn(np.zeros((1, *obs_space.shape), dtype=obs_space.dtype))
            obs_space = spaces.Box(-np.inf, np.inf, sample.shape[1:], np.float32)
        return obs_space, self.batch.action_space

    def _flat(self, observations: np.ndarray) -> np.ndarray:
        if self.observation_fn is not None:
            observations = np.stack([self.observation_fn(arm) for arm in observations])
        return observations.reshape(self.num_slots, -1)

    def reset(
        self, seeds: Sequence[int | None], options: Sequence[Mapping[str, Any] | None]
    ) -> tuple[np.ndarray, list[dict]]:
        """Reset every arm, the batch seeded from the first slot's seed; ``options`` are not taken."""
        if any(options):
            raise ValueError("the batched env takes no reset options; use --vec arms for per-arm options")
        observations, infos = self.batch.reset(seed=seeds[0])
        self._returns[:] = 0.0
        self._lengths[:] = 0
        self._term_sums[:] = 0.0
        self._contact_events[:] = 0
        self._contact_steps[:] = 0
        self._in_contact = infos["collisions"] > 0
        return self._flat(observations), [{} for _ in range(self.num_slots)]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict], list[dict]]:
        """Step every arm (autoreset); returns as :meth:`ArmGroup.step`."""
        b, n = self.batch.num_arms, self.batch.num_modules
        arm_actions = np.asarray(actions, dtype=float).reshape(b, n, 2)
        observations, reward, terminated, truncated, infos = self.batch.step(arm_actions)
        self._returns += reward
        self._lengths += 1
        done = terminated | truncated
        self._add_to_episode_sums(infos.get("final_info", infos))  # the step's own infos, not the next episode's
        slot_infos: list[dict[str, Any]] = [{} for _ in range(self.num_slots)]
        if done.any():
            final = self._flat(infos["final_observation"])
            succeeded = terminated & infos["final_info"]["is_success"]  # a contact may end it too
            elapsed = round(time.perf_counter() - self._t_start, 6)
            for arm in np.flatnonzero(done):
                for slot in range(arm * n, (arm + 1) * n):
                    slot_infos[slot] = {
                        "terminal_observation": final[slot].copy(),
                        "TimeLimit.truncated": bool(truncated[arm]),
                    }
                # The reporting slot (module 0) carries the arm-episode statistics, once.
                slot_infos[arm * n]["is_success"] = bool(succeeded[arm])
                slot_infos[arm * n]["episode"] = self._episode_statistics(arm, elapsed)
            self._returns[done] = 0.0
            self._lengths[done] = 0
            self._term_sums[:, done] = 0.0
            self._contact_events[done] = 0
            self._contact_steps[done] = 0
            self._in_contact[done] = infos["collisions"][done] > 0  # the fresh episodes' start
        rewards = np.repeat(reward.astype(np.float32), n)
        return self._flat(observations), rewards, np.repeat(done, n), slot_infos, [{} for _ in range(self.num_slots)]

    def _add_to_episode_sums(self, step_infos: Mapping[str, np.ndarray]) -> None:
        """Add a step's reward terms and contacts (its infos before any autoreset) to the episode sums."""
        np.add(self._term_sums, [step_infos[key] for key in REWARD_KEYS], out=self._term_sums)
        touching = step_infos["collisions"] > 0
        np.add(self._contact_events, touching > self._in_contact, out=self._contact_events)  # contact began
        np.add(self._contact_steps, touching, out=self._contact_steps)
        self._in_contact = touching

    def _episode_statistics(self, arm: int, elapsed: float) -> dict[str, Any]:
        """SB3's ``{r, l, t}`` of an arm's finished episode, with each reward term's sum and its contacts."""
        episode: dict[str, Any] = {"r": float(self._returns[arm]), "l": int(self._lengths[arm]), "t": elapsed}
        for name, sums in zip(ALL_REWARD_TERMS, self._term_sums, strict=True):
            episode[f"r_{name}"] = float(sums[arm])
        episode["contact_events"] = int(self._contact_events[arm])
        episode["contact_time"] = float(self._contact_steps[arm] * self.batch.control_dt)
        return episode

    # -- attribute access: one batch, the same value for every arm ------------------------------
    def get_attr(self, name: str, arms: Iterable[int]) -> list[Any]:
        value = getattr(self.batch, name)
        return [value for _ in arms]

    def set_attr(self, name: str, value: Any, arms: Iterable[int]) -> None:
        setattr(self.batch, name, value)

    def env_method(self, name: str, args: tuple, kwargs: dict, arms: Iterable[int]) -> list[Any]:
        result = getattr(self.batch, name)(*args, **kwargs)
        return [result for _ in arms]

    def render(self) -> list[np.ndarray | None]:
        return [None] * self.batch.num_arms

    def close(self) -> None:
        pass


# -- subprocess workers ---------------------------------------------------------------------
def serve(group: ArmGroup | BatchedGroup, command: str, payload: Any) -> Any:
    """Run one command on ``group`` (shared by in-process and subprocess groups)."""
    if command == "step":
        return group.step(payload)
    if command == "reset":
        return group.reset(*payload)
    if command == "spaces":
        return group.spaces(), group.sizes
    if command in ("get_attr", "set_attr", "env_method"):
        return getattr(group, command)(*payload)
    if command == "render":
        return group.render()
    if command == "close":
        return group.close()
    raise ValueError(f"unknown command {command!r}")


def worker(remote: Connection, parent: Connection, group_args: tuple) -> None:
    """Own an :class:`ArmGroup` and serve the parent's commands until ``close``.

    Replies are ``(True, result)`` or ``(False, formatted traceback)``, so an error in a
    worker is raised in the parent instead of leaving it waiting on a dead pipe.
    """
    parent.close()
    try:
        group = ArmGroup(*group_args)
    except Exception:
        remote.send((False, traceback.format_exc()))
        remote.close()
        return
    try:
        while True:
            command, payload = remote.recv()
            try:
                remote.send((True, serve(group, command, payload)))
            except Exception:
                remote.send((False, traceback.format_exc()))
            if command == "close":
                break
    except (KeyboardInterrupt, EOFError):
        group.close()
    finally:
        remote.close()

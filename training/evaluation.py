"""Seeded evaluation episodes for training-time comparisons (learned policy vs MDC on the same seeds).

Episode ``k`` of an evaluation uses reset seed ``seed + k``, the convention of
``mdc-eval``, so two controllers evaluated with the same ``seed`` face identical
episodes. The full evaluation toolkit (tables, plots, video) is ``baselines.evaluate``;
this module only holds what a training callback needs, and runs in-process.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = [
    "EpisodeResult",
    "Summary",
    "mdc_actor",
    "run_gym_episodes",
    "run_module_episodes",
    "shared_actor",
    "summarize",
]

#: ``(N, 18)`` module observations (base first) → ``(N, 2)`` actions.
ModuleActor = Callable[[np.ndarray], np.ndarray]
#: Builds the action dict from the parallel env's observation dict (MDC's multi-agent form).
DictActor = Callable[[Mapping[str, np.ndarray]], Mapping[str, np.ndarray]]


@dataclass(frozen=True)
class EpisodeResult:
    """One evaluation episode.

    ``time_to_goal`` is the simulated time (s) of the first step within the success
    tolerance, NaN if never; ``final_distance`` in m; ``collisions`` summed contacts.
    """

    seed: int
    success: bool
    time_to_goal: float
    final_distance: float
    collisions: int
    steps: int
    episode_return: float


@dataclass(frozen=True)
class Summary:
    """Aggregates over episodes: success rate (0-1), median time to goal over successes (s, NaN if none),
    mean final distance (m), mean contacts per episode, mean return."""

    episodes: int
    success_rate: float
    median_time_to_goal: float
    mean_final_distance: float
    mean_collisions: float
    mean_return: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def summarize(results: Sequence[EpisodeResult]) -> Summary:
    """Aggregate episode results (see :class:`Summary`)."""
    if not results:
        raise ValueError("summarize needs at least one episode")
    times = [r.time_to_goal for r in results if r.success]
    return Summary(
        episodes=len(results),
        success_rate=float(np.mean([r.success for r in results])),
        median_time_to_goal=float(np.median(times)) if times else math.nan,
        mean_final_distance=float(np.mean([r.final_distance for r in results])),
        mean_collisions=float(np.mean([r.collisions for r in results])),
        mean_return=float(np.mean([r.episode_return for r in results])),
    )


class _Tracker:
    """Accumulates one episode from the per-step shared info of either env view."""

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.first_success = math.nan
        self.collisions = 0
        self.steps = 0
        self.episode_return = 0.0
        self.distance = math.nan

    def add(self, reward: float, info: Mapping[str, Any]) -> None:
        self.steps += 1
        self.episode_return += float(reward)
        self.collisions += int(info["collisions"])
        self.distance = float(info["distance"])
        if info["is_success"] and math.isnan(self.first_success):
            self.first_success = float(info["time"])

    def result(self) -> EpisodeResult:
        return EpisodeResult(
            seed=self.seed,
            success=not math.isnan(self.first_success),
            time_to_goal=self.first_success,
            final_distance=self.distance,
            collisions=self.collisions,
            steps=self.steps,
            episode_return=self.episode_return,
        )


def run_module_episodes(
    env: Any, actor: ModuleActor | DictActor, seeds: Sequence[int], dict_actor: bool = False
) -> list[EpisodeResult]:
    """Run one episode per seed on a PettingZoo ParallelEnv.

    Args:
        env: a :class:`mdc_env.ModularArmEnv` (reused; reset with each seed).
        actor: ``(N, 18) → (N, 2)`` on the stacked module observations, base first, or,
            with ``dict_actor=True``, ``{agent: obs} → {agent: action}``.
        seeds: reset seeds, one episode each.
    """
    results = []
    agents = list(env.possible_agents)
    for seed in seeds:
        observations, _ = env.reset(seed=int(seed))
        tracker = _Tracker(int(seed))
        while env.agents:
            if dict_actor:
                actions = dict(actor(observations))
            else:
                rows = np.asarray(actor(np.stack([observations[a] for a in agents])))
                actions = dict(zip(agents, rows, strict=True))
            observations, rewards, _, _, infos = env.step(actions)
            tracker.add(rewards[agents[0]], infos[agents[0]])
        results.append(tracker.result())
    return results


def run_gym_episodes(env: gym.Env, actor: Callable[[Any], np.ndarray], seeds: Sequence[int]) -> list[EpisodeResult]:
    """Run one episode per seed on a Gymnasium view (``mdc_env/ModularArm-v0`` or ``…Goal-v0``)."""
    results = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        tracker = _Tracker(int(seed))
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(actor(obs))
            tracker.add(reward, info)
            done = terminated or truncated
        results.append(tracker.result())
    return results


def shared_actor(model: Any, deterministic: bool = True) -> ModuleActor:
    """A trained SB3 model as a module actor: one batched ``predict`` for all modules of the arm."""

    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=deterministic)[0]

    return act


def mdc_actor(**mdc_kwargs: Any) -> DictActor:
    """The MDC baseline (``baselines.mdc.MDCController``) in its multi-agent form (broadcast-capable).

    Imported lazily so training works without the baselines package; raises ImportError if absent.
    """
    from baselines.mdc import MDCController

    controller = MDCController(**mdc_kwargs)
    return controller.act

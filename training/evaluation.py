"""Seeded evaluation episodes for training-time comparisons (learned policy vs MDC on the same seeds).

Episode ``k`` of an evaluation uses reset seed ``seed + k``, the convention of
``mdc-eval``, so two controllers evaluated with the same ``seed`` face identical
episodes. The full evaluation toolkit (tables, plots, video) is ``mdc_baselines.evaluate``;
this module only holds what a training callback needs, and runs in-process.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mdc_env.infos import reward_terms

__all__ = [
    "EpisodeResult",
    "EpisodeTally",
    "Summary",
    "append_eval_row",
    "best_model_score",
    "eval_line",
    "eval_row_score",
    "mdc_actor",
    "training_postfix",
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
    Contacts as ``mdc-eval`` counts them (``mdc_baselines.evaluate.run_episode``):
    ``contact_events`` the steps with contact after a step without (the start pose is
    free), ``contact_time_s`` the steps with contact times the control period (s).
    ``term_returns`` maps each reward term (``info["reward_<term>"]``) to its episode sum (for the
    goal-conditioned Gymnasium view these are the parallel env's terms, not its HER reward).
    """

    seed: int
    success: bool
    time_to_goal: float
    final_distance: float
    collisions: int
    steps: int
    episode_return: float
    contact_events: int = 0
    contact_time_s: float = 0.0
    term_returns: Mapping[str, float] = field(default_factory=dict, hash=False)

    @property
    def success_without_contact(self) -> bool:
        """Reached the goal and touched nothing in the whole episode (``mdc-eval``'s definition)."""
        return self.success and self.collisions == 0


@dataclass(frozen=True)
class Summary:
    """Aggregates over episodes (rates 0-1, times s, distances m).

    ===========================  ========================================================================
    ``episodes``                 episodes evaluated
    ``success_rate``             share that reached the goal
    ``median_time_to_goal``      over the successful episodes (NaN if none)
    ``mean_final_distance``      end effector to goal at the end
    ``mean_collisions``          summed contacts per episode (grows with the control rate)
    ``mean_return``              episode return
    ``success_without_contact``  share that reached the goal without ever touching an obstacle
    ``contact_episode_share``    share with any contact
    ``mean_contact_events``      contacts that start, per episode
    ``mean_contact_time_s``      time in contact per episode
    ``term_returns``             mean episode sum of each reward term; ``as_dict`` keys ``return_<term>``
    ===========================  ========================================================================
    """

    episodes: int
    success_rate: float
    median_time_to_goal: float
    mean_final_distance: float
    mean_collisions: float
    mean_return: float
    success_without_contact: float
    contact_episode_share: float
    mean_contact_events: float
    mean_contact_time_s: float
    term_returns: Mapping[str, float] = field(default_factory=dict, hash=False)

    def as_dict(self) -> dict[str, float]:
        """The fields as one flat dict; each reward term's mean return as ``return_<term>``."""
        flat = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "term_returns"}
        flat.update({f"return_{name}": value for name, value in self.term_returns.items()})
        return flat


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
        success_without_contact=float(np.mean([r.success_without_contact for r in results])),
        contact_episode_share=float(np.mean([r.collisions > 0 for r in results])),
        mean_contact_events=float(np.mean([r.contact_events for r in results])),
        mean_contact_time_s=float(np.mean([r.contact_time_s for r in results])),
        term_returns=_mean_term_returns(results),
    )


def _mean_term_returns(results: Sequence[EpisodeResult]) -> dict[str, float]:
    """Each reward term's mean episode sum, over the episodes that report it (first-seen order)."""
    names = dict.fromkeys(name for r in results for name in r.term_returns)
    return {name: float(np.mean([r.term_returns[name] for r in results if name in r.term_returns])) for name in names}


def best_model_score(summary: Summary) -> tuple[float, float, float]:
    """The best-model order, largest best: contact-free successes, then successes, then speed."""
    return _score(summary.success_without_contact, summary.success_rate, summary.median_time_to_goal)


def eval_row_score(row: Mapping[str, str]) -> tuple[float, float, float]:
    """:func:`best_model_score` of an ``eval.csv`` row; files written before the contact metrics lack
    that column, and their success rate stands in for it (exact without obstacles, an upper bound with)."""
    success_rate = float(row["success_rate"])
    without_contact = row.get("success_without_contact")
    return _score(
        float(without_contact) if without_contact not in (None, "") else success_rate,
        success_rate,
        float(row["median_time_to_goal"]),
    )


def _score(success_without_contact: float, success_rate: float, median_time: float) -> tuple[float, float, float]:
    return (success_without_contact, success_rate, -(math.inf if math.isnan(median_time) else median_time))


def eval_line(timesteps: int, learned: Summary, mdc: Summary | None) -> str:
    """The line both engines print after an evaluation: the deterministic policy on the evaluation episodes
    (``eval_env_kwargs``: PyBullet by default), then MDC on the same ones. Labelled so, because the
    progress bar's ``train_success`` counts other episodes (:func:`training_postfix`)."""
    line = (
        f"eval @ {timesteps} ({learned.episodes} evaluation episodes, deterministic): success "
        f"{learned.success_rate:.2f} (contact-free {learned.success_without_contact:.2f}), "
        f"median time {learned.median_time_to_goal:.2f} s"
    )
    if mdc is not None:
        line += f" | MDC {mdc.success_rate:.2f} (contact-free {mdc.success_without_contact:.2f})"
        line += f", {mdc.median_time_to_goal:.2f} s"
    return line


def training_postfix(episode_return: float, success_rate: float | None) -> dict[str, str]:
    """The progress bar's postfix: the training episodes' mean return and success (the last 100 episodes of
    the training envs, with the exploring policy, on the training backend), named ``train_*`` to keep them
    apart from the evaluation's figures (:func:`eval_line`)."""
    postfix = {"train_return": f"{episode_return:.2f}"}
    if success_rate is not None and math.isfinite(success_rate):
        postfix["train_success"] = f"{success_rate:.2f}"
    return postfix


def append_eval_row(path: Path, row: Mapping[str, float]) -> None:
    """Append ``row`` to the ``eval.csv`` at ``path``; a file that exists keeps its columns (a resumed run)."""
    new = not path.exists()
    columns = list(row)
    if not new:
        with open(path, newline="") as f:
            columns = next(csv.reader(f), columns)
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerow(row)


class EpisodeTally:
    """Contacts and reward-term sums of one episode, accumulated from the per-step shared info.

    The contact counts are ``mdc-eval``'s (``mdc_baselines.evaluate.run_episode``), so the two
    tools agree on the same episode: a contact event is a step with ``collisions > 0`` after
    one without (the start pose is checked free), contact time is the steps with contact
    times the control period, the ``time`` of the first step (``time`` counts from 0 at reset).
    Also used by :class:`mdc_training.arms.ArmGroup` for the bridge's episode statistics.
    """

    __slots__ = ("contact_events", "contact_steps", "control_period", "term_returns", "_touching")

    def __init__(self) -> None:
        self.contact_events = 0
        self.contact_steps = 0
        self.control_period = math.nan
        self.term_returns: dict[str, float] = {}
        self._touching = False

    def add(self, info: Mapping[str, Any]) -> None:
        touching = info.get("collisions", 0) > 0
        if touching:
            self.contact_steps += 1
            if not self._touching:
                self.contact_events += 1
        self._touching = touching
        if math.isnan(self.control_period):
            self.control_period = float(info.get("time", math.nan))
        sums = self.term_returns
        for name, value in reward_terms(info).items():
            sums[name] = sums.get(name, 0.0) + float(value)

    @property
    def contact_time_s(self) -> float:
        return self.contact_steps * self.control_period if self.contact_steps else 0.0


class _Tracker:
    """Accumulates one episode from the per-step shared info of either env view."""

    def __init__(self, seed: int) -> None:
        self.seed = seed
        self.first_success = math.nan
        self.collisions = 0
        self.steps = 0
        self.episode_return = 0.0
        self.distance = math.nan
        self.tally = EpisodeTally()

    def add(self, reward: float, info: Mapping[str, Any]) -> None:
        self.steps += 1
        self.episode_return += float(reward)
        self.collisions += int(info["collisions"])
        self.distance = float(info["distance"])
        if info["is_success"] and math.isnan(self.first_success):
            self.first_success = float(info["time"])
        self.tally.add(info)

    def result(self) -> EpisodeResult:
        return EpisodeResult(
            seed=self.seed,
            success=not math.isnan(self.first_success),
            time_to_goal=self.first_success,
            final_distance=self.distance,
            collisions=self.collisions,
            steps=self.steps,
            episode_return=self.episode_return,
            contact_events=self.tally.contact_events,
            contact_time_s=self.tally.contact_time_s,
            term_returns=dict(self.tally.term_returns),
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
    """The MDC baseline (``mdc_baselines.mdc.MDCController``) in its multi-agent form (broadcast-capable).

    Imported lazily so training works without the baselines package; raises ImportError if absent.
    """
    from mdc_baselines.mdc import MDCController

    controller = MDCController(**mdc_kwargs)
    return controller.act

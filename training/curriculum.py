"""Scenario mixtures and curricula for the shared-policy env of ``mdc-train``.

A curriculum is a list of *stages*; each stage is a scenario *mixture*. The YAML key
``curriculum`` of a hyperparameter block reads::

    curriculum:
      - {scenarios: {random_reach: 1.0}, until_timesteps: 2.0e+6}
      - {scenarios: {random_reach: 0.3, random_obstacles: 0.7}, until_success: 0.8}
      - {scenarios: {random_reach: 0.2, blocking_bars: 0.8}}

| stage key | meaning |
|---|---|
| ``scenarios`` | scenario name → weight (> 0); the ``n_arms`` arms are split by weight (:func:`split_arms`) |
| ``until_timesteps`` | the stage ends when the run's total timesteps reach this |
| ``until_success`` | the stage ends when the rolling training success rate (``model.ep_success_buffer``, over at least :data:`MIN_SUCCESS_EPISODES` arm-episodes of this stage) reaches this (0–1) |

A stage may give both conditions (it ends at the first); every stage but the last needs
one, the last runs to the end of training. A single stage without conditions is a plain
scenario mixture. :class:`CurriculumCallback` switches stages between rollouts and
appends every switch to ``<run_dir>/curriculum.csv`` (``timesteps, stage, reason``), from
which :func:`begin` recomputes the stage when a run is resumed.
"""

from __future__ import annotations

import csv
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv

__all__ = [
    "CURRICULUM_CSV",
    "MIN_SUCCESS_EPISODES",
    "CurriculumCallback",
    "Stage",
    "begin",
    "parse_curriculum",
    "read_log",
    "split_arms",
]

#: File of stage switches in a run directory.
CURRICULUM_CSV = "curriculum.csv"
#: Arm-episodes a stage must have collected before its ``until_success`` is checked.
MIN_SUCCESS_EPISODES = 100
_STAGE_KEYS = ("scenarios", "until_timesteps", "until_success")
_LOG_FIELDS = ("timesteps", "stage", "reason")


@dataclass(frozen=True)
class Stage:
    """One curriculum stage: a scenario mixture and when it ends (``None``: no such condition)."""

    scenarios: dict[str, float]
    until_timesteps: int | None = None
    until_success: float | None = None

    @property
    def has_condition(self) -> bool:
        return self.until_timesteps is not None or self.until_success is not None


# -- parsing -------------------------------------------------------------------------------------
def parse_curriculum(raw: Any, known_scenarios: Sequence[str], n_arms: int) -> tuple[Stage, ...]:
    """The stages of a ``curriculum`` value, checked; ``ValueError`` naming ``curriculum[i].field`` otherwise."""
    if not isinstance(raw, Sequence) or isinstance(raw, str) or not raw:
        raise ValueError(f"curriculum must be a non-empty list of stages, got {raw!r}")
    stages = tuple(_parse_stage(i, item, known_scenarios, n_arms) for i, item in enumerate(raw))
    last_until = -math.inf
    for i, stage in enumerate(stages):
        final = i == len(stages) - 1
        if not final and not stage.has_condition:
            raise ValueError(f"curriculum[{i}]: a stage before the last needs until_timesteps or until_success")
        if final and stage.has_condition:
            raise ValueError(f"curriculum[{i}]: the last stage runs to the end of training; remove its until_* keys")
        if stage.until_timesteps is not None:
            if stage.until_timesteps <= last_until:
                raise ValueError(
                    f"curriculum[{i}].until_timesteps must exceed the previous stage's ({int(last_until)}), "
                    f"got {stage.until_timesteps}"
                )
            last_until = stage.until_timesteps
    return stages


def _parse_stage(index: int, item: Any, known_scenarios: Sequence[str], n_arms: int) -> Stage:
    where = f"curriculum[{index}]"
    if not isinstance(item, Mapping):
        raise ValueError(f"{where} must be a mapping with key scenarios, got {item!r}")
    unknown = sorted(set(item) - set(_STAGE_KEYS))
    if unknown:
        raise ValueError(f"{where}.{unknown[0]} is not a stage key (expected one of {list(_STAGE_KEYS)})")
    scenarios = item.get("scenarios")
    if not isinstance(scenarios, Mapping) or not scenarios:
        raise ValueError(f"{where}.scenarios must be a non-empty mapping of scenario name to weight, got {scenarios!r}")
    weights: dict[str, float] = {}
    for name, weight in scenarios.items():
        if name not in known_scenarios:
            raise ValueError(f"{where}.scenarios: unknown scenario {name!r} (expected one of {list(known_scenarios)})")
        if not _is_number(weight) or not math.isfinite(weight) or weight <= 0:
            raise ValueError(f"{where}.scenarios.{name}: weight must be a positive number, got {weight!r}")
        weights[name] = float(weight)
    if len(weights) > n_arms:
        raise ValueError(f"{where}.scenarios: {len(weights)} scenarios need at least as many arms, n_arms is {n_arms}")
    return Stage(weights, _until_timesteps(where, item.get("until_timesteps")), _until_success(where, item))


def _until_timesteps(where: str, value: Any) -> int | None:
    if value is None:
        return None
    if not _is_number(value) or not math.isfinite(value) or value <= 0 or value != int(value):
        raise ValueError(f"{where}.until_timesteps must be a positive whole number of timesteps, got {value!r}")
    return int(value)


def _until_success(where: str, item: Mapping[str, Any]) -> float | None:
    value = item.get("until_success")
    if value is None:
        return None
    if not _is_number(value) or not 0.0 < value <= 1.0:
        raise ValueError(f"{where}.until_success must be a success rate in (0, 1], got {value!r}")
    return float(value)


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def split_arms(weights: Mapping[str, float], n_arms: int) -> dict[str, int]:
    """``n_arms`` arms split by weight: largest-remainder rounding, then at least one arm per scenario.

    Ties in the remainders go to the scenario listed first; a scenario rounded to no arm
    takes one from the scenario with the most (the first of those).
    """
    names = list(weights)
    if len(names) > n_arms:
        raise ValueError(f"{len(names)} scenarios need at least as many arms, n_arms is {n_arms}")
    total = sum(weights.values())
    quotas = [n_arms * weights[name] / total for name in names]
    arms = [math.floor(q) for q in quotas]
    by_remainder = sorted(range(len(names)), key=lambda i: (-(quotas[i] - arms[i]), i))
    for i in by_remainder[: n_arms - sum(arms)]:
        arms[i] += 1
    for i in range(len(names)):
        if arms[i] == 0:
            donor = max(range(len(names)), key=lambda j: (arms[j], -j))
            arms[donor] -= 1
            arms[i] = 1
    return dict(zip(names, arms, strict=True))


# -- the log of stage switches -------------------------------------------------------------------------
def read_log(path: Path) -> list[dict[str, Any]]:
    """Rows of a ``curriculum.csv`` (``timesteps`` and ``stage`` as ints); ``[]`` if it does not exist."""
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return [
            {"timesteps": int(r["timesteps"]), "stage": int(r["stage"]), "reason": r["reason"]}
            for r in csv.DictReader(f)
        ]


def _write_log(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=_LOG_FIELDS)
        writer.writeheader()
        writer.writerows(rows)


def _append_log(path: Path, timesteps: int, stage: int, reason: str) -> None:
    if not path.exists():
        _write_log(path, [])
    with open(path, "a", newline="") as f:
        csv.DictWriter(f, fieldnames=_LOG_FIELDS).writerow({"timesteps": timesteps, "stage": stage, "reason": reason})


def begin(stages: Sequence[Stage], path: Path, timesteps: int) -> int:
    """The stage a session starting at ``timesteps`` trains in, with ``path`` brought up to date.

    A new run logs ``(0, 0, start)``. A resumed run continues in the stage of the last
    switch at or before its checkpoint; switches logged after it (an interrupted session
    went further than its last checkpoint) are dropped, as that stretch is trained again.
    Stages whose ``until_timesteps`` is already reached are skipped (and logged).
    """
    rows = read_log(path)
    kept = [r for r in rows if r["timesteps"] <= timesteps]
    if not rows:
        _write_log(path, [{"timesteps": timesteps, "stage": 0, "reason": "start"}])
    elif len(kept) < len(rows):
        _write_log(path, kept)
    stage = min(kept[-1]["stage"], len(stages) - 1) if kept else 0
    while _reached_timesteps(stages[stage], timesteps) and stage < len(stages) - 1:
        stage += 1
        _append_log(path, timesteps, stage, "timesteps")
    return stage


def _reached_timesteps(stage: Stage, timesteps: int) -> bool:
    return stage.until_timesteps is not None and timesteps >= stage.until_timesteps


# -- switching stages during training ------------------------------------------------------------------
class CurriculumCallback(BaseCallback):
    """Switch the model's training env to the next stage's between rollouts.

    At every rollout end it logs ``train/curriculum_stage`` (the stage the rollout was
    collected in), then checks the stage's conditions; on a switch it builds the next
    stage's VecEnv with ``build_env(stage, previous_env)``, seeds it with
    ``seed + timesteps``, hands it to the model (``set_env``, which checks ``num_envs`` and
    the spaces), resets it into ``model._last_obs`` (episode starts all True, as
    ``learn`` does on its first reset), closes the previous env and appends the switch to
    ``log_path``.

    Args:
        stages: the curriculum.
        stage: the stage training starts in (:func:`begin`).
        build_env: ``(stage index, previous env) → VecEnv`` of that stage (wrappers included).
        seed: the run's seed.
        log_path: ``curriculum.csv`` of the run.
        min_episodes: arm-episodes of the stage before ``until_success`` is checked.
    """

    def __init__(
        self,
        stages: Sequence[Stage],
        stage: int,
        build_env: Callable[[int, VecEnv], VecEnv],
        seed: int,
        log_path: Path,
        min_episodes: int = MIN_SUCCESS_EPISODES,
        verbose: int = 1,
    ) -> None:
        super().__init__(verbose)
        self.stages = tuple(stages)
        self.stage = int(stage)
        self.build_env = build_env
        self.seed = int(seed)
        self.log_path = Path(log_path)
        self.min_episodes = int(min_episodes)
        self.stage_episodes = 0

    def _on_step(self) -> bool:
        infos, dones = self.locals.get("infos", ()), self.locals.get("dones", ())
        # The episodes SB3 adds to ep_success_buffer after this step: done with an is_success entry.
        ended = [done and info.get("is_success") is not None for info, done in zip(infos, dones, strict=True)]
        self.stage_episodes += sum(ended)
        return True

    def stage_success_rate(self) -> float | None:
        """Mean of the stage's episodes in ``model.ep_success_buffer``, once it has ``min_episodes``; else None."""
        buffer = self.model.ep_success_buffer
        if self.stage_episodes < self.min_episodes or not buffer:
            return None
        recent = list(buffer)[-min(self.stage_episodes, len(buffer)) :]
        return float(np.mean(recent))

    def _end_reason(self) -> str | None:
        stage = self.stages[self.stage]
        if self.stage == len(self.stages) - 1:
            return None
        if _reached_timesteps(stage, self.num_timesteps):
            return "timesteps"
        if stage.until_success is not None:
            rate = self.stage_success_rate()
            if rate is not None and rate >= stage.until_success:
                return "success"
        return None

    def _on_rollout_end(self) -> None:
        self.logger.record("train/curriculum_stage", self.stage)
        reason = self._end_reason()
        if reason is None:
            return
        while True:
            self.stage += 1
            _append_log(self.log_path, self.num_timesteps, self.stage, reason)
            if self.verbose:
                print(f"mdc-train: curriculum stage {self.stage} at {self.num_timesteps} timesteps ({reason})")
            reason = "timesteps"
            if self.stage == len(self.stages) - 1 or not _reached_timesteps(
                self.stages[self.stage], self.num_timesteps
            ):
                break
        self._switch_env()

    def _switch_env(self) -> None:
        model = self.model
        previous = model.get_env()
        venv = self.build_env(self.stage, previous)
        venv.seed(self.seed + self.num_timesteps)
        model.set_env(venv)
        model._last_obs = venv.reset()
        model._last_episode_starts = np.ones((venv.num_envs,), dtype=bool)
        normalizer = model.get_vec_normalize_env()
        if normalizer is not None:  # off-policy algorithms store the raw observation too
            model._last_original_obs = normalizer.get_original_obs()
        self.stage_episodes = 0
        previous.close()

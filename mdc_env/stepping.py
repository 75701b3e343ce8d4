"""One control step of ``B`` arms, the one implementation both envs call.

A step runs actions → limits → physics → readings → comms and sensors → observations → reward
terms → termination → infos. :class:`mdc_env.env.ModularArmEnv` calls it with ``B = 1`` (either
backend) and :class:`mdc_env.vector.BatchedArmEnv` with ``B`` kinematic arms; each env keeps only
what is its own: how actions arrive (a dict of agents, a ``(B, N, 2)`` array), how its physics is
driven (a :class:`~mdc_env.sim.base.SimBackend`, a :class:`~mdc_env.sim.kinematic.KinematicBatch`),
and how results leave it (per-agent dicts, per-arm arrays with autoreset).

* :func:`check_reward_weights`: the reward weights of either env, checked once.
* :func:`clip_actions`: finite rate fractions into ``[-1, 1]``.
* :class:`Observer`: what the modules observe, exact (:mod:`mdc_env.core`, :mod:`mdc_env.messages`)
  or through the chain of module processors and the sensor models (:mod:`mdc_env.comms`,
  :mod:`mdc_env.sensors`), saturated at the observation bounds.
* :func:`step_reward`: the reward terms (avoidance terms when weighted) and their sum.
* :func:`episode_end`: termination, truncation and success.
* :func:`step_infos`: the infos of every arm (:mod:`mdc_env.infos` keys), as per-arm arrays.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from mdc_env import core, messages
from mdc_env.comms import ChainObserver, CommsConfig
from mdc_env.core import ALL_REWARD_TERMS, AVOIDANCE_TERMS, DEFAULT_REWARD_WEIGHTS, ArmConstants, Readings
from mdc_env.infos import REWARD_KEYS, point_keys
from mdc_env.sensors import SensorsConfig
from mdc_env.workspace import Workspace

__all__ = [
    "EpisodeRules",
    "Observer",
    "all_terms",
    "check_reward_weights",
    "clip_actions",
    "episode_end",
    "no_reward",
    "step_infos",
    "step_reward",
]


def check_reward_weights(weights: Mapping[str, float] | None) -> dict[str, float]:
    """:data:`~mdc_env.core.DEFAULT_REWARD_WEIGHTS` updated by ``weights``; a bad key or value is a
    one-line error naming it."""
    merged = dict(DEFAULT_REWARD_WEIGHTS)
    if weights is None:
        return merged
    if not isinstance(weights, Mapping):
        raise TypeError(f"reward_weights must be a dict, got {weights!r}")
    for key, value in weights.items():
        if key not in merged:
            raise ValueError(f"reward_weights key must be one of {tuple(merged)}, got {key!r}")
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ValueError(f"reward_weights[{key!r}] must be a finite number, got {value!r}")
        merged[key] = float(value)
    return merged


def clip_actions(command: np.ndarray) -> np.ndarray:
    """Rate fractions clipped into ``[-1, 1]`` (np.minimum/np.maximum: np.clip's values without its wrapper)."""
    return np.minimum(np.maximum(command, -1.0), 1.0)


@dataclass(frozen=True)
class EpisodeRules:
    """When an episode ends: ``max_cycles`` control steps, at success, at the first contact."""

    max_cycles: int
    terminate_on_success: bool
    terminate_on_contact: bool


def step_reward(
    workspace: Workspace, previous: Readings, readings: Readings, command: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray, np.ndarray]:
    """The team reward of ``B`` arms from ``previous`` to ``readings`` under ``command`` ``(B, N, 2)``.

    Returns ``(terms, avoidance, reward, at_goal)``: the ``(B, 4)`` terms of
    :data:`~mdc_env.core.REWARD_TERMS` (the workspace's buffer, valid until its next call), the ``(B, 3)``
    avoidance terms or ``None`` while none is weighted (they are then 0 and not computed), the ``(B,)``
    reward (their sum) and whether each end effector is within the tolerance.
    """
    terms, reward, at_goal = workspace.reward(previous, readings, command)
    if not workspace.avoidance:
        return terms, None, reward, at_goal
    avoidance = workspace.avoidance_terms(previous, readings)
    return terms, avoidance, reward + avoidance.sum(axis=1), at_goal


def all_terms(terms: np.ndarray, avoidance: np.ndarray | None) -> np.ndarray:
    """``(B, 7)`` every reward term (columns :data:`~mdc_env.core.ALL_REWARD_TERMS`) of :func:`step_reward`'s parts."""
    if avoidance is None:
        avoidance = np.zeros((terms.shape[0], len(AVOIDANCE_TERMS)))
    return np.concatenate([terms, avoidance], axis=1)


def episode_end(at_goal: Any, in_contact: Any, cycle: Any, rules: EpisodeRules) -> tuple[Any, Any, Any]:
    """``(terminated, truncated, success)`` after step ``cycle``: elementwise, for ``(B,)`` arrays or one
    arm's Python bools and int alike (``x ^ True`` is "not" for both).

    ``in_contact``: whether any module touches an obstacle (read only with ``terminate_on_contact``); a
    contact then ends the episode as a failure, even at the goal.
    """
    terminated = at_goal & rules.terminate_on_success
    success = at_goal
    if rules.terminate_on_contact:
        terminated = terminated | in_contact
        success = success & (in_contact ^ True)
    truncated = (cycle >= rules.max_cycles) & (terminated ^ True)
    return terminated, truncated, success


def step_infos(
    readings: Readings,
    goal: np.ndarray,
    healthy: np.ndarray,
    terms: np.ndarray,
    success: np.ndarray,
    time_s: np.ndarray,
) -> dict[str, np.ndarray]:
    """The infos of ``B`` arms (keys of :mod:`mdc_env.infos`): ``(B,)`` arrays, ``proximity`` and
    ``healthy`` ``(B, N)``, each a new array. ``terms`` ``(B, 7)`` are the reward terms (zeros at reset),
    ``success`` the step's from :func:`episode_end` (at reset: the end effector within the tolerance)."""
    r = readings
    infos = dict(zip(point_keys("end_effector"), r.end_effector.T.copy(), strict=True))
    infos.update(zip(point_keys("goal"), np.asarray(goal, dtype=float).T.copy(), strict=True))
    infos |= {
        "distance": r.distance.copy(),
        "is_success": success.copy(),
        "collisions": r.contacts.sum(axis=1),
        "min_clearance": r.clearance.copy(),
        "time": np.array(time_s, dtype=float),
        "saturated_joints": r.saturated_joints.copy(),
        "failed_modules": (~healthy).sum(axis=1),
        "proximity": r.proximity.copy(),
        "healthy": healthy.copy(),
    }
    infos.update(zip(REWARD_KEYS, terms.T.copy(), strict=True))
    return infos


def no_reward(num_arms: int) -> np.ndarray:
    """The reward terms at reset, before any step: ``(B, 7)`` zeros."""
    return np.zeros((num_arms, len(ALL_REWARD_TERMS)))


class Observer:
    """What the modules of ``B`` arms observe: ``(B, N, D)`` float32 matrices.

    Exact readings (with ``hops`` neighbour blocks) while the models are off; with ``comms`` or
    ``sensors`` on, the chain of module processors of :mod:`mdc_env.comms`, whose observations are
    saturated at ``space``'s bounds (a very noisy camera can report a goal beyond any the env accepts;
    without the models every reading lies inside them already).
    """

    def __init__(
        self,
        constants: ArmConstants,
        hops: int,
        comms: CommsConfig | None,
        sensors: SensorsConfig | None,
        space: spaces.Box,
        num_arms: int,
    ) -> None:
        self.constants = constants
        self.hops = messages.check_neighbour_hops(hops)
        self.space = space
        self.chain = None
        if comms is not None or sensors is not None:
            self.chain = ChainObserver(comms, sensors, self.hops, constants, num_arms)

    @property
    def models_on(self) -> bool:
        """Whether observations travel the chain (a model is on), so each step's must be computed once."""
        return self.chain is not None

    def exact(self, readings: Readings, goal: np.ndarray, healthy: np.ndarray) -> np.ndarray:
        """The exact observations: :func:`mdc_env.core.observation_matrix` and the neighbour blocks."""
        if not self.hops:
            return core.observation_matrix(readings, goal, healthy, self.constants)
        return messages.neighbour_observations(readings, goal, healthy, self.constants, self.hops)

    def start(
        self,
        readings: Readings,
        goal: np.ndarray,
        healthy: np.ndarray,
        control_dt: float,
        rngs: Sequence[np.random.Generator],
        rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """The first observations ``(len(rows), N, D)`` of the episodes starting on arms ``rows`` (all
        by default) of the batch ``readings``, ``goal``, ``healthy``; ``rngs``: those arms' noise generators."""
        if self.chain is None:
            matrix = self.exact(readings, goal, healthy)
            return matrix if rows is None else matrix[rows]
        if rows is not None:
            readings, goal, healthy = readings.take(rows), goal[rows], healthy[rows]
        return self._saturated(self.chain.reset(readings, goal, healthy, control_dt, list(rngs), rows))

    def step(self, readings: Readings, goal: np.ndarray, healthy: np.ndarray, control_dt: float) -> np.ndarray:
        """Every arm's observations after a step (the chain advances by one control step)."""
        if self.chain is None:
            return self.exact(readings, goal, healthy)
        return self._saturated(self.chain.observe(readings, goal, healthy, control_dt))

    def _saturated(self, matrix: np.ndarray) -> np.ndarray:
        # np.minimum/np.maximum: np.clip's values without its Python-level wrapper.
        return np.minimum(np.maximum(matrix, self.space.low, out=matrix), self.space.high, out=matrix)

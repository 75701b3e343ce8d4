"""Local observation features for learned module policies.

Every module observes ^iP_a (end effector) and ^iP_d (goal) in its own frame
(:data:`mdc_env.OBS` ``ee_position`` and ``goal_position``, metres). A network can
learn their difference, but two derived quantities halve the samples a shared PPO
policy needs (issue 4): the **unit error direction** ``e / |e|`` with ``e = ^iP_d −
^iP_a`` (dimensionless, in the module's frame) and the **log error distance**
``ln(|e| + 1 mm)`` (``ln`` of metres: −6.9 at the goal, −4.5 at 1 cm, 0 at 1 m).
Both are functions of the module's own observation, so a policy that uses them is
still local-only.

Two equivalent forms:

* :func:`with_error_features`: numpy, ``(..., 18) → (..., 22)``; pass it as the
  bridge's ``observation_fn`` if the features must be in the observation itself.
* :class:`ErrorFeaturesExtractor`: the same computation inside the torch policy
  (``policy_kwargs=dict(features_extractor_class=ErrorFeaturesExtractor)``). A model
  trained this way still takes the env's raw 18-entry observation, so evaluators
  need no feature code: ``PPO.load(path).predict(obs_matrix)`` just works. The CLI
  uses this form (``features: error`` in the hyperparameter YAML).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from mdc_env.env import OBS

__all__ = [
    "DISTANCE_OFFSET",
    "ERROR_FEATURE_DIM",
    "ErrorFeaturesExtractor",
    "error_features",
    "with_error_features",
]

#: Added to the error distance before the log (m): keeps ``ln`` finite at the goal.
DISTANCE_OFFSET = 1e-3
#: Number of entries :func:`error_features` appends: unit direction (3) and log distance (1).
ERROR_FEATURE_DIM = 4
# Below this error (m) the direction is numerically meaningless; divide by this instead.
_MIN_NORM = 1e-9


def error_features(obs: np.ndarray) -> np.ndarray:
    """Unit error direction and log error distance of local observations.

    Args:
        obs: ``(..., 18)`` module observations in the env's layout.

    Returns:
        ``(..., 4)`` float32: ``e/|e|`` (3, dimensionless, module frame) and ``ln(|e| + 1 mm)`` (ln m).
    """
    obs = np.asarray(obs, dtype=np.float32)
    error = obs[..., OBS["goal_position"]] - obs[..., OBS["ee_position"]]
    distance = np.linalg.norm(error, axis=-1, keepdims=True)
    direction = error / np.maximum(distance, _MIN_NORM)
    return np.concatenate([direction, np.log(distance + DISTANCE_OFFSET)], axis=-1).astype(np.float32)


def with_error_features(obs: np.ndarray) -> np.ndarray:
    """``obs`` with :func:`error_features` appended: ``(..., 18) → (..., 22)`` float32."""
    obs = np.asarray(obs, dtype=np.float32)
    return np.concatenate([obs, error_features(obs)], axis=-1)


def extend_observation_space(space: gym.spaces.Box) -> gym.spaces.Box:
    """The Box of :func:`with_error_features` outputs, given the raw observation Box."""
    low = np.concatenate([space.low, -np.ones(3, np.float32), [np.log(DISTANCE_OFFSET)]]).astype(np.float32)
    high = np.concatenate([space.high, np.ones(3, np.float32), [np.inf]]).astype(np.float32)
    return gym.spaces.Box(low, high, dtype=np.float32)


class ErrorFeaturesExtractor(BaseFeaturesExtractor):
    """Torch form of :func:`with_error_features`: raw observation in, raw + 4 features out.

    The extractor has no parameters; the policy's MLP follows it. The output layout
    is the raw observation followed by the unit error direction and the log distance.
    """

    def __init__(self, observation_space: gym.spaces.Box) -> None:
        super().__init__(observation_space, features_dim=int(observation_space.shape[0]) + ERROR_FEATURE_DIM)
        self._ee = OBS["ee_position"]
        self._goal = OBS["goal_position"]

    def forward(self, observations: th.Tensor) -> th.Tensor:
        error = observations[..., self._goal] - observations[..., self._ee]
        distance = th.linalg.vector_norm(error, dim=-1, keepdim=True)
        direction = error / distance.clamp_min(_MIN_NORM)
        return th.cat([observations, direction, th.log(distance + DISTANCE_OFFSET)], dim=-1)

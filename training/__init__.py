"""Training shared local policies with stable-baselines3.

* :mod:`training.bridge`: :class:`~training.bridge.ModuleVecEnv`, every module of every arm one slot of
  an SB3 ``VecEnv`` (parameter sharing), with seeding, truncation, autoreset, subprocess workers and
  episode statistics.
* :mod:`training.features`: the local error-direction and log-distance features.
* :mod:`training.train`: the ``mdc-train`` command line.
"""

from training.bridge import ArmGroup, ModuleVecEnv
from training.features import ErrorFeaturesExtractor, error_features, with_error_features

__all__ = ["ArmGroup", "ErrorFeaturesExtractor", "ModuleVecEnv", "error_features", "with_error_features"]

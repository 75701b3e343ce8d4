"""Training shared local policies with stable-baselines3.

* :mod:`training.bridge`: :class:`~training.bridge.ModuleVecEnv`, every module of every arm one slot of
  an SB3 ``VecEnv`` (parameter sharing), with seeding, truncation, autoreset, subprocess workers and
  episode statistics; :mod:`training.arms` is its torch-free engine (what workers import).
* :mod:`training.features`: the local error-direction and log-distance features.
* :mod:`training.evaluation`, :mod:`training.callbacks`: seeded evaluation against MDC during training.
* :mod:`training.train`: the ``mdc-train`` command line.
* :mod:`training.curriculum`, :mod:`training.sweep`, :mod:`training.wrappers`: scenario mixtures and
  curricula, seed sweeps, the step penalty.
* :mod:`training.imitation`: a warm start cloned from an MDC teacher (behaviour cloning, DAgger rounds).
* :mod:`training.ship`, :mod:`training.report`, :mod:`training.statistics`: shipping models and seed
  groups, the comparison report, its rliable statistics (IQM, bootstrap intervals, profiles).
* :mod:`training.avoidance_study`: the obstacle-avoidance study as one resumable command.

Names are imported lazily so that ``import training.arms`` (in every worker) does not import torch.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = ["ArmGroup", "ErrorFeaturesExtractor", "ModuleVecEnv", "error_features", "with_error_features"]

_WHERE = {
    "ArmGroup": "training.arms",
    "ModuleVecEnv": "training.bridge",
    "ErrorFeaturesExtractor": "training.features",
    "error_features": "training.features",
    "with_error_features": "training.features",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'training' has no attribute {name!r}")

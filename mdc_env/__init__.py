"""mdc-env: decentralized control of modular hyper-redundant arms.

``mdc_env.parallel_env(**kwargs)`` gives the PettingZoo ``ParallelEnv`` (every
module an agent), ``mdc_env.env(**kwargs)`` its AEC form, and importing the
package registers the Gymnasium ids ``mdc_env/ModularArm-v0`` (centralized) and
``mdc_env/ModularArmGoal-v0`` (goal-conditioned, for HER).
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import Any

# Only the registry: the Gymnasium ids below name their entry points as strings, so registering
# them loads no env code (and no PettingZoo).
import gymnasium

from mdc_env.arm import HARDWARE_MODULE, SIMULATION_MODULE, ArmSpec, ModuleSpec, replace_module, uniform_arm
from mdc_env.core import OBS, OBSERVATION_FIELDS
from mdc_env.messages import NEIGHBOUR, NEIGHBOUR_DIM, NEIGHBOUR_FIELDS, split_observation
from mdc_env.obstacles import Bar, Sphere
from mdc_env.scenarios import SCENARIOS, Scenario, make_scenario

__version__ = "0.1.0"

__all__ = [
    "ArmSpec",
    "Bar",
    "EnvStateError",
    "HARDWARE_MODULE",
    "ModularArmEnv",
    "ModuleSpec",
    "NEIGHBOUR",
    "NEIGHBOUR_DIM",
    "NEIGHBOUR_FIELDS",
    "OBS",
    "OBSERVATION_FIELDS",
    "SCENARIOS",
    "SIMULATION_MODULE",
    "Scenario",
    "Sphere",
    "env",
    "make_scenario",
    "parallel_env",
    "replace_module",
    "split_observation",
    "uniform_arm",
]

#: Steps before the Gymnasium TimeLimit truncates: an upper bound (30 s at the obstacle scenarios'
#: 0.05 s); every built-in scenario's own episode length (``max_time_s``) truncates it first.
GYM_MAX_EPISODE_STEPS = 600


#: Served from :mod:`mdc_env.env` on first use, so that the pure modules (core, kinematics, kernels,
#: comms, sensors, the batched env, …) import without PettingZoo.
_FROM_ENV_MODULE = ("EnvStateError", "ModularArmEnv", "parallel_env")


def __getattr__(name: str) -> Any:
    if name in _FROM_ENV_MODULE:
        return getattr(importlib.import_module("mdc_env.env"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_FROM_ENV_MODULE))


def env(**kwargs: Any):
    """The AEC form of :func:`parallel_env`, wrapped in PettingZoo's order enforcing."""
    from pettingzoo.utils import parallel_to_aec, wrappers  # only the AEC form needs them

    return wrappers.OrderEnforcingWrapper(parallel_to_aec(__getattr__("parallel_env")(**kwargs)))


class _Package(types.ModuleType):
    """This package's module type: ``mdc_env.env`` stays the AEC factory above.

    The import system sets a package's attribute named after a submodule when it first loads that
    submodule; ``mdc_env/env.py`` is now loaded on first use (after this file ran), which would replace
    the function by the module. (``from mdc_env.env import …`` reads ``sys.modules`` and is unaffected.)
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "env" and isinstance(value, types.ModuleType):
            return
        super().__setattr__(name, value)

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        # Pickled by name, as any module is: (cloud)pickle finds its module reducer by exact type, which
        # this subclass is not, and Ray's cloudpickle pickles env creators that refer to `mdc_env`.
        return importlib.import_module, (self.__name__,)


sys.modules[__name__].__class__ = _Package


def _register() -> None:
    for env_id, entry in (
        ("mdc_env/ModularArm-v0", "mdc_env.gym_env:CentralizedArmEnv"),
        ("mdc_env/ModularArmGoal-v0", "mdc_env.gym_env:GoalArmEnv"),
    ):
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry, max_episode_steps=GYM_MAX_EPISODE_STEPS)


_register()

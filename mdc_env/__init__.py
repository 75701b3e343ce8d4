"""mdc-env: decentralized control of modular hyper-redundant arms.

``mdc_env.parallel_env(**kwargs)`` gives the PettingZoo ``ParallelEnv`` (every
module an agent), ``mdc_env.env(**kwargs)`` its AEC form, and importing the
package registers the Gymnasium ids ``mdc_env/ModularArm-v0`` (centralized) and
``mdc_env/ModularArmGoal-v0`` (goal-conditioned, for HER).
"""

from __future__ import annotations

from typing import Any

import gymnasium
from pettingzoo.utils import parallel_to_aec, wrappers

from mdc_env.arm import HARDWARE_MODULE, SIMULATION_MODULE, ArmSpec, ModuleSpec, replace_module, uniform_arm
from mdc_env.env import OBS, OBSERVATION_FIELDS, EnvStateError, ModularArmEnv, parallel_env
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


def env(**kwargs: Any):
    """The AEC form of :func:`parallel_env`, wrapped in PettingZoo's order enforcing."""
    return wrappers.OrderEnforcingWrapper(parallel_to_aec(parallel_env(**kwargs)))


def _register() -> None:
    for env_id, entry in (
        ("mdc_env/ModularArm-v0", "mdc_env.gym_env:CentralizedArmEnv"),
        ("mdc_env/ModularArmGoal-v0", "mdc_env.gym_env:GoalArmEnv"),
    ):
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry, max_episode_steps=GYM_MAX_EPISODE_STEPS)


_register()

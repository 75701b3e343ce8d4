"""VecEnv wrappers used by training (reward shaping that the env's team reward does not offer)."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

__all__ = ["StepPenalty"]


class StepPenalty(VecEnvWrapper):
    """Subtract a constant ``penalty`` from every slot's reward at every step.

    The env's team reward (progress, success, collisions, action size) pays for distance
    closed but hardly for closing it *soon*: under discounting, a step of delay costs
    only ``(1 − γ)`` of the remaining progress. A constant cost per step makes every step
    before success cost the same, which is what "time to goal" measures. Episode
    statistics (``infos[i]["episode"]``) still report the env's own return.

    Args:
        venv: the training VecEnv.
        penalty: reward units per control step (0.1 s by default), ``>= 0``.
    """

    def __init__(self, venv: VecEnv, penalty: float) -> None:
        if not np.isfinite(penalty) or penalty < 0:
            raise ValueError(f"penalty must be a finite number >= 0, got {penalty!r}")
        super().__init__(venv)
        self.penalty = float(penalty)

    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        return obs, rewards - np.float32(self.penalty), dones, infos

"""Side-by-side VecEnvs, for training one shared policy on arms of several module counts at once.

:class:`ConcatVecEnv` puts VecEnvs with identical observation and action spaces one
after the other: slots ``0 … n₀−1`` are the first VecEnv's, the next ``n₁`` the
second's, and so on. Each part keeps its own conventions (truncation flags, terminal
observations, episode statistics), which pass through unchanged. ``mdc-train`` uses it
with ``mixed_modules: [4, 6, 8, 12]``: one batched kinematic VecEnv per module count.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

__all__ = ["ConcatVecEnv"]


class ConcatVecEnv(VecEnv):
    """VecEnvs with identical spaces, concatenated slot-wise.

    ``seed(s)`` seeds part ``j`` with ``s + first_slot(j)``, so each part gets the seeds
    it would get alone at that offset and the whole is reproducible.
    """

    def __init__(self, venvs: Sequence[VecEnv]) -> None:
        if not venvs:
            raise ValueError("ConcatVecEnv needs at least one VecEnv")
        first = venvs[0]
        for v in venvs[1:]:
            if v.observation_space != first.observation_space or v.action_space != first.action_space:
                raise ValueError("all parts of a ConcatVecEnv need the same observation and action spaces")
        self.venvs = list(venvs)
        sizes = [v.num_envs for v in self.venvs]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
        super().__init__(int(self.offsets[-1]), first.observation_space, first.action_space)

    def _parts(self):
        for j, v in enumerate(self.venvs):
            yield v, int(self.offsets[j]), int(self.offsets[j + 1])

    def seed(self, seed: int | None = None) -> list[int | None]:
        seeds = super().seed(seed)
        out: list[int | None] = []
        for v, lo, _ in self._parts():
            out.extend(v.seed(seeds[lo]))
        return out

    def reset(self):
        observations = []
        self.reset_infos = []
        for v, lo, hi in self._parts():
            v.set_options(self._options[lo:hi])
            observations.append(v.reset())
            self.reset_infos.extend(v.reset_infos)
        self._reset_seeds()
        self._reset_options()
        return np.concatenate(observations)

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        if actions.shape[0] != self.num_envs:
            raise ValueError(f"expected actions for {self.num_envs} slots, got shape {actions.shape}")
        for v, lo, hi in self._parts():
            v.step_async(actions[lo:hi])

    def step_wait(self) -> VecEnvStepReturn:
        results = [v.step_wait() for v in self.venvs]
        infos = [info for r in results for info in r[3]]
        for v, lo, _ in self._parts():
            self.reset_infos[lo : lo + v.num_envs] = v.reset_infos
        return (
            np.concatenate([r[0] for r in results]),
            np.concatenate([r[1] for r in results]),
            np.concatenate([r[2] for r in results]),
            infos,
        )

    def close(self) -> None:
        for v in self.venvs:
            v.close()

    def _by_part(self, indices: VecEnvIndices) -> list[tuple[int, int]]:
        """(part, local index) of every requested slot, in order."""
        out = []
        for i in self._get_indices(indices):
            j = int(np.searchsorted(self.offsets, i, side="right") - 1)
            out.append((j, int(i - self.offsets[j])))
        return out

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [self.venvs[j].get_attr(attr_name, [k])[0] for j, k in self._by_part(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for j, k in self._by_part(indices):
            self.venvs[j].set_attr(attr_name, value, [k])

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return [
            self.venvs[j].env_method(method_name, *method_args, indices=[k], **method_kwargs)[0]
            for j, k in self._by_part(indices)
        ]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [self.venvs[j].env_is_wrapped(wrapper_class, [k])[0] for j, k in self._by_part(indices)]

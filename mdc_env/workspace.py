"""The env's per-step readings, observations, actuator limits and reward, into reused buffers.

The functions of :mod:`mdc_env.core` and :mod:`mdc_env.actuators` allocate their outputs
and check and convert their arguments on every call. For one arm that costs more than
the compiled kernels' own arithmetic: about 20 output arrays and 60 argument conversions
per step. A :class:`Workspace` is made once per episode for one arm, goal and set of
obstacles: it allocates the outputs once and lays out the kernels' argument tuples once,
so a step's calls pass only what changed. Results are bitwise those of the core
functions (``tests/test_workspace.py``); without the compiled kernels, or for arrays not
laid out as the kernels take them, the core functions are called instead.

Buffers are reused, so a result is valid only for a while (each method says how long);
observations, which leave the env, are always new arrays.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mdc_env import core, kernels
from mdc_env.actuators import limit_velocity
from mdc_env.core import ArmConstants, BatchObstacles, Geometry, Readings

__all__ = ["Workspace"]


class Workspace:
    """Kernel buffers and argument layouts for ``B`` arms of one :class:`ArmConstants`.

    ``goal`` is ``(B, 3)`` world m, ``obstacles`` the arms' :class:`BatchObstacles`.
    """

    def __init__(
        self,
        constants: ArmConstants,
        obstacles: BatchObstacles,
        goal: np.ndarray,
        reward_weights: Mapping[str, float],
        success_tolerance: float,
        control_dt: float,
    ) -> None:
        self.constants, self.obstacles = constants, obstacles
        self.goal = np.ascontiguousarray(goal, dtype=float)
        self.reward_weights, self.success_tolerance = dict(reward_weights), float(success_tolerance)
        self.control_dt = float(control_dt)
        b, n, m = self.goal.shape[0], constants.num_modules, obstacles.count
        c = constants
        # The link-obstacle geometry is scratch: readings do not keep it.
        scratch = np.empty((3, b, n, m))
        self._readings = [self._new_readings(b, n) for _ in range(2)]
        self._next = 0
        # read(angles, <these>): geometry constants, goal, sensing constants, outputs.
        inputs = (*kernels.geometry_constants(c, obstacles), self.goal, *kernels.sense_constants(c))
        self._read_arguments = [
            (*inputs, r.rotations, r.origins, r.end_effector, *scratch)
            + (r.distance, r.proximity, r.obstacle_point, r.obstacle_distance, r.clearance, r.saturated_joints)
            for r in self._readings
        ]
        self._reward_constants = kernels.reward_constants(self.reward_weights, self.success_tolerance)
        #: Whether the avoidance reward terms are on (any of their weights nonzero); read once per episode.
        self.avoidance = core.avoidance_enabled(self.reward_weights)
        self._reward_outputs = (np.empty((b, 4)), np.empty(b), np.empty(b, dtype=bool))
        self._limits = (c.joint_limit, c.max_velocity, c.max_acceleration, self.control_dt)

    @staticmethod
    def _new_readings(b: int, n: int) -> Readings:
        """One set of output buffers (its angles, velocities and contacts are replaced by the
        caller's arrays at every read)."""
        empty = np.empty
        return Readings(
            angles=empty((b, n, 2)),
            velocities=empty((b, n, 2)),
            rotations=empty((b, n, 3, 3)),
            origins=empty((b, n, 3)),
            end_effector=empty((b, 3)),
            distance=empty(b),
            proximity=empty((b, n), dtype=bool),
            obstacle_point=empty((b, n, 3)),
            obstacle_distance=empty((b, n)),
            clearance=empty(b),
            contacts=np.zeros((b, n), dtype=np.int64),
            saturated_joints=empty(b, dtype=np.int64),
        )

    def read(
        self, angles: np.ndarray, velocities: np.ndarray, contacts: np.ndarray, pose: Geometry | None = None
    ) -> Readings:
        """:func:`core.read` of joint states ``(B, N, 2)`` and contacts ``(B, N)``.

        The result stays valid until the second read after it (a step compares two readings):
        two sets of buffers alternate. ``angles``, ``velocities`` and ``contacts`` are kept, not copied.
        """
        if pose is not None:  # the backend's geometry: only the sensing is left to do
            return self._read_core(angles, velocities, contacts, pose)
        k = self._next
        try:
            kernels.compiled.read(angles, *self._read_arguments[k])
        except TypeError:  # angles not laid out as the kernel takes them (a custom backend's views)
            return self._read_core(angles, velocities, contacts)
        self._next = 1 - k
        readings = self._readings[k]
        readings.angles, readings.velocities, readings.contacts = angles, velocities, contacts
        return readings

    def _read_core(
        self, angles: np.ndarray, velocities: np.ndarray, contacts: np.ndarray, pose: Geometry | None = None
    ) -> Readings:
        """:func:`core.read` itself (new arrays)."""
        return core.read(angles, velocities, contacts, self.goal, self.constants, self.obstacles, pose)

    read = kernels.choose("read", read, _read_core)

    def limit_velocity(self, command: np.ndarray, readings: Readings, healthy: np.ndarray) -> np.ndarray:
        """:func:`actuators.limit_velocity` of normalised ``command`` ``(B, N, 2)`` from ``readings``
        (rad/s; a new array)."""
        out = np.empty(command.shape)
        try:  # the kernel scales the command by max_velocity itself
            kernels.compiled.limit_velocity(
                command, readings.angles, readings.velocities, *self._limits, healthy, out, self.constants.max_velocity
            )
        except TypeError:  # readings not laid out as the kernel takes them: the general path
            return self._limit_velocity_general(command, readings, healthy)
        return out

    def _limit_velocity_general(self, command: np.ndarray, readings: Readings, healthy: np.ndarray) -> np.ndarray:
        target = command * self.constants.max_velocity
        q, qd = readings.angles.reshape(target.shape), readings.velocities.reshape(target.shape)
        return limit_velocity(target, q, qd, *self._limits, healthy)

    limit_velocity = kernels.choose("limit_velocity", limit_velocity, _limit_velocity_general)

    def observation_dict(self, readings: Readings, healthy: np.ndarray, agents: list[str]) -> dict[str, np.ndarray]:
        """One arm's observations as ``{agent: (OBS_DIM,) float32 array}``, agent ``i`` module ``i``:
        new arrays, each its own, which one kernel call builds."""
        try:
            inputs = kernels.observation_inputs(readings, self.goal, healthy)
            return kernels.compiled.observations(*inputs, self.constants.observation_constants, agents)
        except TypeError:  # readings not laid out as the kernel takes them: the general path
            return self._observation_dict_general(readings, healthy, agents)

    def _observation_dict_general(
        self, readings: Readings, healthy: np.ndarray, agents: list[str]
    ) -> dict[str, np.ndarray]:
        matrix = core.observation_matrix(readings, self.goal, healthy, self.constants)[0]
        return {agent: row.copy() for agent, row in zip(agents, matrix, strict=True)}

    observation_dict = kernels.choose("observations", observation_dict, _observation_dict_general)

    def reward(
        self, previous: Readings, readings: Readings, command: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:func:`core.reward_matrix` from ``previous`` to ``readings`` under ``command``: terms
        ``(B, 4)``, reward ``(B,)``, success ``(B,)``, valid until the next call (buffers reused)."""
        try:
            kernels.compiled.reward(
                previous.distance,
                readings.distance,
                readings.contacts,
                command,
                *self._reward_constants,
                *self._reward_outputs,
            )
        except TypeError:  # contacts or command not laid out as the kernel takes them
            return self._reward_general(previous, readings, command)
        return self._reward_outputs

    def _reward_general(
        self, previous: Readings, readings: Readings, command: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        command = command.reshape(readings.angles.shape)  # (B, N, 2), as reward_matrix takes it
        return core.reward_matrix(previous.distance, readings, command, self.reward_weights, self.success_tolerance)

    reward = kernels.choose("reward", reward, _reward_general)

    def avoidance_terms(self, previous: Readings, readings: Readings) -> np.ndarray:
        """:func:`core.avoidance_terms` from ``previous`` to ``readings``: ``(B, 3)``, a new array.

        Called only when :attr:`avoidance` is on: its terms are added to :meth:`reward`'s reward then.
        """
        return core.avoidance_terms(previous.contacts, readings, self.constants, self.reward_weights, self.control_dt)

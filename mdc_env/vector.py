"""Many arms at once on the kinematic backend, numpy-vectorized.

:class:`BatchedArmEnv` steps ``B`` arms of one scenario together, with the same actions,
observations, rewards, limits, proximity, failures, neighbour messages and comms and sensor models
as :class:`mdc_env.env.ModularArmEnv`: both run the one stepping core of :mod:`mdc_env.stepping`;
physics is :class:`mdc_env.sim.kinematic.KinematicBatch`. Arms whose episode ends are reset at once
(autoreset); every arm draws its episodes and its noise from its own generator spawned from the reset
seed, so a seeded run repeats exactly, and arm ``k`` repeats a single kinematic env given arm ``k``'s
generator, bitwise.

Trainers take it through ``mdc_training.bridge`` (``ModuleVecEnv(..., batched=True)`` or
``make_vec_env``: every module of every arm one slot of an SB3 ``VecEnv``); this package imports
neither stable-baselines3 nor torch.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from gymnasium import spaces

from mdc_env import bounds, core, messages
from mdc_env.comms import CommsConfig, check_fits_episode, noise_generator, parse_comms
from mdc_env.comms import observation_space as comms_observation_space
from mdc_env.core import BatchObstacles
from mdc_env.obstacles import Obstacle
from mdc_env.scenarios import Episode, Scenario, make_scenario
from mdc_env.sensors import SensorsConfig, parse_sensors
from mdc_env.sim.kinematic import KinematicBatch
from mdc_env.stepping import (
    EpisodeRules,
    Observer,
    all_terms,
    check_reward_weights,
    clip_actions,
    episode_end,
    no_reward,
    step_infos,
    step_reward,
)
from mdc_env.workspace import Workspace

__all__ = ["BatchedArmEnv"]


class BatchedArmEnv:
    """``B`` arms of one scenario stepped together, numpy-vectorized, with autoreset.

    Args:
        num_arms: ``B``.
        scenario: a name from :data:`mdc_env.SCENARIOS` or a :class:`Scenario`.
        seed: seed of the first :meth:`reset` (``None``: fresh entropy).
        control_dt: one step (s); default the scenario's (0.05 s on the obstacle scenarios, else 0.1 s).
        reward_weights: as :class:`ModularArmEnv` (avoidance terms included).
        terminate_on_success: end an arm's episode when it reaches the goal.
        terminate_on_contact: end an arm's episode, as a failure, at its first step with a contact.
        neighbour_hops: ``k``, neighbour blocks in every observation (:mod:`mdc_env.messages`).
        comms: the communication model, as :class:`ModularArmEnv` (:mod:`mdc_env.comms`).
        sensors: the sensor models, as :class:`ModularArmEnv` (:mod:`mdc_env.sensors`).
        backend: must be ``"kinematic"`` (accepted so ModularArmEnv keyword dicts can be reused).
        physics_dt, solver_iterations: accepted and ignored, as the single kinematic env does.
        render_mode: must be ``None`` (the batch draws no pictures); ``render_size`` is ignored.
        **overrides: scenario overrides (``num_modules``, ``goal``, ``obstacles``, …), as
            :func:`mdc_env.scenarios.make_scenario`.

    Arrays are ``(B, N, 2)`` actions in ``[-1, 1]`` and ``(B, N, D)`` float32 observations, ``D =
    18 + 18k`` (:func:`mdc_env.messages.observation_dim`), ``19 + 20k`` with the comms model's ages
    (:func:`mdc_env.comms.observation_dim`); rewards, flags and per-arm infos are ``(B,)``.

    Arm ``k`` draws its episodes from its own generator, spawned from the reset seed
    (``SeedSequence(seed).spawn(B)[k]``), and its sensor and link noise from one spawned from that at
    each of its resets, as :class:`ModularArmEnv` does from its own: a single kinematic env whose
    generator is arm ``k``'s repeats arm ``k`` bitwise (``tests/test_vector.py``).
    """

    def __init__(
        self,
        num_arms: int,
        scenario: str | Scenario = "paper_reach",
        *,
        seed: int | None = None,
        control_dt: float | None = None,
        reward_weights: Mapping[str, float] | None = None,
        terminate_on_success: bool = True,
        terminate_on_contact: bool = False,
        neighbour_hops: int = 0,
        comms: CommsConfig | Mapping[str, Any] | None = None,
        sensors: SensorsConfig | Mapping[str, Any] | None = None,
        backend: str = "kinematic",
        physics_dt: float | None = None,
        solver_iterations: int | None = None,
        render_mode: str | None = None,
        render_size: tuple[int, int] | None = None,
        **overrides: Any,
    ) -> None:
        if backend != "kinematic":
            raise ValueError(f"BatchedArmEnv runs the kinematic backend only, got backend={backend!r}")
        if render_mode is not None:
            raise ValueError(f"BatchedArmEnv draws no pictures: render_mode must be None, got {render_mode!r}")
        if isinstance(num_arms, bool) or int(num_arms) != num_arms or num_arms < 1:
            raise ValueError(f"num_arms must be a positive integer, got {num_arms!r}")
        if isinstance(scenario, Scenario):
            if overrides:
                raise ValueError("pass overrides with a scenario name, not with a Scenario instance")
            self.scenario = scenario
        else:
            self.scenario = make_scenario(scenario, **overrides)
        self.num_arms = int(num_arms)
        self.render_mode = None
        self.arm = self.scenario.arm
        self.num_modules = self.arm.num_modules
        self.control_dt = float(self.scenario.control_dt if control_dt is None else control_dt)
        self.max_cycles = self.scenario.episode_cycles(self.control_dt)
        self.success_tolerance = self.scenario.success_tolerance
        self.terminate_on_success = bool(terminate_on_success)
        if not isinstance(terminate_on_contact, (bool, np.bool_)):
            raise TypeError(f"terminate_on_contact must be a bool, got {terminate_on_contact!r}")
        self.terminate_on_contact = bool(terminate_on_contact)
        self.neighbour_hops = messages.check_neighbour_hops(neighbour_hops)
        self.comms = check_fits_episode(parse_comms(comms), self.max_cycles)
        self.sensors = parse_sensors(sensors)
        self.reward_weights = check_reward_weights(reward_weights)
        #: What the observation space is sized for, as :attr:`ModularArmEnv.observation_limits`.
        self.observation_limits = bounds.limits_for(self.arm)
        ages = self.comms is not None and self.comms.observe_age
        self.observation_space = comms_observation_space(self.neighbour_hops, ages, self.observation_limits)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.physics = KinematicBatch(self.arm, self.num_arms, self.control_dt)
        self.constants = self.physics.constants
        b, n = self.num_arms, self.num_modules
        self.observer = Observer(
            self.constants, self.neighbour_hops, self.comms, self.sensors, self.observation_space, b
        )
        self.goal = np.zeros((b, 3))
        self.fail_times = np.full((b, n), np.inf)
        self.cycle = np.zeros(b, dtype=np.int64)
        self.episodes: list[Episode | None] = [None] * b
        self._obstacle_lists: list[tuple[Obstacle, ...]] = [()] * b
        self._rngs: list[np.random.Generator] = []
        self._seed = seed
        self.readings: core.Readings | None = None
        self.healthy = np.ones((b, n), dtype=bool)
        self._workspace: Workspace | None = None

    @property
    def time(self) -> np.ndarray:
        """``(B,)`` simulated time since each arm's reset (s)."""
        return self.cycle * self.control_dt

    @property
    def rules(self) -> EpisodeRules:
        """When an arm's episode ends (read at every step, so the flags may be changed between steps)."""
        return EpisodeRules(self.max_cycles, self.terminate_on_success, self.terminate_on_contact)

    # -- episodes ----------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Start a new episode on every arm; ``seed`` reseeds the per-arm generators."""
        if seed is None:
            seed = self._seed
        self._seed = None
        if seed is not None or not self._rngs:
            children = np.random.SeedSequence(seed).spawn(self.num_arms)
            self._rngs = [np.random.default_rng(child) for child in children]
        # The limits' and the reward's buffers (its weights read here, as ModularArmEnv reads them at
        # reset); the workspace's goal is this env's array, updated in place by every episode start.
        self._workspace = Workspace(
            self.constants,
            self.physics.obstacles,
            self.goal,
            self.reward_weights,
            self.success_tolerance,
            self.control_dt,
        )
        observations = self._start(np.arange(self.num_arms))
        return observations, self._infos(no_reward(self.num_arms), self._at_goal())

    def _start(self, rows: np.ndarray) -> np.ndarray:
        """Sample and start new episodes on ``rows``; returns their first observations."""
        episodes = self.scenario.sample_many([self._rngs[k] for k in rows])  # in lockstep, as one by one
        for k, episode in zip(rows, episodes, strict=True):
            bounds.check_goal(episode.goal, self.arm, self.observation_limits)
            self.episodes[k] = episode
            self._obstacle_lists[k] = episode.obstacles
            self.goal[k] = episode.goal
            self.fail_times[k] = core.failure_times(episode.failures, self.num_modules)
        if any(ep.obstacles for ep in episodes) or self.physics.obstacles.count:
            self._update_obstacles(rows)
        angles = np.stack([ep.joint_angles for ep in episodes])
        self.physics.set_state(angles, np.zeros_like(angles), rows)
        penetrating = (self.physics.surface_gaps()[rows] < 0.0).any(axis=(1, 2))
        if penetrating.any():
            bad = int(rows[np.flatnonzero(penetrating)[0]])
            raise ValueError(f"start pose of arm {bad} penetrates an obstacle")
        self.cycle[rows] = 0
        self.healthy[rows] = core.healthy_at(self.fail_times[rows], 0.0)
        if self.readings is None or rows.size == self.num_arms:
            self.readings = self._read()
        else:
            self._read_rows(rows)
        # Each arm's noise comes from its own generator (only drawn from with a model on).
        noise = [noise_generator(self._rngs[k]) for k in rows] if self.observer.models_on else []
        return self.observer.start(self.readings, self.goal, self.healthy, self.control_dt, noise, rows)

    def _update_obstacles(self, rows: np.ndarray) -> None:
        """Write the obstacle rows of freshly reset arms, re-padding the batch if an arm has more."""
        current = self.physics.obstacles
        wanted = max(len(self._obstacle_lists[k]) for k in rows)
        if wanted > current.count:
            self.physics.set_obstacles(BatchObstacles.from_lists(self._obstacle_lists, count=wanted))
            return
        fresh = BatchObstacles.from_lists([self._obstacle_lists[k] for k in rows], count=current.count)
        self.physics.set_obstacles(current.with_rows(rows, fresh))

    # -- stepping ------------------------------------------------------------------------------------
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Advance every arm by one control period (:mod:`mdc_env.stepping`).

        Args:
            actions: ``(B, N, 2)`` rate fractions in ``[-1, 1]`` (finite; clipped).

        Returns:
            ``observations (B, N, D)``, ``rewards (B,)``, ``terminated (B,)``,
            ``truncated (B,)``, ``infos``: per-arm arrays (see :func:`mdc_env.stepping.step_infos`),
            plus, when any arm finished, ``final_observation (B, N, D)`` (its last observation,
            rows of arms still running are the current ones), ``final_info`` for those
            rows and ``done (B,)``. Finished arms already hold their next episode.
        """
        if self.readings is None or self._workspace is None:
            raise RuntimeError("step() called before reset()")
        command = np.asarray(actions, dtype=float)
        if command.shape != (self.num_arms, self.num_modules, 2):
            raise ValueError(f"actions must have shape {(self.num_arms, self.num_modules, 2)}, got {command.shape}")
        if not np.isfinite(command).all():
            raise ValueError("actions must be finite")
        command = clip_actions(command)
        previous = self.readings
        velocities = self._workspace.limit_velocity(command, previous, self.healthy)
        self.physics.step(velocities, ~self.healthy)
        self.cycle += 1
        self.readings = readings = self._read()
        self.healthy = core.healthy_at(self.fail_times, self.time)
        terms, avoidance, reward, at_goal = step_reward(self._workspace, previous, readings, command)
        rules = self.rules
        in_contact = readings.contacts.any(axis=1) if rules.terminate_on_contact else None
        terminated, truncated, success = episode_end(at_goal.copy(), in_contact, self.cycle, rules)
        observations = self.observer.step(readings, self.goal, self.healthy, self.control_dt)
        infos = self._infos(all_terms(terms, avoidance), success)
        done = terminated | truncated
        if done.any():
            rows = np.flatnonzero(done)
            infos["final_observation"] = observations.copy()
            infos["final_info"] = {key: value.copy() for key, value in infos.items() if key != "final_observation"}
            infos["done"] = done
            observations[rows] = self._start(rows)
            fresh = self._infos(no_reward(self.num_arms), self._at_goal())
            for key in fresh:
                infos[key][rows] = fresh[key][rows]
        return observations, reward.copy(), terminated, truncated, infos

    def _read(self) -> core.Readings:
        p = self.physics
        # Copies: the physics arrays are updated in place on reset, the readings must not follow.
        return core.read(
            p.angles.copy(), p.velocities.copy(), p.contacts(), self.goal, self.constants, p.obstacles, p.pose
        )

    def _read_rows(self, rows: np.ndarray) -> None:
        """Refresh the readings of ``rows`` only (the others have not moved)."""
        p = self.physics
        fresh = core.read(
            p.angles[rows],
            p.velocities[rows],
            p.contacts()[rows],
            self.goal[rows],
            self.constants,
            p.obstacles.take(rows),
            p.pose.take(rows),
        )
        for name, value in vars(fresh).items():
            getattr(self.readings, name)[rows] = value

    def _at_goal(self) -> np.ndarray:
        assert self.readings is not None
        return self.readings.distance <= self.success_tolerance

    def _infos(self, terms: np.ndarray, success: np.ndarray) -> dict[str, np.ndarray]:
        """Per-arm arrays with the keys and meaning of :class:`ModularArmEnv`'s infos (:mod:`mdc_env.infos`):
        ``(B,)`` each, ``proximity`` and ``healthy`` ``(B, N)``."""
        assert self.readings is not None
        return step_infos(self.readings, self.goal, self.healthy, terms, success, self.time)

    def state(self) -> np.ndarray:
        """``(B, 8N + 6)`` global states, as :meth:`ModularArmEnv.state`."""
        if self.readings is None:
            raise RuntimeError("state() called before reset()")
        return core.global_state(self.readings, self.goal, self.healthy, self.constants)

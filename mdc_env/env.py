"""The modular arm as a PettingZoo ParallelEnv: the one implementation of stepping,
observations and reward that every other view (AEC, Gymnasium) reuses."""

from __future__ import annotations

import difflib
import math
import numbers
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from mdc_env import bounds, core, kernels, messages
from mdc_env.arm import ArmSpec, ModuleSpec
from mdc_env.comms import CommsConfig, check_fits_episode, noise_generator, parse_comms
from mdc_env.comms import observation_space as comms_observation_space
from mdc_env.core import DEFAULT_REWARD_WEIGHTS, OBS, OBS_DIM, OBSERVATION_FIELDS, ArmConstants, BatchObstacles
from mdc_env.infos import REWARD_KEYS
from mdc_env.kinematics import forward_kinematics
from mdc_env.notices import warn
from mdc_env.obstacles import Obstacle, link_obstacle_geometry, obstacle_arrays
from mdc_env.scenarios import (
    Episode,
    Scenario,
    make_scenario,
    validate_failures,
    validate_goal,
    validate_joint_angles,
    validate_obstacles,
)
from mdc_env.sensors import SensorsConfig, parse_sensors
from mdc_env.sim import make_backend
from mdc_env.stepping import EpisodeRules, Observer, check_reward_weights, clip_actions, episode_end, step_reward
from mdc_env.workspace import Workspace

__all__ = [
    "ModularArmEnv",
    "EnvStateError",
    "OBSERVATION_FIELDS",
    "OBS",
    "OBS_DIM",
    "DEFAULT_REWARD_WEIGHTS",
    "parallel_env",
]


class EnvStateError(ValueError, RuntimeError):
    """The env was used in the wrong state (step before reset, after the episode ended, after close)."""


# OBSERVATION_FIELDS, OBS, OBS_DIM and DEFAULT_REWARD_WEIGHTS live in mdc_env.core (shared with the
# vectorized env) and are re-exported here.

_OPTION_KEYS = ("joint_angles", "goal", "obstacles", "failures")


def _warn_misspelt_options(options: Mapping[str, Any]) -> None:
    """Warn about reset options that look like a misspelt known one (``gaol``, ``joint_angle``).

    Other keys are ignored without a word, as Gymnasium's envs ignore options they do not read: they
    belong to whoever passed them (a wrapper, or PettingZoo's ``api_test``, which resets with
    ``options={"options": 1}`` only to check that the argument exists), and nothing about them is
    for the user to fix.
    """
    guesses = {key: difflib.get_close_matches(key, _OPTION_KEYS, n=1) for key in options if isinstance(key, str)}
    misspelt = {key: match[0] for key, match in guesses.items() if match and key not in _OPTION_KEYS}
    if misspelt:
        meant = ", ".join(f"{key!r} (did you mean {known!r}?)" for key, known in sorted(misspelt.items()))
        warn(f"reset options {meant} are ignored; known options are {_OPTION_KEYS}", stacklevel=4)


#: The avoidance reward terms while none is weighted (they are then not computed).
_NO_AVOIDANCE = [0.0] * len(core.AVOIDANCE_TERMS)
#: Every reward term at reset (no step yet).
_NO_REWARD = [0.0] * len(core.ALL_REWARD_TERMS)


class ModularArmEnv(ParallelEnv):
    """A modular hyper-redundant arm in which every module is an agent.

    ## Description

    The arm of Vittor, Willgoss and Furukawa (*Hyper-Redundant Manipulator Control
    for Reconfigurability and Obstacle Avoidance*): N modules in series, each with
    two revolute joints at its base (about local y, then local x) and a link along
    its local z. Every module is an agent that sees only local data: the end
    effector and the goal in its own frame (the paper's ^iP_a, ^iP_d), its own
    joints, its proximity sensor, its health and its hop count from the end
    effector. All modules share one team reward. Physics runs in PyBullet
    (``backend="pybullet"``); positions are metres, angles radians, time seconds.

    Module ``i``'s frame is ``F_i = F_{i−1} · Trans(0, 0, l_{i−1}) · Ry(θy_i) ·
    Rx(θx_i)``, with ``F_{−1}`` the base frame; the end effector is ``(0, 0,
    l_{N−1})`` in ``F_{N−1}``.

    ## Agents

    ``possible_agents = ["module_0", …, "module_{N-1}"]``: ``module_0`` is at the
    base, ``module_{N-1}`` carries the end effector. All agents act every step and
    leave together when the episode ends.

    ## Action Space

    Per agent ``Box(-1, 1, (2,), float32)``: commanded angular velocity of the
    module's ``(θx, θy)`` joints as a fraction of its ``max_velocity``. The command
    is then limited by the actuator model (:mod:`mdc_env.actuators`): speed,
    acceleration (``max_acceleration``) and joint range (``±joint_limit``, braking
    in time). Finite out-of-range values are clipped; NaN/inf, wrong shapes and
    unknown agents raise ``ValueError``. **A missing agent commands zero velocity.**

    ## Observation Space

    Per agent a flat ``Box(float32)`` of 18 entries (``18 + 18k`` with neighbour messages,
    below), identical for every agent and morphology (so one network can be shared); see
    :data:`OBSERVATION_FIELDS` and :data:`OBS`. Every bound is finite (:mod:`mdc_env.bounds`):
    with ``R``, ``L``, ``V``, ``S``, ``M`` the reach, link length, joint speed, sensor range and
    module count of :attr:`observation_limits` (the reference family
    :data:`~mdc_env.bounds.REFERENCE_LIMITS`, ``R = 8 m``, ``L = 0.5 m``, ``V = 2π rad/s``,
    ``S = 0.5 m``, ``M = 32``, shared by every arm within it; an arm beyond it widens them to 1.01×
    its own):

    =====  ========================  =======  ===================  ===========================================
    index  field                     unit     bounds               meaning
    =====  ========================  =======  ===================  ===========================================
    0–2    ``ee_position``           m        ``[−R, R]``          ^iP_a, end effector in the module's frame
    3–5    ``goal_position``         m        ``[−2R, 2R]``        ^iP_d, goal in the module's frame
    6–7    ``joint_angles``          rad      ``[−π, π]``          own (θx, θy)
    8–9    ``joint_velocities``      rad/s    ``[−V, V]``          own (θx, θy) rates
    10     ``proximity``             0/1      ``[0, 1]``           obstacle within ``sensor_range`` of the axis
    11–13  ``obstacle_point``        m        ``[−(L+S), L+S]``    nearest sensed obstacle point (module
                                                                   frame), 0 if idle
    14     ``obstacle_distance``     m        ``[0, S]``           axis → nearest obstacle surface, clipped
                                                                   to [0, range]
    15     ``healthy``               0/1      ``[0, 1]``           0 after the module failed
    16     ``hops_to_end_effector``  count    ``[0, M−1]``         0 for the end-effector module, N−1 at the
                                                                   base
    17     ``link_length``           m        ``[0, L]``           own link length
    =====  ========================  =======  ===================  ===========================================

    Goals farther than ``R`` from the base (from ``goal=``, ``reset(options={"goal": …})`` or a
    custom scenario) are rejected with ``ValueError``, so ``goal_position`` stays in its bounds.

    **Neighbour messages** (``neighbour_hops=k > 0``, :mod:`mdc_env.messages`): what a chain of
    module processors could pass along. The 18 entries are followed by ``2k`` blocks of
    :data:`~mdc_env.messages.NEIGHBOUR_DIM` = 9 entries (``18 + 18k`` in all,
    :func:`~mdc_env.messages.observation_dim`), for the neighbours at hop offsets ``+1 … +k``
    (towards the end effector: ``module_{i+1} … module_{i+k}``), then ``−1 … −k`` (towards the
    base); :func:`~mdc_env.messages.split_observation` separates them. A block
    (:data:`~mdc_env.messages.NEIGHBOUR_FIELDS`, slices :data:`~mdc_env.messages.NEIGHBOUR`):

    =====  =====================  =====  ==================  ==========================================
    index  field                  unit   bounds              meaning
    =====  =====================  =====  ==================  ==========================================
    0      ``present``            0/1    ``[0, 1]``          the neighbour exists; 0 beyond the arm's
                                                             end (then the whole block is 0)
    1      ``proximity``          0/1    ``[0, 1]``          the neighbour's proximity sensor fires
    2–4    ``arm_point``          m      ``[−R, R]``         its link axis point nearest its sensed
                                                             obstacle point, in this module's frame;
                                                             0 when idle
    5–7    ``obstacle_point``     m      ``[−(R+S), R+S]``   its sensed obstacle surface point, in
                                                             this module's frame; 0 when idle
    8      ``obstacle_distance``  m      ``[0, S]``          its own ``obstacle_distance`` reading
    =====  =====================  =====  ==================  ==========================================

    Points are mapped as eqs. 2–3 composed hop by hop, ``R_iᵀ (R_j p + o_j − o_i)``. The layout
    depends on ``k`` only (one policy runs on any module count). Messages carry a neighbour's
    sensor readings whatever its health (a failed module's sensor still reports).

    **Communication and sensor models** (``comms=``, :mod:`mdc_env.comms`; ``sensors=``,
    :mod:`mdc_env.sensors`; both off by default, and then everything is bitwise as without them).
    With either on, ^iP_a, ^iP_d and the neighbour blocks are built module by module from the
    measurements as eqs. 2–3 say (the end effector's camera, each sender's encoder angles); with
    ``comms`` they arrive ``latency_steps`` control steps per hop late, may be lost (``dropout``: the
    module keeps the last message) and are quantised (``quantisation_m``). ``comms`` with
    ``observe_age=True`` (its default) appends ``1 + 2k`` entries after all of the above
    (``19 + 20k`` in all, :func:`mdc_env.comms.observation_dim`):

    ==========  ===================  =====  =============================================
    index       field                unit   meaning
    ==========  ===================  =====  =============================================
    18 + 18k    ``goal_age``         s      age of the ^iP_a / ^iP_d held: time since the
                                            camera measured them (0 at the end effector)
    19 + 18k …  ``neighbour_ages``   s      age of each neighbour block's reading, in block
                                            order; 0 for a block beyond the arm's end
    ==========  ===================  =====  =============================================

    Ages are clipped to :data:`mdc_env.comms.MAX_AGE_S`; :func:`mdc_env.comms.split_ages` separates
    them. ``observe_age=False`` keeps the ``18 + 18k`` layout (for policies trained without the
    model). ``infos`` and ``state()`` are always the exact truth.

    ``state()`` is the global state: all joint angles (2N), velocities (2N), end
    effector (3), goal (3), health (N), proximity flags (N), obstacle distances
    (N) and link lengths (N), as ``float32``; ``neighbour_hops`` does not change it.
    ``state_space`` bounds them as above: ``[−π, π]``, ``[−V, V]``, the base ± ``R`` on every
    world axis for the end effector and the goal, ``[0, 1]``, ``[0, 1]``, ``[0, S]``, ``[0, L]``.

    ## Rewards

    One team reward for every agent, the sum of the terms ``infos[agent]["reward_<term>"]``:
    ``progress = w_progress · (d_prev − d)`` (m of distance closed), ``success =
    w_success · is_success``, ``collision = −w_collision · contacts`` (per contact
    count, every step), ``action = −w_action · mean(a²)``, and three avoidance terms, off
    (weight 0) by default, that can teach a learned policy to avoid obstacles:

    * ``contact_event = −w_contact_event`` at each step at which the arm goes from no contact
      to contact (any module touching any obstacle);
    * ``contact_time = −w_contact_time · control_dt · [arm in contact]``: per second of contact,
      so at most ``w_contact_time`` a second whatever the contact count and control rate;
    * ``clearance = −w_clearance · control_dt · mean_i(proximity_i · (1 − obstacle_distance_i /
      sensor_range_i))``: shaping from the proximity readings, 0 while nothing is sensed, at most
      ``w_clearance`` a second.

    The avoidance terms are computed (and added) only when one of their weights is nonzero, so
    the default reward is unchanged; the infos always hold all seven
    (:data:`mdc_env.core.ALL_REWARD_TERMS`, keys :data:`mdc_env.infos.REWARD_KEYS`). Weights: :data:`DEFAULT_REWARD_WEIGHTS`,
    overridable by ``reward_weights`` (read at every reset: changing ``env.reward_weights`` or
    ``env.success_tolerance`` takes effect from the next episode).

    ## Starting State

    Sampled by the scenario (:mod:`mdc_env.scenarios`) from the reset seed, or set
    exactly by ``reset(options={"joint_angles": (N, 2) rad, "goal": (3,) m,
    "obstacles": [...], "failures": [(module, time_s), ...]})``. Joint velocities
    start at zero. A start pose whose links penetrate an obstacle is rejected with
    ``ValueError``.

    ## Episode End

    Termination when the end effector is within ``success_tolerance`` of the goal
    (if ``terminate_on_success``), or, with ``terminate_on_contact``, at the first step
    in which any module touches an obstacle (a failure: ``is_success`` is then False even
    at the goal); truncation after ``max_cycles`` steps, which is the scenario's episode
    length in seconds (``max_time_s``) over ``control_dt`` unless ``max_cycles`` is given.

    ## Info

    Every agent's ``infos`` is flat, one Python number or bool per key (so tensor-based
    libraries such as TorchRL carry it; :mod:`mdc_env.infos` rebuilds positions and terms):
    ``end_effector_x``/``_y``/``_z`` and ``goal_x``/``_y``/``_z`` (world m), ``distance`` (m),
    ``is_success``, ``collisions`` (arm–obstacle contacts this step), ``min_clearance`` (m, arm
    surface to nearest obstacle surface; ``inf`` without obstacles), ``time`` (s),
    ``saturated_joints`` (joints at their range limit), ``failed_modules``, the reward terms
    ``reward_progress``, ``reward_success``, ``reward_collision``, ``reward_action``,
    ``reward_contact_event``, ``reward_contact_time``, ``reward_clearance``, and its own
    ``proximity`` and ``healthy``.

    ## Arguments

    ===========================  ===============  ============================================
    argument                     default          meaning
    ===========================  ===============  ============================================
    ``scenario``                 ``paper_reach``  name from :data:`mdc_env.SCENARIOS` or a Scenario
    ``num_modules``/``module``   scenario's       uniform arm override
    ``modules``                  scenario's       exact module specs, base → end effector
    ``goal``/``obstacles``       scenario's       fixed goal (m) / obstacle list
    ``failures``                 scenario's       ``[(module_index, time_s), …]``
    ``max_cycles``               from time        steps before truncation (overrides ``max_time_s``)
    ``max_time_s``               scenario's       episode length (s): 20 s ``random_reach``, 30 s others
    ``success_tolerance``        0.01 m           success distance
    ``terminate_on_success``     ``True``         end the episode on success
    ``reward_weights``           see Rewards      dict overriding some weights
    ``terminate_on_contact``     ``False``        end the episode (failed) at the first contact
    ``neighbour_hops``           0                ``k``: neighbour blocks per side in the observation
    ``comms``                    ``None``         communication model: a ``CommsConfig`` or a mapping
                                                  (``latency_steps``, ``dropout``, ``quantisation_m``,
                                                  ``observe_age``); settable between episodes
    ``sensors``                  ``None``         sensor models: a ``SensorsConfig`` or a mapping of
                                                  ``camera``/``encoders``/``proximity``; settable too
    ``control_dt``               scenario's       one step of the env (s): 0.05 s on the obstacle
                                                  scenarios, 0.1 s elsewhere
    ``physics_dt``               0.01 s           PyBullet time step
    ``solver_iterations``        50               PyBullet solver iterations
    ``render_mode``              ``None``         ``"rgb_array"`` or ``"human"`` (GUI)
    ``render_size``              (320, 240)       rgb_array frame width, height
    ``backend``                  ``"pybullet"``   physics backend
    ===========================  ===============  ============================================

    ## Version History

    * v0: initial release.
    * v0 (unchanged defaults): ``neighbour_hops`` (neighbour messages in the observation), the
      ``contact_event``/``contact_time``/``clearance`` reward terms and ``terminate_on_contact``,
      all off by default (observations, rewards and trajectories then bitwise as before).
    * v0 (unchanged defaults): ``comms`` and ``sensors`` (the chain of module processors and real
      sensors), off by default (bitwise as before).
    * v0 (same observations, rewards and trajectories): infos are flat, one number or bool per key —
      ``reward_<term>`` replaces the nested ``reward_terms`` dict, ``end_effector_x``/``_y``/``_z``
      and ``goal_x``/``_y``/``_z`` the position arrays (the Gymnasium views: ``proximity_<i>``,
      ``healthy_<i>``); observation, state and goal-env spaces have finite bounds (the Bounds
      column above, :mod:`mdc_env.bounds`), and goals farther than ``R`` from the base are
      rejected. Models saved with the earlier ±inf spaces load and predict unchanged.
    """

    metadata = {
        "name": "modular_arm_v0",
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Scenario = "paper_reach",
        *,
        num_modules: int | None = None,
        module: ModuleSpec | None = None,
        modules: tuple[ModuleSpec, ...] | None = None,
        goal: object = None,
        obstacles: tuple[Obstacle, ...] | None = None,
        failures: tuple[tuple[int, float], ...] | None = None,
        max_cycles: int | None = None,
        max_time_s: float | None = None,
        success_tolerance: float | None = None,
        terminate_on_success: bool = True,
        reward_weights: Mapping[str, float] | None = None,
        terminate_on_contact: bool = False,
        neighbour_hops: int = 0,
        comms: CommsConfig | Mapping[str, Any] | None = None,
        sensors: SensorsConfig | Mapping[str, Any] | None = None,
        control_dt: float | None = None,
        physics_dt: float = 0.01,
        solver_iterations: int = 50,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (320, 240),
        backend: str = "pybullet",
    ) -> None:
        overrides = dict(
            num_modules=num_modules,
            module=module,
            modules=modules,
            goal=goal,
            obstacles=obstacles,
            failures=failures,
            max_cycles=max_cycles,
            max_time_s=max_time_s,
            success_tolerance=success_tolerance,
        )
        if isinstance(scenario, Scenario):
            if any(v is not None for v in overrides.values()):
                raise ValueError("pass overrides with a scenario name, not with a Scenario instance")
            self.scenario = scenario
        else:
            self.scenario = make_scenario(scenario, **overrides)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if control_dt is None:
            control_dt = self.scenario.control_dt
        for name, value in (("control_dt", control_dt), ("physics_dt", physics_dt)):
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0 < value < math.inf:
                raise ValueError(f"{name} must be a positive time in seconds, got {value!r}")
        if isinstance(solver_iterations, bool) or not isinstance(solver_iterations, numbers.Integral):
            raise TypeError(f"solver_iterations must be an integer, got {solver_iterations!r}")
        if solver_iterations < 1:
            raise ValueError(f"solver_iterations must be at least 1, got {solver_iterations!r}")
        for name, flag in (
            ("terminate_on_success", terminate_on_success),
            ("terminate_on_contact", terminate_on_contact),
        ):
            if not isinstance(flag, (bool, np.bool_)):
                raise TypeError(f"{name} must be a bool, got {flag!r}")
        self.neighbour_hops = messages.check_neighbour_hops(neighbour_hops)
        self._comms = parse_comms(comms)
        self._sensors = parse_sensors(sensors)
        if (
            not isinstance(render_size, (tuple, list))
            or len(render_size) != 2
            or not all(isinstance(s, numbers.Integral) and not isinstance(s, bool) and s >= 1 for s in render_size)
        ):
            raise ValueError(f"render_size must be (width, height) in whole pixels >= 1, got {render_size!r}")
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.terminate_on_success = bool(terminate_on_success)
        self.terminate_on_contact = bool(terminate_on_contact)
        self.reward_weights = check_reward_weights(reward_weights)
        self.max_cycles = self.scenario.episode_cycles(float(control_dt))
        check_fits_episode(self._comms, self.max_cycles)
        self.success_tolerance = self.scenario.success_tolerance
        self.backend_name = backend
        self._sim = make_backend(
            backend,
            control_dt=float(control_dt),
            physics_dt=float(physics_dt),
            solver_iterations=int(solver_iterations),
            gui=render_mode == "human",
            visual_shapes=render_mode is not None,  # only pictures need them; they add ~30 % to a world build
        )
        # A backend that keeps the geometry at its current angles (the kinematic one) offers it as
        # ``pose``; asked once here (a missing attribute costs an exception on every step).
        self._sim_has_pose = hasattr(type(self._sim), "pose") or "pose" in getattr(self._sim, "__dict__", {})
        self.control_dt = float(control_dt)
        if backend == "pybullet":
            self._warn_if_too_weak(self.scenario.arm)

        arm = self.scenario.arm
        self.possible_agents = [f"module_{i}" for i in range(arm.num_modules)]
        self.agents: list[str] = []
        self._agent_index = {a: i for i, a in enumerate(self.possible_agents)}
        self._agent_set = frozenset(self.possible_agents)
        #: What the observation spaces are sized for: the reference family, or this arm where it goes beyond.
        self.observation_limits = bounds.limits_for(arm)
        self._observation_space = comms_observation_space(
            self.neighbour_hops, self._ages_observed(self._comms), self.observation_limits
        )
        self._action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        n = arm.num_modules
        self.state_space = bounds.state_space(arm, self.observation_limits)
        if self.scenario.goal is not None:  # a fixed goal is checked now, not at the first reset
            bounds.check_goal(self.scenario.goal, arm, self.observation_limits)

        self._np_random: np.random.Generator | None = None
        self._np_random_seed: int | None = None
        self._episode: Episode | None = None
        self._arm: ArmSpec = arm
        self._readings: core.Readings | None = None  # batch of one arm
        self._observer: Observer | None = None  # what the modules observe this episode (models on or off)
        self._healthy = np.ones(n, dtype=bool)
        self._locked = ~self._healthy
        self._health_list = self._healthy.tolist()
        self._failed_count = 0
        self._next_failure_s = -np.inf  # health is recomputed from this time (s) on; see _update_health
        self._cycle = 0
        self._closed = False
        self._set_arm_constants(arm)

    # -- construction helpers -------------------------------------------------------
    @staticmethod
    def _warn_if_too_weak(arm: ArmSpec) -> None:
        need = arm.holding_torques()
        weak = [i for i, m in enumerate(arm.modules) if m.max_torque < need[i]]
        if weak:
            i = weak[0]
            warn(
                f"module {i}'s max_torque {arm.modules[i].max_torque:.0f} N·m is below the {need[i]:.0f} N·m needed to "
                f"hold this arm outstretched against gravity ({len(weak)} module(s) affected): it will sag and "
                "miss its commanded motion; raise ModuleSpec.max_torque"
            )

    def _set_arm_constants(self, arm: ArmSpec) -> None:
        self._arm = arm
        self._constants = ArmConstants.from_arm(arm)

    # -- communication and sensor models (mdc_env.comms, mdc_env.sensors) --------------------
    @staticmethod
    def _ages_observed(config: CommsConfig | None) -> bool:
        return config is not None and config.observe_age

    @property
    def comms(self) -> CommsConfig | None:
        """The communication model (``None``: exact, instantaneous vectors). Settable between episodes
        (a :class:`~mdc_env.CommsConfig`, a mapping or ``None``; read at the next reset), as long
        as the observation layout stays the same (ages observed or not)."""
        return self._comms

    @comms.setter
    def comms(self, value: CommsConfig | Mapping[str, Any] | None) -> None:
        config = check_fits_episode(parse_comms(value), self.max_cycles)
        if self._ages_observed(config) != self._ages_observed(self._comms):
            raise ValueError(
                "comms: this change would add or remove the age entries of the observation; "
                "make a new env (or keep observe_age as it is)"
            )
        self._comms = config

    @property
    def sensors(self) -> SensorsConfig | None:
        """The sensor models (``None``: exact). Settable between episodes; read at the next reset."""
        return self._sensors

    @sensors.setter
    def sensors(self, value: SensorsConfig | Mapping[str, Any] | None) -> None:
        self._sensors = parse_sensors(value)

    def _start_observer(self) -> np.ndarray:
        """At reset: what the modules observe this episode (the comms and sensor models as set now) and
        their first ``(1, N, D)`` observations."""
        self._observer = Observer(
            self._constants, self.neighbour_hops, self._comms, self._sensors, self._observation_space, 1
        )
        assert self._readings is not None
        rngs = [noise_generator(self.np_random)] if self._observer.models_on else []
        return self._observer.start(self._readings, self._goal, self._healthy[None], self.control_dt, rngs)

    # -- PettingZoo API ---------------------------------------------------------------
    # Both return the same object every call (PettingZoo requires it); no method cache,
    # which would keep every env alive.
    def observation_space(self, agent: str) -> spaces.Box:
        self._index_of(agent)
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Box:
        self._index_of(agent)
        return self._action_space

    def _index_of(self, agent: object) -> int:
        try:
            return self._agent_index[agent]  # type: ignore[index]
        except (KeyError, TypeError):
            raise ValueError(f"unknown agent {agent!r}; agents are {self.possible_agents}") from None

    @property
    def arm(self) -> ArmSpec:
        """The arm in use."""
        return self._arm

    @property
    def np_random(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random()
        return self._np_random

    @np_random.setter
    def np_random(self, value: np.random.Generator) -> None:
        # As Gymnasium's Env: the generator the next unseeded resets draw from (e.g. arm k's of a
        # BatchedArmEnv, to repeat that arm).
        if not isinstance(value, np.random.Generator):
            raise TypeError(f"np_random must be a numpy Generator, got {value!r}")
        self._np_random, self._np_random_seed = value, None

    @property
    def episode(self) -> Episode:
        """The current episode's start pose, goal, obstacles and failures."""
        if self._episode is None:
            raise EnvStateError("no episode yet: call reset() first")
        return self._episode

    @property
    def time(self) -> float:
        """Simulated time since reset (s)."""
        return self._cycle * self.control_dt

    def reset(self, seed: int | None = None, options: Mapping[str, Any] | None = None):
        if self._closed:
            raise EnvStateError("the env is closed; make a new one")
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
                raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
        episode = self.scenario.sample(self.np_random)
        episode = self._apply_options(episode, options)
        bounds.check_goal(episode.goal, self._arm, self.observation_limits)
        self._check_start_clear(episode)
        self._episode = episode
        self._sim.build(self._arm, episode.obstacles)
        self._obstacles = BatchObstacles.from_lists([episode.obstacles])
        self._goal = episode.goal[None]  # (1, 3): the batch of one the core functions take
        self._goal_list = episode.goal.tolist()  # the infos' goal_x, goal_y, goal_z
        self._fail_times = core.failure_times(episode.failures, self._arm.num_modules)[None]
        self._workspace = Workspace(
            self._constants, self._obstacles, self._goal, self.reward_weights, self.success_tolerance, self.control_dt
        )
        self._sim.set_joint_state(episode.joint_angles, np.zeros_like(episode.joint_angles))
        self._cycle = 0
        self._next_failure_s = -np.inf
        self._update_health(0.0)
        self.agents = list(self.possible_agents)
        self._readings = self._read()
        # When the episode ends, read at reset as the reward weights are (one object, not three lookups a step).
        self._rules = EpisodeRules(self.max_cycles, self.terminate_on_success, self.terminate_on_contact)
        first = self._start_observer()
        at_goal = self._readings.distance.item() <= self._workspace.success_tolerance
        return self._observations(first), self._infos(_NO_REWARD, at_goal)

    def _apply_options(self, episode: Episode, options: Mapping[str, Any] | None) -> Episode:
        if options is None:
            return episode
        if not isinstance(options, Mapping):
            raise TypeError(f"options must be a dict or None, got {options!r}")
        _warn_misspelt_options(options)
        changes: dict[str, Any] = {}
        if options.get("joint_angles") is not None:
            changes["joint_angles"] = validate_joint_angles(options["joint_angles"], self._arm)
        if options.get("goal") is not None:
            changes["goal"] = validate_goal(options["goal"])
        if options.get("obstacles") is not None:
            changes["obstacles"] = validate_obstacles(options["obstacles"])
        if options.get("failures") is not None:
            changes["failures"] = validate_failures(options["failures"], self._arm.num_modules)
        return replace(episode, **changes)

    def _check_start_clear(self, episode: Episode) -> None:
        if not episode.obstacles:
            return
        c = self._constants
        rot, origins, _ = forward_kinematics(episode.joint_angles, c.lengths, c.base_rotation, c.base_position)
        tips = origins + rot[:, :, 2] * c.lengths[:, None]
        gap = link_obstacle_geometry(origins, tips, obstacle_arrays(episode.obstacles))[0] - c.radii[:, None]
        if np.any(gap < 0.0):
            i, j = map(int, np.argwhere(gap < 0.0)[0])
            raise ValueError(
                f"start pose rejected: module {i}'s link penetrates obstacle {j} by {-gap[i, j] * 1000:.1f} mm"
            )

    def _update_health(self, time_s: float) -> None:
        """Set the health at ``time_s`` (s), and what follows from it; work only when a module fails."""
        if time_s < self._next_failure_s:
            return
        healthy = core.healthy_at(self._fail_times, time_s)[0]  # failed from its failure time on
        self._healthy = healthy
        self._locked = ~healthy
        self._health_list = healthy.tolist()
        self._failed_count = len(healthy) - int(np.count_nonzero(healthy))
        # Health changes next when time reaches the earliest failure still to come, less healthy_at's
        # 1e-9 s; asked again a hair earlier, so rounding never skips the exact rule.
        upcoming = self._fail_times[0][healthy]
        self._next_failure_s = float(upcoming.min()) - 2e-9 if upcoming.size else np.inf

    def step(self, actions: Mapping[str, Any]):
        self._check_can_step()
        command = self._parse_actions(actions)
        readings = self._readings
        assert readings is not None
        # self._healthy is already the health at self.time: reset and every step's end set it.
        workspace = self._workspace
        velocities = workspace.limit_velocity(command, readings, self._healthy)
        self._sim.step(velocities, self._locked, readings.clearance.item())
        self._cycle += 1
        previous = readings
        self._readings = readings = self._read()
        self._update_health(self.time)

        # One arm: the core's (1, …) results as Python scalars at once (.item(), .tolist()), which the
        # rules and the dicts below handle faster than numpy would.
        terms, avoidance, batch_reward, at_goal = step_reward(workspace, previous, readings, command)
        values = terms[0].tolist() + (_NO_AVOIDANCE if avoidance is None else avoidance[0].tolist())
        rules = self._rules
        in_contact = rules.terminate_on_contact and any(readings.contacts[0].tolist())
        terminated, truncated, success = episode_end(at_goal.item(), in_contact, self._cycle, rules)
        reward = batch_reward.item()
        observations = self._observations()
        infos = self._infos(values, success)
        agents = self.agents
        rewards = dict.fromkeys(agents, reward)
        terminations = dict.fromkeys(agents, terminated)
        truncations = dict.fromkeys(agents, truncated)
        if terminated or truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _check_can_step(self) -> None:
        if self._closed:
            raise EnvStateError("the env is closed; make a new one")
        if self._episode is None:
            raise EnvStateError("step() called before reset()")
        if not self.agents:
            raise EnvStateError("the episode has ended; call reset() before step()")

    def _parse_actions(self, actions: Mapping[str, Any]) -> np.ndarray:
        """The ``(N, 2)`` command of an action dict, clipped; the kernel takes the common case (a dict
        of finite float arrays of shape (2,), one per agent) in one call, and leaves the rest to Python."""
        command = np.empty((self._arm.num_modules, 2))
        if kernels.compiled.gather_actions(actions, self.possible_agents, command):
            return command
        return self._parse_actions_general(actions)

    def _parse_actions_general(self, actions: Mapping[str, Any]) -> np.ndarray:
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict mapping agent names to arrays of shape (2,), got {actions!r}")
        if actions.keys() == self._agent_set:
            # Fast path (every agent acted, all well-formed): one array conversion instead of N.
            try:
                command = np.array([actions[agent] for agent in self.possible_agents], dtype=float)
            except (TypeError, ValueError):
                command = None
            if command is not None and command.shape == (self._arm.num_modules, 2) and np.isfinite(command).all():
                return clip_actions(command)
        command = np.zeros((self._arm.num_modules, 2))
        for agent, action in actions.items():
            index = self._index_of(agent)
            try:
                value = np.asarray(action, dtype=float)
            except (TypeError, ValueError):
                raise TypeError(f"action of {agent} must be a numeric array of shape (2,), got {action!r}") from None
            if value.shape != (2,):
                raise ValueError(f"action of {agent} must have shape (2,) = (θx, θy) rates, got shape {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"action of {agent} must be finite, got {value.tolist()}")
            command[index] = value
        return clip_actions(command)

    _parse_actions = kernels.choose("gather_actions", _parse_actions, _parse_actions_general)

    # -- measurement ------------------------------------------------------------------
    def _read(self) -> core.Readings:
        angles, velocities = self._sim.joint_state()
        contacts = self._sim.contacts()
        pose = self._sim.pose if self._sim_has_pose else None
        return self._workspace.read(angles[None], velocities[None], contacts[None], pose)

    def _observations(self, matrix: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Every agent's observation: rows of ``matrix`` (``(1, N, D)``, at reset) or of this step's."""
        readings, observer = self._readings, self._observer
        assert readings is not None and observer is not None
        if matrix is None:
            if not observer.models_on and not self.neighbour_hops:
                # The common case: one kernel call builds the agents' arrays (the same values).
                return self._workspace.observation_dict(readings, self._healthy[None], self.possible_agents)
            matrix = observer.step(readings, self._goal, self._healthy[None], self.control_dt)
        return {agent: row.copy() for agent, row in zip(self.possible_agents, matrix[0], strict=True)}

    def _infos(self, terms: list[float], success: bool) -> dict[str, dict[str, Any]]:
        """Every agent's info from the reward ``terms`` (in :data:`~mdc_env.core.ALL_REWARD_TERMS` order)
        and the step's success (:func:`mdc_env.stepping.episode_end`): flat, one number or bool per
        key (:mod:`mdc_env.infos`); the values of :func:`mdc_env.stepping.step_infos` for one arm."""
        r = self._readings
        assert r is not None
        distance = r.distance.item()
        ee_x, ee_y, ee_z = r.end_effector[0].tolist()
        goal_x, goal_y, goal_z = self._goal_list
        shared = {
            "end_effector_x": ee_x,
            "end_effector_y": ee_y,
            "end_effector_z": ee_z,
            "goal_x": goal_x,
            "goal_y": goal_y,
            "goal_z": goal_z,
            "distance": distance,
            "is_success": success,
            "collisions": sum(r.contacts[0].tolist()),  # a Python sum of 6 ints: cheaper than numpy's
            "min_clearance": r.clearance.item(),
            "time": self.time,
            "saturated_joints": r.saturated_joints.item(),
            "failed_modules": self._failed_count,
            "proximity": False,
            "healthy": True,
        }
        shared.update(zip(REWARD_KEYS, terms, strict=True))
        infos = {}
        # A copy of the shared entries per agent, changed where the agent's own differ: about
        # three times as fast as building each dict (these are the common values).
        for agent, sensed, healthy in zip(
            self.possible_agents, r.proximity[0].tolist(), self._health_list, strict=True
        ):
            info = infos[agent] = shared.copy()
            if sensed:
                info["proximity"] = True
            if not healthy:
                info["healthy"] = False
        return infos

    def state(self) -> np.ndarray:
        r = self._readings
        if r is None:
            raise EnvStateError("state() called before reset()")
        return core.global_state(r, self._goal, self._healthy[None], self._constants)[0]

    # -- rendering and lifecycle -------------------------------------------------------
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            warn("render() called with render_mode=None; pass render_mode='rgb_array' or 'human'")
            return None
        if self._closed:
            raise EnvStateError("the env is closed; make a new one")
        if self._readings is None:
            raise EnvStateError("render() called before reset()")
        if self.render_mode == "human":
            return None
        width, height = self.render_size
        target = (self._constants.base_position + self.episode.goal) / 2
        return self._sim.render(width, height, target, distance=1.6 * self._arm.reach + 0.3)

    def close(self) -> None:
        if not self._closed:
            self._sim.close()
            self._closed = True
            self.agents = []

    def __getstate__(self) -> dict:
        # The physics world is not picklable: a copy (pickle, deepcopy) carries the episode, the time,
        # the health and the joint state, and rebuilds a world of its own on unpickling, so it continues
        # the same episode. Its random stream is fresh: copies made by vectorizers never replay the
        # original's future episodes unless reset() is given a seed.
        state = self.__dict__.copy()
        built = self._readings is not None and not self._closed
        state.update(_readings=None, _np_random=None, _np_random_seed=None)
        state["_joint_state"] = self._sim.joint_state() if built else None
        return state

    def __setstate__(self, state: dict) -> None:
        joint_state = state.pop("_joint_state", None)
        self.__dict__.update(state)
        if joint_state is not None and self._episode is not None:
            self._sim.build(self._arm, self._episode.obstacles)
            self._sim.set_joint_state(*joint_state)
            self._readings = self._read()


def parallel_env(**kwargs: Any) -> ModularArmEnv:
    """The modular arm as a PettingZoo ``ParallelEnv``; keyword arguments as :class:`ModularArmEnv`."""
    return ModularArmEnv(**kwargs)

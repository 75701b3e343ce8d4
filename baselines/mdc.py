"""Modular Decentralized Control (MDC), the paper's baseline (Vittor, Willgoss, Furukawa, sections 3-4).

One controller per module. A module's command is computed from **its own agent's
observation only** (see :data:`mdc_env.env.OBS`): the end effector ^iP_a and the
goal ^iP_d in its frame, its own joint angles, its proximity sensor, its health and
its hop count from the end effector. Nothing global is read; a module swapped for a
longer one changes nobody else's input except through the geometry it observes.

Sign convention (derived for this project's frames, proved in ``tests/test_mdc.py``)
------------------------------------------------------------------------------------
Module ``i``'s frame is ``F_i = F_{i-1} · Trans(0, 0, l_{i-1}) · Ry(θy) · Rx(θx)`` and the
observation gives ^iP_a, ^iP_d in ``F_i`` (after the module's own rotation). The end
effector is carried by the module, so its coordinates in ``F_i`` do not change when the
module turns; turning by ``Δθx`` moves it, seen from the unturned frame, to
``Rx(Δθx) · ^iP_a``. ``Rx(+α)`` maps ``(0, 0, 1)`` to ``(0, −sin α, cos α)``: the angle
``atan2(y, z)`` *decreases* by ``α``. ``Ry(+β)`` maps ``(0, 0, 1)`` to ``(sin β, 0, cos β)``:
``atan2(x, z)`` *increases* by ``β``. Aligning ^iP_a with ^iP_d therefore needs

    Δθx = −[atan2(y_d, z_d) − atan2(y_a, z_a)]   (minus the paper's eq. 4)
    Δθy = +[atan2(x_d, z_d) − atan2(x_a, z_a)]   (the paper's eq. 5)

each wrapped by eq. 6. (The θy joint turns about ``Rx(−θx)·ŷ`` in ``F_i``, not exactly
about the local y axis; eqs. 4-5 ignore this coupling and so does :func:`joint_goal`, as
the paper does. The repel direction below uses the exact axes.)

First-order response
--------------------
Commanded joint rate = rotational goal / τ, clipped per joint to the module's rated
speed. τ is shortest at the end effector (``tau_end_effector``) and grows ×1.2 per
module towards the base (section 4.2); a module reads its hop count from observation
entry ``hops_to_end_effector``. The env's action is a fraction of the module's
``max_velocity``, which is not in the observation: the controller is given the
module's **rated speed** (``rated_speed``, default 40°/s, Table 1 of the paper and the
project's module specs) and divides by it. A module whose real speed differs just
sees a proportionally different gain (the env clips the fraction to [−1, 1]).

Obstacle avoidance (``avoidance=``)
-----------------------------------
* ``"off"``: goal seeking only.
* ``"literal"``: eq. 10 read literally: while the module's proximity sensor fires
  (q = 0) the rotational goal is reversed, ``θ_new = 2(q − 0.5) · θ``.
* ``"repel"``: the prose of section 4.2, "repel itself from the obstacle in the shortest
  possible path moving away from the obstacle": while the sensor fires the module
  turns, at ``repel_speed`` × rated speed, in the joint direction that increases the
  distance between its link's closest axis point and the sensed obstacle point
  fastest (the gradient of that distance with respect to its two joint angles).
* ``broadcast=True`` (with ``"repel"``; section 3.3, "where individual link motions are
  insufficient ... successive links can be activated through broadcast messages"):
  a module whose sensor fires decides its own motion is insufficient when the obstacle
  is inside ``broadcast_distance`` of its axis or the closest axis point lies in the
  first ``broadcast_lever`` fraction of its link (its own rotation barely moves that
  point). It then sends an avoidance request carrying its closest axis point and the
  obstacle point to the module on its base side; each receiver moves its own joints to
  push that arm point away (same gradient rule, in its frame) and relays it one hop
  further, up to ``broadcast_depth`` hops. Requests live for the control step in which
  they are sent (they are re-sent every step while the condition holds). Messages
  travel hop by hop as in eqs. 2-3: the receiver maps points into its frame with the
  sender's joint angles (part of the message) and its own link length.

Where the chain avoider's messages come from
--------------------------------------------
With the env's ``neighbour_hops=k`` (:mod:`mdc_env.messages`) every observation carries the
sensor readings of the ``k`` neighbours on each side, already mapped into the module's frame.
The chain avoider then takes its constraints from the end-effector-side blocks of its *own
observation* (the channel a learned policy sees) instead of relaying its own messages: both
kinds of controller act on exactly the same information, and each module acts alone (no
ordering, ``predict`` works row by row). With ``k = 0`` (the default observation) it relays
constraints module to module as before, as far as ``chain.depth`` hops.

Under the env's communication model (``comms=``, :mod:`mdc_env.comms`) every controller here reads
its own, delayed and noisy, observation: the indices of :data:`mdc_env.env.OBS` are unchanged and
the age entries the model appends are ignored. The chain avoider's constraints travel over the
env's links only with ``neighbour_hops=k`` (take ``k`` at least ``chain.depth``); with ``k = 0`` its
own relay, and the ``broadcast`` requests, stay instantaneous and lossless (``reset`` warns).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from mdc_baselines.chain import ChainConfig, Constraint, chain_rates, own_constraint, relay_constraints
from mdc_baselines.delay import DelayAwareConfig, ModuleDelayState, slowed_chain
from mdc_baselines.module_frames import closest_axis_point, relay_request, repel_direction, theta_y_axis
from mdc_env.comms import split_ages
from mdc_env.env import OBS, OBS_DIM
from mdc_env.messages import NEIGHBOUR, NEIGHBOUR_DIM
from mdc_env.notices import warn

__all__ = [
    "AVOIDANCE_MODES",
    "AvoidanceRequest",
    "MDCConfig",
    "MDCController",
    "JOINT_SIGN",
    "channel_constraints",
    "joint_goal",
    "literal_avoidance",
    "paper_rotational_goal",
    "relay_request",
    "repel_direction",
    "theta_y_axis",
    "time_constant",
    "wrap_angle",
]

AVOIDANCE_MODES = ("off", "literal", "repel", "chain")

#: Control period (s) the chain avoider assumes until ``reset(env)`` gives it the env's.
DEFAULT_CONTROL_DT = 0.1

#: Multiply the paper's (eq. 4, eq. 5) by this to get (Δθx, Δθy) in this project's frames.
JOINT_SIGN = np.array([-1.0, 1.0])


# -- the paper's equations ---------------------------------------------------------------------
def wrap_angle(theta: np.ndarray | float) -> np.ndarray:
    """Eq. 6 in radians: ``θ + 2π`` if ``θ ≤ −π``, ``θ − 2π`` if ``θ > π``, else ``θ``.

    One wrap, as in the paper: exact for differences of two ``atan2`` values, which lie
    in ``(−2π, 2π)``; the result is in ``(−π, π]``.
    """
    if isinstance(theta, float):  # one module's angle (numpy's float64 included): the same arithmetic, 20× faster
        return theta - 2 * math.pi if theta > math.pi else (theta + 2 * math.pi if theta <= -math.pi else theta)
    theta = np.asarray(theta, dtype=float)
    return np.where(theta > math.pi, theta - 2 * math.pi, np.where(theta <= -math.pi, theta + 2 * math.pi, theta))


def paper_rotational_goal(p_a: np.ndarray, p_d: np.ndarray) -> np.ndarray:
    """Eqs. 4-5 (with eq. 6) as printed: ``(θx, θy)`` in rad, shape ``(..., 2)``.

    ``p_a``, ``p_d``: ``(..., 3)`` end effector and goal in the module frame (m). The
    inverse tangents are four-quadrant (the paper's "(0, 360) range").
    """
    p_a = np.asarray(p_a, dtype=float)
    p_d = np.asarray(p_d, dtype=float)
    theta_x = wrap_angle(np.arctan2(p_d[..., 1], p_d[..., 2]) - np.arctan2(p_a[..., 1], p_a[..., 2]))
    theta_y = wrap_angle(np.arctan2(p_d[..., 0], p_d[..., 2]) - np.arctan2(p_a[..., 0], p_a[..., 2]))
    if p_a.ndim == 1 and p_d.ndim == 1:
        return np.array([theta_x, theta_y])
    return np.stack([theta_x, theta_y], axis=-1)


def joint_goal(p_a: np.ndarray, p_d: np.ndarray) -> np.ndarray:
    """Joint-angle change ``(Δθx, Δθy)`` (rad) that turns ^iP_a towards ^iP_d in this project's frames."""
    return JOINT_SIGN * paper_rotational_goal(p_a, p_d)


def literal_avoidance(goal: np.ndarray, proximity: np.ndarray | float) -> np.ndarray:
    """Eq. 10: ``2 · (q − 0.5) · goal`` with ``q = 1`` while the sensor is idle, ``q = 0`` while it fires."""
    q = 1.0 - np.asarray(proximity, dtype=float)
    return 2.0 * (q - 0.5)[..., None] * np.asarray(goal, dtype=float)


def time_constant(hops: np.ndarray | float, tau_end_effector: float, growth: float = 1.2) -> np.ndarray:
    """τ (s) of a module ``hops`` modules from the end effector: ``τ_EE · growth^hops`` (section 4.2)."""
    return tau_end_effector * growth ** np.asarray(hops, dtype=float)


# -- broadcast messages ------------------------------------------------------------------------
@dataclass(frozen=True)
class AvoidanceRequest:
    """An avoidance broadcast as sent: points in *the sender's* frame (m) and the sender's joint angles.

    ``arm_point`` is the sender's closest link-axis point to the obstacle (or a point it
    relays), ``obstacle_point`` the obstacle point; ``sender_angles`` ``(θx, θy)`` (rad) let
    the receiver map both into its own frame (eqs. 2-3); ``hops_left`` counts the modules
    that still act on it, the receiver included.
    """

    arm_point: np.ndarray
    obstacle_point: np.ndarray
    sender_angles: np.ndarray
    hops_left: int


# -- the controller ----------------------------------------------------------------------------
@dataclass(frozen=True)
class MDCConfig:
    """Parameters shared by every module's controller (each applies them to its own data).

    ``tau_end_effector`` (s): first-order time constant of the end-effector module;
    ``tau_growth``: factor per hop towards the base (paper: 1.2);
    ``rated_speed`` (rad/s): the module's rated joint speed, used to turn rad/s into the
    env's fraction-of-max-velocity action (paper Table 1: 40°/s);
    ``avoidance``: ``"off"``, ``"literal"`` (eq. 10), ``"repel"`` (prose) or ``"chain"``
    (constraint messages along the arm, :mod:`mdc_baselines.chain`; parameters in ``chain``);
    ``repel_speed``: repel rate as a fraction of the rated speed;
    ``broadcast``: relay avoidance to base-side modules (only with ``"repel"``);
    ``broadcast_depth``: hops a request travels; ``broadcast_distance`` (m) and
    ``broadcast_lever`` (fraction of the link): when a module's own motion counts as insufficient;
    ``delay_aware``: the delay-aware law of :mod:`mdc_baselines.delay` (a :class:`DelayAwareConfig`, or
    ``True`` for its defaults; ``None``/``False``: the paper's MDC), with every avoidance mode.
    """

    tau_end_effector: float = 0.25
    tau_growth: float = 1.2
    rated_speed: float = math.radians(40.0)
    avoidance: str = "repel"
    repel_speed: float = 1.0
    broadcast: bool = False
    broadcast_depth: int = 2
    broadcast_distance: float = 0.025
    broadcast_lever: float = 0.3
    chain: ChainConfig = field(default_factory=ChainConfig)
    delay_aware: DelayAwareConfig | None = None

    def __post_init__(self) -> None:
        if self.delay_aware is True:
            object.__setattr__(self, "delay_aware", DelayAwareConfig())
        elif self.delay_aware is False:
            object.__setattr__(self, "delay_aware", None)
        if self.delay_aware is not None and not isinstance(self.delay_aware, DelayAwareConfig):
            raise TypeError(
                f"MDCConfig.delay_aware must be a DelayAwareConfig, a bool or None, got {self.delay_aware!r}"
            )
        if self.avoidance not in AVOIDANCE_MODES:
            raise ValueError(f"avoidance must be one of {AVOIDANCE_MODES}, got {self.avoidance!r}")
        for name in ("tau_end_effector", "tau_growth", "rated_speed", "repel_speed"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"MDCConfig.{name} must be a positive finite number, got {value!r}")
        if self.broadcast and self.avoidance != "repel":
            raise ValueError("broadcast=True needs avoidance='repel' (the relayed request is a repel motion)")
        if int(self.broadcast_depth) < 1:
            raise ValueError(f"broadcast_depth must be at least 1, got {self.broadcast_depth!r}")
        if not isinstance(self.chain, ChainConfig):
            raise TypeError(f"MDCConfig.chain must be a ChainConfig, got {self.chain!r}")


class MDCController:
    """The paper's MDC as a policy: one identical local controller per module.

    ``predict(observation)`` takes one module's 18-entry observation (or a batch of them,
    one per row) and returns its action, SB3 style, so MDC is evaluated exactly like a
    shared trained policy. ``act(observations)`` takes the parallel env's observation dict
    and returns the action dict; only this form carries broadcast messages between
    neighbouring modules (``predict`` on a single observation has nobody to talk to).
    """

    name = "mdc"

    def __init__(self, config: MDCConfig | None = None, **overrides: Any) -> None:
        base = config or MDCConfig()
        self.config = replace(base, **overrides) if overrides else base
        self._control_dt = DEFAULT_CONTROL_DT  # the chain avoider's clock; reset(env) reads the env's
        self._delay_states: dict[str, ModuleDelayState] = {}  # the delay-aware law's memory, per module

    # -- one module -----------------------------------------------------------------------------
    def goal_rates(self, obs: np.ndarray, rate_scale: float = 1.0) -> np.ndarray:
        """Joint rates (rad/s) from eqs. 4-6 and the first-order response, before avoidance;
        ``rate_scale`` is the delay-aware law's factor (1.0: the paper's MDC)."""
        cfg = self.config
        goal = joint_goal(obs[OBS["ee_position"]], obs[OBS["goal_position"]])
        tau = time_constant(obs[OBS["hops_to_end_effector"]][0], cfg.tau_end_effector, cfg.tau_growth)
        return goal / tau * rate_scale  # × 1.0 leaves every float as it is: the paper's MDC bitwise

    def module_action(
        self, obs: np.ndarray, requests: tuple[AvoidanceRequest, ...] = (), rate_scale: float = 1.0
    ) -> tuple[np.ndarray, list[AvoidanceRequest]]:
        """One module's action (fraction of rated speed, per joint in [−1, 1]) and the requests it sends.

        ``requests`` are broadcasts received from the end-effector-side neighbour, in its
        frame; this module maps them into its own with its own link length. The returned
        requests are in this module's frame, for its base-side neighbour. ``rate_scale``: see
        :meth:`goal_rates`.
        """
        obs, healthy = _module_observation(obs)
        if not healthy:
            return np.zeros(2), []  # a failed module's brake is locked; it neither moves nor relays
        cfg = self.config
        rated = cfg.rated_speed
        fires = obs[OBS["proximity"]][0] > 0.5
        angles = obs[OBS["joint_angles"]]
        rates = self.goal_rates(obs, rate_scale)
        outgoing: list[AvoidanceRequest] = []
        if cfg.avoidance == "literal":
            rates = literal_avoidance(rates, float(fires))
        elif cfg.avoidance == "repel":
            directions = []
            if fires:
                length = obs[OBS["link_length"]][0]
                point = obs[OBS["obstacle_point"]]
                arm_point = closest_axis_point(point, length)
                directions.append(repel_direction(arm_point, point, angles[0]))
                if cfg.broadcast and self._own_motion_insufficient(obs, arm_point):
                    outgoing.append(AvoidanceRequest(arm_point, point, angles.copy(), int(cfg.broadcast_depth)))
            for request in requests:
                arm_point, point = relay_request(
                    request.arm_point, request.obstacle_point, request.sender_angles, obs[OBS["link_length"]][0]
                )
                directions.append(repel_direction(arm_point, point, angles[0]))
                if request.hops_left > 1:
                    outgoing.append(AvoidanceRequest(arm_point, point, angles.copy(), request.hops_left - 1))
            if directions:
                total = np.sum(directions, axis=0)
                norm = np.linalg.norm(total)
                rates = cfg.repel_speed * rated * (total / norm if norm > 1e-9 else total)
        return np.minimum(np.maximum(rates / rated, -1.0), 1.0), outgoing  # np.clip's values, without its wrapper

    def _own_motion_insufficient(self, obs: np.ndarray, arm_point: np.ndarray) -> bool:
        cfg = self.config
        too_close = obs[OBS["obstacle_distance"]][0] < cfg.broadcast_distance
        short_lever = arm_point[2] < cfg.broadcast_lever * obs[OBS["link_length"]][0]
        return bool(too_close or short_lever)

    # -- SB3-style and multi-agent interfaces ---------------------------------------------------
    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, None]:
        """SB3-style: ``(18,)`` or ``(B, 18)`` module observations → ``(2,)`` or ``(B, 2)`` actions, ``None``.

        Every row is one module acting on its own observation (no broadcast). MDC is
        deterministic and stateless; ``state``/``episode_start``/``deterministic`` exist
        for interface compatibility. The delay-aware law keeps each module's joint history, so it
        runs through :meth:`act` only.
        """
        if self.config.delay_aware is not None:
            raise ValueError(
                "the delay-aware MDC keeps each module's joint history: call act(observations), not predict"
            )
        obs = np.asarray(observation, dtype=float)
        act = self.chain_module_action if self.config.avoidance == "chain" else self.module_action
        if obs.ndim == 1:
            return act(obs)[0].astype(np.float32), None
        if obs.ndim != 2:
            raise ValueError(f"observation must have shape ({OBS_DIM},) or (B, {OBS_DIM}), got {obs.shape}")
        return np.stack([act(row)[0] for row in obs]).astype(np.float32), None

    def act(self, observations: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Parallel-env form: every module's action from its own observation (and, with broadcast, messages).

        Messages flow from the end effector towards the base (the paper's one-way
        information flow). A module's base-side neighbour is the one whose observed hop
        count is one larger: that is how the modules are wired, no global index is used.
        With ``delay_aware``, each module first corrects its own observation (:mod:`mdc_baselines.delay`).
        """
        observations, scales = self.delay_corrected(observations)
        if self.config.avoidance == "chain":
            if any(split_ages(obs)[0].shape[-1] > OBS_DIM for obs in observations.values()):
                # The env's neighbour channel carries the constraints: every module acts on its own observation.
                return {
                    agent: self.chain_module_action(obs, rate_scale=scales[agent])[0].astype(np.float32)
                    for agent, obs in observations.items()
                }
            # Constraints travel from the end effector towards the base, one hop per module.
            return _down_the_chain(observations, self.chain_module_action, None, scales)
        if not self.config.broadcast:
            return {
                agent: self.module_action(obs, rate_scale=scales[agent])[0].astype(np.float32)
                for agent, obs in observations.items()
            }
        return _down_the_chain(
            observations, lambda obs, inbox, scale: self.module_action(obs, tuple(inbox), scale), (), scales
        )

    def delay_corrected(
        self, observations: Mapping[str, np.ndarray]
    ) -> tuple[Mapping[str, np.ndarray], dict[str, float]]:
        """Every module's observation and goal-rate scale under the delay-aware law (as given, and 1.0,
        without it). Each module corrects its own, with its own memory only. (Public so that other
        delay laws can be measured against it: ``benchmarks.delay_aware --candidates``.)"""
        delay = self.config.delay_aware
        if delay is None:
            return observations, dict.fromkeys(observations, 1.0)
        corrected: dict[str, np.ndarray] = {}
        scales: dict[str, float] = {}
        for agent, raw in observations.items():
            full = np.asarray(raw, dtype=float)
            obs, ages = split_ages(full)
            state = self._delay_states.setdefault(agent, ModuleDelayState(delay))
            age = 0.0 if ages is None else float(ages[0])
            fixed, scales[agent] = state.correct(obs, age, self._control_dt, joint_goal)
            corrected[agent] = full if fixed is obs else np.concatenate([fixed, full[obs.shape[0] :]])
        return corrected, scales

    def chain_module_action(
        self,
        obs: np.ndarray,
        received: tuple[tuple[Constraint, ...], np.ndarray] | None = None,
        rate_scale: float = 1.0,
    ) -> tuple[np.ndarray, tuple[tuple[Constraint, ...], np.ndarray] | None]:
        """One module of the chain avoider: its action and the message for its base-side neighbour.

        ``received`` is the end-effector-side neighbour's message: its constraints in *its* frame and
        its joint angles (eqs. 2-3: this module maps them with its own link length). The message
        sent on is this module's constraints in its own frame and its angles. A failed module neither
        moves nor relays. ``rate_scale``: the delay-aware law's factor, applied to the chain's speed caps
        (:func:`mdc_baselines.delay.slowed_chain`).
        """
        obs, healthy = _module_observation(obs)
        if not healthy:
            return np.zeros(2), None
        cfg = self.config
        length = float(obs[OBS["link_length"]][0])
        angles = obs[OBS["joint_angles"]]
        if split_ages(obs)[0].shape[0] > OBS_DIM:
            held = channel_constraints(obs, cfg.chain.depth)
        else:
            held = [] if received is None else list(relay_constraints(received[0], received[1], length))
        if obs[OBS["proximity"]][0] > 0.5:
            point = obs[OBS["obstacle_point"]]
            held.append(own_constraint(point, float(obs[OBS["obstacle_distance"]][0]), length, cfg.chain.depth))
        lever = max(float(np.linalg.norm(obs[OBS["ee_position"]])), length)
        gain = cfg.chain.step_gain * cfg.tau_end_effector / self._control_dt  # τ_EE = control period / step_gain
        goal = gain * self.goal_rates(obs)
        if math.cos(float(angles[0])) < 0.0:
            # Past a quarter turn in θx the θy joint turns about Rx(−θx)·ŷ ≈ −ŷ of the module's frame,
            # so eq. 5's θy goal points the wrong way; the chain uses the axis it really has.
            goal[1] = -goal[1]
        chain = slowed_chain(cfg.chain, rate_scale)  # the delay-aware scale acts on the caps
        rates = chain_rates(
            goal,
            held,
            float(angles[0]),
            cfg.rated_speed,
            chain,
            lever,
            obs[OBS["joint_velocities"]],
        )
        action = np.minimum(np.maximum(rates / cfg.rated_speed, -1.0), 1.0)
        return action, ((tuple(held), angles.copy()) if held else None)

    def reset(self, env: Any = None, seed: int | None = None) -> None:
        """MDC keeps no state between steps; the chain avoider and the delay-aware law read the env's control
        period (their clock); the delay-aware law forgets every module's history."""
        self._delay_states = {}
        env = getattr(env, "parallel", env)
        control_dt = getattr(env, "control_dt", None)
        if control_dt is not None:
            self._control_dt = float(control_dt)
        cfg = self.config
        relays_itself = cfg.broadcast or (cfg.avoidance == "chain" and not getattr(env, "neighbour_hops", 0))
        if relays_itself and getattr(env, "comms", None) is not None:
            warn(
                "MDC relays its own avoidance messages instantly, past the env's comms model; give the env "
                "neighbour_hops=k (with avoidance='chain') for the constraints to travel over its links"
            )


def channel_constraints(obs: np.ndarray, depth: int | None = None) -> list[Constraint]:
    """The constraints a module reads from its observation's neighbour blocks (``neighbour_hops=k``):
    one per end-effector-side neighbour within ``depth`` hops (``None``: all ``k``) whose sensor fires,
    its points already in this module's frame (m)."""
    blocks = split_ages(obs)[0][OBS_DIM:].reshape(-1, NEIGHBOUR_DIM)
    hops = blocks.shape[0] // 2  # blocks: +1 … +k (towards the end effector), then −1 … −k
    reach = hops if depth is None else min(hops, int(depth))
    out = []
    # Farthest first: the order in which relayed constraints arrive (the projections are applied in turn).
    for block in blocks[:reach][::-1]:
        if block[NEIGHBOUR["present"]][0] > 0.5 and block[NEIGHBOUR["proximity"]][0] > 0.5:
            distance = float(block[NEIGHBOUR["obstacle_distance"]][0])
            out.append(Constraint(block[NEIGHBOUR["arm_point"]], block[NEIGHBOUR["obstacle_point"]], distance))
    return out


def _module_observation(obs: np.ndarray) -> tuple[np.ndarray, bool]:
    """One module's observation as float64, checked for shape, and whether the module is healthy.

    The observation is the env's 18 entries, optionally followed by ``2k`` neighbour blocks
    (``neighbour_hops=k``) and the comms model's ``1 + 2k`` ages (ignored); only the chain avoider reads
    the blocks."""
    obs = np.asarray(obs, dtype=float)
    try:
        if obs.ndim != 1:
            raise ValueError
        split_ages(obs)
    except ValueError:
        raise ValueError(
            f"a module observation has shape ({OBS_DIM} + {2 * NEIGHBOUR_DIM}·k,) for neighbour_hops=k "
            f"(+ 1 + 2k ages under the comms model), got {obs.shape}"
        ) from None
    return obs, bool(obs[OBS["healthy"]][0] >= 0.5)


def _down_the_chain(
    observations: Mapping[str, np.ndarray],
    module_step: Callable[[np.ndarray, Any, float], tuple[np.ndarray, Any]],
    wire: Any,
    scales: Mapping[str, float],
) -> dict[str, np.ndarray]:
    """Every module's action, computed from the end effector towards the base: ``module_step(obs, wire,
    rate_scale)`` returns a module's action and what it sends down the wire to its base-side neighbour
    (the module whose observed hop count is one larger; no global index is used)."""
    by_hops = sorted(observations, key=lambda a: float(observations[a][OBS["hops_to_end_effector"]][0]))
    actions: dict[str, np.ndarray] = {}
    for agent in by_hops:
        action, wire = module_step(observations[agent], wire, scales[agent])
        actions[agent] = action.astype(np.float32)
    return actions

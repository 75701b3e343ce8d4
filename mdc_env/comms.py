"""The chain of module processors: messages between neighbouring modules, with latency, dropout and quantisation.

By default the env hands every module exact, instantaneous vectors. ``ModularArmEnv(comms=...)``
(a :class:`CommsConfig` or a mapping of its fields) makes them travel as on the paper's hardware:
each module has a processor with a link to each neighbour, and

* the end-effector module knows ^nP_a from its own kinematics (``(0, 0, l)``) and ^nP_d from its
  stereo camera (eq. 9, :mod:`mdc_env.sensors`);
* every other module ``i`` computes ^iP_a and ^iP_d from the last message of module ``i+1`` as
  eqs. 2-3 say, ``^iP = Trans(0, 0, l_i) · Ry(θy_{i+1}) · Rx(θx_{i+1}) · ^{i+1}P``: the sender's
  joint angles (as its encoders read them) travel with the message, the receiver knows its own
  length, and it passes the result on to module ``i−1`` at the same step;
* the neighbour messages of :mod:`mdc_env.messages` (``neighbour_hops=k``) travel over the same
  links: a module forwards its own sensor reading and the ``k − 1`` nearest readings it holds,
  towards the base (mapped as above) and towards the end effector (mapped by the inverse,
  ``^{i+1}p = (Ry(θy_{i+1}) · Rx(θx_{i+1}))ᵀ (^ip − (0, 0, l_i))``, with the receiver's own angles
  and the sender's length, which the message carries). So the chain avoider reading its
  neighbour blocks faces the same link as MDC and a learned policy.

Per hop and direction, a message sent at control step ``t`` is delivered at step
``t + latency_steps`` (latency is counted in control steps, an integer: ``latency_steps_for``
rounds seconds to the nearest step), unless it is lost, each with probability ``dropout``
independently; a module keeps the last message it received. Information sent by the end effector
at step ``t`` therefore reaches the module ``h`` hops away at ``t + h · latency_steps`` exactly
when nothing is lost. With ``quantisation_m`` every transmitted length (points, distances; m) is
rounded to a multiple of it at every hop; flags and angles are sent as they are (angles are
encoder counts already when :class:`mdc_env.sensors.JointEncoders` are on).

At reset the links start in the steady state of an arm that has stood still at its start pose:
every message in flight carries that pose's readings, with the ages they would have (``h ·
latency_steps`` at hop ``h``).

**Age in the observation.** With the model on (and ``observe_age=True``, the default) every
observation gains ``1 + 2k`` entries after all existing ones (:data:`AGE_FIELDS`): the age (s) of
the ^iP_a / ^iP_d information the module holds (time since the camera measured it; 0 at the end
effector), then one age per neighbour block in block order (0 for a block beyond the arm's end).
Ages are clipped to :data:`MAX_AGE_S`. ``observe_age=False`` keeps the ``18 + 18k`` layout, so
policies trained without the model (the shipped ones) run unchanged under it. The two layouts
never have the same length (``18 + 18k`` is even, ``19 + 20k`` odd): :func:`split_ages` tells them
apart.

Randomness (dropout, and the sensor noise of :mod:`mdc_env.sensors`) comes from a generator
spawned at every reset from the seed sequence of the env's own generator: ``reset(seed=s)``
reproduces it exactly, and the episodes the env draws are those it draws without the models.
"""

from __future__ import annotations

import math
import numbers
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np
from gymnasium import spaces

from mdc_env import messages
from mdc_env.bounds import REFERENCE_LIMITS, ObservationLimits
from mdc_env.core import OBS, OBS_DIM, ArmConstants, Readings, observation_matrix
from mdc_env.kinematics import module_rotation
from mdc_env.messages import NEIGHBOUR, NEIGHBOUR_DIM
from mdc_env.sensors import Measurement, SensorsConfig, from_fields, measure

__all__ = [
    "AGE_FIELDS",
    "MAX_AGE_S",
    "CommsConfig",
    "ChainObserver",
    "check_fits_episode",
    "latency_steps_for",
    "noise_generator",
    "observation_dim",
    "observation_space",
    "parse_comms",
    "split_ages",
]

#: The entries the model appends (with ``observe_age``): (name, size per hop count ``k``, unit, meaning).
AGE_FIELDS: tuple[tuple[str, str, str, str], ...] = (
    ("goal_age", "1", "s", "age of the ^iP_a / ^iP_d this module holds: time since the camera measured them"),
    ("neighbour_ages", "2k", "s", "age of each neighbour block's reading, in block order; 0 beyond the arm's end"),
)
#: Ages are clipped to this (s): a finite bound for the observation space, far beyond any episode.
MAX_AGE_S = 3600.0


@dataclass(frozen=True)
class CommsConfig:
    """The links between module processors.

    ``latency_steps``: per-hop delay in control steps (integer ≥ 0); ``dropout``: probability in [0, 1)
    that one message on one hop is lost; ``quantisation_m``: resolution (m) of transmitted lengths,
    ``None`` for exact; ``observe_age``: append the message ages to the observation (see the module
    docstring).
    """

    latency_steps: int = 0
    dropout: float = 0.0
    quantisation_m: float | None = None
    observe_age: bool = True

    def __post_init__(self) -> None:
        latency = self.latency_steps
        if isinstance(latency, bool) or not isinstance(latency, numbers.Integral):
            raise TypeError(f"comms.latency_steps must be an integer number of control steps, got {latency!r}")
        if latency < 0:
            raise ValueError(f"comms.latency_steps must be >= 0, got {latency!r}")
        object.__setattr__(self, "latency_steps", int(latency))
        dropout = self.dropout
        if isinstance(dropout, bool) or not isinstance(dropout, numbers.Real) or not 0.0 <= dropout < 1.0:
            raise ValueError(f"comms.dropout must be a probability in [0, 1), got {dropout!r}")
        object.__setattr__(self, "dropout", float(dropout))
        step = self.quantisation_m
        if step is not None:
            if isinstance(step, bool) or not isinstance(step, numbers.Real) or not 0.0 < step < math.inf:
                raise ValueError(f"comms.quantisation_m must be a positive length in metres or None, got {step!r}")
            object.__setattr__(self, "quantisation_m", float(step))
        if not isinstance(self.observe_age, (bool, np.bool_)):
            raise TypeError(f"comms.observe_age must be a bool, got {self.observe_age!r}")
        object.__setattr__(self, "observe_age", bool(self.observe_age))

    def as_dict(self) -> dict[str, object]:
        """Plain dict of the fields (for cards and YAML)."""
        return asdict(self)


def parse_comms(value: object) -> CommsConfig | None:
    """The env's ``comms`` argument: ``None`` (off), a :class:`CommsConfig` or a mapping of its fields."""
    if value is None:
        return None
    if isinstance(value, CommsConfig):
        return value
    if isinstance(value, Mapping):
        return from_fields(CommsConfig, value, "comms")
    raise TypeError(f"comms must be a CommsConfig, a mapping of its fields or None, got {value!r}")


def check_fits_episode(config: CommsConfig | None, episode_steps: int) -> CommsConfig | None:
    """``config`` if its latency lets a message sent in an episode of ``episode_steps`` control steps arrive
    within it, else a one-line error. Why refuse: the links hold every message in flight (``latency_steps``
    per link and direction) and start warmed up over ``(N − 1) · latency_steps`` steps, so an unbounded
    latency would fill the machine's memory and never finish a reset, to model links that deliver nothing."""
    if config is not None and config.latency_steps > episode_steps:
        raise ValueError(
            f"comms.latency_steps must be at most the episode's {episode_steps} control steps (no message sent "
            f"in it would arrive), got {config.latency_steps}"
        )
    return config


def latency_steps_for(latency_s: float, control_dt: float) -> int:
    """A per-hop latency in seconds as control steps, rounded to the nearest step (halves up)."""
    if isinstance(latency_s, bool) or not isinstance(latency_s, numbers.Real) or not 0.0 <= latency_s < math.inf:
        raise ValueError(f"latency must be a non-negative time in seconds, got {latency_s!r}")
    return int(math.floor(latency_s / control_dt + 0.5 + 1e-9))  # 0.15 / 0.1 is 1.4999… in binary


def observation_dim(hops: int, ages: bool) -> int:
    """Entries of a module's observation: ``18 + 18k``, plus ``1 + 2k`` ages with ``ages``."""
    k = messages.check_neighbour_hops(hops)
    return messages.observation_dim(k) + ((1 + 2 * k) if ages else 0)


def observation_space(hops: int, ages: bool, limits: ObservationLimits = REFERENCE_LIMITS) -> spaces.Box:
    """:func:`mdc_env.messages.observation_space` (sized for ``limits``), followed by the ages in
    ``[0, MAX_AGE_S]`` with ``ages``."""
    space = messages.observation_space(hops, limits)
    if not ages:
        return space
    count = 1 + 2 * messages.check_neighbour_hops(hops)
    low = np.concatenate([space.low, np.zeros(count, dtype=np.float32)])
    high = np.concatenate([space.high, np.full(count, MAX_AGE_S, dtype=np.float32)])
    return spaces.Box(low, high, dtype=np.float32)


def split_ages(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """An observation ``(…, D)`` as (its ``18 + 18k`` entries, its ``1 + 2k`` ages or ``None``), views.

    The layouts with and without ages never share a length (even vs odd), so ``D`` decides.
    """
    obs = np.asarray(obs)
    size = obs.shape[-1]
    if size >= OBS_DIM and (size - OBS_DIM) % (2 * NEIGHBOUR_DIM) == 0:
        return obs, None
    extra = size - OBS_DIM - 1
    if extra < 0 or extra % (2 * NEIGHBOUR_DIM + 2):
        raise ValueError(f"a module observation has 18 + 18k or 19 + 20k entries, got {size}")
    k = extra // (2 * NEIGHBOUR_DIM + 2)
    cut = messages.observation_dim(k)
    return obs[..., :cut], obs[..., cut:]


def noise_generator(env_generator: np.random.Generator) -> np.random.Generator:
    """A generator for one episode's noise, spawned from ``env_generator``'s seed sequence (its own
    stream is not advanced, so the episodes it draws do not change)."""
    seed_sequence = getattr(env_generator.bit_generator, "seed_seq", None)
    if isinstance(seed_sequence, np.random.SeedSequence):
        return np.random.Generator(np.random.PCG64(seed_sequence.spawn(1)[0]))
    # A generator without a spawnable seed sequence: seeded by one draw from it instead.
    return np.random.default_rng(int(env_generator.integers(2**63)))


# -- the chain -----------------------------------------------------------------------------------------
@dataclass
class _Held:
    """What one module holds from one neighbour: points in its own frame, stamps in control steps."""

    goal: np.ndarray  # (6,) ^iP_a, ^iP_d (down direction only)
    goal_stamp: int
    blocks: np.ndarray  # (k, 9) neighbour readings, block layout of mdc_env.messages
    stamps: np.ndarray  # (k,) int, the step each reading was measured


class ChainObserver:
    """Builds one arm's observations from measurements passed along the chain (module docstring).

    ``comms=None`` is an ideal link (no delay, no loss, no quantisation, no ages): what the env uses
    when only sensor models are on. Call :meth:`reset` after each env reset, then :meth:`observe` once
    per reset and step, in order.
    """

    def __init__(
        self, comms: CommsConfig | None, sensors: SensorsConfig | None, hops: int, constants: ArmConstants
    ) -> None:
        self.comms = comms
        self.sensors = sensors
        self.hops = messages.check_neighbour_hops(hops)
        self.constants = constants
        self._latency = comms.latency_steps if comms is not None else 0
        self._dropout = comms.dropout if comms is not None else 0.0
        self._quantum = comms.quantisation_m if comms is not None else None
        self.ages_observed = comms is not None and comms.observe_age
        self._step = 0

    # -- per episode ------------------------------------------------------------------------------
    def reset(self, readings: Readings, goal: np.ndarray, rng: np.random.Generator) -> None:
        """Start an episode at ``readings``: links in the steady state of the still start pose."""
        n, k = self.constants.num_modules, self.hops
        self._rng = rng
        self._down = [
            _Held(np.zeros(6), 0, np.zeros((k, NEIGHBOUR_DIM)), np.zeros(k, dtype=np.int64)) for _ in range(n)
        ]
        self._up = [_Held(np.zeros(6), 0, np.zeros((k, NEIGHBOUR_DIM)), np.zeros(k, dtype=np.int64)) for _ in range(n)]
        # Links j → j−1 (index j) and j → j+1 (index j): messages in flight with their delivery step.
        self._down_links: list[deque] = [deque() for _ in range(n)]
        self._up_links: list[deque] = [deque() for _ in range(n)]
        # Warm up without noise or loss on the start pose's exact readings until every message in
        # flight and every held reading is what the still arm would have sent.
        exact = measure(readings, goal, self.constants, None, rng)
        warm_up = max(n - 1, k) * self._latency + 1
        for step in range(-warm_up, 0):
            self._exchange(exact, step, lossless=True)

    def observe(self, readings: Readings, goal: np.ndarray, healthy: np.ndarray, control_dt: float) -> np.ndarray:
        """This step's observation matrix ``(N, D)`` float32: measure, exchange messages, assemble."""
        measurement = measure(readings, goal, self.constants, self.sensors, self._rng)
        self._exchange(measurement, self._step, lossless=False)
        out = self._assemble(readings, goal, healthy, measurement, control_dt)
        self._step += 1
        return out

    # -- messages ---------------------------------------------------------------------------------
    def _exchange(self, m: Measurement, step: int, lossless: bool) -> None:
        """One control step of both directions: every module sends, every due message is delivered."""
        n, c = self.constants.num_modules, self.constants
        own = self._own_blocks(m)
        lost = np.zeros((2, n), dtype=bool)
        if not lossless and self._dropout > 0.0:
            lost = self._rng.random((2, n)) < self._dropout
        # Towards the base, from the end effector down (with no latency a message sent now is delivered now).
        for j in range(n - 1, 0, -1):
            held = self._down[j]
            if j == n - 1:
                tip = np.array([0.0, 0.0, c.lengths[j]])
                goal, goal_stamp = np.concatenate([tip, tip + m.goal_from_end_effector]), step
            else:
                goal, goal_stamp = held.goal, held.goal_stamp
            blocks, stamps = self._forwarded(own[j], step, held)
            message = (self._quantised(goal), goal_stamp, self._quantised_blocks(blocks), stamps, m.angles[j].copy())
            self._send(
                self._down_links[j], message, step, bool(lost[0, j]), lambda msg, j=j: self._deliver_down(j, msg)
            )
        # Towards the end effector, from the base up.
        for j in range(n - 1):
            blocks, stamps = self._forwarded(own[j], step, self._up[j])
            message = (self._quantised_blocks(blocks), stamps, float(c.lengths[j]))
            self._send(
                self._up_links[j], message, step, bool(lost[1, j]), lambda msg, j=j: self._deliver_up(j, msg, m.angles)
            )

    def _send(self, link: deque, message: tuple, step: int, lost: bool, deliver) -> None:
        link.append((step + self._latency, lost, message))
        while link and link[0][0] <= step:
            _, dropped, due = link.popleft()
            if not dropped:
                deliver(due)

    def _forwarded(self, own: np.ndarray, step: int, held: _Held) -> tuple[np.ndarray, np.ndarray]:
        """The readings a module sends on: its own, then the ``k − 1`` nearest it holds."""
        k = self.hops
        if k == 0:
            return np.zeros((0, NEIGHBOUR_DIM)), np.zeros(0, dtype=np.int64)
        blocks = np.concatenate([own[None], held.blocks[: k - 1]])
        stamps = np.concatenate([[step], held.stamps[: k - 1]]).astype(np.int64)
        return blocks, stamps

    def _deliver_down(self, sender: int, message: tuple) -> None:
        goal, goal_stamp, blocks, stamps, angles = message
        receiver = self._down[sender - 1]
        rotation = module_rotation(angles)
        offset = np.array([0.0, 0.0, self.constants.lengths[sender - 1]])
        receiver.goal = np.concatenate([rotation @ goal[:3] + offset, rotation @ goal[3:] + offset])
        receiver.goal_stamp = goal_stamp
        receiver.blocks = _map_blocks(blocks, rotation, offset, inverse=False)
        receiver.stamps = stamps

    def _deliver_up(self, sender: int, message: tuple, angles: np.ndarray) -> None:
        blocks, stamps, sender_length = message
        receiver = self._up[sender + 1]
        rotation = module_rotation(angles[sender + 1])  # the receiver's own angles, as its encoders read them
        receiver.blocks = _map_blocks(blocks, rotation, np.array([0.0, 0.0, sender_length]), inverse=True)
        receiver.stamps = stamps

    def _own_blocks(self, m: Measurement) -> np.ndarray:
        """``(N, 9)``: every module's own reading in its own frame, as a neighbour block."""
        n = self.constants.num_modules
        blocks = np.zeros((n, NEIGHBOUR_DIM))
        fires = m.proximity
        blocks[:, NEIGHBOUR["present"]] = 1.0
        blocks[:, NEIGHBOUR["proximity"]] = fires[:, None]
        along = np.minimum(np.maximum(m.obstacle_point[:, 2], 0.0), self.constants.lengths)
        arm = np.zeros((n, 3))
        arm[:, 2] = along
        blocks[:, NEIGHBOUR["arm_point"]] = np.where(fires[:, None], arm, 0.0)
        blocks[:, NEIGHBOUR["obstacle_point"]] = np.where(fires[:, None], m.obstacle_point, 0.0)
        blocks[:, NEIGHBOUR["obstacle_distance"]] = m.obstacle_distance[:, None]
        return blocks

    def _quantised(self, values: np.ndarray) -> np.ndarray:
        q = self._quantum
        return values if q is None else np.round(values / q) * q

    def _quantised_blocks(self, blocks: np.ndarray) -> np.ndarray:
        q = self._quantum
        if q is None:
            return blocks
        out = blocks.copy()
        lengths = slice(NEIGHBOUR["arm_point"].start, NEIGHBOUR["obstacle_distance"].stop)
        out[:, lengths] = np.round(blocks[:, lengths] / q) * q
        return out

    # -- the observation ----------------------------------------------------------------------------
    def _assemble(
        self, readings: Readings, goal: np.ndarray, healthy: np.ndarray, m: Measurement, control_dt: float
    ) -> np.ndarray:
        n, k, step = self.constants.num_modules, self.hops, self._step
        base = observation_matrix(readings, goal, healthy, self.constants)[0].astype(float)
        tip = np.array([0.0, 0.0, self.constants.lengths[n - 1]])
        goal_info = np.array([held.goal for held in self._down])
        goal_info[n - 1] = np.concatenate([tip, tip + m.goal_from_end_effector])
        goal_stamps = np.array([held.goal_stamp for held in self._down], dtype=np.int64)
        goal_stamps[n - 1] = step
        base[:, 0:6] = goal_info
        base[:, OBS["joint_angles"]] = _wrapped(m.angles)
        base[:, OBS["proximity"]] = m.proximity[:, None]
        base[:, OBS["obstacle_point"]] = np.where(m.proximity[:, None], m.obstacle_point, 0.0)
        base[:, OBS["obstacle_distance"]] = m.obstacle_distance[:, None]
        parts = [base]
        if k:
            blocks = np.concatenate(
                [np.array([held.blocks for held in self._down]), np.array([held.blocks for held in self._up])], axis=1
            )  # (N, 2k, 9): +1 … +k, then −1 … −k
            parts.append(blocks.reshape(n, 2 * k * NEIGHBOUR_DIM))
        if self.ages_observed:
            block_stamps = np.concatenate(
                [np.array([held.stamps for held in self._down]), np.array([held.stamps for held in self._up])], axis=1
            ).reshape(n, 2 * k)
            present = blocks[..., NEIGHBOUR["present"]][..., 0] > 0.5 if k else np.zeros((n, 0), dtype=bool)
            ages = np.concatenate([(step - goal_stamps)[:, None], np.where(present, step - block_stamps, 0)], axis=1)
            parts.append(np.minimum(ages * control_dt, MAX_AGE_S))
        return np.concatenate(parts, axis=1).astype(np.float32)


def _map_blocks(blocks: np.ndarray, rotation: np.ndarray, offset: np.ndarray, inverse: bool) -> np.ndarray:
    """Neighbour blocks' points into the receiver's frame: ``R p + o`` or, ``inverse``, ``Rᵀ (p − o)``;
    idle blocks keep their zero points."""
    out = blocks.copy()
    if not len(blocks):
        return out
    fires = blocks[:, NEIGHBOUR["proximity"]][:, 0] > 0.5
    for name in ("arm_point", "obstacle_point"):
        points = blocks[:, NEIGHBOUR[name]]
        mapped = (points - offset) @ rotation if inverse else points @ rotation.T + offset
        out[:, NEIGHBOUR[name]] = np.where(fires[:, None], mapped, 0.0)
    return out


def _wrapped(angles: np.ndarray) -> np.ndarray:
    """Angles wrapped into [−π, π], as the exact observation wraps them."""
    if np.abs(angles).max(initial=0.0) <= np.pi:
        return angles
    return np.where(np.abs(angles) > np.pi, np.remainder(angles + np.pi, 2 * np.pi) - np.pi, angles)

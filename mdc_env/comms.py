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
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np
from gymnasium import spaces

from mdc_env import kernels, messages
from mdc_env.bounds import REFERENCE_LIMITS, ObservationLimits
from mdc_env.core import OBS, OBS_DIM, ArmConstants, Readings, observation_matrix
from mdc_env.kinematics import module_rotation
from mdc_env.messages import NEIGHBOUR, NEIGHBOUR_DIM
from mdc_env.sensors import Measurement, NoiseStreams, SensorsConfig, from_fields, measure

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
class _Chain:
    """The links of ``B`` arms: what every module holds, and the messages in flight on every link.

    Points are in the holder's frame, stamps in control steps since the arm's reset. A link carries one
    message per step and delivers it ``L = latency_steps`` steps later, so each is a ring of ``L + 1``
    slots (bounded by the latency, as the links of a real chain), indexed by :attr:`tick` (the same for
    every arm); ``sent`` marks the slots holding a message (none in the first ``L`` steps of the warm-up).
    Ring arrays are ``(B, L + 1, N, …)``, indexed by the sending module.
    """

    tick: int  # relay steps done: this step's message goes to slot tick % (L + 1)
    step: np.ndarray  # (B,) this step of each arm's episode
    goal: np.ndarray  # (B, N, 6) ^iP_a, ^iP_d held from the module towards the end effector
    goal_stamp: np.ndarray  # (B, N)
    down_blocks: np.ndarray  # (B, N, k, 9) readings of modules +1 … +k
    down_stamps: np.ndarray  # (B, N, k)
    up_blocks: np.ndarray  # (B, N, k, 9) readings of modules −1 … −k
    up_stamps: np.ndarray  # (B, N, k)
    down_goal: np.ndarray  # towards the base: what each module sent, slot by slot
    down_goal_stamp: np.ndarray
    down_sent_blocks: np.ndarray
    down_sent_stamps: np.ndarray
    down_rotations: np.ndarray  # Ry(θy) · Rx(θx) of the sender's angles as its encoders read them
    down_lost: np.ndarray
    up_sent_blocks: np.ndarray  # towards the end effector
    up_sent_stamps: np.ndarray
    up_lost: np.ndarray
    sent: np.ndarray  # (B, L + 1) the slot holds a message (the same for every link of an arm)

    @classmethod
    def empty(cls, b: int, n: int, k: int, latency: int) -> _Chain:
        s = latency + 1
        zeros, ints = np.zeros, np.int64
        return cls(
            tick=0,
            step=zeros(b, dtype=ints),
            goal=zeros((b, n, 6)),
            goal_stamp=zeros((b, n), dtype=ints),
            down_blocks=zeros((b, n, k, NEIGHBOUR_DIM)),
            down_stamps=zeros((b, n, k), dtype=ints),
            up_blocks=zeros((b, n, k, NEIGHBOUR_DIM)),
            up_stamps=zeros((b, n, k), dtype=ints),
            down_goal=zeros((b, s, n, 6)),
            down_goal_stamp=zeros((b, s, n), dtype=ints),
            down_sent_blocks=zeros((b, s, n, k, NEIGHBOUR_DIM)),
            down_sent_stamps=zeros((b, s, n, k), dtype=ints),
            down_rotations=zeros((b, s, n, 3, 3)),
            down_lost=zeros((b, s, n), dtype=bool),
            up_sent_blocks=zeros((b, s, n, k, NEIGHBOUR_DIM)),
            up_sent_stamps=zeros((b, s, n, k), dtype=ints),
            up_lost=zeros((b, s, n), dtype=bool),
            sent=zeros((b, s), dtype=bool),
        )

    def put(self, rows: np.ndarray, other: _Chain) -> None:
        """Arms ``rows`` take ``other``'s state (one arm of ``other`` per row), its rings turned to this
        chain's tick (a ring's slots are its messages' order, not their content)."""
        shift = self.tick - other.tick
        for name, value in vars(other).items():
            if name == "tick":
                continue
            if name in _RINGS:
                value = np.roll(value, shift, axis=1)
            getattr(self, name)[rows] = value


#: The ring arrays of a :class:`_Chain` (slot axis 1).
_RINGS = frozenset(
    (
        "down_goal",
        "down_goal_stamp",
        "down_sent_blocks",
        "down_sent_stamps",
        "down_rotations",
        "down_lost",
        "up_sent_blocks",
        "up_sent_stamps",
        "up_lost",
        "sent",
    )
)


class ChainObserver:
    """Builds the observations of ``B`` arms from measurements passed along each chain (module docstring).

    ``comms=None`` is an ideal link (no delay, no loss, no quantisation, no ages): what the envs use
    when only sensor models are on. :meth:`reset` starts the episodes of some arms and returns their
    first observations; :meth:`observe` then advances every arm by one control step. Each arm draws
    its noise from its own generator, and every computation is elementwise per arm, so an arm's
    observations are bitwise the same whatever batch it is computed in.
    """

    def __init__(
        self,
        comms: CommsConfig | None,
        sensors: SensorsConfig | None,
        hops: int,
        constants: ArmConstants,
        num_arms: int = 1,
    ) -> None:
        self.comms = comms
        self.sensors = sensors
        self.hops = messages.check_neighbour_hops(hops)
        self.constants = constants
        self._latency = comms.latency_steps if comms is not None else 0
        self._dropout = comms.dropout if comms is not None else 0.0
        self._quantum = comms.quantisation_m if comms is not None else None
        self.ages_observed = comms is not None and comms.observe_age
        n = constants.num_modules
        self._chain = _Chain.empty(num_arms, n, self.hops, self._latency)
        self._noise = NoiseStreams(num_arms, n, sensors, self._dropout > 0.0)
        self._all = np.arange(num_arms)
        self._offsets = np.zeros((n, 3))  # (0, 0, l_i): module i's tip in its own frame
        self._offsets[:, 2] = constants.lengths

    # -- per episode ------------------------------------------------------------------------------
    def reset(
        self,
        readings: Readings,
        goal: np.ndarray,
        healthy: np.ndarray,
        control_dt: float,
        rngs: list[np.random.Generator],
        rows: np.ndarray | None = None,
    ) -> np.ndarray:
        """Start the episodes of arms ``rows`` (all by default) at ``readings``, ``goal`` and ``healthy``
        (those arms' rows only), with the links in the steady state of the still start pose; returns their
        first observations ``(len(rows), N, D)``. ``rngs`` are those arms' noise generators."""
        b = readings.angles.shape[0]
        chain = _Chain.empty(b, self.constants.num_modules, self.hops, self._latency)
        # Warm up without noise or loss on the start pose's exact readings until every message in
        # flight and every held reading is what the still arm would have sent.
        exact = measure(readings, goal, self.constants, None, None)
        warm_up = max(self.constants.num_modules - 1, self.hops) * self._latency + 1
        chain.step[:] = -warm_up
        for _ in range(warm_up):
            self._exchange(chain, exact, None)
            chain.step += 1
            chain.tick += 1
        rows = self._all if rows is None else np.asarray(rows)
        self._noise.restart(rows, rngs)
        out = self._advance(chain, readings, goal, healthy, control_dt, rows)
        if rows.size == self._all.size:
            self._chain = chain
        else:
            self._chain.put(rows, chain)
        return out

    def observe(self, readings: Readings, goal: np.ndarray, healthy: np.ndarray, control_dt: float) -> np.ndarray:
        """This step's observations ``(B, N, D)`` float32 of every arm: measure, exchange messages, assemble."""
        return self._advance(self._chain, readings, goal, healthy, control_dt, self._all)

    def _advance(
        self,
        chain: _Chain,
        readings: Readings,
        goal: np.ndarray,
        healthy: np.ndarray,
        control_dt: float,
        rows: np.ndarray,
    ) -> np.ndarray:
        """One step of the arms ``rows`` of this observer, whose links are ``chain``."""
        noise = self._noise.draw(rows)
        measurement = measure(readings, goal, self.constants, self.sensors, noise)
        self._exchange(chain, measurement, noise.dropout)
        out = self._assemble(chain, readings, goal, healthy, measurement, control_dt)
        chain.step += 1
        chain.tick += 1
        return out

    # -- messages ---------------------------------------------------------------------------------
    def _exchange(self, chain: _Chain, m: Measurement, dropout: np.ndarray | None) -> None:
        """One control step of both directions on every link of every arm: every module sends, every
        due message is delivered.

        With latency no message crosses two hops in one step: the messages sent ``L`` steps ago are
        delivered, then every module sends from what it holds now. Without latency a message is relayed
        on in the step it arrives, as the processors do: ``N − 1`` relay rounds take the end effector's
        news to the base (and the base's neighbour readings up), each round every link at once.
        """
        n = self.constants.num_modules
        slots = self._latency + 1
        write, due = chain.tick % slots, (chain.tick + 1) % slots
        chain.sent[:, write] = True
        delivered = np.ascontiguousarray(chain.sent[:, due])  # (B,) the arm's links have carried a message so long
        lost = dropout < self._dropout if dropout is not None else np.zeros((chain.step.shape[0], 2, n), dtype=bool)
        rotations = module_rotation(m.angles)  # (B, N, 3, 3) each module's Ry · Rx as its encoders read them
        rounds = -1 if self._latency else n - 1
        self._relay(chain, m, rotations, lost, delivered, write, due, rounds)

    def _relay(
        self,
        chain: _Chain,
        m: Measurement,
        rotations: np.ndarray,
        lost: np.ndarray,
        delivered: np.ndarray,
        write: int,
        due: int,
        rounds: int,
    ) -> None:
        """The relay of :meth:`_exchange` from this step's measurement ``m``: ``rounds < 0`` delivers ring
        slot ``due`` and sends into ``write`` once (with latency), else sends and delivers ``rounds`` times
        (without)."""
        c = chain
        kernels.compiled.relay(
            *(c.goal, c.goal_stamp, c.down_blocks, c.down_stamps, c.up_blocks, c.up_stamps),
            *(c.down_goal, c.down_goal_stamp, c.down_sent_blocks, c.down_sent_stamps, c.down_rotations),
            *(c.down_lost, c.up_sent_blocks, c.up_sent_stamps, c.up_lost),
            np.ascontiguousarray(m.proximity, dtype=bool),
            np.ascontiguousarray(m.obstacle_point, dtype=float),
            np.ascontiguousarray(m.obstacle_distance, dtype=float),
            rotations,
            np.ascontiguousarray(m.goal_from_end_effector, dtype=float),
            self.constants.lengths,
            c.step,
            lost,
            delivered,
            write,
            due,
            rounds,
            -1.0 if self._quantum is None else self._quantum,
        )

    def _relay_numpy(
        self,
        chain: _Chain,
        m: Measurement,
        rotations: np.ndarray,
        lost: np.ndarray,
        delivered: np.ndarray,
        write: int,
        due: int,
        rounds: int,
    ) -> None:
        """The numpy reference of :meth:`_relay`."""
        own, tip_goal = self._own_blocks(m), m.goal_from_end_effector
        if rounds < 0:
            self._deliver(chain, due, delivered, rotations)
            self._send(chain, write, own, lost, rotations, tip_goal)
            return
        for _ in range(rounds):
            self._send(chain, write, own, lost, rotations, tip_goal)
            self._deliver(chain, due, delivered, rotations)

    _relay = kernels.choose("relay", _relay, _relay_numpy)

    def _send(
        self, chain: _Chain, slot: int, own: np.ndarray, lost: np.ndarray, rotations: np.ndarray, tip_goal: np.ndarray
    ) -> None:
        """Every module's messages from what it holds now, written into ring ``slot``: towards the base its
        ^iP_a, ^iP_d (the end effector's from its own tip and camera), its readings and its angles' rotation;
        towards the end effector its readings. Transmitted lengths are quantised there."""
        n = self.constants.num_modules
        goal = chain.down_goal[:, slot]
        goal[...] = chain.goal
        tip = self._offsets[n - 1]
        goal[:, n - 1, :3] = tip
        goal[:, n - 1, 3:] = tip + tip_goal
        self._quantise(goal)
        stamp = chain.down_goal_stamp[:, slot]
        stamp[...] = chain.goal_stamp
        stamp[:, n - 1] = chain.step
        self._forward(own, chain.down_blocks, chain.down_sent_blocks[:, slot])
        self._forward_stamps(chain.step, chain.down_stamps, chain.down_sent_stamps[:, slot])
        chain.down_rotations[:, slot] = rotations
        chain.down_lost[:, slot] = lost[:, 0]
        if not self.hops:
            return
        self._forward(own, chain.up_blocks, chain.up_sent_blocks[:, slot])
        self._forward_stamps(chain.step, chain.up_stamps, chain.up_sent_stamps[:, slot])
        chain.up_lost[:, slot] = lost[:, 1]

    def _deliver(self, chain: _Chain, slot: int, delivered: np.ndarray, rotations: np.ndarray) -> None:
        """Every message of ring ``slot`` that was not lost reaches its neighbour, mapped into its frame
        (eqs. 2-3): module ``i`` from ``i + 1`` by the sender's angles, module ``i + 1`` from ``i`` by its
        own angles as its encoders read them now and the sender's length. Others keep what they held."""
        offsets = self._offsets[:-1, None, :]  # (N − 1, 1, 3): l_i of module i, receiver down, sender up
        # Towards the base: receivers 0 … N − 2 from senders 1 … N − 1.
        arrives = delivered[:, None] & ~chain.down_lost[:, slot, 1:]  # (B, N − 1)
        rotation = chain.down_rotations[:, slot, 1:]
        b, links = arrives.shape
        goal = _rotate(rotation, chain.down_goal[:, slot, 1:].reshape(b, links, 2, 3)) + offsets
        np.copyto(chain.goal[:, :-1], goal.reshape(b, links, 6), where=arrives[..., None])
        np.copyto(chain.goal_stamp[:, :-1], chain.down_goal_stamp[:, slot, 1:], where=arrives)
        if not self.hops:
            return
        _receive_blocks(chain.down_blocks[:, :-1], chain.down_sent_blocks[:, slot, 1:], arrives, rotation, offsets)
        np.copyto(chain.down_stamps[:, :-1], chain.down_sent_stamps[:, slot, 1:], where=arrives[..., None])
        # Towards the end effector: receivers 1 … N − 1 from senders 0 … N − 2.
        arrives = delivered[:, None] & ~chain.up_lost[:, slot, :-1]
        _receive_blocks(
            chain.up_blocks[:, 1:], chain.up_sent_blocks[:, slot, :-1], arrives, rotations[:, 1:], offsets, inverse=True
        )
        np.copyto(chain.up_stamps[:, 1:], chain.up_sent_stamps[:, slot, :-1], where=arrives[..., None])

    def _forward(self, own: np.ndarray, held: np.ndarray, out: np.ndarray) -> None:
        """Into ``out`` ``(B, N, k, 9)``: the readings every module sends on, its own ``(B, N, 9)`` then the
        ``k − 1`` nearest it holds, lengths quantised."""
        k = self.hops
        if k == 0:
            return
        out[:, :, 0] = own
        out[:, :, 1:] = held[:, :, : k - 1]
        self._quantise(out[..., _LENGTHS])

    def _forward_stamps(self, step: np.ndarray, stamps: np.ndarray, out: np.ndarray) -> None:
        """Into ``out`` ``(B, N, k)``: when the readings :meth:`_forward` sends were measured."""
        k = self.hops
        if k == 0:
            return
        out[:, :, 0] = step[:, None]
        out[:, :, 1:] = stamps[:, :, : k - 1]

    def _own_blocks(self, m: Measurement) -> np.ndarray:
        """``(B, N, 9)``: every module's own reading in its own frame, as a neighbour block."""
        fires = m.proximity[..., None]
        blocks = np.zeros((*m.proximity.shape, NEIGHBOUR_DIM))
        blocks[..., NEIGHBOUR["present"]] = 1.0
        blocks[..., NEIGHBOUR["proximity"]] = fires
        arm = np.zeros(m.obstacle_point.shape)
        arm[..., 2] = np.minimum(np.maximum(m.obstacle_point[..., 2], 0.0), self.constants.lengths)
        blocks[..., NEIGHBOUR["arm_point"]] = np.where(fires, arm, 0.0)
        blocks[..., NEIGHBOUR["obstacle_point"]] = np.where(fires, m.obstacle_point, 0.0)
        blocks[..., NEIGHBOUR["obstacle_distance"]] = m.obstacle_distance[..., None]
        return blocks

    def _quantise(self, values: np.ndarray) -> None:
        """Round transmitted lengths (m) to multiples of ``quantisation_m``, in place."""
        q = self._quantum
        if q is not None:
            steps = np.divide(values, q)  # contiguous, whatever the view: the rounding runs on it
            np.round(steps, out=steps)
            np.multiply(steps, q, out=values)

    # -- the observation ----------------------------------------------------------------------------
    def _assemble(
        self,
        chain: _Chain,
        readings: Readings,
        goal: np.ndarray,
        healthy: np.ndarray,
        m: Measurement,
        control_dt: float,
    ) -> np.ndarray:
        """The observations ``(B, N, D)`` float32 of what every module holds and measures now."""
        n, k, b = self.constants.num_modules, self.hops, chain.step.shape[0]
        out = np.empty((b, n, observation_dim(k, self.ages_observed)), dtype=np.float32)
        kernels.compiled.chain_observations(
            observation_matrix(readings, goal, healthy, self.constants),
            *(chain.goal, chain.goal_stamp, chain.down_blocks, chain.down_stamps, chain.up_blocks, chain.up_stamps),
            np.ascontiguousarray(m.angles, dtype=float),
            np.ascontiguousarray(m.proximity, dtype=bool),
            np.ascontiguousarray(m.obstacle_point, dtype=float),
            np.ascontiguousarray(m.obstacle_distance, dtype=float),
            np.ascontiguousarray(m.goal_from_end_effector, dtype=float),
            self.constants.lengths,
            chain.step,
            float(control_dt),
            MAX_AGE_S,
            self.ages_observed,
            out,
        )
        return out

    def _assemble_numpy(
        self,
        chain: _Chain,
        readings: Readings,
        goal: np.ndarray,
        healthy: np.ndarray,
        m: Measurement,
        control_dt: float,
    ) -> np.ndarray:
        """The numpy reference of :meth:`_assemble`."""
        n, k = self.constants.num_modules, self.hops
        step, b = chain.step, chain.step.shape[0]
        width = OBS_DIM + 2 * k * NEIGHBOUR_DIM
        # Written straight into the float32 result: each value is rounded once, as a cast at the end would.
        out = np.empty((b, n, width + (1 + 2 * k if self.ages_observed else 0)), dtype=np.float32)
        out[..., :OBS_DIM] = observation_matrix(readings, goal, healthy, self.constants)
        tip = self._offsets[n - 1]
        out[..., 0:6] = chain.goal
        out[:, n - 1, 0:3] = tip
        out[:, n - 1, 3:6] = tip + m.goal_from_end_effector
        fires = m.proximity[..., None]
        out[..., OBS["joint_angles"]] = _wrapped(m.angles)
        out[..., OBS["proximity"]] = fires
        out[..., OBS["obstacle_point"]] = np.where(fires, m.obstacle_point, 0.0)
        out[..., OBS["obstacle_distance"]] = m.obstacle_distance[..., None]
        half = OBS_DIM + k * NEIGHBOUR_DIM  # blocks +1 … +k, then −1 … −k
        out[..., OBS_DIM:half] = chain.down_blocks.reshape(b, n, k * NEIGHBOUR_DIM)
        out[..., half:width] = chain.up_blocks.reshape(b, n, k * NEIGHBOUR_DIM)
        if self.ages_observed:
            goal_stamps = chain.goal_stamp.copy()
            goal_stamps[:, n - 1] = step
            out[..., width] = np.minimum((step[:, None] - goal_stamps) * control_dt, MAX_AGE_S)
            for blocks, stamps, first in (
                (chain.down_blocks, chain.down_stamps, width + 1),
                (chain.up_blocks, chain.up_stamps, width + 1 + k),
            ):
                present = blocks[..., NEIGHBOUR["present"].start] > 0.5
                ages = np.where(present, step[:, None, None] - stamps, 0)
                out[..., first : first + k] = np.minimum(ages * control_dt, MAX_AGE_S)
        return out

    _assemble = kernels.choose("chain_observations", _assemble, _assemble_numpy)


def _rotate(rotations: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``R p`` for rotations ``(…, 3, 3)`` and points ``(…, P, 3)``, elementwise (batch-independent rounding)."""
    r = rotations[..., None, :, :]
    return points[..., 0:1] * r[..., :, 0] + points[..., 1:2] * r[..., :, 1] + points[..., 2:3] * r[..., :, 2]


def _rotate_back(rotations: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``Rᵀ p`` for rotations ``(…, 3, 3)`` and points ``(…, P, 3)``, elementwise."""
    r = rotations[..., None, :, :]
    return points[..., 0:1] * r[..., 0, :] + points[..., 1:2] * r[..., 1, :] + points[..., 2:3] * r[..., 2, :]


def _receive_blocks(
    held: np.ndarray,
    sent: np.ndarray,
    arrives: np.ndarray,
    rotation: np.ndarray,
    offset: np.ndarray,
    inverse: bool = False,
) -> None:
    """Receivers whose message ``arrives`` ``(…,)`` take its neighbour blocks ``sent`` ``(…, k, 9)`` into
    ``held``, their points mapped into the receiver's frame: ``R p + o`` or, ``inverse``, ``Rᵀ (p − o)``
    (``rotation`` ``(…, 3, 3)``, ``offset`` broadcasting to ``(…, 1, 3)``).

    Only firing blocks are mapped (usually few): an idle block's points are 0 wherever it is
    (every block is built so, and mapping keeps it so).
    """
    np.copyto(held, sent, where=arrives[..., None, None])
    fires = (sent[..., NEIGHBOUR["proximity"].start] > 0.5) & arrives[..., None]  # (…, k)
    if not fires.any():
        return
    where = np.nonzero(fires)
    links = where[:-1]
    points = sent[..., _POINTS][where].reshape(-1, 2, 3)  # the arm point and the obstacle point
    shift = np.broadcast_to(offset, (*sent.shape[:-2], 1, 3))[links]
    turn = rotation[links]
    mapped = _rotate_back(turn, points - shift) if inverse else _rotate(turn, points) + shift
    held[..., _POINTS][where] = mapped.reshape(-1, 6)


#: A neighbour block's two points (arm point, obstacle point), adjacent: 6 entries.
_POINTS = slice(NEIGHBOUR["arm_point"].start, NEIGHBOUR["obstacle_point"].stop)
#: A neighbour block's transmitted lengths (m): its points and its obstacle distance.
_LENGTHS = slice(NEIGHBOUR["arm_point"].start, NEIGHBOUR["obstacle_distance"].stop)


def _wrapped(angles: np.ndarray) -> np.ndarray:
    """Angles wrapped into [−π, π], as the exact observation wraps them."""
    return np.where(np.abs(angles) > np.pi, np.remainder(angles + np.pi, 2 * np.pi) - np.pi, angles)

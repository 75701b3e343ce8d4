"""Neighbour messages: what a chain of module processors can pass along, appended to every observation.

With ``neighbour_hops = k > 0`` (an argument of :class:`mdc_env.env.ModularArmEnv` and of
:class:`mdc_env.vector.BatchedArmEnv`) every module's observation is its 18 entries
(:data:`mdc_env.core.OBSERVATION_FIELDS`) followed by ``2k`` neighbour blocks of
:data:`NEIGHBOUR_DIM` entries, for the neighbours at the hop offsets of
:func:`neighbour_offsets`: ``+1 … +k`` (towards the end effector: modules ``i+1 … i+k``),
then ``−1 … −k`` (towards the base). A block (:data:`NEIGHBOUR_FIELDS`, slices in
:data:`NEIGHBOUR`):

=====  =====================  =====  =================  ==============================================
index  field                  unit   bounds             meaning
=====  =====================  =====  =================  ==============================================
0      ``present``            0/1    ``[0, 1]``         the neighbour exists (1), or lies beyond the
                                                        arm's end (0: the whole block is 0)
1      ``proximity``          0/1    ``[0, 1]``         the neighbour's proximity sensor fires
2–4    ``arm_point``          m      ``[−R, R]``        the neighbour link's axis point nearest its
                                                        sensed obstacle point, in this module's frame;
                                                        0 when idle
5–7    ``obstacle_point``     m      ``[−(R+S), R+S]``  the neighbour's sensed obstacle surface point,
                                                        in this module's frame; 0 when idle
8      ``obstacle_distance``  m      ``[0, S]``         the neighbour's own ``obstacle_distance``
                                                        reading (axis to surface, clipped to its range)
=====  =====================  =====  =================  ==============================================

``R`` and ``S`` are the reach and sensor range of the observation limits (:mod:`mdc_env.bounds`;
:func:`neighbour_bounds`).

The layout depends on ``k`` only, never on the module count, so one policy runs on any arm.
Neighbour ``j``'s arm point in its own frame is ``(0, 0, clip(p_z, 0, l_j))`` for its sensed
point ``p`` (:func:`mdc_baselines.module_frames.closest_axis_point`); both points reach module
``i``'s frame as ``R_iᵀ (R_j p + o_j − o_i)``, which is eqs. 2–3 composed hop by hop
(``^{i−1}p = Trans(0, 0, l_{i−1}) · Ry(θy_i) · Rx(θx_i) · ^ip`` towards the base, its inverse
towards the end effector). Messages carry the neighbours' sensor readings whatever their
health: a failed module's joints are locked, its sensor still reports.
"""

from __future__ import annotations

import numbers
from functools import lru_cache

import numpy as np
from gymnasium import spaces

from mdc_env.arm import MAX_MODULES
from mdc_env.bounds import REFERENCE_LIMITS, ObservationLimits, module_bounds
from mdc_env.core import OBS_DIM, ArmConstants, Readings, observation_matrix

__all__ = [
    "NEIGHBOUR_FIELDS",
    "NEIGHBOUR_DIM",
    "NEIGHBOUR",
    "check_neighbour_hops",
    "neighbour_offsets",
    "observation_dim",
    "neighbour_bounds",
    "observation_space",
    "neighbour_block",
    "neighbour_observations",
    "split_observation",
]

#: Layout of one neighbour block: (name, size, unit, meaning), as :data:`mdc_env.core.OBSERVATION_FIELDS`.
NEIGHBOUR_FIELDS: tuple[tuple[str, int, str, str], ...] = (
    ("present", 1, "0/1", "1 if the neighbour exists, 0 beyond the arm's end (then the whole block is 0)"),
    ("proximity", 1, "0/1", "1 while the neighbour's proximity sensor fires"),
    ("arm_point", 3, "m", "neighbour's link axis point nearest its sensed obstacle point, this module's frame; 0 idle"),
    ("obstacle_point", 3, "m", "neighbour's sensed obstacle surface point in this module's frame; 0 when idle"),
    ("obstacle_distance", 1, "m", "neighbour's obstacle_distance reading (axis to surface, clipped to its range)"),
)


def _field_slices() -> dict[str, slice]:
    out, start = {}, 0
    for name, size, _, _ in NEIGHBOUR_FIELDS:
        out[name] = slice(start, start + size)
        start += size
    return out


#: Slices of a neighbour block by field name, e.g. ``block[NEIGHBOUR["arm_point"]]``.
NEIGHBOUR: dict[str, slice] = _field_slices()
NEIGHBOUR_DIM = sum(size for _, size, _, _ in NEIGHBOUR_FIELDS)
#: ``arm_point`` and ``obstacle_point`` together (adjacent: one assignment fills both).
_POINTS = slice(NEIGHBOUR["arm_point"].start, NEIGHBOUR["obstacle_point"].stop)


#: The largest hop count: beyond it every block would be padding on any arm (``MAX_MODULES − 1``).
MAX_HOPS = MAX_MODULES - 1


def check_neighbour_hops(value: object) -> int:
    """``value`` as a hop count: an integer (not a bool) in ``[0, MAX_HOPS]``, else a one-line error."""
    if type(value) is int and 0 <= value <= MAX_HOPS:  # the common case, without the slower abstract-class check
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"neighbour_hops must be a non-negative integer, got {value!r}")
    if value < 0:
        raise ValueError(f"neighbour_hops must be a non-negative integer, got {value!r}")
    if value > MAX_HOPS:
        raise ValueError(
            f"neighbour_hops must be at most {MAX_HOPS} (no arm has more than {MAX_MODULES} modules), got {value!r}"
        )
    return int(value)


def neighbour_offsets(hops: int) -> tuple[int, ...]:
    """Hop offsets of the ``2k`` blocks, in order: ``(+1, …, +k, −1, …, −k)``."""
    k = check_neighbour_hops(hops)
    return tuple(range(1, k + 1)) + tuple(range(-1, -k - 1, -1))


def observation_dim(hops: int) -> int:
    """Entries of a module's observation with ``hops`` neighbour hops: ``18 + 2·9·k``."""
    return OBS_DIM + 2 * NEIGHBOUR_DIM * check_neighbour_hops(hops)


def neighbour_bounds(limits: ObservationLimits = REFERENCE_LIMITS) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` float32 bounds of one neighbour block, from the limits' reach ``R`` and sensor range ``S``:
    ``present`` and ``proximity`` in [0, 1]; ``arm_point`` in ``[−R, R]`` (a point of the arm, at most the arm's
    length from this module's joint); ``obstacle_point`` in ``[−(R + S), R + S]`` (within ``S`` of such a point);
    ``obstacle_distance`` in ``[0, S]``."""
    high = np.empty(NEIGHBOUR_DIM)
    high[NEIGHBOUR["present"]] = high[NEIGHBOUR["proximity"]] = 1.0
    high[NEIGHBOUR["arm_point"]] = limits.reach
    high[NEIGHBOUR["obstacle_point"]] = limits.reach + limits.sensor_range
    high[NEIGHBOUR["obstacle_distance"]] = limits.sensor_range
    low = -high
    for name in ("present", "proximity", "obstacle_distance"):
        low[NEIGHBOUR[name]] = 0.0
    return low.astype(np.float32), high.astype(np.float32)


def observation_space(hops: int, limits: ObservationLimits = REFERENCE_LIMITS) -> spaces.Box:
    """The per-module observation space for ``hops`` neighbour hops (``hops = 0``: the 18-entry one), sized for
    ``limits`` (:func:`mdc_env.bounds.limits_for`; the default is the reference family every preset arm is in).

    Bounds: :func:`mdc_env.bounds.module_bounds`, then :func:`neighbour_bounds` for each of the ``2k`` blocks.
    """
    k = check_neighbour_hops(hops)
    low, high = module_bounds(limits)
    block_low, block_high = neighbour_bounds(limits)
    low = np.concatenate([low, np.tile(block_low, 2 * k)])
    high = np.concatenate([high, np.tile(block_high, 2 * k)])
    return spaces.Box(low, high, dtype=np.float32)


@lru_cache(maxsize=64)
def _pairs(num_modules: int, hops: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``P = N·2k`` (receiver, sender) pairs of every block, module-major in block order, as
    ``senders (P,)`` (a missing one replaced by the receiver: any valid index, the block is zeroed),
    ``missing (P,)`` and ``flat (P, 6)``: where :func:`neighbour_block`'s ``(2N, 3N)`` table of every
    point in every frame holds the pair's (arm point, obstacle point)."""
    n = num_modules
    offsets = np.array(neighbour_offsets(hops), dtype=np.int64)
    receivers = np.repeat(np.arange(n), offsets.size)
    senders = receivers + np.tile(offsets, n)
    missing = (senders < 0) | (senders >= n)
    senders = np.where(missing, receivers, senders)
    # Row 2s + p (sender s's point p: 0 arm, 1 obstacle), column 3i + c (coordinate c in receiver i's frame).
    point, axis = np.arange(2)[:, None], np.arange(3)[None, :]
    flat = ((2 * senders[:, None, None] + point) * (3 * n) + 3 * receivers[:, None, None] + axis).reshape(-1, 6)
    for array in (senders, missing, flat):
        array.flags.writeable = False
    return senders, missing, flat


def neighbour_block(readings: Readings, constants: ArmConstants, hops: int) -> np.ndarray:
    """``(B, N, 2·9·k)`` float32 neighbour blocks of every module of ``B`` arms (layout in the module docstring).

    Numpy, vectorised and with few calls (their per-call cost dominates on arrays this small): every
    module's two points are mapped to the world, then into every module's frame by one ``(2N × 3) ·
    (3 × 3N)`` product per arm, from which each block takes its pair's six coordinates.
    """
    k = check_neighbour_hops(hops)
    b, n = readings.proximity.shape
    if k == 0:
        return np.zeros((b, n, 0), dtype=np.float32)
    senders, missing, flat = _pairs(n, k)
    rotations, origins, sensed = readings.rotations, readings.origins, readings.obstacle_point
    # World points of every sender: its axis point nearest its sensed point, and the sensed point.
    along = np.minimum(np.maximum(sensed[..., 2], 0.0), constants.lengths)  # (B, N) m along the link axis
    world = np.empty((b, n, 2, 3))
    np.add(origins, rotations[..., :, 2] * along[..., None], out=world[:, :, 0])
    np.add(origins, (rotations @ sensed[..., None])[..., 0], out=world[:, :, 1])  # R_j p + o_j
    # R_iᵀ (w − o_i) of every point w in every frame i: the rows w times R_i's columns, side by side.
    columns = rotations.transpose(0, 2, 1, 3).reshape(b, 3, 3 * n)
    table = world.reshape(b, 2 * n, 3) @ columns
    table -= (origins[:, :, None, :] @ rotations).reshape(b, 1, 3 * n)
    firing = readings.proximity[:, senders]  # (B, P)
    out = np.empty((b, senders.size, NEIGHBOUR_DIM), dtype=np.float32)
    out[..., NEIGHBOUR["present"]] = 1.0
    out[..., NEIGHBOUR["proximity"]] = firing[..., None]
    out[..., _POINTS] = np.where(firing[..., None], table.reshape(b, -1)[:, flat], 0.0)
    out[..., NEIGHBOUR["obstacle_distance"]] = readings.obstacle_distance[:, senders, None]
    out[:, missing] = 0.0  # beyond the arm's end: the whole block
    return out.reshape(b, n, 2 * NEIGHBOUR_DIM * k)


def neighbour_observations(
    readings: Readings, goal: np.ndarray, healthy: np.ndarray, constants: ArmConstants, hops: int
) -> np.ndarray:
    """``(B, N, 18 + 18k)`` float32: :func:`mdc_env.core.observation_matrix` followed by the neighbour blocks."""
    base = observation_matrix(readings, goal, healthy, constants)
    return np.concatenate([base, neighbour_block(readings, constants, hops)], axis=-1)


def split_observation(obs: np.ndarray, hops: int) -> tuple[np.ndarray, np.ndarray]:
    """Observations ``(…, 18 + 18k)`` as ``(base (…, 18), blocks (…, 2k, 9))`` (views, no copy)."""
    k = check_neighbour_hops(hops)
    obs = np.asarray(obs)
    if obs.shape[-1:] != (observation_dim(k),):
        raise ValueError(f"observations for neighbour_hops={k} end in {observation_dim(k)} entries, got {obs.shape}")
    return obs[..., :OBS_DIM], obs[..., OBS_DIM:].reshape(*obs.shape[:-1], 2 * k, NEIGHBOUR_DIM)

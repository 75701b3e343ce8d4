"""Sensors as they are: a stereo camera at the end effector, joint encoders and imperfect proximity sensors.

By default the env measures perfectly: the goal relative to the end effector, the joint angles and
the proximity readings are the simulator's exact values. ``ModularArmEnv(sensors=...)`` replaces
any of the three by a model of a real sensor, each off unless given:

* :class:`StereoCamera` (``camera``): the goal as the end effector's stereo camera measures it
  (the paper's ^nP_g, eq. 9). Depth from disparity, ``z = f·b/d``: a disparity error of
  ``σ_d`` pixels gives a range error of ``σ_z = z²·σ_d/(f·b)`` (linearised), growing with the
  square of the distance; the bearing error is ``z·σ_d/f`` on each axis across the line of
  sight. The field of view is not modelled: the camera sees the goal wherever it is, as the paper
  assumes; "depth" is the distance along the line of sight.
* :class:`JointEncoders` (``encoders``): every module reads its joint angles through an encoder
  of ``counts_per_turn`` counts, so angles are rounded to multiples of ``2π / counts_per_turn``
  (the observation's ``joint_angles`` and the angles modules send each other, eqs. 2-3). Joint
  velocities are the motor driver's readings and are not quantised.
* :class:`ProximitySensor` (``proximity``): an obstacle within the sensor range is reported with
  probability ``detection_probability`` per module and control step (a miss reads as idle); an
  idle sensor reports a phantom obstacle with probability ``false_positive_rate`` per module and
  step, at a distance uniform in ``[0, sensor_range]`` from a uniformly drawn point of the link
  axis, in a uniformly drawn direction across it.

Every draw comes from the generator the env derives from its seeded one at each reset
(:mod:`mdc_env.comms`), so ``reset(seed=s)`` reproduces the noise exactly. With any sensor model
on, the env builds ^iP_a and ^iP_d module by module from the measurements as in eqs. 2-3
(:mod:`mdc_env.comms`); ``infos`` and ``state()`` stay the exact truth.

Default camera: the Intel RealSense D405, a small short-range stereo camera meant for close
work such as an arm's wrist. From Intel's D400-series datasheet (document 337029, revision 017,
September 2023, which covers the D405): baseline 18 mm, depth field of view 87° × 58°, ideal
range 7–50 cm, depth accuracy ±2 % at 50 cm. The focal length is derived, not quoted: at the
1280 × 720 depth resolution an 87° horizontal field of view gives ``f = 640 px / tan(43.5°) ≈ 674
px``. The disparity noise, 0.08 px RMS, is the subpixel RMS Intel's D400 tuning white paper gives
as typical of the series, not a D405 datasheet figure. Those documents are not part of this
repository and the numbers were not checked against a copy here (only the 7–50 cm ideal range was,
against a distributor's product page): check them before quoting them. With them the range error at 0.5 m is
``0.5² · 0.08 / (674 · 0.018) ≈ 1.6 mm`` RMS (:meth:`StereoCamera.range_error`). For a camera
with a given error at a given distance use :meth:`StereoCamera.with_range_error`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

from mdc_env.core import ArmConstants, Readings

__all__ = [
    "StereoCamera",
    "JointEncoders",
    "ProximitySensor",
    "SensorsConfig",
    "Measurement",
    "Noise",
    "NoiseStreams",
    "parse_sensors",
    "measure",
    "rotate_back",
]


def _positive(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 < value < math.inf:
        raise ValueError(f"{owner}.{name} must be a positive finite number, got {value!r}")
    return float(value)


def _probability(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{owner}.{name} must be a probability in [0, 1], got {value!r}")
    return float(value)


@dataclass(frozen=True)
class StereoCamera:
    """The end effector's stereo camera: ``baseline_m`` (m), ``focal_length_px`` (pixels) and the RMS
    ``disparity_noise_px`` (pixels); defaults: Intel RealSense D405 (module docstring)."""

    baseline_m: float = 0.018
    focal_length_px: float = 674.0
    disparity_noise_px: float = 0.08

    def __post_init__(self) -> None:
        for name in ("baseline_m", "focal_length_px", "disparity_noise_px"):
            object.__setattr__(self, name, _positive("StereoCamera", name, getattr(self, name)))

    def range_error(self, distance_m: float | np.ndarray) -> float | np.ndarray:
        """RMS range error (m) at ``distance_m``: ``z² · σ_d / (f · b)``."""
        return np.square(distance_m) * self.disparity_noise_px / (self.focal_length_px * self.baseline_m)

    def bearing_error(self, distance_m: float | np.ndarray) -> float | np.ndarray:
        """RMS error (m) on each axis across the line of sight at ``distance_m``: ``z · σ_d / f``."""
        return np.asarray(distance_m) * self.disparity_noise_px / self.focal_length_px

    @classmethod
    def with_range_error(cls, error_m: float, distance_m: float = 0.5, **geometry: float) -> StereoCamera:
        """The camera of ``geometry`` (baseline, focal length; D405 by default) whose disparity noise gives an
        RMS range error of ``error_m`` at ``distance_m`` (a sweep's "20 mm at 0.5 m")."""
        base = cls(**geometry)
        error = _positive("StereoCamera", "range error", error_m)
        distance = _positive("StereoCamera", "distance", distance_m)
        return cls(base.baseline_m, base.focal_length_px, error * base.focal_length_px * base.baseline_m / distance**2)

    def measure(self, vector: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A noisy measurement of ``vector`` ``(3,)`` (m, camera to goal): range noise along the line of
        sight, bearing noise across it."""
        return self.measure_many(np.asarray(vector, dtype=float)[None], rng.standard_normal(4)[None])[0]

    def measure_many(self, vectors: np.ndarray, draws: np.ndarray) -> np.ndarray:
        """:meth:`measure` of ``B`` vectors ``(B, 3)`` (m) from ``B`` rows of four standard normal ``draws``
        (three across the line of sight, one along it); a vector of length 0 is reported exactly."""
        distance = np.sqrt((vectors * vectors).sum(axis=1))
        degenerate = distance < 1e-12
        safe = np.where(degenerate, 1.0, distance)
        direction = vectors / safe[:, None]
        across = draws[:, :3] * self.bearing_error(safe)[:, None]
        across -= (across * direction).sum(axis=1)[:, None] * direction
        along = draws[:, 3] * self.range_error(safe)
        noisy = vectors + across + along[:, None] * direction
        return np.where(degenerate[:, None], vectors, noisy)


@dataclass(frozen=True)
class JointEncoders:
    """Joint encoders of ``counts_per_turn`` counts per revolution: angles read in steps of 2π / counts."""

    counts_per_turn: int = 4096

    def __post_init__(self) -> None:
        value = self.counts_per_turn
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise ValueError(f"JointEncoders.counts_per_turn must be a positive integer, got {value!r}")
        object.__setattr__(self, "counts_per_turn", int(value))

    @property
    def resolution_rad(self) -> float:
        """One count (rad)."""
        return 2.0 * math.pi / self.counts_per_turn

    def read(self, angles: np.ndarray) -> np.ndarray:
        """``angles`` (rad) rounded to the nearest count."""
        step = self.resolution_rad
        return np.round(angles / step) * step


@dataclass(frozen=True)
class ProximitySensor:
    """Each module's proximity sensor: ``detection_probability`` that an obstacle in range is reported,
    ``false_positive_rate``: probability per control step that an idle sensor reports a phantom one."""

    detection_probability: float = 0.95
    false_positive_rate: float = 0.01

    def __post_init__(self) -> None:
        for name in ("detection_probability", "false_positive_rate"):
            object.__setattr__(self, name, _probability("ProximitySensor", name, getattr(self, name)))


_SENSOR_TYPES: dict[str, type] = {"camera": StereoCamera, "encoders": JointEncoders, "proximity": ProximitySensor}


@dataclass(frozen=True)
class SensorsConfig:
    """Which sensors are modelled (``None``: exact). Each field takes its dataclass, a mapping of its
    fields, or ``True`` for the defaults."""

    camera: StereoCamera | None = None
    encoders: JointEncoders | None = None
    proximity: ProximitySensor | None = None

    def __post_init__(self) -> None:
        for name, kind in _SENSOR_TYPES.items():
            object.__setattr__(self, name, _sensor(name, kind, getattr(self, name)))

    @property
    def active(self) -> bool:
        """Whether any sensor is modelled."""
        return self.camera is not None or self.encoders is not None or self.proximity is not None

    def as_dict(self) -> dict[str, Any]:
        """Plain nested dict (for cards and YAML); ``None`` for sensors that are exact."""
        return {name: None if getattr(self, name) is None else asdict(getattr(self, name)) for name in _SENSOR_TYPES}


def from_fields(kind: type, value: Mapping[str, Any], where: str) -> Any:
    """The dataclass ``kind`` built from the mapping ``value``; an unknown field is a one-line error naming ``where``."""
    known = {f.name for f in fields(kind)}
    unknown = sorted(set(value) - known)
    if unknown:
        raise ValueError(f"{where} has unknown field {unknown[0]!r}; fields are {sorted(known)}")
    return kind(**value)


def _sensor(name: str, kind: type, value: object) -> Any:
    if value is None or value is False:
        return None
    if value is True:
        return kind()
    if isinstance(value, kind):
        return value
    if isinstance(value, Mapping):
        return from_fields(kind, value, f"sensors.{name}")
    raise TypeError(f"sensors.{name} must be a {kind.__name__}, a mapping of its fields, True or None, got {value!r}")


def parse_sensors(value: object) -> SensorsConfig | None:
    """The env's ``sensors`` argument as a :class:`SensorsConfig`, or ``None`` when every sensor is exact."""
    if value is None:
        return None
    if isinstance(value, SensorsConfig):
        config = value
    elif isinstance(value, Mapping):
        unknown = sorted(set(value) - set(_SENSOR_TYPES))
        if unknown:
            raise ValueError(f"sensors has unknown key {unknown[0]!r}; keys are {sorted(_SENSOR_TYPES)}")
        config = SensorsConfig(**value)
    else:
        raise TypeError(f"sensors must be a SensorsConfig, a mapping or None, got {value!r}")
    return config if config.active else None


@dataclass
class Measurement:
    """What the modules of ``B`` arms measure at one step (module frames, SI units)."""

    angles: np.ndarray  # (B, N, 2) rad, as the encoders read them
    proximity: np.ndarray  # (B, N) bool
    obstacle_point: np.ndarray  # (B, N, 3) m, 0 when idle
    obstacle_distance: np.ndarray  # (B, N) m, the sensor range when idle
    goal_from_end_effector: np.ndarray  # (B, 3) m, the camera's ^nP_g in the end-effector module's frame


@dataclass
class Noise:
    """One step's random draws of ``B`` arms, each arm's from its own generator (see :class:`NoiseStreams`)."""

    camera: np.ndarray | None  # (B, 4) standard normal: bearing (3) and range (1)
    proximity: np.ndarray | None  # (B, N, 5) uniform: miss, phantom, phantom gap, angle and height
    dropout: np.ndarray | None  # (B, 2, N) uniform: loss of each message towards the base, towards the tip


class NoiseStreams:
    """The noise of ``B`` arms, each arm's from its own generator, whatever the readings (reproducible).

    An arm's generator gives its draws :data:`CHUNK_STEPS` control steps at a time: the camera's
    standard normals, then one uniform block per step for the proximity sensors and the message losses.
    One call per arm and chunk instead of per step (on a large batch, per-step calls would cost as
    much as everything else the models do); an arm's stream depends on its generator only, so an arm
    draws the same noise in any batch.
    """

    #: Control steps of noise drawn at once per arm (bounded: a few kB per arm).
    CHUNK_STEPS = 32

    def __init__(self, num_arms: int, num_modules: int, config: SensorsConfig | None, dropout: bool) -> None:
        n, k = num_modules, self.CHUNK_STEPS
        self.num_modules = n
        self.camera = config is not None and config.camera is not None
        self.proximity = config is not None and config.proximity is not None
        self.dropout = bool(dropout)
        self.uniform_count = (5 * n if self.proximity else 0) + (2 * n if self.dropout else 0)
        self._rngs: list[np.random.Generator | None] = [None] * num_arms
        self._normals = np.zeros((num_arms, k, 4))
        self._uniforms = np.zeros((num_arms, k, self.uniform_count))
        self._next = np.full(num_arms, k)  # the chunk step each arm draws next; k: refill first

    def restart(self, rows: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Arms ``rows`` draw from ``rngs`` from now on (a fresh chunk at their next draw)."""
        for row, rng in zip(rows, rngs, strict=True):
            self._rngs[row] = rng
        self._next[rows] = self.CHUNK_STEPS

    def draw(self, rows: np.ndarray) -> Noise:
        """This step's noise of arms ``rows`` (each arm's next step of its own stream)."""
        steps = self._next[rows]
        for row in rows[steps >= self.CHUNK_STEPS]:
            self._refill(int(row))
        steps = self._next[rows]
        self._next[rows] = steps + 1
        n, b = self.num_modules, rows.size
        normals = self._normals[rows, steps] if self.camera else None
        uniforms = self._uniforms[rows, steps]
        sensed = None
        if self.proximity:  # per module: (miss, phantom) for all modules, then (gap, angle, height) for all
            sensed = np.concatenate(
                [uniforms[:, : 2 * n].reshape(b, n, 2), uniforms[:, 2 * n : 5 * n].reshape(b, n, 3)], axis=2
            )
        lost = uniforms[:, self.uniform_count - 2 * n :].reshape(b, 2, n) if self.dropout else None
        return Noise(camera=normals, proximity=sensed, dropout=lost)

    def _refill(self, row: int) -> None:
        rng, k = self._rngs[row], self.CHUNK_STEPS
        if rng is None:
            raise RuntimeError(f"arm {row} has no noise generator: restart it first")
        if self.camera:
            self._normals[row] = rng.standard_normal((k, 4))
        if self.uniform_count:
            self._uniforms[row] = rng.random((k, self.uniform_count))
        self._next[row] = 0


def measure(
    readings: Readings,
    goal: np.ndarray,
    constants: ArmConstants,
    config: SensorsConfig | None,
    noise: Noise | None,
) -> Measurement:
    """The measurements of the ``B`` arms of ``readings`` (exact where ``config`` models no sensor)."""
    last = constants.num_modules - 1
    # ^nP_g = ^nP_d − ^nP_a (eq. 9), the end effector at (0, 0, l) of the last module's frame: R_nᵀ (g − e).
    goal_vector = rotate_back(readings.rotations[:, last], goal - readings.end_effector)
    angles = readings.angles.astype(float)
    proximity = readings.proximity.copy()
    point = readings.obstacle_point.copy()
    distance = readings.obstacle_distance.astype(float)
    if config is not None and noise is not None:
        if config.camera is not None:
            goal_vector = config.camera.measure_many(goal_vector, noise.camera)
        if config.encoders is not None:
            angles = config.encoders.read(angles)
        if config.proximity is not None:
            proximity, point, distance = _proximity(config.proximity, proximity, point, distance, constants, noise)
    return Measurement(angles, proximity, point, distance, goal_vector)


def rotate_back(rotations: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """``Rᵀ v`` for ``(B, 3, 3)`` rotations and ``(B, 3)`` vectors, elementwise: an arm's result does
    not depend on the batch it is computed in."""
    return (
        vectors[:, 0:1] * rotations[:, 0, :]
        + vectors[:, 1:2] * rotations[:, 1, :]
        + vectors[:, 2:3] * rotations[:, 2, :]
    )


def _proximity(
    sensor: ProximitySensor,
    proximity: np.ndarray,
    point: np.ndarray,
    distance: np.ndarray,
    constants: ArmConstants,
    noise: Noise,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Misses and phantoms of ``(B, N)`` sensors from this step's draws."""
    draws = noise.proximity
    sensor_range = np.broadcast_to(constants.sensor_range, proximity.shape)
    missed = proximity & (draws[..., 0] >= sensor.detection_probability)
    phantom = ~proximity & (draws[..., 1] < sensor.false_positive_rate)
    proximity = (proximity & ~missed) | phantom
    np.copyto(point, 0.0, where=missed[..., None])
    np.copyto(distance, sensor_range, where=missed)
    if phantom.any():  # a few sensors: only theirs are drawn in space
        ghosts = draws[phantom]
        gap = ghosts[:, 2] * sensor_range[phantom]  # axis to the phantom surface (m)
        angle = 2.0 * math.pi * ghosts[:, 3]
        height = ghosts[:, 4] * np.broadcast_to(constants.lengths, phantom.shape)[phantom]
        point[phantom] = np.stack([gap * np.cos(angle), gap * np.sin(angle), height], axis=-1)
        distance[phantom] = gap
    return proximity, point, distance

"""Module and arm descriptions: frozen, validated, SI units (m, kg, rad, s).

A modular arm is an ordered tuple of :class:`ModuleSpec` from the base to the end
effector. Module ``i`` has two revolute joints at its base, rotating about its
local **y first, then x**, and a rigid link of ``length`` along its local z.

The parent→child transform of module ``i`` is ``Trans(0, 0, l_{i-1}) · Ry(θy_i) ·
Rx(θx_i)``; the parent of module 0 is the base frame (``ArmSpec.base_position``,
``ArmSpec.base_orientation``). The end effector sits at ``(0, 0, l_{N-1})`` in the
last module's frame.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np

__all__ = [
    "ArmSpec",
    "ModuleSpec",
    "HARDWARE_MODULE",
    "SIMULATION_MODULE",
    "uniform_arm",
    "replace_module",
    "MIN_LENGTH",
    "MAX_LENGTH",
]

#: Documented range of module link lengths (m) used by random morphologies.
MIN_LENGTH = 0.05
MAX_LENGTH = 0.40


def _check_positive_finite(owner: str, name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{owner}.{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{owner}.{name} must be positive and finite, got {value!r}")
    return value


@dataclass(frozen=True)
class ModuleSpec:
    """One swappable module: two base joints (about y, then x) and a link along z.

    ========================  ======  =============================================
    field                     unit    meaning
    ========================  ======  =============================================
    ``length``                m       link length, joint to the next module's joint
    ``radius``                m       casing radius (capsule around the link axis)
    ``mass``                  kg      module mass, centred on the link
    ``joint_limit``           rad     each joint moves in ``[-limit, +limit]``
    ``max_velocity``          rad/s   actuator speed limit per joint
    ``max_acceleration``      rad/s²  actuator acceleration limit per joint
    ``sensor_range``          m       proximity shell radius around the link axis
    ``max_torque``            N·m     motor torque available to track commands
    ``name``                  —       label shown in reports
    ========================  ======  =============================================
    """

    length: float
    radius: float
    mass: float
    joint_limit: float
    max_velocity: float
    max_acceleration: float
    sensor_range: float
    max_torque: float = 200.0
    name: str = "module"

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "name":
                if not isinstance(self.name, str):
                    raise TypeError(f"ModuleSpec.name must be a str, got {self.name!r}")
                continue
            object.__setattr__(self, f.name, _check_positive_finite("ModuleSpec", f.name, getattr(self, f.name)))
        if self.joint_limit > math.pi:
            raise ValueError(f"ModuleSpec.joint_limit must be at most pi rad (180 deg), got {self.joint_limit!r}")

    def with_changes(self, **changes: object) -> ModuleSpec:
        """A copy with some fields replaced (validated again)."""
        return replace(self, **changes)


#: The paper's hardware module (Table 1): 205 mm, Ø76 mm, 1.05 kg, ±40°, 40°/s, 200°/s², 50 mm shell.
HARDWARE_MODULE = ModuleSpec(
    length=0.205,
    radius=0.038,
    mass=1.05,
    joint_limit=math.radians(40.0),
    max_velocity=math.radians(40.0),
    max_acceleration=math.radians(200.0),
    sensor_range=0.050,
    name="hardware",
)

#: The paper's simulation module (section 4): 100 mm notional link, ±180° actuators,
#: the hardware's rate limits and sensor shell. The radius is thinner than the
#: hardware casing (the paper draws lines); 15 mm keeps a 100 mm link slender.
SIMULATION_MODULE = ModuleSpec(
    length=0.100,
    radius=0.015,
    mass=0.5,
    joint_limit=math.pi,
    max_velocity=math.radians(40.0),
    max_acceleration=math.radians(200.0),
    sensor_range=0.050,
    name="simulation",
)


#: The most modules an arm may have. Far beyond the paper's six and the report's twelve; it bounds what an
#: arm costs (scenario sampling, the chain's messages, the observation with neighbour blocks), so that a
#: mistyped count is a one-line error instead of a machine-filling build.
MAX_MODULES = 40


def _check_count(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"num_modules must be an integer, got {value!r} ({type(value).__name__})")
    if int(value) < 1:
        raise ValueError(f"num_modules must be at least 1, got {value!r}")
    if int(value) > MAX_MODULES:
        raise ValueError(f"num_modules must be at most {MAX_MODULES} (mdc_env.arm.MAX_MODULES), got {value!r}")
    return int(value)


def _as_vector3(name: str, value: object) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"ArmSpec.{name} must have shape (3,), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"ArmSpec.{name} must be finite, got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class ArmSpec:
    """An ordered tuple of modules from the base (index 0) to the end effector.

    ``base_position`` (m) and ``base_orientation`` (xyzw quaternion) place the
    base frame in the world; the default is the world origin with z up.
    """

    modules: tuple[ModuleSpec, ...]
    base_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    _base_rotation: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        modules = self.modules
        if isinstance(modules, ModuleSpec) or not isinstance(modules, Iterable):
            raise TypeError(f"ArmSpec.modules must be a sequence of ModuleSpec, got {modules!r}")
        modules = tuple(modules)
        if len(modules) < 1:
            raise ValueError("ArmSpec.modules must hold at least 1 module, got 0")
        if len(modules) > MAX_MODULES:
            raise ValueError(
                f"ArmSpec.modules must hold at most {MAX_MODULES} modules (MAX_MODULES), got {len(modules)}"
            )
        for k, m in enumerate(modules):
            if not isinstance(m, ModuleSpec):
                raise TypeError(f"ArmSpec.modules[{k}] must be a ModuleSpec, got {m!r}")
        object.__setattr__(self, "modules", modules)
        object.__setattr__(self, "base_position", _as_vector3("base_position", self.base_position))
        quat = np.asarray(self.base_orientation, dtype=float)
        if quat.shape != (4,) or not np.all(np.isfinite(quat)) or abs(np.linalg.norm(quat) - 1.0) > 1e-6:
            raise ValueError(
                f"ArmSpec.base_orientation must be a unit xyzw quaternion of shape (4,), got {self.base_orientation!r}"
            )
        object.__setattr__(self, "base_orientation", tuple(float(q) for q in quat))
        object.__setattr__(self, "_base_rotation", _quat_to_matrix(quat))

    @property
    def num_modules(self) -> int:
        return len(self.modules)

    @property
    def lengths(self) -> np.ndarray:
        """Link lengths (m), base to end effector."""
        return np.array([m.length for m in self.modules])

    @property
    def reach(self) -> float:
        """Sum of link lengths (m): the farthest the end effector gets from the base."""
        return float(self.lengths.sum())

    @property
    def base_rotation(self) -> np.ndarray:
        """Base frame rotation matrix (3×3), a read-only copy."""
        return self._base_rotation.copy()

    def holding_torques(self, gravity: float = 9.81) -> np.ndarray:
        """``(N,)`` torque (N·m) each module's joints need to hold the arm stretched horizontally.

        Gravity on every module from this one to the end effector, each mass at its link's
        centre: the static worst case over poses (motion needs more).
        """
        lengths = self.lengths
        masses = self.column("mass")
        need = np.empty(self.num_modules)
        for i in range(self.num_modules):
            lever = np.cumsum(lengths[i:]) - lengths[i:] / 2  # joint i to the centre of each later link
            need[i] = gravity * float(np.sum(masses[i:] * lever))
        return need

    def column(self, name: str) -> np.ndarray:
        """One field of every module as an array, e.g. ``arm.column("max_velocity")``."""
        return np.array([getattr(m, name) for m in self.modules], dtype=float)


def _quat_to_matrix(q: Sequence[float]) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def uniform_arm(num_modules: int, module: ModuleSpec = SIMULATION_MODULE, **arm_kwargs: object) -> ArmSpec:
    """An arm of ``num_modules`` identical modules."""
    n = _check_count(num_modules)
    if not isinstance(module, ModuleSpec):
        raise TypeError(f"module must be a ModuleSpec, got {module!r}")
    return ArmSpec(modules=(module,) * n, **arm_kwargs)


def replace_module(arm: ArmSpec, index: int, module: ModuleSpec) -> ArmSpec:
    """The same arm with module ``index`` (0 = base, negative counts from the end effector) swapped."""
    if isinstance(index, bool) or not isinstance(index, numbers.Integral):
        raise TypeError(f"index must be an integer, got {index!r}")
    n = arm.num_modules
    if not -n <= index < n:
        raise ValueError(f"index must be in [-{n}, {n - 1}] for an arm of {n} modules, got {index}")
    modules = list(arm.modules)
    modules[index] = module
    return replace(arm, modules=tuple(modules))

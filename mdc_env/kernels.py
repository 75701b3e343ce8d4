"""The compiled kernels (``mdc_env/_kernels.c``) or their numpy references: the one place that chooses.

``pip install .`` (or ``-e .``) compiles them where a C compiler works and installs without them
elsewhere (``setup.py``); :data:`compiled` is then ``None``. Each computation that has a kernel is
one function, declared by the module that owns it with :func:`choose` (or, in loops, :func:`pick`):
its compiled version runs while the kernel is loaded, its numpy reference otherwise (same results to
rounding, ``tests/test_kernels.py``, at a few times the cost per step). The choice is made at every
call from :data:`compiled`, so setting it to ``None`` runs the references.

The argument layouts the kernels take (:func:`geometry_constants`, :func:`geometry_outputs`,
:func:`sense_constants`, :func:`reward_constants`, :func:`observation_inputs`) are here too, for the
callers that lay them out once and reuse them (:mod:`mdc_env.workspace`).
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable, Mapping
from types import ModuleType
from typing import Any, TypeVar

compiled: ModuleType | None
try:
    from mdc_env import _kernels as compiled
except ImportError:  # installed without a working C compiler, or a source tree that was never built
    compiled = None
    warnings.warn(
        "mdc_env's compiled kernels are not built (reinstall where a C compiler works, or run `pip install -e .` "
        "in the source tree); using the numpy reference implementation, which is slower",
        RuntimeWarning,
        stacklevel=2,
    )

__all__ = [
    "REWARD_TERMS",
    "SATURATION_TOLERANCE",
    "available",
    "choose",
    "compiled",
    "geometry_constants",
    "geometry_outputs",
    "observation_inputs",
    "pick",
    "reward_constants",
    "sense_constants",
]

#: Tolerance (rad) under which a joint counts as sitting at its range limit (the ``sense`` kernel's).
SATURATION_TOLERANCE = 1e-6
#: The reward terms in the column order of the ``reward`` kernel.
REWARD_TERMS = ("progress", "success", "collision", "action")

F = TypeVar("F", bound=Callable[..., Any])


def available(kernel: str) -> bool:
    """Whether the compiled ``kernel`` is loaded (an older build may lack a newer kernel)."""
    return getattr(compiled, kernel, None) is not None


def choose(kernel: str, compiled_version: F, numpy_version: Callable[..., Any]) -> F:
    """One computation with a compiled kernel: a function (or method) calling ``compiled_version``
    while ``kernel`` is loaded, else ``numpy_version``, with the same arguments.

    ``compiled_version`` calls ``compiled.<kernel>`` itself (it runs only while it is there) and gives
    the result its name and docstring; ``numpy_version`` is the reference it is tested against.
    """

    @functools.wraps(compiled_version)
    def either(*args: Any, **kwargs: Any) -> Any:
        if getattr(compiled, kernel, None) is None:
            return numpy_version(*args, **kwargs)
        return compiled_version(*args, **kwargs)

    return either  # type: ignore[return-value]


def pick(kernel: str, numpy_version: F) -> F:
    """The compiled ``kernel`` itself while it is loaded, else ``numpy_version`` (same signature): for
    loops that call it many times per step, chosen once per step."""
    function = getattr(compiled, kernel, None)
    return numpy_version if function is None else function


# -- argument layouts ------------------------------------------------------------------------------
def geometry_constants(constants: Any, obstacles: Any) -> tuple:
    """The ``geometry``/``read`` kernels' arguments after the angles: the arm's and obstacles' constants."""
    return (
        constants.lengths,
        constants.base_rotation,
        constants.base_position,
        obstacles.starts,
        obstacles.directions,
        obstacles.radii,
        obstacles.valid,
    )


def geometry_outputs(pose: Any) -> tuple:
    """The arrays the kernels write a :class:`mdc_env.core.Geometry` into, in their order."""
    return (
        pose.rotations,
        pose.origins,
        pose.end_effector,
        pose.axis_distance,
        pose.axis_parameter,
        pose.core_parameter,
    )


def sense_constants(constants: Any) -> tuple:
    """The ``sense``/``read`` kernels' arm constants: link radii, sensor ranges, joint limits, saturation tolerance."""
    return (constants.radii, constants.sensor_range, constants.joint_limit, SATURATION_TOLERANCE)


def reward_constants(weights: Mapping[str, float], success_tolerance: float) -> tuple[float, ...]:
    """The ``reward`` kernel's scalar arguments: the weights in its term order, the tolerance (m)."""
    return (*(float(weights[name]) for name in REWARD_TERMS), float(success_tolerance))


def observation_inputs(readings: Any, goal: Any, healthy: Any) -> tuple:
    """The ``observations`` kernel's first ten arguments, in its order."""
    r = readings
    return (
        r.rotations,
        r.origins,
        r.end_effector,
        goal,
        r.angles,
        r.velocities,
        r.proximity,
        r.obstacle_point,
        r.obstacle_distance,
        healthy,
    )

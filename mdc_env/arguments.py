"""Module conveniences in env keyword arguments, shared by ``mdc-eval`` and ``mdc-train``.

:class:`~mdc_env.env.ModularArmEnv` (and the batched kinematic env) take the arm as
``modules=(ModuleSpec, …)``. Command lines and YAML files want shorter forms:

| key | meaning |
|---|---|
| any :class:`~mdc_env.arm.ModuleSpec` field (``sensor_range=0.1``) | that field of every module |
| ``lengths=[0.1, 0.3, …]`` | one link length per module (m); the module count follows |

:func:`env_arguments` turns them into ``modules``; every other key passes through for the env
to check.

    env_arguments("random_reach", {"sensor_range": 0.1, "max_cycles": 50})
    # {"max_cycles": 50, "modules": (ModuleSpec(..., sensor_range=0.1), ...)}
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from mdc_env.arm import ModuleSpec
from mdc_env.scenarios import make_scenario

__all__ = ["MODULE_FIELDS", "env_arguments"]

#: ModuleSpec fields an env-kwargs entry may set for every module (``sensor_range=0.1``).
MODULE_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(ModuleSpec) if f.name != "name")


def env_arguments(scenario: str, kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``ModularArmEnv`` keyword arguments with the module conveniences turned into ``modules``.

    ``<ModuleSpec field>=value`` changes that field of every module and ``lengths=[…]`` sets
    one link length per module (its length is the module count), starting from the
    scenario's own modules (so ``paper_long_third_link`` keeps its long link unless told), or
    from copies of its first module when ``num_modules`` changes the count, as the env does.
    Everything else passes through for the env to check. Raises ``ValueError``/``TypeError``
    naming the field.
    """
    changes = {key: kwargs[key] for key in MODULE_FIELDS if key in kwargs}
    passed = {key: value for key, value in kwargs.items() if key not in MODULE_FIELDS and key != "lengths"}
    if not changes and "lengths" not in kwargs:
        return passed
    named = next(iter(changes), "lengths")
    for key in ("module", "modules"):
        if key in passed:
            raise ValueError(f"{key} cannot be combined with {named}")
    if "length" in changes and "lengths" in kwargs:
        raise ValueError("give either length (every module) or lengths (one per module), not both")
    modules = make_scenario(scenario).arm.modules
    count = _module_count(passed.pop("num_modules", None), kwargs.get("lengths"))
    if count is not None and count != len(modules):
        modules = (modules[0],) * count
    modules = tuple(m.with_changes(**changes) for m in modules)
    if "lengths" in kwargs:
        modules = tuple(m.with_changes(length=length) for m, length in zip(modules, kwargs["lengths"], strict=True))
    passed["modules"] = modules
    return passed


def _module_count(num_modules: Any, lengths: Any) -> int | None:
    """The module count asked for by ``num_modules`` and/or ``lengths`` (``None``: the scenario's)."""
    if num_modules is not None and (
        isinstance(num_modules, bool) or not isinstance(num_modules, numbers.Integral) or num_modules < 1
    ):
        raise ValueError(f"num_modules must be a positive integer, got {num_modules!r}")
    if lengths is None:
        return num_modules
    if not isinstance(lengths, (list, tuple)) or not lengths:
        raise ValueError(f"lengths must be a non-empty list of link lengths in metres, got {lengths!r}")
    if num_modules is not None and num_modules != len(lengths):
        raise ValueError(f"lengths has {len(lengths)} entries but num_modules is {num_modules}")
    return len(lengths)

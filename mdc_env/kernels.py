"""The compiled kernels (``mdc_env/_kernels.c``), or ``None`` where the extension was not built.

``pip install .`` (or ``-e .``) compiles them where a C compiler works and installs without them
elsewhere (``setup.py``). Without them, :mod:`mdc_env.core` and :mod:`mdc_env.actuators` use
their numpy references, which give the same results to rounding (``tests/test_kernels.py``) at a few times the cost per step.
"""

from __future__ import annotations

import warnings
from types import ModuleType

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

__all__ = ["compiled"]

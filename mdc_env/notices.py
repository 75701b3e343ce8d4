"""Warnings to the user of the env and its controllers.

Plain ``UserWarning`` text, not ``gymnasium.logger.warn``'s: that colours the message with terminal escape
codes, which pytest's warnings summary, log files and notebooks show raw.
"""

from __future__ import annotations

import warnings


def warn(message: str, stacklevel: int = 2) -> None:
    """Warn with ``message``; ``stacklevel`` 2 names the line that called the caller (the user's, usually)."""
    warnings.warn(message, UserWarning, stacklevel=stacklevel + 1)

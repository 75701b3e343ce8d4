"""Shared timing helper: cases measured interleaved, so machine load hits every case alike."""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable, Mapping


def interleaved(cases: Mapping[str, Callable[[], float]], rounds: int = 7) -> dict[str, float]:
    """Every case's figure, the median over ``rounds`` interleaved rounds.

    Each case is a callable that does one block of work, times what it wants timed
    (setup such as a reset can stay outside) and returns seconds per unit of work.
    Round ``r`` runs every case once, in turn, so a load change during the run affects
    all cases alike and their ratios stay meaningful. One untimed warm-up round first.
    """
    return {name: statistics.median(values) for name, values in interleaved_samples(cases, rounds).items()}


def interleaved_samples(cases: Mapping[str, Callable[[], float]], rounds: int = 7) -> dict[str, list[float]]:
    """Every case's figure in each of ``rounds`` interleaved rounds (see :func:`interleaved`)."""
    samples: dict[str, list[float]] = {name: [] for name in cases}
    for case in cases.values():
        case()
    for _ in range(rounds):
        for name, case in cases.items():
            samples[name].append(case())
    return samples


def round_ratios(samples: Mapping[str, list[float]], numerator: str, denominator: str) -> list[float]:
    """Per-round ratios of two cases: each round's pair ran back to back, so load drifts cancel."""
    return [a / b for a, b in zip(samples[numerator], samples[denominator], strict=True)]


def per_unit(work: Callable[[], int]) -> float:
    """Seconds per unit of ``work()``, which returns the number of units it did."""
    start = time.perf_counter()
    units = work()
    return (time.perf_counter() - start) / units


def linear_fit(xs: list[float], ys: list[float]) -> tuple[float, float, float]:
    """Least-squares ``y = slope · x + intercept``; returns ``(slope, intercept, r²)``."""
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    sxy = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True))
    slope = sxy / sxx
    intercept = my - slope * mx
    ss_res = sum((y - slope * x - intercept) ** 2 for x, y in zip(xs, ys, strict=True))
    ss_tot = sum((y - my) ** 2 for y in ys)
    return slope, intercept, 1.0 - ss_res / ss_tot if ss_tot > 0 else 1.0


def print_machine() -> None:
    """One line about the machine and its load, printed above every benchmark's table."""
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(
        f"# {platform.python_implementation()} {platform.python_version()}, {os.cpu_count()} CPUs, load average {load}"
    )

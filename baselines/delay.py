"""Delay-aware module law: MDC (and the chain avoider) on information that is late by the chain's latency.

Why MDC breaks on the real chain (``comms=``, :mod:`mdc_env.comms`). Module ``i``, ``h`` hops from the
end effector, computes ^iP_a and ^iP_d from messages that are ``h · L`` control steps old (``L`` the
per-hop latency): its observation's ``goal_age``. Every module closes the *whole* rotational goal it
sees, at a gain ``k_h = 1/τ_h`` (τ ×1.2 per hop towards the base), so the error ``e`` of the arm closes
roughly as ``ė(t) = −Σ_h k_h · e(t − d_h)`` with ``d_h = h · L · Δt``. Such a loop stays stable while
``Σ_h k_h · d_h`` is below about 1; MDC's six modules at one 0.1 s step per hop have ``Σ k_h d_h = 3.2``,
and its arm swings hundreds of millimetres round the goal (``docs/baselines.md``).

What a module can do about it, with what it has (its own observation, its own joint history):

* **Age-scaled damping** (on by default). How far its goal may have moved since its information was
  measured is the age times how fast that information changes: the *drift* ``age · ω`` (rad), with
  ``ω`` the rate at which the module's rotational goal changed between its last two fresh messages or
  (a module that has just started moving sees no change yet) its own joint speed, whichever is larger.
  The module scales its goal rate by ``1 / (1 + damping · age · ω)``: full MDC speed while what it
  knows is still, slower the further it may have drifted (with ``damping`` = 25 /rad, to half speed at
  a drift of 0.04 rad, 2.3°). While the arm moves fast every module's gain ``k_h`` falls, and with it
  the loop gain ``Σ_h k_h · d_h``; once the arm is nearly still MDC's own gains come back, where its
  approach is slowest anyway.
* **Own-motion prediction** (off by default: measured to cost success, ``docs/baselines.md``). The
  stale ^iP_d is the goal in this module's frame *as the frame was when the camera measured it*; the
  module has turned since, by an amount it knows from its own history:
  ``^iP_d ← R(θ_now)ᵀ · R(θ_then) · ^iP_d`` (``R = Ry·Rx``, the module's rotation). ^iP_a needs no such
  correction: the end effector is carried by the module.

With information of age 0 (comms off, zero latency, the end-effector module always) neither applies
and the module acts exactly as MDC (bitwise: ``tests/test_delay_aware.py``).

The state (joint history, the last two message stamps and goals) is per module, kept by
:class:`ModuleDelayState`; the history is bounded by :data:`MAX_HISTORY_STEPS`. Beyond it the oldest
angles stand in, which is exact for the still start pose the links begin with.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from mdc_baselines.chain import ChainConfig
from mdc_env.core import OBS
from mdc_env.kinematics import module_rotation

__all__ = ["MAX_HISTORY_STEPS", "DelayAwareConfig", "ModuleDelayState", "slowed_chain"]

#: Own joint angles a module keeps (control steps): a latency longer than this sees the oldest kept.
MAX_HISTORY_STEPS = 4096


@dataclass(frozen=True)
class DelayAwareConfig:
    """Parameters of the delay-aware law (module docstring); every module uses the same.

    ``predict_own_motion``: rotate the stale ^iP_d by the module's own motion since it was measured;
    ``damping`` (1/rad, ≥ 0): gain of the age-scaled damping on the drift ``age · ω`` (0 = off);
    ``own_speed_weight`` (≥ 0): weight of the module's own joint speed as a measure of how fast the
    chain moves (0 = the messages' rate of change only). The defaults were tuned on ``random_reach`` seeds 7000-7039 (``python -m benchmarks.delay_aware
    --candidates``), not on the sweep's held-out seeds.
    """

    predict_own_motion: bool = False
    damping: float = 25.0
    own_speed_weight: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.predict_own_motion, (bool, np.bool_)):
            raise TypeError(f"DelayAwareConfig.predict_own_motion must be a bool, got {self.predict_own_motion!r}")
        for name in ("damping", "own_speed_weight"):
            value = getattr(self, name)
            valid = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if not valid or value < 0:
                raise ValueError(f"DelayAwareConfig.{name} must be a finite number >= 0, got {value!r}")


class ModuleDelayState:
    """One module's memory for the delay-aware law: its own joint angles, one entry per control step (kept
    for the own-motion prediction only), and its last two fresh rotational goals with the step their
    information was measured at."""

    def __init__(self, config: DelayAwareConfig) -> None:
        self.config = config
        self._angles: deque[np.ndarray] = deque(maxlen=MAX_HISTORY_STEPS)
        self._goals: list[tuple[int, np.ndarray]] = []
        self._step = -1

    def correct(
        self,
        obs: np.ndarray,
        goal_age_s: float,
        control_dt: float,
        rotational_goal: Callable[[np.ndarray, np.ndarray], np.ndarray],
    ) -> tuple[np.ndarray, float]:
        """This step's observation with ^iP_d predicted for the module's own motion, and the goal-rate
        scale. ``rotational_goal(p_a, p_d)`` is the law's joint goal (rad); call once per control step.

        With ``goal_age_s`` 0 the observation is returned as it is with a scale of 1.0.
        """
        self._step += 1
        cfg = self.config
        angles = obs[OBS["joint_angles"]]
        if cfg.predict_own_motion:  # only the prediction reads the history
            self._angles.append(np.array(angles, dtype=float))
        lag = int(round(goal_age_s / control_dt))
        if lag <= 0:
            self._goals.clear()  # fresh information: nothing to predict, no stale rate to keep
            return obs, 1.0
        if cfg.predict_own_motion:
            then = self._angles[max(0, len(self._angles) - 1 - lag)]
            turn = module_rotation(np.asarray(angles, dtype=float)).T @ module_rotation(then)
            obs = obs.copy()
            obs[OBS["goal_position"]] = turn @ obs[OBS["goal_position"]]
        if cfg.damping == 0.0:
            return obs, 1.0
        goal = np.asarray(rotational_goal(obs[OBS["ee_position"]], obs[OBS["goal_position"]]), dtype=float)
        speed = cfg.own_speed_weight * float(np.linalg.norm(obs[OBS["joint_velocities"]]))
        speed = max(speed, self._message_rate(self._step - lag, goal, control_dt))
        return obs, 1.0 / (1.0 + cfg.damping * goal_age_s * speed)

    def _message_rate(self, stamp: int, goal: np.ndarray, control_dt: float) -> float:
        """How fast (rad/s) the rotational goal changed between the last two messages measured at
        different steps (a repeated or lost message brings nothing new); 0 until there are two."""
        if not self._goals or self._goals[-1][0] != stamp:
            self._goals.append((stamp, goal))
            del self._goals[:-2]
        if len(self._goals) < 2:
            return 0.0
        (first, old), (last, new) = self._goals
        return float(np.linalg.norm(new - old)) / ((last - first) * control_dt)


def slowed_chain(chain: ChainConfig, rate_scale: float) -> ChainConfig:
    """The chain avoider's parameters for a module whose goal-rate scale is ``rate_scale``
    (:meth:`ModuleDelayState.correct`): its speed caps (``cruise_speed``, ``link_speed``) scaled by it.

    Why the caps and not the goal rates: the chain avoider's goal rates are far above its caps (τ_EE is
    one control period over ``step_gain``), so scaling the rates would leave a saturated, delayed loop as
    it is (measured: more contacts, ``docs/baselines.md``). A scale of 1 returns ``chain`` itself.
    """
    if rate_scale == 1.0:
        return chain
    return replace(chain, cruise_speed=chain.cruise_speed * rate_scale, link_speed=chain.link_speed * rate_scale)

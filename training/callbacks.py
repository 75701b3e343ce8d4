"""Training callbacks: a tqdm progress bar, a periodic evaluation that runs MDC on the same seeds, and
the mean of the episode statistics the VecEnvs add beyond SB3's return, length and time."""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

from mdc_training.evaluation import (
    EpisodeResult,
    Summary,
    append_eval_row,
    best_model_score,
    eval_line,
    eval_row_score,
    mdc_actor,
    summarize,
    training_postfix,
)

__all__ = ["ComparisonEvalCallback", "RewardTermsCallback", "TqdmProgressCallback"]


class TqdmProgressCallback(BaseCallback):
    """A progress bar over timesteps (module-samples for the shared env) using tqdm.

    SB3's own ``progress_bar=True`` needs ``rich``, which is not a dependency. The postfix shows the
    training episodes' rolling mean return and success rate (``train_*``: not the evaluation's).
    ``total_timesteps`` is where training stops (whole rollouts: :func:`mdc_training.train.training_end`),
    so the bar's total is right from the start.
    """

    def __init__(self, total_timesteps: int, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.total_timesteps = int(total_timesteps)
        self.bar: tqdm | None = None
        self._last_postfix = 0.0

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total_timesteps, initial=self.model.num_timesteps, unit="step", dynamic_ncols=True)

    def _on_step(self) -> bool:
        assert self.bar is not None
        # Only a curriculum stage with another rollout size can still carry training past the total.
        self.bar.total = max(self.bar.total, self.model.num_timesteps)
        self.bar.update(self.model.num_timesteps - self.bar.n)
        now = time.monotonic()
        if now - self._last_postfix > 2.0 and self.model.ep_info_buffer:
            self._last_postfix = now
            success = np.mean(self.model.ep_success_buffer) if self.model.ep_success_buffer else None
            postfix = training_postfix(float(np.mean([e["r"] for e in self.model.ep_info_buffer])), success)
            self.bar.set_postfix(postfix, refresh=False)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


class TimeEstimateCallback(BaseCallback):
    """Says once, after the first rollout and update, how long the rest of the run will take.

    For runs without the progress bar (whose ETA says the same): the first iteration's wall time
    times the iterations left, printed when that is at least ``min_seconds``. Periodic evaluations
    come on top and are not in the estimate.
    """

    def __init__(self, total_timesteps: int, min_seconds: float = 60.0, verbose: int = 0) -> None:
        super().__init__(verbose)
        self.total_timesteps = int(total_timesteps)
        self.min_seconds = float(min_seconds)
        self._started: tuple[float, int] | None = None
        self.estimate_s: float | None = None

    def _on_rollout_start(self) -> None:
        now, done = time.perf_counter(), self.model.num_timesteps
        if self._started is None:
            self._started = (now, done)
        elif self.estimate_s is None and done > self._started[1]:
            seconds, samples = now - self._started[0], done - self._started[1]
            left = max(self.total_timesteps - done, 0)
            self.estimate_s = seconds * left / samples
            if self.estimate_s >= self.min_seconds:
                print(
                    f"mdc-train: {samples} timesteps (one rollout and update) took {seconds:.1f} s: "
                    f"≈ {self.estimate_s / 60:.0f} min for the {left} left, plus evaluations",
                    flush=True,
                )

    def _on_step(self) -> bool:
        return True


class RewardTermsCallback(BaseCallback):
    """At every rollout end, log ``rollout/ep_<key>_mean`` for each extra numeric key of the episode infos.

    SB3 keeps each finished episode's ``info["episode"]`` dict in ``model.ep_info_buffer``
    and logs only ``r`` and ``l`` (``rollout/ep_rew_mean``, ``rollout/ep_len_mean``). The
    VecEnvs of this project add the episode sum of each reward term (``r_<term>``, e.g.
    ``r_progress``) and ``contact_events`` / ``contact_time`` (s); this logs their means over
    the buffer (the episodes that carry the key), in SB3's ``rollout/`` group. Nothing is
    logged when the dicts hold only ``r``, ``l``, ``t``.
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        for key, value in _episode_info_means(self.model.ep_info_buffer or ()).items():
            self.logger.record(f"rollout/ep_{key}_mean", value)


#: The keys of SB3's own ``Monitor`` episode dicts: return, length, wall time.
_SB3_EPISODE_KEYS = frozenset({"r", "l", "t"})


def _episode_info_means(episodes: Sequence[Mapping[str, Any]] | Any) -> dict[str, float]:
    """Mean of each numeric key beyond ``r``/``l``/``t`` over the episode dicts that hold it (first-seen order)."""
    values: dict[str, list[float]] = {}
    for episode in episodes:
        for key, value in episode.items():
            if key not in _SB3_EPISODE_KEYS and _is_number(value):
                values.setdefault(key, []).append(float(value))
    return {key: float(np.mean(v)) for key, v in values.items()}


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


Evaluator = Callable[[Any, Sequence[int]], list[EpisodeResult]]


class ComparisonEvalCallback(BaseCallback):
    """Every ``eval_freq`` timesteps, evaluate the model on fixed seeds and log it next to MDC.

    MDC is deterministic, so its results on the seeds are computed once (first
    evaluation) and logged again at every evaluation, which puts both curves on the
    same TensorBoard chart: ``eval/success_rate`` vs ``eval/mdc_success_rate``,
    ``eval/median_time_to_goal`` vs ``eval/mdc_median_time_to_goal`` (s, over
    successful episodes), ``eval/mean_final_distance`` (m), ``eval/mean_collisions``,
    the contact metrics (``eval/success_without_contact``, ``eval/contact_episode_share``,
    ``eval/mean_contact_events``, ``eval/mean_contact_time_s``) and each reward term's mean
    return (``eval/return_<term>``): every key of :meth:`Summary.as_dict`.
    Rows are appended to ``<run_dir>/eval.csv``; the best model is saved to
    ``<run_dir>/best_model.zip``: highest success rate without contact, then highest
    success rate, then shortest median time (without obstacles the first two are equal,
    so this is success rate, then time).

    Args:
        evaluate_model: ``(model, seeds) → results`` for the learned policy.
        evaluate_mdc: ``seeds → results`` for MDC, or None to skip it (e.g. baselines absent).
        seeds: evaluation reset seeds (``mdc-eval`` convention: ``seed + k``).
        eval_freq: timesteps between evaluations.
        run_dir: where ``eval.csv`` and ``best_model.zip`` go (None: no files).
    """

    def __init__(
        self,
        evaluate_model: Evaluator,
        evaluate_mdc: Callable[[Sequence[int]], list[EpisodeResult]] | None,
        seeds: Sequence[int],
        eval_freq: int,
        run_dir: Path | None = None,
        verbose: int = 1,
    ) -> None:
        super().__init__(verbose)
        self.evaluate_model = evaluate_model
        self.evaluate_mdc = evaluate_mdc
        self.seeds = [int(s) for s in seeds]
        self.eval_freq = int(eval_freq)
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self.mdc_summary: Summary | None = None
        self.history: list[dict[str, float]] = []
        self._last_eval = -math.inf
        self._best: tuple[float, float, float] = (-math.inf, -math.inf, -math.inf)

    def _init_callback(self) -> None:
        # On --resume, continue counting from the loaded model's timesteps.
        self._last_eval = self.model.num_timesteps
        if self.run_dir is not None and (self.run_dir / "eval.csv").exists():
            with open(self.run_dir / "eval.csv", newline="") as f:
                rows = list(csv.DictReader(f))
            for row in rows:
                self._best = max(self._best, eval_row_score(row))

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.num_timesteps - self._last_eval >= self.eval_freq:
            self._last_eval = self.num_timesteps
            self.evaluate_now()
        return True

    def mdc(self) -> Summary | None:
        """MDC's summary on the evaluation seeds, computed on first use."""
        if self.mdc_summary is None and self.evaluate_mdc is not None:
            self.mdc_summary = summarize(self.evaluate_mdc(self.seeds))
        return self.mdc_summary

    def evaluate_now(self) -> dict[str, float]:
        """Evaluate, log, append to ``eval.csv``, keep the best model; return the logged row."""
        started = time.perf_counter()
        learned = summarize(self.evaluate_model(self.model, self.seeds))
        row: dict[str, float] = {"timesteps": float(self.num_timesteps), **learned.as_dict()}
        mdc = self.mdc()
        if mdc is not None:
            row.update({f"mdc_{k}": v for k, v in mdc.as_dict().items() if k != "episodes"})
        row["eval_seconds"] = time.perf_counter() - started
        for key, value in row.items():
            if key != "timesteps":
                self.logger.record(f"eval/{key}", value)
        self.logger.dump(self.num_timesteps)
        self.history.append(row)
        self._write(row, learned)
        if self.verbose:
            tqdm.write(eval_line(self.num_timesteps, learned, mdc))
        return row

    def _write(self, row: dict[str, float], learned: Summary) -> None:
        if self.run_dir is None:
            return
        append_eval_row(self.run_dir / "eval.csv", row)
        score = best_model_score(learned)
        if score > self._best:
            self._best = score
            self.model.save(self.run_dir / "best_model.zip")


def mdc_evaluator(make_env: Callable[[], Any], **mdc_kwargs: Any) -> Callable[[Sequence[int]], list[EpisodeResult]]:
    """MDC on seeds in a fresh env from ``make_env`` (a parallel env), or raise ImportError if baselines is absent."""
    from mdc_training.evaluation import run_module_episodes

    actor = mdc_actor(**mdc_kwargs)

    def evaluate(seeds: Sequence[int]) -> list[EpisodeResult]:
        env = make_env()
        try:
            return run_module_episodes(env, actor, seeds, dict_actor=True)
        finally:
            env.close()

    return evaluate

"""Training callbacks: a tqdm progress bar and a periodic evaluation that runs MDC on the same seeds."""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm

from training.evaluation import EpisodeResult, Summary, mdc_actor, summarize

__all__ = ["ComparisonEvalCallback", "TqdmProgressCallback"]


class TqdmProgressCallback(BaseCallback):
    """A progress bar over timesteps (module-samples for the shared env) using tqdm.

    SB3's own ``progress_bar=True`` needs ``rich``, which is not a dependency.
    The postfix shows the rolling mean episode return and success rate.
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
        # The last rollout may overshoot the requested total by up to one vector step per slot.
        self.bar.total = max(self.bar.total, self.model.num_timesteps)
        self.bar.update(self.model.num_timesteps - self.bar.n)
        now = time.monotonic()
        if now - self._last_postfix > 2.0 and self.model.ep_info_buffer:
            self._last_postfix = now
            postfix = {"ep_rew": f"{np.mean([e['r'] for e in self.model.ep_info_buffer]):.2f}"}
            if self.model.ep_success_buffer:
                postfix["success"] = f"{np.mean(self.model.ep_success_buffer):.2f}"
            self.bar.set_postfix(postfix, refresh=False)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


Evaluator = Callable[[Any, Sequence[int]], list[EpisodeResult]]


class ComparisonEvalCallback(BaseCallback):
    """Every ``eval_freq`` timesteps, evaluate the model on fixed seeds and log it next to MDC.

    MDC is deterministic, so its results on the seeds are computed once (first
    evaluation) and logged again at every evaluation, which puts both curves on the
    same TensorBoard chart: ``eval/success_rate`` vs ``eval/mdc_success_rate``,
    ``eval/median_time_to_goal`` vs ``eval/mdc_median_time_to_goal`` (s, over
    successful episodes), ``eval/mean_final_distance`` (m), ``eval/mean_collisions``.
    Rows are appended to ``<run_dir>/eval.csv``; the best model (highest success rate,
    then shortest median time) is saved to ``<run_dir>/best_model.zip``.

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
        self._best: tuple[float, float] = (-math.inf, -math.inf)

    def _init_callback(self) -> None:
        # On --resume, continue counting from the loaded model's timesteps.
        self._last_eval = self.model.num_timesteps
        if self.run_dir is not None and (self.run_dir / "eval.csv").exists():
            with open(self.run_dir / "eval.csv", newline="") as f:
                rows = list(csv.DictReader(f))
            for row in rows:
                score = (float(row["success_rate"]), -_nan_to_inf(float(row["median_time_to_goal"])))
                self._best = max(self._best, score)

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
            line = f"eval @ {self.num_timesteps}: success {learned.success_rate:.2f}"
            line += f", median time {learned.median_time_to_goal:.2f} s"
            if mdc is not None:
                line += f" | MDC {mdc.success_rate:.2f}, {mdc.median_time_to_goal:.2f} s"
            tqdm.write(line)
        return row

    def _write(self, row: dict[str, float], learned: Summary) -> None:
        if self.run_dir is None:
            return
        path = self.run_dir / "eval.csv"
        new = not path.exists()
        fields = list(row)
        if not new:  # a resumed run keeps the file's columns
            with open(path, newline="") as f:
                fields = next(csv.reader(f), fields)
        with open(path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow(row)
        score = (learned.success_rate, -_nan_to_inf(learned.median_time_to_goal))
        if score > self._best:
            self._best = score
            self.model.save(self.run_dir / "best_model.zip")


def _nan_to_inf(value: float) -> float:
    return math.inf if math.isnan(value) else value


def mdc_evaluator(make_env: Callable[[], Any], **mdc_kwargs: Any) -> Callable[[Sequence[int]], list[EpisodeResult]]:
    """MDC on seeds in a fresh env from ``make_env`` (a parallel env), or raise ImportError if baselines is absent."""
    from training.evaluation import run_module_episodes

    actor = mdc_actor(**mdc_kwargs)

    def evaluate(seeds: Sequence[int]) -> list[EpisodeResult]:
        env = make_env()
        try:
            return run_module_episodes(env, actor, seeds, dict_actor=True)
        finally:
            env.close()

    return evaluate

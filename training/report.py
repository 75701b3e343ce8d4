"""The learned-vs-MDC comparison report: one command writes ``report.md``, ``report.json`` and the training curves.

    python -m training.report --out docs/comparison

Every row runs through ``baselines.evaluate.run_episode`` (what ``mdc-eval`` runs) and is
summarized by ``baselines.evaluate.aggregate`` and ``training.compare.paired_summary``, so
the numbers mean what they mean everywhere else. Episode ``k`` of a family uses reset seed
``seed + k`` for every controller: all controllers face the same episodes. Families:

* ``random_reach`` on held-out seeds from 2 000 000 (training evaluates on 1 000 000+);
* the four paper scenarios (deterministic start and goal: only the random policy varies by seed);
* ``blocking_bars``;
* link failure at random times: ``random_reach`` episodes in which one module, drawn per seed,
  fails at a time drawn uniformly in 0–5 s (``reset(options={"failures": …})``, see
  :class:`RandomFailureEnv`);
* zero-shot morphology: ``random_reach`` with 4, 8 and 12 modules, and with every module's
  length drawn in [0.07, 0.13] m per episode (the env is rebuilt for each episode's arm).

The training curves come from the ``*_eval.csv`` copies of the runs' ``eval.csv`` kept in
``models/`` (``runs/`` is not committed).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from baselines.evaluate import EpisodeResult, aggregate, make_policy, run_episode
from mdc_env.arm import SIMULATION_MODULE
from mdc_env.env import ModularArmEnv
from training.compare import paired_summary

__all__ = [
    "FAILURE_WINDOW_S",
    "Family",
    "LENGTH_RANGE_M",
    "RandomFailureEnv",
    "build_report",
    "default_families",
    "main",
    "plot_training_curves",
    "random_failure",
    "random_lengths",
    "run_family",
]

#: Held-out seeds: training's periodic evaluation uses 1 000 000 + k, the report 2 000 000 + k.
HELD_OUT_SEED = 2_000_000
#: A random module fails at a time drawn uniformly in this window (s).
FAILURE_WINDOW_S = (0.0, 5.0)
#: Randomized morphology: each module's length drawn uniformly in this range (m), per episode.
LENGTH_RANGE_M = (0.07, 0.13)
#: Salts so the failure and length draws are streams of their own, independent of the episode sampler's.
_FAILURE_STREAM = 0xFA11
_LENGTH_STREAM = 0x1E46

DEFAULT_MODELS = ("models/ppo_shared_random_reach.zip", "models/ppo_shared_mixed_4_12.zip")
BASELINES = ("mdc", "dls", "random")


# -- perturbed episodes ------------------------------------------------------------------------------
def random_failure(seed: int, num_modules: int) -> list[tuple[int, float]]:
    """The ``[(module_index, time_s)]`` failure of episode ``seed``: one module, a time in :data:`FAILURE_WINDOW_S`."""
    rng = np.random.default_rng([_FAILURE_STREAM, int(seed)])
    return [(int(rng.integers(num_modules)), float(rng.uniform(*FAILURE_WINDOW_S)))]


class RandomFailureEnv(ModularArmEnv):
    """A :class:`ModularArmEnv` whose every ``reset(seed)`` adds :func:`random_failure` of that seed.

    The failure depends on the seed only, so every controller meets the same failure in the
    same episode; explicit ``options["failures"]`` still win.
    """

    def reset(self, seed: int | None = None, options: Mapping[str, Any] | None = None):
        merged = dict(options or {})
        if seed is not None and merged.get("failures") is None:
            merged["failures"] = random_failure(seed, self.arm.num_modules)
        return super().reset(seed=seed, options=merged)


def random_lengths(seed: int, num_modules: int = 6) -> dict[str, Any]:
    """Env overrides of episode ``seed``: ``num_modules`` simulation modules, lengths in :data:`LENGTH_RANGE_M` (m)."""
    rng = np.random.default_rng([_LENGTH_STREAM, int(seed)])
    lengths = rng.uniform(*LENGTH_RANGE_M, size=num_modules)
    return {"modules": tuple(SIMULATION_MODULE.with_changes(length=float(v)) for v in lengths)}


# -- families ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Family:
    """One block of the report: a scenario, its seeds, and how the env of an episode is built.

    ``per_seed`` (if given) maps an episode seed to extra env overrides (the env is rebuilt
    whenever they change); ``env_class`` lets a family perturb ``reset`` (:class:`RandomFailureEnv`).
    """

    key: str
    title: str
    scenario: str
    episodes: int
    seed: int = HELD_OUT_SEED
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    per_seed: Callable[[int], dict[str, Any]] | None = None
    env_class: type[ModularArmEnv] = ModularArmEnv
    zero_shot: bool = False

    @property
    def seeds(self) -> range:
        return range(self.seed, self.seed + self.episodes)


def default_families(episodes: int | None = None) -> list[Family]:
    """The report's families; ``episodes`` (if given) replaces every family's episode count."""
    families = [Family("random_reach", "random_reach (held-out seeds)", "random_reach", 100)]
    for name in ("paper_reach", "paper_long_third_link", "paper_link_failure", "paper_two_bars"):
        # Deterministic start and goal: 10 seeds only tell the random policy's spread.
        families.append(Family(name, f"{name} (paper)", name, 10))
    families.append(Family("blocking_bars", "blocking_bars", "blocking_bars", 100))
    families.append(
        Family(
            "random_failure",
            "random_reach, one random module fails at 0-5 s",
            "random_reach",
            100,
            env_class=RandomFailureEnv,
        )
    )
    for n in (4, 8, 12):
        families.append(
            Family(
                f"modules_{n}",
                f"random_reach, {n} modules",
                "random_reach",
                50,
                env_kwargs={"num_modules": n},
                zero_shot=True,
            )
        )
    families.append(
        Family(
            "random_lengths",
            "random_reach, module lengths in [70, 130] mm per episode",
            "random_reach",
            50,
            per_seed=random_lengths,
            zero_shot=True,
        )
    )
    if episodes is not None:
        families = [replace(f, episodes=episodes) for f in families]
    return families


def run_family(policy: Any, family: Family, backend: str, label: str | None = None) -> list[EpisodeResult]:
    """Run ``policy`` on every seed of ``family`` with ``baselines.evaluate.run_episode``."""
    results: list[EpisodeResult] = []
    env: ModularArmEnv | None = None
    built_for: dict[str, Any] | None = None
    try:
        for seed in family.seeds:
            kwargs = {**family.env_kwargs, "backend": backend, **(family.per_seed(seed) if family.per_seed else {})}
            if env is None or kwargs != built_for:
                # A new morphology needs a new env (and a new physics world).
                if env is not None:
                    env.close()
                env, built_for = family.env_class(family.scenario, **kwargs), kwargs
            results.append(run_episode(env, policy, seed, label=label))
    finally:
        if env is not None:
            env.close()
    return results


# -- summaries ---------------------------------------------------------------------------------------
def summarize_row(ours: Sequence[EpisodeResult], mdc: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Success, median time to goal (s), final distance (mm), contacts, and the paired count vs MDC."""
    paired = paired_summary(ours, mdc)
    summary = aggregate(ours)
    return {
        "episodes": paired["episodes"],
        "seeds": [ours[0].seed, ours[-1].seed],
        "success_rate": paired["success_rate"],
        "median_time_to_goal_s": paired["median_time_to_goal_s"],
        "median_final_distance_mm": float(np.median([r.final_distance_mm for r in ours])),
        "mean_final_distance_mm": paired["mean_final_distance_mm"],
        "mean_contacts": paired["mean_contacts"],
        "collision_episode_rate": summary["collision_episode_rate"],
        "episodes_faster_than_mdc": paired["episodes_faster_than_other"],
    }


def _num(value: float | None, digits: int) -> str:
    return "—" if value is None else f"{value:.{digits}f}"


def _markdown_row(label: str, s: Mapping[str, Any], is_mdc: bool) -> str:
    return (
        f"| {label} | {s['episodes']} ({s['seeds'][0]}..{s['seeds'][1]}) | {100 * s['success_rate']:.0f} % | "
        f"{_num(s['median_time_to_goal_s'], 2)} | {_num(s['median_final_distance_mm'], 1)} | "
        f"{_num(s['mean_contacts'], 2)} | {100 * s['collision_episode_rate']:.0f} % | "
        f"{'—' if is_mdc else s['episodes_faster_than_mdc']} |"
    )


TABLE_HEADER = (
    "| controller | episodes (seeds) | success | median time to goal (s) | median final distance (mm) | "
    "contacts / episode | episodes with contact | reached sooner than MDC |\n|---|---|---|---|---|---|---|---|"
)


def verdict(label: str, ours: Mapping[str, Any], mdc: Mapping[str, Any]) -> str:
    """One plain sentence: does ``label`` beat MDC here on success, on median time, on contacts?"""
    parts = []
    s, m = ours["success_rate"], mdc["success_rate"]
    parts.append(
        f"success {100 * s:.0f} % vs MDC {100 * m:.0f} % ({'better' if s > m else 'equal' if s == m else 'WORSE'})"
    )
    t, mt = ours["median_time_to_goal_s"], mdc["median_time_to_goal_s"]
    if t is not None and mt is not None:
        parts.append(
            f"median time {t:.2f} s vs {mt:.2f} s ({'faster' if t < mt else 'equal' if t == mt else 'SLOWER'})"
        )
    c, mc = ours["mean_contacts"], mdc["mean_contacts"]
    if c > 0 or mc > 0:
        parts.append(f"contacts/episode {c:.2f} vs {mc:.2f} ({'fewer' if c < mc else 'equal' if c == mc else 'MORE'})")
    return f"**{label} {'beats' if beats_mdc(ours, mdc) else 'does not beat'} MDC**: " + "; ".join(parts) + "."


def beats_mdc(ours: Mapping[str, Any], mdc: Mapping[str, Any]) -> bool:
    """No worse than MDC on success, median time and contacts, and strictly better on success or time."""
    s, m = ours["success_rate"], mdc["success_rate"]
    t, mt = ours["median_time_to_goal_s"], mdc["median_time_to_goal_s"]
    time_known = t is not None and mt is not None
    no_worse = s >= m and (not time_known or t <= mt) and ours["mean_contacts"] <= mdc["mean_contacts"]
    return no_worse and (s > m or (time_known and t < mt))


# -- training curves -----------------------------------------------------------------------------------
def read_eval_csv(path: Path) -> dict[str, np.ndarray]:
    """A run's ``eval.csv`` (written by ``mdc-train``) as columns of floats (empty cells → NaN)."""
    with path.open() as handle:
        rows = list(csv.DictReader(handle))
    return {key: np.array([float(r[key]) if r[key] not in ("", "None") else math.nan for r in rows]) for key in rows[0]}


def plot_training_curves(curves: Mapping[str, Path], out: Path) -> Path:
    """Success rate and median time to goal (s) vs module-samples, learned (solid) vs MDC (dashed), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, (label, path) in enumerate(curves.items()):
        data = read_eval_csv(path)
        x = data["timesteps"] / 1e6
        color = f"C{k}"
        ax_s.plot(x, 100 * data["success_rate"], "-o", color=color, label=label)
        ax_s.plot(x, 100 * data["mdc_success_rate"], "--", color=color, alpha=0.6, label=f"MDC (same seeds as {label})")
        ax_t.plot(x, data["median_time_to_goal"], "-o", color=color, label=label)
        ax_t.plot(x, data["mdc_median_time_to_goal"], "--", color=color, alpha=0.6, label="MDC")
    ax_s.set(xlabel="module-samples (millions)", ylabel="eval success rate (%)", title="success (training eval)")
    ax_t.set(xlabel="module-samples (millions)", ylabel="median time to goal (s)", title="time to goal (training eval)")
    ax_s.legend(fontsize=7)
    for ax in (ax_s, ax_t):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# -- the report ----------------------------------------------------------------------------------------
def _controllers(models: Sequence[str]) -> list[tuple[str, str]]:
    """``(label, make_policy name)`` of every controller, MDC first (the reference of every row)."""
    return [("MDC", "mdc")] + [(Path(m).stem, m) for m in models] + [("DLS", "dls"), ("random", "random")]


def build_report(
    out: Path,
    models: Sequence[str] = DEFAULT_MODELS,
    families: Sequence[Family] | None = None,
    backend: str = "pybullet",
    curves: Mapping[str, Path] | None = None,
    command: str = "python -m training.report",
    log: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run every controller on every family, write ``report.md``, ``report.json`` and the curves PNG into ``out``."""
    families = list(families if families is not None else default_families())
    log = log or (lambda line: print(line, flush=True))
    controllers = _controllers(models)
    policies = {label: make_policy(name) for label, name in controllers}
    start = time.perf_counter()
    blocks = []
    for family in families:
        t0 = time.perf_counter()
        results = {label: run_family(policies[label], family, backend, label=label) for label, _ in controllers}
        rows = {label: summarize_row(res, results["MDC"]) for label, res in results.items()}
        blocks.append({"family": family.key, "title": family.title, "zero_shot": family.zero_shot, "rows": rows})
        log(
            f"{family.key}: {family.episodes} episodes x {len(controllers)} controllers in {time.perf_counter() - t0:.1f} s"
        )
    wall = time.perf_counter() - start
    out.mkdir(parents=True, exist_ok=True)
    curve_png = None
    if curves:
        curve_png = plot_training_curves(curves, out / "training_curves.png")
    meta = {"command": command, "backend": backend, "models": list(models), "wall_seconds": wall}
    report = {"meta": meta, "families": blocks}
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "report.md").write_text(_markdown(report, families, [m for m in models], curve_png, curves or {}))
    log(f"wrote {out / 'report.md'} and {out / 'report.json'} ({wall:.0f} s of episodes)")
    return report


def _markdown(
    report: Mapping[str, Any], families: Sequence[Family], models: Sequence[str], png: Path | None, curves: Mapping
) -> str:
    meta = report["meta"]
    learned = [Path(m).stem for m in models]
    lines = [
        "# Learned shared policy vs MDC, DLS and random",
        "",
        f"Generated by `{meta['command']}` (backend **{meta['backend']}**, {meta['wall_seconds']:.0f} s of episodes"
        " on the project's 2-core machine). Do not edit by hand: re-run the command.",
        "",
        "Every controller runs the same episodes (reset seed `seed + k`) through `baselines.evaluate.run_episode`. "
        "Success: the end effector within the scenario's tolerance of the goal before the time limit. Median time "
        "to goal: over the controller's successful episodes. Contacts: arm-obstacle contacts summed over the steps "
        "of an episode, averaged over episodes. *Reached sooner than MDC*: episodes in which the controller reached "
        "the goal strictly sooner than MDC did (MDC failing counts as never).",
        "",
        "Controllers: " + ", ".join(f"`{m}`" for m in models) + " (one PPO policy shared by every module, local "
        "observations only; see [`docs/training.md`](../training.md)), MDC (the paper's decentralized controller), "
        "DLS (centralized damped least squares, no obstacle avoidance) and uniform random actions.",
        "",
    ]
    if "ppo_shared_mixed_4_12" in learned:
        lines += [
            "`ppo_shared_mixed_4_12` was trained on 4, 6, 8 and 12-module arms, so its rows on 4, 8 and 12 modules "
            "are *not* zero-shot; `ppo_shared_random_reach` saw only 6 modules of 100 mm.",
            "",
        ]
    lines += _summary_table(report["families"], learned)
    by_key = {f.key: f for f in families}
    for block in report["families"]:
        family = by_key[block["family"]]
        rows = block["rows"]
        lines += [f"## {block['title']}", ""]
        lines += [_family_note(family), ""] if _family_note(family) else []
        lines.append(TABLE_HEADER)
        lines += [_markdown_row(label, s, label == "MDC") for label, s in rows.items()]
        lines.append("")
        lines += [f"- {verdict(name, rows[name], rows['MDC'])}" for name in learned if name in rows]
        lines.append("")
    if png is not None:
        sources = ", ".join(f"`{p}`" for p in curves.values())
        lines += [
            "## Training curves",
            "",
            f"![training curves]({png.name})",
            "",
            "Periodic evaluation during training (50 episodes from seed 1 000 000 on `random_reach`, on the training "
            f"env's kinematic backend), learned (solid) vs MDC on the same seeds (dashed), from {sources} "
            "(copies of the runs' `eval.csv`). Median times there are over each controller's own successful "
            "episodes, so MDC's excludes the episodes it fails.",
            "",
        ]
        for label, path in curves.items():
            last = {k: v[-1] for k, v in read_eval_csv(Path(path)).items()}
            lines.append(
                f"- `{label}` at {last['timesteps'] / 1e6:.1f}M module-samples: {100 * last['success_rate']:.0f} % "
                f"success, median {last['median_time_to_goal']:.2f} s; MDC on the same seeds "
                f"{100 * last['mdc_success_rate']:.0f} %, {last['mdc_median_time_to_goal']:.2f} s."
            )
        lines.append("")
    return "\n".join(lines)


def _summary_table(blocks: Sequence[Mapping[str, Any]], learned: Sequence[str]) -> list[str]:
    """Per family and learned policy: success and median time next to MDC's, and whether it beats MDC."""
    head = "| family | MDC success, median time | " + " | ".join(learned) + " |"
    lines = ["## Summary", "", head, "|" + "---|" * (2 + len(learned))]
    for block in blocks:
        rows = block["rows"]

        def cell(s: Mapping[str, Any]) -> str:
            return f"{100 * s['success_rate']:.0f} %, {_num(s['median_time_to_goal_s'], 2)} s"

        verdicts = [
            f"{cell(rows[n])}: {'**beats MDC**' if beats_mdc(rows[n], rows['MDC']) else 'does not beat MDC'}"
            for n in learned
            if n in rows
        ]
        lines.append(f"| {block['title']} | {cell(rows['MDC'])} | " + " | ".join(verdicts) + " |")
    lines += [
        "",
        "*Beats MDC* means: no worse on success rate, median time to goal and contacts per episode, and strictly "
        "better on success rate or median time. Episode counts differ per family (see each table).",
        "",
    ]
    return lines


def _family_note(family: Family) -> str:
    if family.key == "random_failure":
        lo, hi = FAILURE_WINDOW_S
        return (
            f"Per episode, one module drawn uniformly (base to end effector) fails at a time drawn uniformly in "
            f"[{lo:.0f}, {hi:.0f}] s, from a generator seeded by the episode seed "
            '(`training.report.random_failure`), passed as `reset(options={"failures": ...})`. A failure of a '
            "base-side module early on can make the goal unreachable for every controller."
        )
    if family.key == "random_lengths":
        lo, hi = LENGTH_RANGE_M
        return (
            f"Per episode, each of the 6 modules gets a length drawn uniformly in [{lo * 1000:.0f}, {hi * 1000:.0f}] "
            "mm from a generator seeded by the episode seed (`training.report.random_lengths`); the env is built "
            "anew for each episode's arm. Zero-shot for both learned policies (trained on 100 mm modules only)."
        )
    if family.key.startswith("paper_"):
        return "Deterministic start and goal: MDC, DLS and the learned policies run the same episode every seed."
    if family.key.startswith("modules_"):
        return "Uniform arm of 100 mm simulation modules; zero-shot for `ppo_shared_random_reach` (trained on 6)."
    return ""


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m training.report", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("docs/comparison"))
    parser.add_argument("--models", nargs="+", default=list(DEFAULT_MODELS), help="saved SB3 models (.zip)")
    parser.add_argument("--episodes", type=int, default=None, help="episodes of every family (default: per family)")
    parser.add_argument("--backend", default="pybullet", choices=("pybullet", "kinematic"))
    args = parser.parse_args(argv)
    curves = {}
    for model in args.models:
        csv_path = Path(model).with_name(Path(model).stem + "_eval.csv")
        if csv_path.exists():
            curves[Path(model).stem] = csv_path
    command = "python -m training.report " + " ".join(argv if argv is not None else sys.argv[1:])
    build_report(args.out, args.models, default_families(args.episodes), args.backend, curves, command.strip())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The comparison report (training.report): its perturbed families, its verdicts and a tiny end-to-end run."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from baselines.evaluate import make_policy
from training import report

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "ppo_shared_random_reach.zip"


def test_random_failure_is_one_module_in_the_window_and_fixed_by_the_seed():
    draws = [report.random_failure(seed, 6) for seed in range(200)]
    assert all(len(d) == 1 and 0 <= d[0][0] < 6 for d in draws)
    times = np.array([d[0][1] for d in draws])
    assert times.min() >= report.FAILURE_WINDOW_S[0] and times.max() <= report.FAILURE_WINDOW_S[1]
    assert {d[0][0] for d in draws} == set(range(6))  # every module gets to fail
    assert report.random_failure(7, 6) == report.random_failure(7, 6)


def test_random_failure_env_fails_the_drawn_module_during_the_episode():
    env = report.RandomFailureEnv("random_reach", backend="kinematic")
    seed = next(s for s in range(100) if report.random_failure(s, 6)[0][1] < 1.0)
    module, at = report.random_failure(seed, 6)[0]
    env.reset(seed=seed)
    assert env.episode.failures == ((module, at),)
    infos = {}
    while env.agents and (not infos or infos["module_0"]["time"] <= at + 0.1):
        _, _, _, _, infos = env.step({a: np.zeros(2, dtype=np.float32) for a in env.agents})
    assert infos["module_0"]["failed_modules"] == 1
    env.close()


def test_random_lengths_are_in_range_and_differ_between_episodes():
    first = [m.length for m in report.random_lengths(0)["modules"]]
    second = [m.length for m in report.random_lengths(1)["modules"]]
    lo, hi = report.LENGTH_RANGE_M
    assert len(first) == 6 and all(lo <= v <= hi for v in first + second)
    assert first != second


def test_run_family_rebuilds_the_env_for_each_episodes_arm():
    family = next(f for f in report.default_families(2) if f.key == "random_lengths")
    results = report.run_family(make_policy("mdc"), family, "kinematic")
    reach = [r.final_distance_mm for r in results]
    assert [r.seed for r in results] == list(family.seeds) and len(set(reach)) == 2


def test_verdict_says_plainly_when_the_policy_does_not_beat_mdc():
    mdc = {"success_rate": 0.9, "median_time_to_goal_s": 1.5, "mean_contacts": 0.0}
    worse = {"success_rate": 0.8, "median_time_to_goal_s": 1.2, "mean_contacts": 0.0}
    better = {"success_rate": 0.95, "median_time_to_goal_s": 1.4, "mean_contacts": 0.0}
    assert "does not beat MDC" in report.verdict("p", worse, mdc) and "WORSE" in report.verdict("p", worse, mdc)
    assert "beats MDC" in report.verdict("p", better, mdc) and "not" not in report.verdict("p", better, mdc)
    more_contacts = {**better, "mean_contacts": 5.0}
    assert "does not beat MDC" in report.verdict("p", more_contacts, mdc) and "MORE" in report.verdict(
        "p", more_contacts, mdc
    )


def test_tiny_report_writes_markdown_json_and_curves(tmp_path):
    keys = {"random_reach", "paper_reach", "random_failure", "modules_4", "random_lengths"}
    families = [f for f in report.default_families(2) if f.key in keys]
    curves = {"ppo_shared_random_reach": ROOT / "models" / "ppo_shared_random_reach_eval.csv"}
    result = report.build_report(tmp_path, [str(MODEL)], families, "kinematic", curves, log=lambda _: None)
    text = (tmp_path / "report.md").read_text()
    data = json.loads((tmp_path / "report.json").read_text())
    assert (tmp_path / "training_curves.png").stat().st_size > 10_000
    assert (
        [b["family"] for b in data["families"]]
        == [f.key for f in families]
        == [b["family"] for b in result["families"]]
    )
    for block in data["families"]:
        assert set(block["rows"]) == {"MDC", "ppo_shared_random_reach", "DLS", "random"}
        assert all(row["episodes"] == 2 for row in block["rows"].values())
    for label in ("| MDC | 2 (2000000..2000001) |", "| ppo_shared_random_reach | 2 ", "| DLS | 2 ", "| random | 2 "):
        assert text.count(label) == len(families)
    assert "backend **kinematic**" in text and "training_curves.png" in text and "## Summary" in text


def test_episode_override_applies_to_every_family():
    assert {f.episodes for f in report.default_families(3)} == {3}
    assert replace(report.default_families()[0]).episodes == 100


@pytest.mark.parametrize("name", ["ppo_shared_random_reach", "ppo_shared_mixed_4_12"])
def test_shipped_eval_curves_end_at_the_models_training_budget(name):
    card = json.loads((ROOT / "models" / f"{name}.json").read_text())
    data = report.read_eval_csv(ROOT / "models" / f"{name}_eval.csv")
    assert data["timesteps"][-1] == card["timesteps"]

"""The mdc-train CLI end to end, its hyperparameter handling, resume, and the learned-vs-MDC evaluation."""

from __future__ import annotations

import csv
import json
import re
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml

# The train extra (torch, stable-baselines3): without it the module skips.
pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3 import PPO, SAC, HerReplayBuffer  # noqa: E402
from stable_baselines3.common.save_util import load_from_zip_file  # noqa: E402

import mdc_env  # noqa: E402
from mdc_training import train as train_mod  # noqa: E402
from mdc_training.evaluation import EpisodeResult, run_module_episodes, summarize  # noqa: E402
from mdc_training.features import ErrorFeaturesExtractor, error_features, with_error_features  # noqa: E402

# A few thousand module-samples on 2 short-episode arms: seconds, not minutes.
TINY = [
    "--vec",
    "arms",
    "--arms",
    "2",
    "--eval-episodes",
    "2",
    "--eval-freq",
    "768",
    "--env-kwargs",
    "max_cycles=16",
    "--params",
    "n_steps=32",
    "batch_size=96",
    "n_epochs=2",
    "save_freq=768",
    "policy_kwargs.net_arch=[16]",
    "--no-progress",
]


def _run(tmp_path, *extra: str) -> None:
    assert train_mod.main(["--log-folder", str(tmp_path), *extra]) == 0


def test_cli_trains_saves_evaluates_and_the_model_loads_back(tmp_path):
    _run(tmp_path, "--algo", "ppo", "--scenario", "random_reach", "--timesteps", "1500", "--seed", "3", *TINY)
    run = tmp_path / "ppo" / "random_reach_1"
    for name in ("config.yml", "command.txt", "progress.csv", "final_model.zip", "best_model.zip", "summary.json"):
        assert (run / name).is_file(), name
    assert list((run / "tb").glob("events.out.tfevents.*"))
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["model_1536_steps.zip", "model_768_steps.zip"]
    config = yaml.safe_load((run / "config.yml").read_text())
    assert (config["algo"], config["scenario"], config["seed"], config["timesteps"]) == ("ppo", "random_reach", 3, 1500)
    assert config["hyperparams"]["n_steps"] == 32 and config["hyperparams"]["env_kwargs"] == {"max_cycles": 16}
    assert (run / "command.txt").read_text().startswith("mdc-train --log-folder")
    summary = json.loads((run / "summary.json").read_text())
    assert summary["num_timesteps"] == 1536  # whole rollouts of 32 steps x 12 slots
    assert summary["final_eval"]["episodes"] == 2

    model = PPO.load(run / "final_model.zip", device="cpu")
    assert isinstance(model.policy.features_extractor, ErrorFeaturesExtractor)
    env = mdc_env.parallel_env(scenario="random_reach", max_cycles=16)
    results = run_module_episodes(env, lambda obs: model.predict(obs, deterministic=True)[0], seeds=[1_000_000])
    env.close()
    assert results[0].steps >= 1


def test_eval_csv_puts_mdc_next_to_the_learned_policy_on_the_same_seeds(tmp_path):
    _run(tmp_path, "--timesteps", "800", *TINY)
    with open(tmp_path / "ppo" / "random_reach_1" / "eval.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["timesteps"]) for r in rows] == [768.0, 1152.0]
    assert {"success_rate", "mdc_success_rate", "median_time_to_goal", "mdc_median_time_to_goal"} <= set(rows[0])
    # MDC is deterministic on fixed seeds: the same numbers at every evaluation.
    assert rows[0]["mdc_mean_final_distance"] == rows[1]["mdc_mean_final_distance"]
    from mdc_baselines.mdc import MDCController

    env = mdc_env.parallel_env(scenario="random_reach", max_cycles=16)
    direct = summarize(run_module_episodes(env, MDCController().act, [1_000_000, 1_000_001], dict_actor=True))
    env.close()
    assert float(rows[0]["mdc_mean_final_distance"]) == pytest.approx(direct.mean_final_distance)


def test_training_runs_without_the_baselines_package(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mdc_baselines.mdc", None)  # import fails as if absent
    _run(tmp_path, "--timesteps", "400", *TINY)
    assert "MDC comparison disabled" in capsys.readouterr().err
    header = (tmp_path / "ppo" / "random_reach_1" / "eval.csv").read_text().splitlines()[0]
    assert "success_rate" in header and "mdc_" not in header


def test_resume_continues_from_the_latest_checkpoint(tmp_path):
    _run(tmp_path, "--timesteps", "800", *TINY)
    run = tmp_path / "ppo" / "random_reach_1"
    # Simulate an interrupted run: only a checkpoint survives.
    (run / "final_model.zip").unlink()
    (run / "summary.json").unlink()
    assert train_mod.latest_checkpoint(run).name == "model_768_steps.zip"
    assert train_mod.main(["--resume", str(run), "--timesteps", "1900", "--no-progress"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["num_timesteps"] == 1920
    assert len((run / "command.txt").read_text().splitlines()) == 2
    assert (run / "progress_2.csv").is_file()
    assert yaml.safe_load((run / "config.yml").read_text())["timesteps"] == 1900
    assert PPO.load(run / "final_model.zip", device="cpu").num_timesteps == 1920


@pytest.mark.parametrize(
    ("extra", "named"),
    [
        (["--scenario", "random_reach"], ["--scenario"]),  # even at its default value: it would not apply
        (["--params", "n_steps=64", "--arms", "4"], ["--params", "--arms"]),
        (["--env-kwargs", "max_cycles=8"], ["--env-kwargs"]),
        (["--algo", "sac", "--env", "centralized"], ["--algo", "--env"]),
        (["--seed", "1"], ["--seed"]),
        (["--seeds", "0-1"], ["--seeds"]),
        (["--eval-episodes", "0", "--eval-freq", "10"], ["--eval-episodes", "--eval-freq"]),
        (["--log-folder", "elsewhere", "--hyperparams", "x.yml"], ["--log-folder", "--hyperparams"]),
        (["--init-from", "m.zip", "--init-log-std", "-1"], ["--init-from", "--init-log-std"]),
        (["--jobs", "2"], ["--jobs"]),  # a single run trains one seed
        (["--workers", "2", "--vec", "batched"], ["--workers", "--vec"]),
    ],
)
def test_resume_refuses_the_options_it_would_not_apply_naming_them(tmp_path, extra, named):
    run = tmp_path / "ppo" / "random_reach_1"
    run.mkdir(parents=True)
    (run / "config.yml").write_text("timesteps: 100\n")
    with pytest.raises(SystemExit) as raised:
        train_mod.main(["--resume", str(run), "--timesteps", "200", "--no-progress", *extra])
    message = raised.value.code
    assert isinstance(message, str) and "\n" not in message and message.startswith("mdc-train: --resume")
    for flag in named:
        assert flag in message
    assert "--timesteps and --no-progress" in message  # what does apply
    assert (run / "config.yml").read_text() == "timesteps: 100\n"  # refused before anything changed


def test_resuming_a_sweep_takes_jobs_and_refuses_the_rest(tmp_path, monkeypatch):
    sweep_dir = tmp_path / "ppo" / "random_reach_1"
    sweep_dir.mkdir(parents=True)
    train_mod.sweep.write_sweep_file(sweep_dir, [0, 1], {"timesteps": 100})
    jobs = []
    monkeypatch.setattr(train_mod, "_run_sweep", lambda directory, command, args: jobs.append(args.jobs) or 0)
    assert train_mod.main(["--resume", str(sweep_dir), "--jobs", "2", "--timesteps", "300", "--no-progress"]) == 0
    assert jobs == [2] and train_mod.sweep.read_sweep_file(sweep_dir)[1]["timesteps"] == 300
    with pytest.raises(SystemExit) as raised:
        train_mod.main(["--resume", str(sweep_dir), "--jobs", "2", "--arms", "4"])
    assert "so --arms would not apply; only --timesteps, --no-progress and --jobs do" in raised.value.code


def test_runs_are_numbered_per_algo_and_scenario(tmp_path):
    dirs = [train_mod.new_run_dir(tmp_path, "ppo", "shared", "random_reach") for _ in range(2)]
    other = train_mod.new_run_dir(tmp_path, "sac", "goal", "paper_reach")
    assert [d.name for d in dirs] == ["random_reach_1", "random_reach_2"]
    assert other == tmp_path / "sac_goal" / "paper_reach_1"
    shutil.rmtree(dirs[0])
    assert train_mod.new_run_dir(tmp_path, "ppo", "shared", "random_reach").name == "random_reach_3"


@pytest.mark.slow
def test_centralized_ppo_and_sac_her_on_the_gymnasium_ids(tmp_path):
    common = ["--eval-episodes", "1", "--env-kwargs", "max_cycles=12", "--no-progress"]
    _run(
        tmp_path,
        "--algo",
        "ppo",
        "--env",
        "centralized",
        "--timesteps",
        "128",
        *common,
        "--params",
        "n_envs=2",
        "n_steps=64",
        "batch_size=64",
    )
    _run(
        tmp_path,
        "--algo",
        "sac",
        "--env",
        "mdc_env/ModularArmGoal-v0",
        "--timesteps",
        "120",
        *common,
        "--params",
        "learning_starts=60",
        "buffer_size=500",
        "batch_size=16",
        "policy_kwargs.net_arch=[16]",
    )
    _run(
        tmp_path,
        "--algo",
        "sac",
        "--timesteps",
        "240",
        "--arms",
        "1",
        *common,
        "--params",
        "learning_starts=60",
        "buffer_size=500",
        "batch_size=16",
        "gradient_steps=1",
    )
    assert SAC.load(tmp_path / "sac" / "random_reach_1" / "final_model.zip", device="cpu").num_timesteps == 240
    assert PPO.load(tmp_path / "ppo_centralized" / "random_reach_1" / "final_model.zip").num_timesteps == 128
    data, _, _ = load_from_zip_file(tmp_path / "sac_goal" / "random_reach_1" / "final_model.zip", device="cpu")
    assert data["replay_buffer_class"] is HerReplayBuffer and data["num_timesteps"] == 120


def test_ppo_refuses_the_goal_env():
    with pytest.raises(SystemExit, match="off-policy HER"):
        train_mod.main(["--algo", "ppo", "--env", "goal", "--no-progress"])


def test_hyperparameters_merge_default_scenario_and_overrides(tmp_path):
    path = tmp_path / "h.yml"
    path.write_text(
        yaml.safe_dump(
            {
                "default": {"n_steps": 64, "policy_kwargs": {"net_arch": [8], "activation_fn": "tanh"}, "gamma": 0.9},
                "paper_reach": {"n_steps": 128, "policy_kwargs": {"log_std_init": -1.0}},
            }
        )
    )
    overrides = train_mod.parse_assignments(["gamma=0.5", "policy_kwargs.net_arch=[4, 4]", "learning_rate=lin_1e-3"])
    params = train_mod.load_hyperparams(path, "paper_reach", overrides)
    assert params["n_steps"] == 128 and params["gamma"] == 0.5
    assert params["policy_kwargs"] == {"net_arch": [4, 4], "activation_fn": "tanh", "log_std_init": -1.0}
    kwargs = train_mod.algo_kwargs({**params, "features": "error", "n_arms": 3})
    assert "n_arms" not in kwargs and "features" not in kwargs
    assert kwargs["policy_kwargs"]["activation_fn"] is torch.nn.Tanh
    assert kwargs["policy_kwargs"]["features_extractor_class"] is ErrorFeaturesExtractor
    assert kwargs["learning_rate"](0.5) == pytest.approx(5e-4)
    # YAML 1.1 reads 1e-3 as a string; it still arrives as a number.
    assert train_mod.load_hyperparams(path, "x", train_mod.parse_assignments(["learning_rate=1e-3"]))[
        "learning_rate"
    ] == pytest.approx(1e-3)
    assert train_mod.load_hyperparams(path, "random_reach")["n_steps"] == 64
    with pytest.raises(ValueError, match="activation_fn"):
        train_mod.algo_kwargs({"policy_kwargs": {"activation_fn": "sigmoid"}})


def test_shipped_hyperparameter_files_build_models():
    for algo, env in (("ppo", "shared"), ("sac", "shared"), ("ppo", "centralized"), ("sac", "centralized")):
        params = train_mod.load_hyperparams(train_mod.hyperparams_path(algo, env), "random_reach")
        assert set(train_mod.algo_kwargs(params)) <= set(train_mod.ALGOS[algo].__init__.__code__.co_varnames)
    assert train_mod.hyperparams_path("sac", "goal").is_file()


def test_error_features_are_unit_direction_and_log_distance():
    obs = np.zeros((2, 18), np.float32)
    obs[0, 0:3] = [0.1, 0.0, 0.0]  # end effector
    obs[0, 3:6] = [0.1, 0.3, 0.4]  # goal 0.5 m away along (0, 0.6, 0.8)
    obs[1, 0:6] = 0.2  # at the goal
    feats = error_features(obs)
    np.testing.assert_allclose(feats[0], [0.0, 0.6, 0.8, np.log(0.5 + 1e-3)], rtol=1e-6)
    np.testing.assert_allclose(feats[1], [0.0, 0.0, 0.0, np.log(1e-3)], rtol=1e-6)
    assert with_error_features(obs).shape == (2, 22)


def test_torch_extractor_matches_the_numpy_features():
    env = mdc_env.parallel_env(scenario="random_reach")
    observations, _ = env.reset(seed=4)
    space = env.observation_space("module_0")
    env.close()
    obs = np.stack(list(observations.values()))
    extractor = ErrorFeaturesExtractor(space)
    assert extractor.features_dim == 22
    out = extractor(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(out, with_error_features(obs), rtol=1e-5, atol=1e-6)


def test_summary_counts_time_to_goal_over_successes_only():
    results = [
        EpisodeResult(0, True, 1.0, 0.005, 0, 10, 1.0),
        EpisodeResult(1, True, 3.0, 0.008, 2, 30, 1.0),
        EpisodeResult(2, False, float("nan"), 0.2, 0, 200, -1.0),
    ]
    s = summarize(results)
    assert (s.episodes, s.success_rate, s.median_time_to_goal, s.mean_collisions) == (
        3,
        pytest.approx(2 / 3),
        2.0,
        2 / 3,
    )


def test_batched_kinematic_vec_env_trains_through_the_cli(tmp_path):
    _run(tmp_path, "--timesteps", "1000", *TINY, "--vec", "batched")
    run = tmp_path / "ppo" / "random_reach_1"
    assert yaml.safe_load((run / "config.yml").read_text())["hyperparams"]["vec"] == "batched"
    assert json.loads((run / "summary.json").read_text())["num_timesteps"] == 1152


def test_ship_copies_the_model_with_a_card_read_from_the_run(tmp_path):
    from mdc_training.ship import ship

    _run(tmp_path, "--timesteps", "700", "--seed", "9", *TINY)
    run = tmp_path / "ppo" / "random_reach_1"
    model_zip, card_path = ship(run, tmp_path / "models" / "tiny", which="final")
    card = json.loads(card_path.read_text())
    shipped, trained = PPO.load(model_zip, device="cpu"), PPO.load(run / "final_model.zip", device="cpu")
    obs = np.random.default_rng(0).normal(size=(8, *trained.observation_space.shape)).astype(np.float32)
    np.testing.assert_array_equal(
        shipped.predict(obs, deterministic=True)[0], trained.predict(obs, deterministic=True)[0]
    )
    with zipfile.ZipFile(model_zip) as archive:
        assert "_last_obs" not in json.loads(archive.read("data"))  # the training slots' rollout state is dropped
    assert card["seed"] == 9 and card["timesteps"] == 768 and card["timesteps_unit"] == "module-samples"
    # Paths relative to the folder the command ran in, the log folder's parent: no folder of this machine.
    log_folder = tmp_path.name
    assert card["source"] == f"{log_folder}/ppo/random_reach_1/final_model.zip"
    assert [line.replace(str(tmp_path), log_folder) for line in (run / "command.txt").read_text().splitlines()] == (
        card["commands"]
    )
    assert str(tmp_path.parent) not in card_path.read_text()
    assert card["wall_seconds"] > 0
    assert card["eval_at_these_timesteps"]["timesteps"] == 768.0
    assert "mdc_success_rate" in card["eval_at_these_timesteps"]


def _absolute_paths(text: str) -> list[str]:
    return re.findall(r"(?<![\w.])/(?:work|tmp|home|root|Users)/[^\s\"]*", text)


def test_no_shipped_card_names_a_folder_of_the_machine_that_trained_it():
    models = Path(__file__).resolve().parents[1] / "models"
    cards = list(models.rglob("*.json"))  # the cards, and the JSON files inside the RLlib checkpoint
    assert len(cards) > 10
    found = {str(p.relative_to(models)): _absolute_paths(p.read_text()) for p in cards}
    assert not {name: paths for name, paths in found.items() if paths}


def test_rewriting_old_cards_makes_their_paths_relative_and_leaves_the_weights_alone(tmp_path):
    from mdc_training.ship import rewrite_cards

    models = tmp_path / "models"
    (models / "group").mkdir(parents=True)
    weights = b"PK weights that must not change"
    (models / "group" / "seed_0.zip").write_bytes(weights)
    card = {
        "model": "seed_0.zip",
        "source": "/work/campaign/runs/ppo/blocking_bars_1/seed_0/final_model.zip",
        "commands": [
            "mdc-train --seeds 0-4 --init-from /work/campaign/imitation/chain.zip --log-folder /work/campaign/runs"
        ],
        "hyperparams": {"init_from": "/work/campaign/imitation/chain.zip", "n_steps": 32},
    }
    (models / "group" / "seed_0.json").write_text(json.dumps(card))
    (models / "group" / "notes.json").write_text(json.dumps({"source": "/work/x/y/z/final_model.zip"}))  # no card

    assert rewrite_cards(models) == [models / "group" / "seed_0.json"]
    rewritten = json.loads((models / "group" / "seed_0.json").read_text())
    assert rewritten["source"] == "runs/ppo/blocking_bars_1/seed_0/final_model.zip"
    assert rewritten["commands"] == ["mdc-train --seeds 0-4 --init-from imitation/chain.zip --log-folder runs"]
    assert rewritten["hyperparams"] == {"init_from": "imitation/chain.zip", "n_steps": 32}
    assert (models / "group" / "seed_0.zip").read_bytes() == weights
    assert json.loads((models / "group" / "notes.json").read_text())["source"].startswith("/work/")
    assert rewrite_cards(models) == []  # nothing absolute is left to rewrite


def test_runs_table_lists_each_runs_overrides_and_evaluation(tmp_path):
    from mdc_training.runs_table import overrides_of, table

    _run(tmp_path, "--timesteps", "800", *TINY)
    text = table(tmp_path / "ppo")
    row = text.splitlines()[2]
    assert row.startswith("| random_reach_1 | `--vec arms --arms 2 max_cycles=16 n_steps=32")
    assert "| 1152 |" in row and "| 2 |" in row
    assert overrides_of("mdc-train --seed 1 --params a=1 b=2 --no-progress") == "a=1 b=2"


def test_paired_comparison_counts_failures_as_never():
    from types import SimpleNamespace

    from mdc_training.compare import paired_summary

    def results(times):
        return [
            SimpleNamespace(seed=k, time_to_goal_s=t, final_distance_mm=5.0, contacts=0) for k, t in enumerate(times)
        ]

    ours, theirs = results([1.0, 2.0, None]), results([1.5, None, None])
    s = paired_summary(ours, theirs)
    assert s["success_rate"] == pytest.approx(2 / 3)
    assert s["median_time_to_goal_s"] == 1.5 and s["median_time_all_episodes_s"] == 2.0
    assert s["episodes_faster_than_other"] == 2
    assert paired_summary(theirs, ours)["median_time_all_episodes_s"] is None  # more than half never arrive
    with pytest.raises(ValueError, match="same seeds"):
        paired_summary(ours, theirs[:2])


@pytest.mark.parametrize("vec", ["arms", "batched"])
def test_mixed_module_counts_train_one_policy(tmp_path, vec):
    params = train_mod.load_hyperparams(
        train_mod.hyperparams_path("ppo", "shared"),
        "random_reach",
        {"vec": vec, "n_arms": 1, "mixed_modules": [3, 5], "env_kwargs": {"max_cycles": 8}},
    )
    venv = train_mod.build_env("shared", "random_reach", params)
    try:
        assert venv.num_envs == 8
        venv.seed(0)
        obs = venv.reset()
        hops = obs[:, mdc_env.OBS["hops_to_end_effector"]][:, 0]
        np.testing.assert_array_equal(hops, [2, 1, 0, 4, 3, 2, 1, 0])
        for _ in range(8):
            _, rewards, dones, infos = venv.step(np.zeros((8, 2), np.float32))
        assert dones.all() and all(info["TimeLimit.truncated"] for info in infos)
        assert [("episode" in info) for info in infos] == [True, False, False, True, False, False, False, False]
    finally:
        venv.close()


def test_time_estimate_is_the_first_iteration_times_the_iterations_left(monkeypatch, capsys):
    from types import SimpleNamespace

    from mdc_training import callbacks

    clock = iter([100.0, 102.0, 110.0])
    monkeypatch.setattr(callbacks.time, "perf_counter", lambda: next(clock))
    estimate = callbacks.TimeEstimateCallback(total_timesteps=100_000, min_seconds=60)
    estimate.model = SimpleNamespace(num_timesteps=0)
    estimate._on_rollout_start()
    estimate.model.num_timesteps = 1000  # one rollout and update in 2 s: 99 000 left take 198 s
    estimate._on_rollout_start()
    estimate.model.num_timesteps = 2000
    estimate._on_rollout_start()  # said once only
    assert estimate.estimate_s == pytest.approx(198.0)
    out = capsys.readouterr().out
    assert out.count("mdc-train:") == 1 and "≈ 3 min for the 99000 left" in out


def test_no_time_estimate_for_a_run_shorter_than_a_minute(tmp_path, capsys):
    _run(tmp_path, "--algo", "ppo", "--scenario", "random_reach", "--timesteps", "1500", *TINY)
    assert "took" not in capsys.readouterr().out

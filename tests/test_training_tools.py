"""mdc-train's run tools: warm start, evaluation at the start, curricula, reward normalization,
module conveniences in env_kwargs, many seeds."""

from __future__ import annotations

import csv
import hashlib
import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import yaml

# The train extra (torch, stable-baselines3): without it the module skips.
pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecNormalize  # noqa: E402

from mdc_training import curriculum  # noqa: E402
from mdc_training import train as train_mod  # noqa: E402
from mdc_training.sweep import parse_seeds  # noqa: E402

ROLLOUT = 384  # 32 steps x 2 arms x 6 modules
# A few rollouts of 2 batched kinematic arms with short episodes; no evaluation unless a test asks.
TINY = ["--vec", "batched", "--arms", "2", "--eval-episodes", "0", "--eval-freq", "1000000000"]
ENV_KWARGS = ["max_cycles=16", "backend=kinematic"]
PARAMS = ["n_steps=32", "batch_size=96", "n_epochs=1", "save_freq=384", "policy_kwargs.net_arch=[16]"]
TWO_STAGES = "curriculum=[{scenarios: {random_reach: 1}, until_timesteps: 384}, {scenarios: {random_reach: 1, blocking_bars: 1}}]"


def _run(tmp_path, *extra: str, params: tuple[str, ...] = (), env_kwargs: tuple[str, ...] = ()) -> None:
    argv = ["--log-folder", str(tmp_path), "--no-progress", *TINY, *extra]
    argv += ["--env-kwargs", *ENV_KWARGS, *env_kwargs, "--params", *PARAMS, *params]
    assert train_mod.main(argv) == 0


def _eval_timesteps(run) -> list[float]:
    with open(run / "eval.csv", newline="") as f:
        return [float(r["timesteps"]) for r in csv.DictReader(f)]


def _column(path, name: str) -> list[float]:
    with open(path, newline="") as f:
        return [float(r[name]) for r in csv.DictReader(f) if r.get(name)]


def _parameters(model) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.policy.state_dict().items()}


# -- warm start ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny run, evaluated on one episode at its end; its final model is the warm start's source."""
    folder = tmp_path_factory.mktemp("source")
    _run(folder, "--timesteps", str(2 * ROLLOUT), "--eval-episodes", "1")
    return folder / "ppo" / "random_reach_1"


def test_init_from_starts_a_new_run_from_the_saved_weights_and_records_the_file(tmp_path, trained):
    source = trained / "final_model.zip"
    _run(tmp_path, "--timesteps", "0", "--eval-episodes", "1", "--init-from", str(source))
    run = tmp_path / "ppo" / "random_reach_1"
    started = PPO.load(run / "final_model.zip", device="cpu")
    assert started.num_timesteps == 0
    expected = _parameters(PPO.load(source, device="cpu"))
    assert all(torch.equal(started.policy.state_dict()[k], v) for k, v in expected.items())
    config = yaml.safe_load((run / "config.yml").read_text())
    assert config["init_from"] == {"path": str(source), "sha256": hashlib.sha256(source.read_bytes()).hexdigest()}
    assert _eval_timesteps(run) == [0.0]  # evaluated where it starts


def test_init_log_std_resets_only_the_action_noise(tmp_path, trained):
    source = trained / "final_model.zip"
    _run(tmp_path, "--timesteps", "0", "--init-from", str(source), "--init-log-std", "-3")
    started = PPO.load(tmp_path / "ppo" / "random_reach_1" / "final_model.zip", device="cpu")
    assert torch.equal(started.policy.log_std, torch.full((2,), -3.0))
    expected = _parameters(PPO.load(source, device="cpu"))
    others = [k for k in expected if k != "log_std"]
    assert others and all(torch.equal(started.policy.state_dict()[k], expected[k]) for k in others)


def test_init_from_a_model_of_other_spaces_is_refused_before_training(tmp_path):
    other = PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=8, batch_size=8, device="cpu")
    other.save(tmp_path / "pendulum.zip")
    with pytest.raises(SystemExit, match=r"init_from .*\(3,\)/\(1,\) do not match the env's \(18,\)/\(2,\)"):
        _run(tmp_path, "--timesteps", "400", "--init-from", str(tmp_path / "pendulum.zip"))
    assert not (tmp_path / "ppo" / "random_reach_1" / "final_model.zip").exists()


def test_init_from_a_missing_file_is_refused_naming_init_from(tmp_path):
    with pytest.raises(SystemExit, match="init_from .*nothing.zip: no such file"):
        _run(tmp_path, "--init-from", str(tmp_path / "nothing.zip"))


# -- evaluation at the start of a resumed run ---------------------------------------------------------
def test_resume_evaluates_at_its_start_unless_eval_csv_has_that_row(tmp_path):
    _run(tmp_path, "--timesteps", str(2 * ROLLOUT), "--eval-episodes", "1")
    run = tmp_path / "ppo" / "random_reach_1"
    assert _eval_timesteps(run) == [768.0]
    # Interrupted after the first checkpoint: the resumed session starts with an evaluation at 384.
    for name in ("final_model.zip", "summary.json", "checkpoints/model_768_steps.zip"):
        (run / name).unlink()
    assert train_mod.main(["--resume", str(run), "--no-progress"]) == 0
    assert _eval_timesteps(run) == [768.0, 384.0, 768.0]
    # Extending a finished run: its last row is already at 768, so no second one there.
    assert train_mod.main(["--resume", str(run), "--timesteps", str(3 * ROLLOUT), "--no-progress"]) == 0
    assert _eval_timesteps(run) == [768.0, 384.0, 768.0, 1152.0]


def test_a_total_that_is_not_whole_rollouts_is_announced_as_where_training_ends(tmp_path, capsys):
    _run(tmp_path, "--timesteps", "400")
    assert "mdc-train: training to 768 timesteps, the first whole rollout of 384 past 400" in capsys.readouterr().out


def test_a_total_of_whole_rollouts_is_not_announced(tmp_path, capsys):
    _run(tmp_path, "--timesteps", str(2 * ROLLOUT))
    assert "training to" not in capsys.readouterr().out


def test_the_progress_bar_shows_where_training_ends_from_its_start(tmp_path, monkeypatch):
    from mdc_training.callbacks import TqdmProgressCallback

    totals: list[int] = []
    start = TqdmProgressCallback._on_training_start
    end = TqdmProgressCallback._on_training_end

    def record_start(self):
        start(self)
        totals.append(self.bar.total)

    def record_end(self):
        totals.append(self.bar.total)
        end(self)

    monkeypatch.setattr(TqdmProgressCallback, "_on_training_start", record_start)
    monkeypatch.setattr(TqdmProgressCallback, "_on_training_end", record_end)
    argv = ["--log-folder", str(tmp_path), *TINY, "--timesteps", "400"]  # with the bar
    assert train_mod.main([*argv, "--env-kwargs", *ENV_KWARGS, "--params", *PARAMS]) == 0
    assert totals == [768, 768]


def test_the_bar_labels_training_episodes_and_the_eval_line_its_evaluation_episodes():
    from mdc_training.evaluation import Summary, eval_line, training_postfix

    assert training_postfix(1.234, 1.0) == {"train_return": "1.23", "train_success": "1.00"}
    assert training_postfix(1.0, None) == {"train_return": "1.00"}
    learned = Summary(50, 0.76, 2.0, 0.01, 0.0, 1.0, 0.7, 0.1, 0.1, 0.05)
    assert eval_line(1000, learned, None).startswith(
        "eval @ 1000 (50 evaluation episodes, deterministic): success 0.76"
    )


# -- curricula --------------------------------------------------------------------------------------
def test_split_arms_rounds_by_largest_remainder_and_gives_every_scenario_an_arm():
    assert curriculum.split_arms({"a": 1, "b": 1, "c": 1}, 4) == {"a": 2, "b": 1, "c": 1}
    assert curriculum.split_arms({"a": 0.3, "b": 0.7}, 10) == {"a": 3, "b": 7}
    assert curriculum.split_arms({"a": 0.99, "b": 0.01}, 4) == {"a": 3, "b": 1}
    assert curriculum.split_arms({"a": 0.2, "b": 0.8}, 128) == {"a": 26, "b": 102}


@pytest.mark.parametrize("vec", ["batched", "arms"])
def test_curriculum_switches_by_timesteps_and_logs_the_stage(tmp_path, vec):
    _run(tmp_path, "--timesteps", str(3 * ROLLOUT), "--vec", vec, params=(TWO_STAGES,))
    run = tmp_path / "ppo" / "random_reach_1"
    assert curriculum.read_log(run / "curriculum.csv") == [
        {"timesteps": 0, "stage": 0, "reason": "start"},
        {"timesteps": 384, "stage": 1, "reason": "timesteps"},
    ]
    assert _column(run / "progress.csv", "train/curriculum_stage") == [0.0, 1.0, 1.0]


def test_curriculum_switches_when_the_stage_success_rate_is_reached(tmp_path):
    # A 10 m success tolerance: every episode succeeds at its first step, 64 arm-episodes a rollout.
    stages = "curriculum=[{scenarios: {random_reach: 1}, until_success: 0.9}, {scenarios: {paper_reach: 1}}]"
    _run(tmp_path, "--timesteps", str(3 * ROLLOUT), params=(stages,), env_kwargs=("success_tolerance=10",))
    rows = curriculum.read_log(tmp_path / "ppo" / "random_reach_1" / "curriculum.csv")
    # 128 >= 100 episodes of the stage after the second rollout.
    assert rows[1:] == [{"timesteps": 768, "stage": 1, "reason": "success"}]


def test_the_stage_env_runs_the_mixture_with_the_runs_env_kwargs():
    params = {"vec": "batched", "n_arms": 3, "env_kwargs": {"max_cycles": 8, "sensor_range": 0.07}}
    stage = curriculum.Stage({"random_reach": 1.0, "blocking_bars": 2.0})
    venv = train_mod.build_env("shared", "random_reach", params, stage)
    try:
        assert [(v.batch.scenario.name, v.batch.num_arms) for v in venv.venvs] == [
            ("random_reach", 1),
            ("blocking_bars", 2),
        ]
        assert all(m.sensor_range == 0.07 for v in venv.venvs for m in v.batch.arm.modules)
        assert all(v.batch.max_cycles == 8 for v in venv.venvs)
    finally:
        venv.close()


def test_the_bridge_runs_the_mixture_arm_by_arm():
    params = {"vec": "arms", "n_arms": 3, "env_kwargs": {"backend": "kinematic", "sensor_range": 0.07}}
    venv = train_mod.build_env(
        "shared", "random_reach", params, curriculum.Stage({"random_reach": 1, "blocking_bars": 2})
    )
    try:
        assert venv.num_envs == 18
        assert [s.name for s in venv.get_attr("scenario")[::6]] == ["random_reach", "blocking_bars", "blocking_bars"]
        assert all(m.sensor_range == 0.07 for arm in venv.get_attr("arm") for m in arm.modules)
    finally:
        venv.close()


def test_resume_continues_in_the_stage_of_its_checkpoint(tmp_path):
    _run(tmp_path, "--timesteps", str(3 * ROLLOUT), params=(TWO_STAGES,))
    run = tmp_path / "ppo" / "random_reach_1"
    for name in ("final_model.zip", "summary.json", "checkpoints/model_1152_steps.zip"):
        (run / name).unlink()
    assert train_mod.main(["--resume", str(run), "--no-progress"]) == 0
    assert _column(run / "progress_2.csv", "train/curriculum_stage") == [1.0]
    assert len(curriculum.read_log(run / "curriculum.csv")) == 2


def test_begin_drops_switches_after_the_checkpoint_and_skips_stages_already_past(tmp_path):
    stages = curriculum.parse_curriculum(
        [
            {"scenarios": {"random_reach": 1}, "until_timesteps": 100},
            {"scenarios": {"random_reach": 1}, "until_timesteps": 200},
            {"scenarios": {"blocking_bars": 1}},
        ],
        ["random_reach", "blocking_bars"],
        n_arms=1,
    )
    log = tmp_path / "curriculum.csv"
    assert curriculum.begin(stages, log, 0) == 0
    log.write_text("timesteps,stage,reason\n0,0,start\n100,1,timesteps\n200,2,timesteps\n")
    assert curriculum.begin(stages, log, 150) == 1
    assert [r["stage"] for r in curriculum.read_log(log)] == [0, 1]
    assert curriculum.begin(stages, log, 250) == 2  # past stage 1's end: logged on the way
    assert curriculum.read_log(log)[-1] == {"timesteps": 250, "stage": 2, "reason": "timesteps"}


@pytest.mark.parametrize(
    ("stages", "message"),
    [
        (
            "[{scenarios: {random_reach: 1}, until_timesteps: 9}, {scenarios: {nowhere: 1}}]",
            r"curriculum\[1\]\.scenarios: unknown scenario 'nowhere'",
        ),
        ("[{scenarios: {random_reach: 0}}]", r"curriculum\[0\]\.scenarios\.random_reach: weight must be a positive"),
        (
            "[{scenarios: {random_reach: 1}}, {scenarios: {blocking_bars: 1}}]",
            r"curriculum\[0\]: a stage before the last needs",
        ),
        (
            "[{scenarios: {random_reach: 1}, until_timesteps: 900}, {scenarios: {random_reach: 1}, until_timesteps: 900}, {scenarios: {blocking_bars: 1}}]",
            r"curriculum\[1\]\.until_timesteps must exceed the previous stage's \(900\)",
        ),
        (
            "[{scenarios: {random_reach: 1}, until_success: 1.5}, {scenarios: {blocking_bars: 1}}]",
            r"curriculum\[0\]\.until_success must be",
        ),
        ("[{scenarios: {random_reach: 1}, until_timesteps: 9}]", r"curriculum\[0\]: the last stage runs to the end"),
        (
            "[{scenarios: {random_reach: 1, blocking_bars: 1, paper_reach: 1}}]",
            r"curriculum\[0\]\.scenarios: 3 scenarios need at least",
        ),
        ("[{scenario: {random_reach: 1}}]", r"curriculum\[0\]\.scenario is not a stage key"),
    ],
)
def test_bad_curricula_are_refused_naming_the_stage_and_field_before_a_run_starts(tmp_path, stages, message):
    with pytest.raises(SystemExit, match=message):
        _run(tmp_path, params=(f"curriculum={stages}",))
    assert not (tmp_path / "ppo").exists()


def test_a_stage_with_another_number_of_slots_is_refused(monkeypatch):
    # Every scenario has 6 modules today; a scenario with another count would change num_envs.
    monkeypatch.setattr(train_mod, "_module_count", lambda kwargs: 4 if kwargs["scenario"] == "blocking_bars" else 6)
    stages = [
        {"scenarios": {"random_reach": 1}, "until_timesteps": 10},
        {"scenarios": {"random_reach": 1, "blocking_bars": 1}},
    ]
    with pytest.raises(SystemExit, match=r"curriculum\[1\]\.scenarios: 10 slots \(arms x modules\) but stage 0 has 12"):
        train_mod.parse_stages("shared", {"n_arms": 2, "curriculum": stages})


def test_curriculum_is_for_the_shared_env_only():
    params = {"n_arms": 2, "curriculum": [{"scenarios": {"random_reach": 1}}]}
    assert len(train_mod.parse_stages("shared", params)) == 1
    with pytest.raises(SystemExit, match="curriculum works with the shared env only"):
        train_mod.parse_stages("centralized", params)


# -- reward normalization -------------------------------------------------------------------------------
def test_normalize_reward_wraps_the_env_saves_the_statistics_and_resume_continues_them(tmp_path):
    _run(
        tmp_path, "--timesteps", str(2 * ROLLOUT), params=("normalize_reward=true", "normalize_kwargs={clip_reward: 5}")
    )
    run = tmp_path / "ppo" / "random_reach_1"
    assert (run / "checkpoints" / "model_vecnormalize_384_steps.pkl").is_file()
    normalizer = VecNormalize.load(
        str(run / "vecnormalize.pkl"), train_mod.build_env("shared", "random_reach", {"vec": "batched"})
    )
    gamma = yaml.safe_load((run / "config.yml").read_text())["hyperparams"]["gamma"]
    assert (normalizer.norm_obs, normalizer.norm_reward, normalizer.clip_reward, normalizer.gamma) == (
        False,
        True,
        5,
        gamma,
    )
    assert normalizer.ret_rms.count == pytest.approx(768, abs=1e-3)  # one return per slot per step
    normalizer.close()
    for name in ("final_model.zip", "summary.json", "vecnormalize.pkl", "checkpoints/model_768_steps.zip"):
        (run / name).unlink()
    assert train_mod.main(["--resume", str(run), "--timesteps", str(3 * ROLLOUT), "--no-progress"]) == 0
    resumed = VecNormalize.load(
        str(run / "vecnormalize.pkl"), train_mod.build_env("shared", "random_reach", {"vec": "batched"})
    )
    assert resumed.ret_rms.count == pytest.approx(1152, abs=1e-3)  # 384 from the checkpoint, then 768 more
    resumed.close()


def test_without_normalize_reward_nothing_is_wrapped(tmp_path):
    _run(tmp_path, "--timesteps", str(ROLLOUT))
    run = tmp_path / "ppo" / "random_reach_1"
    assert not (run / "vecnormalize.pkl").exists()
    assert not list((run / "checkpoints").glob("*vecnormalize*"))


def test_normalize_kwargs_cannot_turn_on_observation_normalization(tmp_path):
    with pytest.raises(SystemExit, match="normalize_kwargs.norm_obs is fixed"):
        _run(tmp_path, params=("normalize_reward=true", "normalize_kwargs={norm_obs: true}"))


# -- env arguments -------------------------------------------------------------------------------------
@pytest.mark.parametrize("vec", ["arms", "batched"])
def test_module_conveniences_in_env_kwargs_reach_the_training_and_evaluation_envs(vec):
    params = {
        "vec": vec,
        "n_arms": 1,
        "env_kwargs": {"backend": "kinematic", "sensor_range": 0.1, "lengths": [0.1, 0.2, 0.1]},
    }
    venv = train_mod.build_env("shared", "random_reach", params)
    evaluators = train_mod._Evaluators("shared", "random_reach", params)
    try:
        arm = venv.batch.arm if vec == "batched" else venv.get_attr("arm")[0]
        assert venv.num_envs == 3
        assert [(m.sensor_range, m.length) for m in arm.modules] == [(0.1, 0.1), (0.1, 0.2), (0.1, 0.1)]
        assert [m.sensor_range for m in evaluators.env.arm.modules] == [0.1, 0.1, 0.1]
    finally:
        venv.close()
        evaluators.close()


def test_bad_module_conveniences_are_refused_naming_the_field():
    with pytest.raises(SystemExit, match="env_kwargs: lengths has 2 entries but num_modules is 3"):
        train_mod.build_env(
            "shared", "random_reach", {"vec": "batched", "env_kwargs": {"lengths": [0.1, 0.1], "num_modules": 3}}
        )


def test_with_the_new_options_off_the_training_env_steps_as_before():
    from mdc_training.bridge import make_vec_env

    params = {"vec": "batched", "n_arms": 3, "env_kwargs": {"max_cycles": 6}}
    ours = train_mod.build_env("shared", "random_reach", params)
    direct = make_vec_env(num_arms=3, scenario="random_reach", max_cycles=6)
    rng = np.random.default_rng(0)
    try:
        for venv in (ours, direct):
            venv.seed(7)
        np.testing.assert_array_equal(ours.reset(), direct.reset())
        for _ in range(8):
            actions = rng.uniform(-1, 1, (ours.num_envs, 2)).astype(np.float32)
            a, b = ours.step(actions), direct.step(actions)
            np.testing.assert_array_equal(a[0], b[0])
            np.testing.assert_array_equal(a[1], b[1])
    finally:
        ours.close()
        direct.close()


# -- many seeds ----------------------------------------------------------------------------------------
def test_seed_lists_and_ranges():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,2,5") == [0, 2, 5]
    assert parse_seeds("0-1,7") == [0, 1, 7]
    with pytest.raises(ValueError, match="--seeds: seed 1 is given twice"):
        parse_seeds("0-2,1")


def test_an_empty_seed_range_is_refused_naming_seeds(tmp_path):
    with pytest.raises(SystemExit, match="--seeds: 3-2 is an empty range"):
        _run(tmp_path, "--seeds", "3-2")
    assert not (tmp_path / "ppo").exists()


def test_seed_and_seeds_are_exclusive(tmp_path):
    with pytest.raises(SystemExit):
        _run(tmp_path, "--seed", "1", "--seeds", "0-1")


def test_seeds_train_one_run_each_and_resume_skips_the_finished_ones(tmp_path, capsys):
    _run(tmp_path, "--timesteps", str(2 * ROLLOUT), "--seeds", "0-1", "--jobs", "1")
    sweep_dir = tmp_path / "ppo" / "random_reach_1"
    assert yaml.safe_load((sweep_dir / "sweep.yml").read_text())["seeds"] == [0, 1]
    assert [yaml.safe_load((sweep_dir / f"seed_{s}" / "config.yml").read_text())["seed"] for s in (0, 1)] == [0, 1]
    first, second = (_parameters(PPO.load(sweep_dir / f"seed_{s}" / "final_model.zip", device="cpu")) for s in (0, 1))
    assert not all(torch.equal(first[k], second[k]) for k in first)
    summary = json.loads((sweep_dir / "sweep_summary.json").read_text())
    assert [(r["seed"], r["num_timesteps"]) for r in summary["seeds"]] == [(0, 768), (1, 768)]
    assert "mdc-train: seed 1: 768 timesteps, no evaluation" in capsys.readouterr().out

    # Seed 1 interrupted after its first checkpoint: resumed; seed 0 finished: left alone.
    finished = (sweep_dir / "seed_0" / "summary.json").read_text()
    for name in ("final_model.zip", "summary.json", "checkpoints/model_768_steps.zip"):
        (sweep_dir / "seed_1" / name).unlink()
    assert train_mod.main(["--resume", str(sweep_dir), "--no-progress"]) == 0
    assert (sweep_dir / "seed_0" / "summary.json").read_text() == finished
    assert len((sweep_dir / "seed_0" / "command.txt").read_text().splitlines()) == 1
    assert len((sweep_dir / "seed_1" / "command.txt").read_text().splitlines()) == 2
    assert json.loads((sweep_dir / "seed_1" / "summary.json").read_text())["num_timesteps"] == 768
    assert len((sweep_dir / "command.txt").read_text().splitlines()) == 2
    # A seed never begun (its directory gone) is started.
    shutil.rmtree(sweep_dir / "seed_1")
    assert train_mod.main(["--resume", str(sweep_dir), "--no-progress"]) == 0
    assert len((sweep_dir / "seed_1" / "command.txt").read_text().splitlines()) == 1
    assert json.loads((sweep_dir / "seed_1" / "summary.json").read_text())["num_timesteps"] == 768
    assert (sweep_dir / "seed_0" / "summary.json").read_text() == finished


def test_jobs_train_seeds_in_subprocesses_with_the_same_results_as_in_process(tmp_path):
    _run(tmp_path / "sweep", "--timesteps", str(ROLLOUT), "--seeds", "0,3", "--jobs", "2")
    _run(tmp_path / "single", "--timesteps", str(ROLLOUT), "--seed", "3")
    in_subprocess = _parameters(PPO.load(tmp_path / "sweep/ppo/random_reach_1/seed_3/final_model.zip", device="cpu"))
    in_process = _parameters(PPO.load(tmp_path / "single/ppo/random_reach_1/final_model.zip", device="cpu"))
    assert all(torch.equal(in_subprocess[k], in_process[k]) for k in in_process)
    summary = json.loads((tmp_path / "sweep/ppo/random_reach_1/sweep_summary.json").read_text())
    assert [(r["seed"], r["num_timesteps"]) for r in summary["seeds"]] == [(0, ROLLOUT), (3, ROLLOUT)]

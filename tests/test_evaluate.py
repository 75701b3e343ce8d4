"""The evaluation toolkit: metrics, seeding, tables, JSON/CSV, the CLI, SB3 models, figures and video."""

import csv
import json
import shutil
import subprocess
import sys
import types
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import mdc_baselines.evaluate as evaluate
from mdc_baselines.evaluate import (
    EpisodeResult,
    SB3Policy,
    aggregate,
    env_arguments,
    evaluate_command,
    format_table,
    load_sb3_model,
    main,
    parse_env_kwargs,
    run_episode,
    run_episodes,
    table_row,
    write_csv,
    write_json,
)
from mdc_baselines.mdc import MDCController
from mdc_baselines.reference import DLSController, ZeroPolicy
from mdc_env.arm import SIMULATION_MODULE
from mdc_env.env import OBS_DIM, ModularArmEnv


def test_metrics_of_a_successful_episode_are_consistent(make_env):
    env = make_env(scenario="random_reach")
    result = run_episode(env, MDCController(), seed=1, record=True)
    traj = result.trajectory
    assert result.success
    assert result.time_to_goal_s == pytest.approx(result.steps * env.control_dt)
    assert result.final_distance_mm <= 10.0
    straight = np.linalg.norm(traj.end_effector[-1] - traj.end_effector[0]) * 1000
    assert result.path_length_mm >= straight - 1e-6
    assert result.min_clearance_mm is None  # no obstacles
    assert result.success_without_contact and result.contact_events == 0 and result.contact_time_s == 0.0
    goal_from_base = np.linalg.norm(traj.goal - np.array(env.arm.base_position))
    assert result.goal_reach_fraction == pytest.approx(goal_from_base / env.arm.reach)
    step_speeds = np.linalg.norm(np.diff(traj.end_effector, axis=0), axis=1) / env.control_dt * 1000
    assert result.peak_speed_mm_s == pytest.approx(step_speeds.max())
    assert traj.angles.shape == (result.steps + 1, 6, 2) and traj.times[-1] == pytest.approx(result.time_to_goal_s)


def test_failed_episode_reports_no_time_and_the_contacts_with_obstacles(make_env):
    env = make_env(scenario="blocking_bars", max_cycles=40)
    result = run_episode(env, MDCController(avoidance="off"), seed=1)
    assert not result.success and result.time_to_goal_s is None
    assert result.steps == 40 and result.min_clearance_mm is not None
    assert result.contacts >= result.contact_steps > 0  # seed 1: the arm drives into the bar
    assert not result.success_without_contact


def test_the_same_seed_gives_every_policy_the_same_episode(make_env):
    for seed in (0, 4):
        starts = []
        for policy in (MDCController(), DLSController(), ZeroPolicy()):
            traj = run_episode(make_env(scenario="blocking_bars"), policy, seed=seed, record=True).trajectory
            starts.append((traj.angles[0], traj.goal, traj.obstacles))
        for angles, goal, obstacles in starts[1:]:
            np.testing.assert_array_equal(angles, starts[0][0])
            np.testing.assert_array_equal(goal, starts[0][1])
            assert obstacles == starts[0][2]


def test_aggregate_and_table():
    results = run_episodes(MDCController(), "random_reach", 3, seed=0)
    summary = aggregate(results)
    assert summary["episodes"] == 3 and summary["success_rate"] == pytest.approx(np.mean([r.success for r in results]))
    times = [r.time_to_goal_s for r in results if r.success]
    assert summary["time_to_goal_s_mean"] == pytest.approx(np.mean(times))
    row = table_row("mdc", "random_reach", summary)
    text = format_table([row])
    markdown = format_table([row], markdown=True)
    assert "random_reach" in text and "±" in text
    assert markdown.startswith("| policy |") and markdown.count("\n") == 2


def test_cli_without_arguments_runs_mdc_on_paper_reach_and_writes_a_picture(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([]) == 0
    out = capsys.readouterr().out
    assert "mdc on paper_reach (seed 0): success=yes" in out and "final distance" in out
    picture = tmp_path / "mdc_paper_reach.png"
    assert picture.exists() and picture.stat().st_size > 30_000


def test_cli_writes_json_and_csv_rows_per_episode(tmp_path):
    args = ["--policy", "dls", "--scenario", "random_reach", "--episodes", "3", "--seed", "10"]
    args += ["--json", str(tmp_path / "o.json"), "--csv", str(tmp_path / "o.csv"), "--no-progress"]
    results = evaluate_command(args, out=lambda _: None)
    data = json.loads((tmp_path / "o.json").read_text())
    assert [row["seed"] for row in data["episodes"]] == [10, 11, 12]
    assert data["complete"] is True
    assert data["summary"]["episodes"] == 3 and data["meta"]["policy"] == "dls"
    assert data["episodes"][0]["min_clearance_mm"] is None
    with open(tmp_path / "o.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 3 and float(rows[1]["final_distance_mm"]) == pytest.approx(results[1].final_distance_mm)


def test_cli_plots_and_video_are_written_headless(tmp_path):
    import imageio.v3 as iio

    figures, video = tmp_path / "figs", tmp_path / "run.gif"
    args = ["--scenario", "paper_two_bars", "--max-cycles", "12", "--plots", str(figures), "--video", str(video)]
    results = evaluate_command(args, out=lambda _: None)
    names = sorted(p.name for p in figures.iterdir())
    stem = "mdc_paper_two_bars"
    assert names == sorted(f"{stem}{suffix}.png" for suffix in ("", "_path", "_angles", "_end_effector", "_proximity"))
    for path in figures.iterdir():
        assert path.stat().st_size > 20_000
        assert iio.improps(path).shape[0] >= 400  # height in pixels
    props = iio.improps(video)
    assert props.shape == (results[0].steps + 1, 480, 640, 3)  # reset frame + one per step, default size
    frames = iio.imread(video)
    assert frames[0].std() > 1.0  # not a blank picture


def test_cli_size_sets_the_video_frame_size(tmp_path):
    import imageio.v3 as iio

    video = tmp_path / "run.gif"
    args = ["--max-cycles", "3", "--no-picture", "--video", str(video), "--size", "200x150", "--frame-every", "2"]
    lines = []
    evaluate_command(args, out=lines.append)
    assert iio.improps(video).shape == (2, 150, 200, 3)  # samples 0 and 2 of 4
    assert f"wrote {video} (2 frames, 200x150)" in lines
    assert not list(tmp_path.glob("*.png"))


@pytest.mark.parametrize("size", ["0x10", "abc", "640", "640x", "x480", "63x480", "640x5000", "-640x480", "6.4x4.8"])
def test_cli_refuses_a_bad_video_size_naming_size(capsys, tmp_path, size):
    _usage_error(capsys, ["--video", str(tmp_path / "v.gif"), "--size", size], "--size")


def test_cli_refuses_size_without_video(capsys):
    _usage_error(capsys, ["--size", "200x150"], "--size", "--video")


class _BoxEnv(gym.Env):
    """Just the spaces SB3 needs to build a model."""

    def __init__(self, obs_dim, act_dim):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (act_dim,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, True, False, {}


def _tiny_model(cls, obs_dim, act_dim, path):
    kwargs = {"n_steps": 8, "batch_size": 8} if cls.__name__ == "PPO" else {"buffer_size": 16}
    model = cls("MlpPolicy", _BoxEnv(obs_dim, act_dim), policy_kwargs={"net_arch": [8]}, device="cpu", **kwargs)
    model.save(path)
    return path


def test_an_untrained_decentralized_ppo_runs_through_the_cli(tmp_path):
    PPO = pytest.importorskip("stable_baselines3").PPO

    path = _tiny_model(PPO, OBS_DIM, 2, tmp_path / "ppo.zip")
    model = load_sb3_model(path)
    assert isinstance(model, PPO)
    args = ["--policy", str(path), "--scenario", "paper_reach", "--max-cycles", "5", "--json", str(tmp_path / "p.json")]
    results = evaluate_command(args + ["--no-picture"], out=lambda _: None)
    assert results[0].steps == 5 and results[0].policy == "ppo"
    assert json.loads((tmp_path / "p.json").read_text())["episodes"][0]["steps"] == 5


def test_a_decentralized_model_gets_each_modules_own_observation(tmp_path):
    PPO = pytest.importorskip("stable_baselines3").PPO

    policy = SB3Policy(load_sb3_model(_tiny_model(PPO, OBS_DIM, 2, tmp_path / "ppo.zip")))
    assert policy.decentralized
    obs = {f"module_{i}": np.random.default_rng(i).normal(size=OBS_DIM).astype(np.float32) for i in range(4)}
    actions = policy.act(obs)
    for agent, o in obs.items():
        np.testing.assert_allclose(actions[agent], policy.predict(o)[0], rtol=1e-5, atol=1e-6)


def test_a_centralized_sac_is_fed_the_global_state(tmp_path, make_env):
    SAC = pytest.importorskip("stable_baselines3").SAC

    env = make_env(scenario="random_reach")
    path = _tiny_model(SAC, env.state_space.shape[0], 12, tmp_path / "sac.zip")
    policy = SB3Policy(load_sb3_model(path))
    assert not policy.decentralized and type(policy.model).__name__ == "SAC"
    obs, _ = env.reset(seed=0)
    policy.reset(env)
    actions = policy.act(obs)
    expected = policy.model.predict(env.state(), deterministic=True)[0].reshape(6, 2)
    for k, agent in enumerate(env.possible_agents):
        np.testing.assert_allclose(actions[agent], expected[k], rtol=1e-5)


def test_cli_runs_on_the_kinematic_backend_too(tmp_path):
    args = ["--scenario", "paper_long_third_link", "--backend", "kinematic", "--json", str(tmp_path / "k.json")]
    results = evaluate_command(args + ["--no-picture"], out=lambda _: None)
    assert results[0].success
    assert json.loads((tmp_path / "k.json").read_text())["meta"]["backend"] == "kinematic"


def test_unknown_policy_names_are_rejected(capsys):
    _usage_error(capsys, ["--policy", "telepathy"], "--policy")


def _usage_error(capsys, argv, *names):
    """``argv`` is rejected like argparse does: exit code 2, one ``mdc-eval: error:`` line naming ``names``."""
    with pytest.raises(SystemExit) as raised:
        evaluate_command(argv, out=lambda _: None)
    assert raised.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    last = err.splitlines()[-1]
    assert last.startswith("mdc-eval: error: ")
    for name in names:
        assert name in last
    return last


def _result(**changes):
    """An EpisodeResult with plain values, for summary and file tests that need no env."""
    values = dict(
        scenario="blocking_bars",
        policy="p",
        seed=0,
        success=True,
        success_without_contact=True,
        time_to_goal_s=2.0,
        final_distance_mm=5.0,
        path_length_mm=100.0,
        peak_speed_mm_s=50.0,
        goal_reach_fraction=0.5,
        min_clearance_mm=10.0,
        contacts=0,
        contact_steps=0,
        contact_events=0,
        contact_time_s=0.0,
        saturations=0,
        failed_modules=0,
        steps=20,
        episode_return=1.0,
    )
    values.update(changes)
    return EpisodeResult(**values)


# -- contact metrics, medians, tables --------------------------------------------------------------------
def test_contact_events_count_the_starts_of_contact_and_contact_time_its_duration(make_env):
    env = make_env(scenario="blocking_bars", max_cycles=60, backend="kinematic")
    per_step = []
    step = env.step

    def recording_step(actions):
        out = step(actions)
        per_step.append(out[4]["module_0"]["collisions"] > 0)
        return out

    env.step = recording_step
    result = run_episode(env, MDCController(avoidance="off"), seed=1)
    starts = sum(now and not before for before, now in zip([False] + per_step[:-1], per_step, strict=True))
    assert result.contact_steps == sum(per_step) > 0
    assert result.contact_events == starts >= 1
    assert result.contact_time_s == pytest.approx(result.contact_steps * env.control_dt)
    assert not result.success_without_contact


def test_aggregate_gives_medians_and_contact_free_success_under_both_names():
    results = [
        _result(seed=0, time_to_goal_s=1.0),
        _result(seed=1, time_to_goal_s=2.0, contacts=3, contact_steps=2, contact_events=1, contact_time_s=0.1),
        _result(seed=2, time_to_goal_s=9.0, success_without_contact=True),
        _result(seed=3, success=False, success_without_contact=False, time_to_goal_s=None, contact_time_s=0.5),
    ]
    results[1].success_without_contact = False
    summary = aggregate(results)
    assert summary["time_to_goal_s_median"] == 2.0 and summary["time_to_goal_s_mean"] == pytest.approx(4.0)
    assert summary["success_without_contact_rate"] == summary["collision_free_success_rate"] == 0.5
    assert summary["contact_time_s_mean"] == pytest.approx(0.15) and summary["contact_time_s_median"] == 0.05
    assert summary["contact_events_mean"] == 0.25
    numeric = ("final_distance_mm", "path_length_mm", "min_clearance_mm", "contacts", "contact_steps", "steps")
    assert all(f"{key}_median" in summary for key in numeric)


def test_table_shows_median_time_and_contact_time_columns():
    summary = aggregate([_result(time_to_goal_s=1.0, contact_time_s=0.2), _result(time_to_goal_s=3.0)])
    row = table_row("mdc", "blocking_bars", summary)
    assert row["time_median"] == "2.0" and row["time"] == "2.0 ± 1.0"
    assert row["contact_time"] == "0.10 ± 0.10"
    head = format_table([row], markdown=True).splitlines()[0]
    assert "| time to goal (s) | median time to goal (s) |" in head and "contact time (s)" in head


def test_table_row_accepts_a_summary_written_before_the_new_metrics():
    old = {k: v for k, v in aggregate([_result()]).items() if "median" not in k and "contact_time" not in k}
    del old["success_without_contact_rate"]
    row = table_row("mdc", "blocking_bars", old)
    assert row["clean"] == "100 %" and row["time_median"] == "—" and row["contact_time"] == "—"


# -- env arguments ---------------------------------------------------------------------------------------
def test_env_kwargs_values_are_python_literals_or_plain_strings():
    parsed = parse_env_kwargs(["control_dt=0.05", "lengths=[0.1, 0.3]", "backend=kinematic", "goal=None"])
    assert parsed == {"control_dt": 0.05, "lengths": [0.1, 0.3], "backend": "kinematic", "goal": None}
    for bad in (["control_dt"], ["=1"], ["a b=1"], ["x=1", "x=2"]):
        with pytest.raises(ValueError):
            parse_env_kwargs(bad)


def test_module_conveniences_change_every_module_of_the_scenarios_own_arm():
    kwargs = env_arguments("paper_long_third_link", {"sensor_range": 0.1, "control_dt": 0.05})
    assert kwargs["control_dt"] == 0.05
    assert [m.sensor_range for m in kwargs["modules"]] == [0.1] * 6
    assert [m.length for m in kwargs["modules"]] == [0.1, 0.1, 0.3, 0.1, 0.1, 0.1]  # its long link kept
    lengths = env_arguments("paper_reach", {"lengths": [0.2, 0.1, 0.15], "radius": 0.02})["modules"]
    assert [m.length for m in lengths] == [0.2, 0.1, 0.15] and {m.radius for m in lengths} == {0.02}
    eight = env_arguments("paper_reach", {"num_modules": 8, "sensor_range": 0.08})
    assert "num_modules" not in eight and len(eight["modules"]) == 8
    assert env_arguments("paper_reach", {"max_cycles": 5}) == {"max_cycles": 5}  # nothing to resolve


def test_cli_env_kwargs_reach_the_env_and_the_json(tmp_path):
    args = ["--scenario", "random_reach", "--backend", "kinematic", "--no-progress", "--episodes", "2"]
    args += ["--env-kwargs", "control_dt=0.05", "max_cycles=4", "--env-kwargs", "lengths=[0.1, 0.2, 0.3]"]
    args += ["sensor_range=0.1", "--json", str(tmp_path / "e.json")]
    results = evaluate_command(args, out=lambda _: None)
    assert [r.steps for r in results] == [4, 4]
    meta = json.loads((tmp_path / "e.json").read_text())["meta"]
    assert meta["control_dt"] == 0.05 and meta["max_cycles"] == 4 and meta["backend"] == "kinematic"
    assert meta["env_kwargs"]["lengths"] == [0.1, 0.2, 0.3] and meta["env_kwargs"]["sensor_range"] == 0.1


def test_cli_env_kwargs_change_the_arm_that_is_run(tmp_path):
    args = ["--scenario", "paper_reach", "--backend", "kinematic", "--picture", str(tmp_path / "p.png")]
    args += ["--env-kwargs", "lengths=[0.1,0.1,0.3,0.1,0.1,0.1]", "sensor_range=0.1", "max_cycles=2"]
    traj = evaluate_command(args, out=lambda _: None)[0].trajectory
    assert list(traj.arm.lengths) == [0.1, 0.1, 0.3, 0.1, 0.1, 0.1]
    assert {m.sensor_range for m in traj.arm.modules} == {0.1}
    assert traj.arm.modules[0] == SIMULATION_MODULE.with_changes(sensor_range=0.1)


@pytest.mark.parametrize(
    ("pairs", "named"),
    [
        (["control_dt"], "control_dt"),
        (["warp_speed=9"], "warp_speed"),
        (["control_dt=-1"], "control_dt"),
        (["physics_dt=fast"], "physics_dt"),
        (["sensor_range=-0.1"], "sensor_range"),
        (["lengths=[0.1, 0.2]", "num_modules=3"], "lengths"),
        (["lengths=0.1"], "lengths"),
        (["max_cycles=0"], "max_cycles"),
        (["backend=warp"], "backend"),
    ],
)
def test_bad_env_kwargs_are_one_line_usage_errors_naming_the_field(capsys, tmp_path, pairs, named):
    _usage_error(capsys, ["--json", str(tmp_path / "x.json"), "--env-kwargs", *pairs], named)
    assert not (tmp_path / "x.json").exists()


def test_env_kwargs_must_agree_with_the_backend_and_max_cycles_flags(capsys):
    _usage_error(capsys, ["--backend", "kinematic", "--env-kwargs", "backend=pybullet"], "--backend")
    _usage_error(capsys, ["--max-cycles", "3", "--env-kwargs", "max_cycles=4"], "--max-cycles")


# -- other bad input ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--avoidance", "telekinesis"], "--avoidance"),
        (["--tau-ee", "-1"], "--tau-ee"),
        (["--tau-growth", "nan"], "--tau-growth"),
        (["--broadcast-depth", "0", "--broadcast"], "--broadcast-depth"),
        (["--avoidance", "off", "--broadcast"], "--broadcast"),
        (["--policy", "dls", "--avoidance", "off"], "--avoidance"),
        (["--episodes", "0"], "--episodes"),
        (["--frame-every", "0"], "--frame-every"),
        (["--torch-threads", "0"], "--torch-threads"),
        (["--policy", "planner", "--planner-time-budget", "0"], "--planner-time-budget"),
        (["--policy", "planner", "--planner-time-budget", "-2"], "--planner-time-budget"),
        (["--policy", "missing_model.zip"], "missing_model.zip"),
    ],
)
def test_bad_options_are_one_line_usage_errors(capsys, argv, named):
    _usage_error(capsys, argv, named)


@pytest.mark.parametrize("missing", ["torch", "stable_baselines3"])
def test_a_saved_model_without_the_train_extra_is_a_one_line_usage_error(capsys, tmp_path, monkeypatch, missing):
    model = tmp_path / "model.zip"
    model.write_bytes(b"PK")
    monkeypatch.setitem(sys.modules, missing, None)  # importing it raises ImportError, as where it is absent
    _usage_error(capsys, ["--policy", str(model)], "train extra", "pip install")


# -- seeds files -------------------------------------------------------------------------------------------
def test_seeds_file_runs_exactly_the_listed_seeds(tmp_path):
    verified = tmp_path / "verified.json"
    verified.write_text(json.dumps({"scenario": "random_reach", "verified_seeds": [7, 3, 11], "note": "x"}))
    args = ["--scenario", "random_reach", "--backend", "kinematic", "--max-cycles", "3", "--no-progress"]
    lines = []
    results = evaluate_command(args + ["--seeds-file", str(verified), "--json", str(tmp_path / "s.json")], lines.append)
    assert [r.seed for r in results] == [7, 3, 11]
    meta = json.loads((tmp_path / "s.json").read_text())["meta"]
    assert meta["seeds"] == [7, 3, 11] and meta["seeds_file"] == str(verified) and meta["seed"] is None
    assert any("3 listed in" in line for line in lines) and any("success w/o contact" in line for line in lines)
    plain = tmp_path / "plain.json"
    plain.write_text("[4, 2, 8]")
    results = evaluate_command(args + ["--seeds-file", str(plain), "--episodes", "2"], out=lambda _: None)
    assert [r.seed for r in results] == [4, 2]


def _verified_set(path, scenario, seeds, **env_kwargs):
    """A verified-set file as mdc_baselines.solvable writes it: seeds with their episodes' fingerprints."""
    from mdc_baselines.solvable import episode_fingerprint

    env = ModularArmEnv(scenario, backend="kinematic", **env_kwargs)
    records = []
    for seed in seeds:
        env.reset(seed=seed)
        records.append({"seed": seed, "fingerprint": episode_fingerprint(env.episode), "verified": True})
    env.close()
    path.write_text(json.dumps({"scenario": scenario, "verified_seeds": list(seeds), "episodes": records}))
    return path


def test_verified_seeds_run_when_they_still_draw_the_verified_episodes(tmp_path):
    path = _verified_set(tmp_path / "v.json", "blocking_bars", [10000, 10001])
    args = ["--scenario", "blocking_bars", "--backend", "kinematic", "--max-cycles", "2", "--no-progress"]
    args += ["--seeds-file", str(path), "--json", str(tmp_path / "o.json")]
    assert [r.seed for r in evaluate_command(args, out=lambda _: None)] == [10000, 10001]
    assert json.loads((tmp_path / "o.json").read_text())["meta"]["seeds_file_episodes_checked"] == 2


def test_verified_seeds_that_now_draw_other_episodes_are_refused(capsys, tmp_path):
    path = _verified_set(tmp_path / "v.json", "blocking_bars", [10000, 10001])
    args = ["--scenario", "blocking_bars", "--seeds-file", str(path), "--env-kwargs", "num_modules=7"]
    _usage_error(capsys, args, "--seeds-file", "2 of 2 seeds draw other episodes")


@pytest.mark.parametrize(
    ("content", "says"),
    [
        ("{not json", "not JSON"),
        ('{"seeds": [1]}', "verified_seeds"),
        ('{"verified_seeds": []}', "non-empty"),
        ('{"verified_seeds": [1, "2"]}', "integers"),
        ('{"verified_seeds": [1, 1]}', "more than once"),
        ('{"scenario": "blocking_bars", "verified_seeds": [1]}', "blocking_bars"),
    ],
)
def test_a_bad_seeds_file_is_a_usage_error_saying_what_is_wrong(capsys, tmp_path, content, says):
    path = tmp_path / "seeds.json"
    path.write_text(content)
    _usage_error(capsys, ["--scenario", "random_reach", "--seeds-file", str(path)], "--seeds-file", says)


def test_seeds_file_excludes_seed_and_bounds_episodes(capsys, tmp_path):
    path = tmp_path / "seeds.json"
    path.write_text("[1, 2]")
    _usage_error(capsys, ["--seeds-file", str(path), "--seed", "3"], "--seed")
    _usage_error(capsys, ["--seeds-file", str(path), "--episodes", "3"], "--episodes")
    _usage_error(capsys, ["--seeds-file", str(tmp_path / "nowhere.json")], "--seeds-file")


# -- policy hooks and the planner --------------------------------------------------------------------------
class _InfoPolicy(ZeroPolicy):
    """Holds still and reports scalars about its episode, like a planner does."""

    name = "info"

    def reset(self, env=None, seed=None):
        self.seed = seed

    def episode_info(self):
        return {"plan_status": "solved" if self.seed % 2 else "timeout", "plan_time_s": np.float64(self.seed / 10)}


def test_a_policys_episode_info_lands_in_rows_json_csv_and_the_summary(tmp_path):
    results = run_episodes(
        _InfoPolicy(), "random_reach", 3, seed=1, env_kwargs={"max_cycles": 2, "backend": "kinematic"}
    )
    assert results[0].extra == {"plan_status": "solved", "plan_time_s": 0.1}
    assert type(results[0].extra["plan_time_s"]) is float
    summary = aggregate(results)
    assert summary["plan_status_counts"] == {"solved": 2, "timeout": 1}
    assert summary["plan_time_s_median"] == pytest.approx(0.2)
    write_csv(tmp_path / "r.csv", results)
    with open(tmp_path / "r.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [row["plan_status"] for row in rows] == ["solved", "timeout", "solved"]
    write_json(tmp_path / "r.json", {}, results)
    assert json.loads((tmp_path / "r.json").read_text())["episodes"][2]["plan_time_s"] == pytest.approx(0.3)


def test_episode_info_may_not_reuse_a_metric_name(make_env):
    class Clashing(ZeroPolicy):
        def episode_info(self):
            return {"success": True}

    with pytest.raises(ValueError, match="success"):
        run_episode(make_env(scenario="random_reach", max_cycles=1, backend="kinematic"), Clashing(), seed=0)


@pytest.fixture
def fake_planner(monkeypatch):
    """A stand-in ``mdc_baselines.planner`` module recording how the CLI built its controller."""
    built = []

    class PlannerController(ZeroPolicy):
        name = "planner"

        def __init__(self, time_budget_s=5.0, margin_m=0.02, seed=None):
            self.time_budget_s = time_budget_s
            built.append(self)

        def episode_info(self):
            return {"planner_status": "solved", "planner_solvable": True, "planner_time_s": 0.01}

    monkeypatch.setitem(
        sys.modules, "mdc_baselines.planner", types.SimpleNamespace(PlannerController=PlannerController)
    )
    return built


def test_planner_policy_is_built_with_the_time_budget_and_reports_its_status(tmp_path, fake_planner):
    args = ["--policy", "planner", "--planner-time-budget", "0.5", "--scenario", "random_obstacles"]
    args += ["--backend", "kinematic", "--max-cycles", "2", "--json", str(tmp_path / "p.json"), "--no-picture"]
    results = evaluate_command(args, out=lambda _: None)
    assert fake_planner[0].time_budget_s == 0.5
    data = json.loads((tmp_path / "p.json").read_text())
    assert data["episodes"][0]["planner_status"] == "solved" and data["meta"]["planner_time_budget_s"] == 0.5
    assert results[0].policy == "planner[time_budget_s=0.5]"


def test_planner_policy_without_the_planner_module_is_a_usage_error(capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "mdc_baselines.planner", None)  # import fails as if the file were missing
    _usage_error(capsys, ["--policy", "planner"], "baselines/planner.py")


def test_the_real_planner_runs_through_the_cli(tmp_path):
    pytest.importorskip("mdc_baselines.planner")
    args = ["--policy", "planner", "--planner-time-budget", "1", "--scenario", "random_obstacles", "--max-cycles", "5"]
    results = evaluate_command(args + ["--json", str(tmp_path / "p.json"), "--no-picture"], out=lambda _: None)
    assert results[0].steps <= 5
    row = json.loads((tmp_path / "p.json").read_text())["episodes"][0]
    assert row["planner_status"] in {"solved", "timeout", "unreachable"} and "planner_time_s" in row


# -- torch threads -----------------------------------------------------------------------------------------
@pytest.fixture
def torch_threads():
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    yield torch
    torch.set_num_threads(before)


def test_a_saved_model_is_evaluated_with_one_torch_thread_unless_told(tmp_path, torch_threads):
    PPO = pytest.importorskip("stable_baselines3").PPO

    path = _tiny_model(PPO, OBS_DIM, 2, tmp_path / "ppo.zip")
    args = ["--policy", str(path), "--max-cycles", "1", "--backend", "kinematic", "--no-picture"]
    torch_threads.set_num_threads(2)
    evaluate_command(args, out=lambda _: None)
    assert torch_threads.get_num_threads() == 1
    evaluate_command(args + ["--torch-threads", "2", "--json", str(tmp_path / "t.json")], out=lambda _: None)
    assert torch_threads.get_num_threads() == 2
    assert json.loads((tmp_path / "t.json").read_text())["meta"]["torch_threads"] == 2


# -- failed and interrupted runs ---------------------------------------------------------------------------
def _failing_run_episode(monkeypatch, failing_seed, error):
    real = evaluate.run_episode

    def run_episode(env, policy, seed, **kwargs):
        if seed == failing_seed:
            raise error
        return real(env, policy, seed, **kwargs)

    monkeypatch.setattr(evaluate, "run_episode", run_episode)


@pytest.mark.parametrize(
    ("error", "code", "says"),
    [(RuntimeError("solver\nexploded"), 1, "RuntimeError: solver exploded"), (KeyboardInterrupt(), 130, "interrupted")],
)
def test_a_run_that_stops_early_leaves_json_marked_incomplete_and_no_csv(
    tmp_path, monkeypatch, capsys, error, code, says
):
    out_json, out_csv = tmp_path / "o.json", tmp_path / "o.csv"
    out_json.write_text('{"complete": true}')  # an earlier run's file must not survive as if it were this run's
    _failing_run_episode(monkeypatch, 12, error)
    args = ["--scenario", "random_reach", "--backend", "kinematic", "--max-cycles", "2", "--episodes", "4"]
    args += ["--seed", "10", "--json", str(out_json), "--csv", str(out_csv), "--no-progress"]
    with pytest.raises(SystemExit) as raised:
        evaluate_command(args, out=lambda _: None)
    assert raised.value.code == code
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("mdc-eval: error: ") and says in err
    assert "seed 12" in err and "2 finished" in err and "incomplete" in err
    data = json.loads(out_json.read_text())
    assert data["complete"] is False and says in data["error"] and data["failed_seed"] == 12
    assert [row["seed"] for row in data["episodes"]] == [10, 11] and data["summary"]["episodes"] == 2
    assert not out_csv.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.json"]  # no temporary files left


def test_a_failed_write_keeps_the_previous_file_and_leaves_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "o.json"
    write_json(path, {"run": 1}, [_result()])
    before = path.read_text()

    def broken_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(evaluate.os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        write_json(path, {"run": 2}, [_result(), _result(seed=1)])
    assert path.read_text() == before and [p.name for p in tmp_path.iterdir()] == ["o.json"]


def test_outputs_that_cannot_be_written_are_rejected_before_the_run(capsys, tmp_path):
    _usage_error(capsys, ["--json", str(tmp_path)], "--json", "directory")
    same = str(tmp_path / "o.txt")
    _usage_error(capsys, ["--json", same, "--csv", same], "--json and --csv")


@pytest.mark.slow
def test_reproduce_writes_the_paper_figures_and_table(tmp_path):
    from mdc_baselines.reproduce import reproduce_command

    args = ["--out", str(tmp_path), "--skip-benchmark", "--skip-sweep", "--skip-obstacles"]
    data = reproduce_command(args, log=lambda _: None)
    text = (tmp_path / "results.md").read_text()
    for scenario in ("paper_reach", "paper_long_third_link", "paper_link_failure", "paper_two_bars"):
        assert (tmp_path / f"mdc_{scenario}_path.png").stat().st_size > 20_000
        assert f"| mdc | {scenario} |" in text
    assert (tmp_path / "mdc_paper_two_bars.gif").exists()
    for stem in ("mdc-off", "mdc-repel-broadcast"):
        assert (tmp_path / f"{stem}_blocking_bars_seed0.png").stat().st_size > 20_000
    assert json.loads((tmp_path / "results.json").read_text())["paper"][0]["summary"]["success_rate"] == 1.0
    assert data["command"].startswith("mdc-eval reproduce")


def test_planner_on_an_unreachable_goal_says_so_in_one_line(capsys):
    pytest.importorskip("ompl")
    from mdc_baselines.evaluate import main

    assert main(["--policy", "planner", "--env-kwargs", "goal=[5,0,0]", "--no-picture", "--backend", "kinematic"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert "planner: unreachable, no collision-free pose puts the end effector at the goal" in line


def test_a_model_trained_with_neighbour_messages_runs_with_its_cards_env_kwargs(tmp_path):
    stable_baselines3 = pytest.importorskip("stable_baselines3")
    from mdc_training.bridge import make_vec_env

    # neighbour_hops=2 on six modules: 54 entries per module, also the size of the arm's global state.
    venv = make_vec_env(num_arms=1, scenario="random_reach", neighbour_hops=2)
    path = tmp_path / "messages.zip"
    stable_baselines3.PPO("MlpPolicy", venv, n_steps=8, batch_size=48, device="cpu").save(path)
    out = tmp_path / "run.json"
    common = ["--policy", str(path), "--backend", "kinematic", "--max-cycles", "3", "--no-picture", "--json", str(out)]
    with pytest.raises(SystemExit):  # without the card the env gives 18 entries: a one-line refusal
        main(common)
    path.with_suffix(".json").write_text(json.dumps({"env_kwargs": {"neighbour_hops": 2}}))
    assert main(common) == 0
    assert json.loads(out.read_text())["meta"]["env_kwargs"] == {
        "neighbour_hops": 2,
        "backend": "kinematic",
        "max_cycles": 3,
    }


# -- what a run leaves in a checkout -------------------------------------------------------------------------
def _git(*args):
    """``git -C <repository root> *args`` (skips the test outside a git checkout)."""
    root = Path(__file__).resolve().parents[1]
    git = shutil.which("git")
    if git is None or not (root / ".git").exists():
        pytest.skip("needs git and a git checkout")
    return subprocess.run([git, "-C", str(root), *args], capture_output=True, text=True, check=False)


def test_reproduce_without_out_writes_into_a_git_ignored_directory_not_the_committed_results():
    from mdc_baselines.reproduce import build_parser

    out = build_parser().parse_args([]).out
    assert "docs" not in out.parts
    assert _git("check-ignore", "-q", str(out / "results.md")).returncode == 0
    assert _git("ls-files", str(out)).stdout == ""  # nothing committed there to overwrite


def test_a_single_run_in_the_repository_root_leaves_no_untracked_picture(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    lines = []
    evaluate_command(["--max-cycles", "2", "--backend", "kinematic", "--video", "run.gif"], out=lines.append)
    written = sorted(line.removeprefix("wrote ").split(" (")[0] for line in lines if line.startswith("wrote "))
    assert written == ["mdc_paper_reach.png", "run.gif"]
    for name in written:  # the same names written in the root are ignored there
        assert _git("check-ignore", "-q", name).returncode == 0
        assert _git("check-ignore", "-q", f"docs/{name}").returncode == 1  # pictures elsewhere stay tracked


@pytest.mark.parametrize(("scenario", "noted"), [("paper_reach", True), ("random_reach", False)])
def test_a_run_whose_seeds_all_draw_one_episode_says_so_before_its_episodes(scenario, noted):
    lines: list[str] = []
    args = [
        "--policy",
        "zero",
        "--scenario",
        scenario,
        "--episodes",
        "2",
        "--max-cycles",
        "2",
        "--backend",
        "kinematic",
    ]
    evaluate_command([*args, "--no-picture"], out=lines.append)
    notes = [line for line in lines if line.startswith("note: ")]
    assert notes == (
        [
            f"note: {scenario} draws the same episode (start pose, goal, obstacles) for every seed, so a "
            "deterministic policy runs it 2 times alike; random_reach, random_obstacles and blocking_bars "
            "draw a new one per seed"
        ]
        if noted
        else []
    )
    assert not noted or lines.index(notes[0]) < next(i for i, line in enumerate(lines) if "(seed 0)" in line)

"""The evaluation toolkit: metrics, seeding, tables, JSON/CSV, the CLI, SB3 models, figures and video."""

import csv
import json

import gymnasium as gym
import numpy as np
import pytest

from baselines.evaluate import (
    SB3Policy,
    aggregate,
    evaluate_command,
    format_table,
    load_sb3_model,
    main,
    run_episode,
    run_episodes,
    table_row,
)
from baselines.mdc import MDCController
from baselines.reference import DLSController, ZeroPolicy
from mdc_env.env import OBS_DIM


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
    assert names == sorted(f"{stem}{suffix}.png" for suffix in ("", "_path", "_angles", "_end_effector"))
    for path in figures.iterdir():
        assert path.stat().st_size > 20_000
        assert iio.improps(path).shape[0] >= 400  # height in pixels
    props = iio.improps(video)
    assert props.shape == (results[0].steps + 1, 240, 320, 3)  # reset frame + one per step
    frames = iio.imread(video)
    assert frames[0].std() > 1.0  # not a blank picture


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
    from stable_baselines3 import PPO

    path = _tiny_model(PPO, OBS_DIM, 2, tmp_path / "ppo.zip")
    model = load_sb3_model(path)
    assert isinstance(model, PPO)
    args = ["--policy", str(path), "--scenario", "paper_reach", "--max-cycles", "5", "--json", str(tmp_path / "p.json")]
    results = evaluate_command(args + ["--no-picture"], out=lambda _: None)
    assert results[0].steps == 5 and results[0].policy == "ppo"
    assert json.loads((tmp_path / "p.json").read_text())["episodes"][0]["steps"] == 5


def test_a_decentralized_model_gets_each_modules_own_observation(tmp_path):
    from stable_baselines3 import PPO

    policy = SB3Policy(load_sb3_model(_tiny_model(PPO, OBS_DIM, 2, tmp_path / "ppo.zip")))
    assert policy.decentralized
    obs = {f"module_{i}": np.random.default_rng(i).normal(size=OBS_DIM).astype(np.float32) for i in range(4)}
    actions = policy.act(obs)
    for agent, o in obs.items():
        np.testing.assert_allclose(actions[agent], policy.predict(o)[0], rtol=1e-5, atol=1e-6)


def test_a_centralized_sac_is_fed_the_global_state(tmp_path, make_env):
    from stable_baselines3 import SAC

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


def test_unknown_policy_names_are_rejected():
    with pytest.raises(SystemExit, match="--policy"):
        evaluate_command(["--policy", "telepathy"])


@pytest.mark.slow
def test_reproduce_writes_the_paper_figures_and_table(tmp_path):
    from baselines.reproduce import reproduce_command

    data = reproduce_command(["--out", str(tmp_path), "--skip-benchmark", "--skip-sweep"], log=lambda _: None)
    text = (tmp_path / "results.md").read_text()
    for scenario in ("paper_reach", "paper_long_third_link", "paper_link_failure", "paper_two_bars"):
        assert (tmp_path / f"mdc_{scenario}_path.png").stat().st_size > 20_000
        assert f"| mdc | {scenario} |" in text
    assert (tmp_path / "mdc_paper_two_bars.gif").exists()
    for stem in ("mdc-off", "mdc-repel-broadcast"):
        assert (tmp_path / f"{stem}_blocking_bars_seed0.png").stat().st_size > 20_000
    assert json.loads((tmp_path / "results.json").read_text())["paper"][0]["summary"]["success_rate"] == 1.0
    assert data["command"].startswith("mdc-eval reproduce")

"""``mdc-train --engine rllib`` on a local Ray: a short run, its folder, resume, mdc-eval of its checkpoint.

Skipped without the ``rllib`` extra (``ray`` not installed): ``.ci/rllib_smoke`` runs this file in a
venv with it. One Ray instance serves the module (2 CPUs, its temporary directory removed at the
end); the first test checks that the engine's own embedded Ray removes its directory too.
"""

from __future__ import annotations

import csv
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")
pytest.importorskip("ray.rllib")
rllib_engine = pytest.importorskip("mdc_training.rllib_engine")

import mdc_env  # noqa: E402
from mdc_baselines.evaluate import evaluate_command, make_policy, run_episodes  # noqa: E402

pytestmark = pytest.mark.timeout(300)

#: Two iterations of 1200 module-samples with 2 env runners of one arm each; evaluations on kinematic arms.
SMOKE_ARGS = [
    "--engine",
    "rllib",
    "--scenario",
    "random_reach",
    "--timesteps",
    "2400",
    "--workers",
    "2",
    "--arms",
    "1",
    "--eval-episodes",
    "2",
    "--eval-freq",
    "1200",
    "--no-progress",
    "--params",
    "train_batch_size_per_learner=1200",
    "minibatch_size=600",
    "save_freq=1200",
    "eval_env_kwargs={backend: kinematic}",
]


def _short_temp_root() -> Path:
    # Ray's socket paths must stay under ~107 characters: a short directory in /tmp, not pytest's tmp_path.
    return Path(tempfile.mkdtemp(prefix="mdcr-", dir="/tmp"))


def test_embedded_ray_removes_its_temporary_directory(monkeypatch):
    assert not ray.is_initialized()
    root = _short_temp_root()
    monkeypatch.setattr(tempfile, "tempdir", str(root))
    try:
        with rllib_engine.ray_session(None, num_cpus=1):
            assert ray.is_initialized()
            made = list(root.iterdir())
            assert len(made) == 1 and made[0].name.startswith("mdc-ray-")
        assert not ray.is_initialized()
        assert list(root.iterdir()) == []
    finally:
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def local_ray():
    root = _short_temp_root()
    ray.init(num_cpus=2, include_dashboard=False, _temp_dir=str(root / "ray"), log_to_driver=False)
    yield
    ray.shutdown()
    shutil.rmtree(root)
    assert not root.exists()


@pytest.fixture(scope="module")
def smoke_run(local_ray, tmp_path_factory):
    folder = tmp_path_factory.mktemp("rllib_runs")
    started = time.perf_counter()
    assert rllib_engine.main([*SMOKE_ARGS, "--log-folder", str(folder)]) == 0
    return folder / "ppo_rllib" / "random_reach_1", time.perf_counter() - started


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_smoke_run_trains_two_iterations_with_two_env_runners_into_the_run_folder(smoke_run):
    run, seconds = smoke_run
    config = (run / "config.yml").read_text()
    assert "engine: rllib" in config and "num_env_runners: 2" in config
    assert (run / "command.txt").read_text().startswith("mdc-train --engine rllib")
    progress = _rows(run / "progress.csv")
    assert [int(float(r["timesteps"])) for r in progress] == [1200, 2400]
    assert all(float(r["samples_per_second"]) > 0 for r in progress)
    evaluations = _rows(run / "eval.csv")
    assert [int(float(r["timesteps"])) for r in evaluations] == [1200, 2400]
    assert all(r["mdc_success_rate"] != "" for r in evaluations)  # MDC beside the policy, same seeds
    summary = json.loads((run / "summary.json").read_text())
    assert summary["engine"] == "rllib" and summary["num_timesteps"] == 2400 and summary["sessions"] == 1
    assert summary["final_eval"]["timesteps"] == 2400
    assert rllib_engine.saved_checkpoints(run) == {
        run / "checkpoints" / "model_1200_steps": 1200,
        run / "checkpoints" / "model_2400_steps": 2400,
        run / "final_model": 2400,
    }
    assert (run / "best_model" / "rllib_checkpoint.json").is_file()
    assert (run / "tb").is_dir()
    assert seconds < 120, f"the smoke run took {seconds:.0f} s"


def test_team_return_is_counted_once_per_arm_and_without_the_step_penalty():
    # 6 modules each receiving the team reward (penalty 0.05 per step already taken off) over 40 steps.
    team_return, steps, penalty = 3.0, 40.0, 0.05
    result = {
        "training_iteration": 1,
        "env_runners": {
            "episode_return_mean": 6 * (team_return - penalty * steps),
            "episode_len_mean": steps,
            "success_rate": 0.5,
            "num_episodes": 4,
        },
    }
    row = rllib_engine._iteration_row(result, modules=6, penalty=penalty)
    assert row["ep_rew_mean"] == pytest.approx(team_return)
    assert row["success_rate"] == 0.5


def test_resume_continues_from_the_latest_checkpoint(smoke_run, tmp_path):
    run, _ = smoke_run
    resumed = tmp_path / "resumed"
    shutil.copytree(run, resumed)
    assert rllib_engine.main(["--resume", str(resumed), "--timesteps", "3600", "--no-progress"]) == 0
    summary = json.loads((resumed / "summary.json").read_text())
    assert summary["num_timesteps"] == 3600 and summary["sessions"] == 2
    assert len((resumed / "command.txt").read_text().splitlines()) == 2
    assert [int(float(r["timesteps"])) for r in _rows(resumed / "progress_2.csv")] == [3600]
    assert rllib_engine.latest_checkpoint(resumed) == (resumed / "final_model", 3600)


def test_resume_refuses_options_the_recorded_run_decides(smoke_run):
    run, _ = smoke_run
    with pytest.raises(SystemExit, match=r"--workers: not used by this engine"):
        rllib_engine.main(["--resume", str(run), "--workers", "1"])


def test_mdc_eval_loads_the_checkpoint_like_any_policy(smoke_run, tmp_path):
    run, _ = smoke_run
    policy = make_policy(str(run / "final_model"))
    assert isinstance(policy, rllib_engine.RLlibPolicy) and policy.name == run.name
    results = run_episodes(policy, "random_reach", 2, 1_000_000, env_kwargs={"backend": "kinematic"})
    assert [r.seed for r in results] == [1_000_000, 1_000_001]
    # The training-time evaluation ran the same episodes with the same deterministic policy.
    final = _rows(run / "eval.csv")[-1]
    assert np.mean([r.final_distance_mm for r in results]) == pytest.approx(
        1000 * float(final["mean_final_distance"]), rel=1e-6
    )
    out = tmp_path / "eval.json"
    evaluate_command(
        [
            *("--policy", str(run / "final_model"), "--scenario", "random_reach", "--episodes", "2"),
            *("--seed", "1000000", "--backend", "kinematic", "--json", str(out)),
        ],
        out=lambda line: None,
    )
    written = json.loads(out.read_text())
    assert written["meta"]["policy"] == run.name
    assert [e["final_distance_mm"] for e in written["episodes"]] == pytest.approx(
        [r.final_distance_mm for r in results]
    )


def test_predict_and_act_give_the_same_deterministic_actions(smoke_run, monkeypatch):
    run, _ = smoke_run
    monkeypatch.chdir(run.parent)  # a path relative to the working directory, as typed on a command line
    policy = make_policy(f"{run.name}/final_model")
    env = mdc_env.parallel_env(scenario="random_reach", backend="kinematic")
    try:
        observations, _ = env.reset(seed=3)
        policy.reset(env)
        acted = policy.act(observations)
        stacked = np.stack([observations[a] for a in env.possible_agents])
        predicted, _ = policy.predict(stacked)
        np.testing.assert_array_equal(np.stack([acted[a] for a in env.possible_agents]), predicted)
        np.testing.assert_array_equal(policy.predict(stacked)[0], predicted)
        assert predicted.shape == (6, 2) and np.all(np.abs(predicted) <= 1.0)
    finally:
        env.close()


def _module_spec(observation_space, action_space):
    from gymnasium import spaces
    from ray.rllib.algorithms.ppo.torch.default_ppo_torch_rl_module import DefaultPPOTorchRLModule
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    spec = RLModuleSpec(
        module_class=DefaultPPOTorchRLModule,
        observation_space=observation_space,
        action_space=action_space,
        model_config=DefaultModelConfig(fcnet_hiddens=[8], free_log_std=isinstance(action_space, spaces.Box)),
    )
    return spec


def _module(observation_space, action_space):
    return _module_spec(observation_space, action_space).build()


def test_per_position_policies_act_for_their_own_module():
    from gymnasium import spaces

    obs_space = spaces.Box(-np.inf, np.inf, (22,), np.float32)
    act_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    modules = {f"position_{i}": _module(obs_space, act_space) for i in range(6)}
    policy = rllib_engine.RLlibPolicy(modules)
    env = mdc_env.parallel_env(scenario="random_reach", backend="kinematic")
    try:
        observations, _ = env.reset(seed=0)
        policy.reset(env)
        actions = policy.act(observations)
        own = policy._actions(modules["position_3"], observations["module_3"][None])[0]
        np.testing.assert_array_equal(actions["module_3"], own)
    finally:
        env.close()
    with pytest.raises(ValueError, match="per-position policies for 6 modules, this arm has 8"):
        policy.reset(mdc_env.parallel_env(scenario="random_reach", num_modules=8, backend="kinematic"))


def test_per_position_config_maps_each_module_to_its_own_policy():
    params = rllib_engine.load_hyperparams_for("random_reach", {"policies": "per_position"})
    config = rllib_engine.build_config("random_reach", params, seed=0)
    assert set(config.policies) == {f"position_{i}" for i in range(6)}
    assert config.policy_mapping_fn("module_4") == "position_4"
    shared = rllib_engine.build_config("random_reach", rllib_engine.load_hyperparams_for("random_reach"), seed=0)
    assert set(shared.policies) == {"shared"} and shared.policy_mapping_fn("module_4") == "shared"


def test_a_checkpoint_of_another_env_is_a_one_line_error(tmp_path, capsys):
    from gymnasium import spaces
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec

    spec = _module_spec(spaces.Box(-1, 1, (4,)), spaces.Discrete(2))
    cartpole = MultiRLModuleSpec(rl_module_specs={"default_policy": spec}).build()
    cartpole.save_to_path(str(tmp_path / "cartpole"))
    with pytest.raises(SystemExit) as err:
        make_policy(str(tmp_path / "cartpole"))
    message = str(err.value)
    assert "\n" not in message and "RLlib checkpoint of another env" in message and "Discrete(2)" in message
    with pytest.raises(SystemExit) as usage:
        evaluate_command(["--policy", str(tmp_path / "cartpole"), "--episodes", "2"])
    assert usage.value.code == 2
    assert "RLlib checkpoint of another env" in capsys.readouterr().err


def test_a_directory_that_is_no_checkpoint_is_a_one_line_error(tmp_path):
    with pytest.raises(SystemExit, match=r"not an RLlib checkpoint"):
        make_policy(str(tmp_path))


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_address_is_a_one_line_error_within_seconds(tmp_path):
    address = f"127.0.0.1:{_closed_port()}"
    command = [sys.executable, "-m", "mdc_training.cli", "--engine", "rllib", "--address", address]
    started = time.perf_counter()
    done = subprocess.run(
        [*command, "--log-folder", str(tmp_path), "--timesteps", "1000"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    elapsed = time.perf_counter() - started
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--address {address}: no Ray cluster reachable" in lines[0]
    assert elapsed < 60, f"{elapsed:.0f} s"
    assert list(tmp_path.iterdir()) == []  # no run directory


def test_the_rllib_example_trains_a_shared_policy_from_its_header_command():
    example = Path(__file__).resolve().parents[1] / "examples" / "rllib_shared_ppo.py"
    done = subprocess.run(
        [sys.executable, str(example), "--iterations", "1", "--env-runners", "1", "--batch", "6000"],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    lines = [line for line in done.stdout.splitlines() if line.startswith("iteration ")]
    assert len(lines) == 1 and "team return" in lines[0] and "nan" not in lines[0]


def test_ship_copies_the_checkpoint_directory_with_its_card(smoke_run, tmp_path):
    from mdc_training.ship import ship

    run, _ = smoke_run
    model, card_path = ship(run, tmp_path / "models" / "ppo_rllib_smoke")
    card = json.loads(card_path.read_text())
    assert model == tmp_path / "models" / "ppo_rllib_smoke" and (model / "rllib_checkpoint.json").is_file()
    assert card["engine"] == "rllib" and card["timesteps"] == 2400
    assert card["source"].endswith("ppo_rllib/random_reach_1/final_model") and not Path(card["source"]).is_absolute()
    assert card["eval_at_these_timesteps"]["timesteps"] == 2400
    assert isinstance(make_policy(str(model)), rllib_engine.RLlibPolicy)

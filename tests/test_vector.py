"""The batched env and its SB3 VecEnv: identical to the single env, autoreset, seeding, SB3 infos."""

from __future__ import annotations

import numpy as np
import pytest

import mdc_env
from mdc_env import Bar
from mdc_env.infos import reward_terms
from mdc_env.vector import BatchedArmEnv


def _single_env_for(batch: BatchedArmEnv, k: int, scenario: str, max_cycles: int):
    ep = batch.episodes[k]
    env = mdc_env.parallel_env(scenario=scenario, backend="kinematic", max_cycles=max_cycles)
    obs, _ = env.reset(
        options={
            "joint_angles": ep.joint_angles,
            "goal": ep.goal,
            "obstacles": list(ep.obstacles),
            "failures": list(ep.failures),
        }
    )
    return env, np.stack(list(obs.values()))


@pytest.mark.parametrize("scenario", ["random_obstacles", "paper_link_failure", "paper_two_bars"])
def test_batched_env_equals_the_single_kinematic_env_arm_by_arm(scenario):
    arms, cycles = 3, 40
    batch = BatchedArmEnv(arms, scenario, seed=5, max_cycles=cycles)
    obs, _ = batch.reset()
    singles = []
    for k in range(arms):
        env, first = _single_env_for(batch, k, scenario, cycles)
        np.testing.assert_allclose(first, obs[k], rtol=0, atol=1e-6)
        singles.append(env)
    rng = np.random.default_rng(0)
    for _ in range(cycles):
        actions = rng.uniform(-1.5, 1.5, (arms, batch.num_modules, 2))  # beyond ±1: clipped the same way
        obs, reward, terminated, truncated, infos = batch.step(actions)
        final = infos.get("final_observation", obs)
        for k, env in enumerate(singles):
            if not env.agents:
                continue
            o, r, te, tr, inf = env.step({a: actions[k, i] for i, a in enumerate(env.possible_agents)})
            # Equal up to rounding: padding obstacles change the shapes numpy sums over.
            np.testing.assert_allclose(np.stack(list(o.values())), final[k], rtol=0, atol=1e-6)
            assert r["module_0"] == pytest.approx(reward[k], abs=1e-12)
            assert (te["module_0"], tr["module_0"]) == (terminated[k], truncated[k])
            source = infos["final_info"] if (terminated[k] or truncated[k]) else infos
            assert inf["module_0"]["collisions"] == source["collisions"][k]
            assert inf["module_0"]["min_clearance"] == pytest.approx(source["min_clearance"][k], abs=1e-12)
            assert reward_terms(inf["module_0"])["collision"] == source["reward_collision"][k]
            if env.agents:
                np.testing.assert_allclose(env.state(), batch.state()[k], rtol=0, atol=1e-6)
    for env in singles:
        env.close()


def test_finished_arms_restart_at_once_and_report_their_last_observation():
    batch = BatchedArmEnv(4, "random_reach", seed=1, max_cycles=5)
    batch.reset()
    zero = np.zeros((4, batch.num_modules, 2))
    for _ in range(4):
        _, _, _, truncated, infos = batch.step(zero)
        assert not truncated.any() and "final_observation" not in infos
    first_goals = batch.goal.copy()
    obs, _, terminated, truncated, infos = batch.step(zero)
    assert truncated.all() and not terminated.any()
    assert (batch.cycle == 0).all()  # already in the next episode
    assert not np.allclose(batch.goal, first_goals)
    np.testing.assert_array_equal(infos["time"], 0.0)  # the infos of the fresh episodes
    np.testing.assert_allclose(infos["final_info"]["time"], 0.5)
    assert not np.array_equal(infos["final_observation"], obs)


def test_seeded_batches_repeat_and_their_arms_differ():
    runs = []
    for _ in range(2):
        batch = BatchedArmEnv(3, "random_obstacles", seed=7)
        obs, _ = batch.reset()
        runs.append((obs, batch.goal.copy()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert len({tuple(g) for g in runs[0][1]}) == 3
    other = BatchedArmEnv(3, "random_obstacles", seed=8)
    other.reset()
    assert not np.allclose(other.goal, runs[0][1])


def test_arms_with_more_obstacles_after_a_reset_are_repadded():
    batch = BatchedArmEnv(6, "random_obstacles", seed=3, max_cycles=2)
    batch.reset()
    counts = set()
    for _ in range(20):
        batch.step(np.zeros((6, batch.num_modules, 2)))
        counts.add(batch.physics.obstacles.count)
        for k in range(6):
            assert batch.physics.obstacles.valid[k].sum() == len(batch.episodes[k].obstacles)
    assert max(counts) >= 3


def test_batched_env_rejects_bad_actions():
    batch = BatchedArmEnv(2, "paper_reach", seed=0)
    batch.reset()
    with pytest.raises(ValueError, match="shape"):
        batch.step(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="finite"):
        batch.step(np.full((2, 6, 2), np.nan))


def test_module_vec_env_slots_are_modules_with_sb3_episode_infos():
    pytest.importorskip("stable_baselines3")
    from mdc_training.bridge import ModuleVecEnv

    venv = ModuleVecEnv({"scenario": "random_reach", "seed": 0, "max_cycles": 3}, num_arms=2, batched=True)
    assert venv.num_envs == 12
    obs = venv.reset()
    assert obs.shape == (12, 18)
    total = np.zeros(12)
    for _ in range(3):
        obs, rewards, dones, infos = venv.step(np.zeros((12, 2), dtype=np.float32))
        total += rewards
        assert rewards.shape == (12,) and dones.shape == (12,)
        assert (rewards.reshape(2, 6) == rewards.reshape(2, 6)[:, :1]).all()  # one team reward per arm
    assert dones.all()
    for k, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (18,)
        if k % 6 == 0:  # the reporting slot of each arm: one episode record per arm-episode
            assert info["episode"]["l"] == 3 and info["is_success"] is False
            assert info["episode"]["r"] == pytest.approx(total[k], rel=1e-5)
        else:
            assert "episode" not in info and "is_success" not in info
    # Module k % 6 of arm k // 6: hop counts run 5 … 0 along each arm.
    np.testing.assert_array_equal(obs[:6, 16], np.arange(5, -1, -1))


def test_module_vec_env_trains_sb3_ppo_and_reseeds():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    from mdc_training.bridge import make_vec_env

    venv = make_vec_env(num_arms=2, scenario="random_reach", max_cycles=10, backend="kinematic")
    venv.seed(11)
    first = venv.reset()
    venv.seed(11)
    np.testing.assert_array_equal(venv.reset(), first)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(total_timesteps=2 * 12 * 16)
    assert len(model.ep_info_buffer) == 2 * (2 * 16 // 10)  # each arm-episode counted once


#: Above the start pose of paper_reach's arm: lifting module 0 brings the arm into it.
BAR_ABOVE = Bar((-0.4, -0.2, 0.1), (-0.4, 0.2, 0.1), 0.01)
#: Every option of the env at once: neighbour messages, the link and sensor models, the avoidance
#: reward terms, both terminate options, obstacles and a module failure.
EVERY_OPTION = dict(
    neighbour_hops=2,
    comms={"latency_steps": 2, "dropout": 0.3, "quantisation_m": 0.002},
    sensors={
        "camera": {"disparity_noise_px": 2.0},
        "encoders": {"counts_per_turn": 1024},
        "proximity": {"detection_probability": 0.8, "false_positive_rate": 0.2},
    },
    reward_weights={"contact_event": 1.0, "contact_time": 2.0, "clearance": 0.5},
    terminate_on_success=True,
    terminate_on_contact=True,
    failures=((2, 0.4),),
    max_cycles=30,
)


def _arm_generator(seed: int, arms: int, k: int) -> np.random.Generator:
    """Arm ``k``'s generator in a batch of ``arms`` reset with ``seed`` (BatchedArmEnv's docstring)."""
    return np.random.default_rng(np.random.SeedSequence(seed).spawn(arms)[k])


def _same(single: dict[str, np.ndarray], batched: np.ndarray) -> bool:
    return np.array_equal(np.stack(list(single.values())), batched)


@pytest.mark.parametrize("latency", [2, 0], ids=["messages late", "messages relayed at once"])
def test_arm_k_of_a_batch_repeats_the_single_kinematic_env_bitwise_with_every_option_on(latency):
    arms, seed, steps = 3, 11, 90
    comms = dict(EVERY_OPTION["comms"], latency_steps=latency)
    options = dict(EVERY_OPTION, obstacles=(BAR_ABOVE,), comms=comms)
    batch = BatchedArmEnv(arms, "paper_reach", seed=seed, **options)
    singles = []
    for k in range(arms):
        env = mdc_env.parallel_env(scenario="paper_reach", backend="kinematic", **options)
        env.np_random = _arm_generator(seed, arms, k)
        singles.append(env)
    obs, infos = batch.reset()
    assert obs.shape[-1] == batch.observation_space.shape[0] == 19 + 20 * 2  # with the message ages
    for k, env in enumerate(singles):
        first, first_infos = env.reset()
        assert _same(first, obs[k])
        assert first_infos["module_0"]["is_success"] == infos["is_success"][k]
    rng = np.random.default_rng(0)
    ended = contacts = sensed = failed = 0
    for _ in range(steps):
        actions = rng.uniform(-1.5, 1.5, (arms, batch.num_modules, 2))
        actions[:, 0, 1] += 1.0  # module 0 tends to lift the arm into the bar above it
        obs, reward, terminated, truncated, infos = batch.step(actions)
        final = infos.get("final_observation", obs)
        last = infos.get("final_info", infos)
        for k, env in enumerate(singles):
            o, r, te, tr, inf = env.step({a: actions[k, i] for i, a in enumerate(env.possible_agents)})
            assert _same(o, final[k])
            assert r["module_0"] == reward[k]
            assert (te["module_0"], tr["module_0"]) == (terminated[k], truncated[k])
            for key, value in inf["module_0"].items():
                expected = last[key][k]
                expected = expected[0] if key in ("proximity", "healthy") else expected  # per module there
                assert value == expected, key
            assert [i["healthy"] for i in inf.values()] == last["healthy"][k].tolist()
            contacts += inf["module_0"]["collisions"] > 0
            sensed += sum(i["proximity"] for i in inf.values())
            failed += inf["module_0"]["failed_modules"]
            if te["module_0"] or tr["module_0"]:
                ended += 1
                fresh, _ = env.reset()  # unseeded: the next episode of the same generator, as the arm's
                assert _same(fresh, obs[k])
            else:
                np.testing.assert_array_equal(env.state(), batch.state()[k])
    assert ended >= arms and contacts and sensed and failed  # autoresets, contacts, sensing and failures all ran
    for env in singles:
        env.close()


def test_the_batched_env_accepts_every_single_env_keyword_and_refuses_pictures():
    batch = BatchedArmEnv(
        2, "random_reach", seed=0, physics_dt=0.01, solver_iterations=50, render_mode=None, render_size=(64, 48)
    )
    assert batch.reset()[0].shape == (2, 6, 18)
    with pytest.raises(ValueError, match="render_mode"):
        BatchedArmEnv(2, "random_reach", render_mode="rgb_array")

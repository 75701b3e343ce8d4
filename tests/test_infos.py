"""Infos are flat: one number or bool per key in every view, so tensor-based libraries can carry them."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import mdc_env
from mdc_env.core import ALL_REWARD_TERMS
from mdc_env.infos import REWARD_KEYS, point, reward_terms
from mdc_env.kinematics import forward_kinematics
from mdc_env.vector import BatchedArmEnv

#: Obstacles, a failure mid-episode, neighbour messages and the avoidance terms on: every info entry is produced.
BUSY = dict(
    scenario="random_obstacles",
    failures=[(2, 0.3)],
    neighbour_hops=2,
    reward_weights={"contact_event": 1.0, "contact_time": 1.0, "clearance": 1.0},
    max_cycles=20,
)


def _assert_flat(info: dict, where: str) -> None:
    for key, value in info.items():
        assert type(value) in (bool, int, float), f"{where}[{key!r}] is a {type(value).__name__}: {value!r}"


def test_parallel_env_infos_are_flat_numbers_and_bools(make_env):
    env = make_env(**BUSY)
    _, infos = env.reset(seed=0)
    steps = 0
    while env.agents:
        for agent, info in infos.items():
            _assert_flat(info, f"step {steps} infos[{agent}]")
        _, _, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
        steps += 1
    assert set(REWARD_KEYS) <= infos["module_0"].keys() and "reward_terms" not in infos["module_0"]


def test_aec_env_infos_are_flat_numbers_and_bools():
    env = mdc_env.env(**BUSY)
    env.reset(seed=0)
    for agent in env.agent_iter(max_iter=60):
        for name, info in env.infos.items():
            _assert_flat(info, f"{agent}'s turn infos[{name}]")
        _, _, terminated, truncated, _ = env.last()
        env.step(None if terminated or truncated else env.action_space(agent).sample())
    env.close()


@pytest.mark.parametrize("env_id", ["mdc_env/ModularArm-v0", "mdc_env/ModularArmGoal-v0"])
def test_gymnasium_views_infos_are_flat_numbers_and_bools(env_id):
    env = gym.make(env_id, **{k: v for k, v in BUSY.items() if k != "max_cycles"})
    _, info = env.reset(seed=0)
    _assert_flat(info, "reset info")
    for step in range(10):
        _, _, _, _, info = env.step(env.action_space.sample())
        _assert_flat(info, f"step {step} info")
    assert [f"proximity_{i}" in info and f"healthy_{i}" in info for i in range(6)] == [True] * 6
    env.close()


def test_batched_env_infos_hold_one_number_per_arm_under_the_parallel_env_keys():
    batch = BatchedArmEnv(3, **BUSY)
    parallel = mdc_env.parallel_env(**BUSY)
    _, infos = batch.reset(seed=0)
    _, single = parallel.reset(seed=0)
    per_module = {"proximity", "healthy"}
    assert set(infos) == set(single["module_0"])
    for _ in range(25):  # past the 20-step episode end: the autoreset entries too
        for key, value in infos.items():
            if key in ("final_observation", "done"):
                continue
            entries = value.items() if key == "final_info" else [(key, value)]
            for name, array in entries:
                assert isinstance(array, np.ndarray) and array.dtype.kind in "bif", name
                assert array.shape == ((3, 6) if name in per_module else (3,)), name
        _, _, _, _, infos = batch.step(np.random.default_rng(0).uniform(-1, 1, (3, 6, 2)))
    parallel.close()


def test_module_vec_env_slot_infos_are_flat_apart_from_sb3_entries():
    pytest.importorskip("stable_baselines3")
    from mdc_training.bridge import make_vec_env

    venv = make_vec_env(num_arms=2, scenario="random_reach", seed=0, max_cycles=5)
    venv.reset()
    for _ in range(5):
        _, _, dones, infos = venv.step(np.zeros((venv.num_envs, 2)))
    assert dones.all()
    assert {"r", "l", "t", "r_progress", "contact_time"} <= infos[0]["episode"].keys()
    for slot, info in enumerate(infos):
        info = dict(info)
        assert isinstance(info.pop("terminal_observation"), np.ndarray)
        _assert_flat(info.pop("episode", {}), f"slot {slot} episode")  # SB3's Monitor convention, flat too
        _assert_flat(info, f"slot {slot} info")


def test_split_positions_and_reward_terms_rebuild_the_originals(make_env):
    env = make_env(scenario="random_obstacles", reward_weights={"clearance": 2.0})
    _, infos = env.reset(seed=3)
    np.testing.assert_array_equal(point(infos["module_0"], "goal"), env.episode.goal)
    for _ in range(5):
        _, rewards, _, _, infos = env.step({a: env.action_space(a).sample() for a in env.agents})
    angles = env.state()[:12].reshape(6, 2).astype(float)
    c = env._constants
    _, _, ee = forward_kinematics(angles, c.lengths, c.base_rotation, c.base_position)
    np.testing.assert_allclose(point(infos["module_3"], "end_effector"), ee, atol=1e-5)  # float32 state angles
    terms = reward_terms(infos["module_3"])
    assert tuple(terms) == ALL_REWARD_TERMS
    assert sum(terms.values()) == pytest.approx(rewards["module_3"], abs=1e-12)

"""Neighbour messages (``neighbour_hops``): layout, frames (eqs. 2-3 hop by hop), spaces, defaults unchanged."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mdc_env
from mdc_baselines.module_frames import closest_axis_point, relay_request
from mdc_env import bounds, core, messages
from mdc_env.arm import uniform_arm
from mdc_env.core import OBS, OBS_DIM, ArmConstants, BatchObstacles
from mdc_env.messages import NEIGHBOUR, NEIGHBOUR_DIM, neighbour_block, neighbour_offsets, split_observation
from mdc_env.obstacles import Bar, Sphere
from mdc_env.vector import BatchedArmEnv

BAR_ABOVE = Bar((-0.4, -0.2, 0.1), (-0.4, 0.2, 0.1), 0.01)  # above paper_reach's straight arm, out of sensor range


def _sensed_readings(num_modules: int, seed: int) -> tuple[core.Readings, ArmConstants]:
    """Readings of a random bent arm with a small sphere 30 mm off every link's axis: every module senses."""
    arm = uniform_arm(num_modules)
    constants = ArmConstants.from_arm(arm)
    rng = np.random.default_rng(seed)
    angles = rng.uniform(-0.7, 0.7, (1, num_modules, 2))
    rotations, origins, _ = core.frames(angles, constants)
    spheres = []
    for i in range(num_modules):
        along = rng.uniform(-0.02, 1.1) * constants.lengths[i]  # some beyond the link's ends: clipped arm points
        side = rotations[0, i, :, 0] * np.cos(i) + rotations[0, i, :, 1] * np.sin(i)
        spheres.append(Sphere(tuple(origins[0, i] + rotations[0, i, :, 2] * along + 0.03 * side), 0.005))
    obstacles = BatchObstacles.from_lists([spheres])
    goal = np.array([[0.3, 0.2, 0.4]])
    readings = core.read(
        angles, np.zeros_like(angles), np.zeros((1, num_modules), np.int64), goal, constants, obstacles
    )
    return readings, constants


def _own_points(readings: core.Readings, constants: ArmConstants, j: int) -> tuple[np.ndarray, np.ndarray]:
    """Module ``j``'s arm point and sensed point in its own frame (m)."""
    sensed = readings.obstacle_point[0, j]
    return closest_axis_point(sensed, constants.lengths[j]), sensed


def test_layout_constants():
    assert NEIGHBOUR_DIM == 9
    assert [(name, size) for name, size, _, _ in messages.NEIGHBOUR_FIELDS] == [
        ("present", 1),
        ("proximity", 1),
        ("arm_point", 3),
        ("obstacle_point", 3),
        ("obstacle_distance", 1),
    ]
    assert NEIGHBOUR["arm_point"] == slice(2, 5) and NEIGHBOUR["obstacle_distance"] == slice(8, 9)
    assert neighbour_offsets(3) == (1, 2, 3, -1, -2, -3)
    assert neighbour_offsets(0) == ()
    assert [messages.observation_dim(k) for k in (0, 1, 2, 5)] == [18, 36, 54, 108]


@pytest.mark.parametrize("bad", [True, 1.0, 2.5, -1, "2", None])
def test_bad_neighbour_hops_are_refused_naming_the_argument(bad):
    with pytest.raises((TypeError, ValueError), match="neighbour_hops"):
        mdc_env.parallel_env(scenario="random_reach", backend="kinematic", neighbour_hops=bad)
    with pytest.raises((TypeError, ValueError), match="neighbour_hops"):
        BatchedArmEnv(2, "random_reach", neighbour_hops=bad)
    with pytest.raises((TypeError, ValueError), match="neighbour_hops"):
        messages.observation_dim(bad)


def test_env_with_messages_passes_the_pettingzoo_parallel_api_test():
    env = mdc_env.parallel_env(scenario="random_obstacles", backend="kinematic", max_cycles=30, neighbour_hops=2)
    parallel_api_test(env, num_cycles=60)


def test_numpy_integers_are_accepted_as_hops():
    env = mdc_env.parallel_env(scenario="random_reach", backend="kinematic", neighbour_hops=np.int64(1))
    assert env.neighbour_hops == 1 and type(env.neighbour_hops) is int
    assert env.observation_space("module_0").shape == (36,)


@pytest.mark.parametrize("hops", [1, 2, 3])
def test_end_effector_side_blocks_are_the_neighbours_points_relayed_down_hop_by_hop(hops):
    readings, constants = _sensed_readings(6, seed=hops)
    assert readings.proximity.all()
    angles, lengths = readings.angles[0], constants.lengths
    blocks = neighbour_block(readings, constants, hops)[0].reshape(6, 2 * hops, NEIGHBOUR_DIM)
    for i in range(6):
        for h in range(1, hops + 1):
            block, j = blocks[i, h - 1], i + h
            if j >= 6:
                continue
            arm_point, obstacle_point = _own_points(readings, constants, j)
            for sender in range(j, i, -1):  # eqs. 2-3, one hop at a time, towards the base
                arm_point, obstacle_point = relay_request(
                    arm_point, obstacle_point, angles[sender], lengths[sender - 1]
                )
            np.testing.assert_allclose(block[NEIGHBOUR["arm_point"]], arm_point, rtol=0, atol=1e-6)
            np.testing.assert_allclose(block[NEIGHBOUR["obstacle_point"]], obstacle_point, rtol=0, atol=1e-6)
            assert block[NEIGHBOUR["obstacle_distance"]][0] == np.float32(readings.obstacle_distance[0, j])


@pytest.mark.parametrize("hops", [1, 2, 3])
def test_base_side_blocks_relayed_down_to_the_neighbour_give_its_own_points(hops):
    readings, constants = _sensed_readings(6, seed=10 + hops)
    angles, lengths = readings.angles[0], constants.lengths
    blocks = neighbour_block(readings, constants, hops)[0].reshape(6, 2 * hops, NEIGHBOUR_DIM)
    for i in range(6):
        for h in range(1, hops + 1):
            block, j = blocks[i, hops + h - 1], i - h
            if j < 0:
                continue
            arm_point = block[NEIGHBOUR["arm_point"]].astype(float)
            obstacle_point = block[NEIGHBOUR["obstacle_point"]].astype(float)
            for sender in range(i, j, -1):  # the block is in module i's frame: relay it down to j's
                arm_point, obstacle_point = relay_request(
                    arm_point, obstacle_point, angles[sender], lengths[sender - 1]
                )
            own_arm, own_sensed = _own_points(readings, constants, j)
            np.testing.assert_allclose(arm_point, own_arm, rtol=0, atol=1e-6)
            np.testing.assert_allclose(obstacle_point, own_sensed, rtol=0, atol=1e-6)


def test_arm_points_lie_on_the_neighbours_link_axis_clipped_to_its_ends():
    readings, constants = _sensed_readings(6, seed=4)
    blocks = neighbour_block(readings, constants, 1)[0].reshape(6, 2, NEIGHBOUR_DIM)
    for i in range(5):  # block 0: module i + 1, whose axis in module i's frame runs from (0, 0, l_i)
        start = np.array([0.0, 0.0, constants.lengths[i]])
        axis = readings.rotations[0, i].T @ readings.rotations[0, i + 1, :, 2]
        offset = blocks[i, 0][NEIGHBOUR["arm_point"]] - start
        along = float(offset @ axis)
        np.testing.assert_allclose(offset, along * axis, atol=1e-6)
        assert -1e-6 <= along <= constants.lengths[i + 1] + 1e-6


def test_missing_neighbours_give_all_zero_blocks_and_idle_ones_zero_points():
    env = mdc_env.parallel_env(scenario="paper_reach", backend="kinematic", neighbour_hops=3)
    obs, _ = env.reset(seed=0)  # no obstacles: every sensor idle
    for i, agent in enumerate(env.possible_agents):
        base, blocks = split_observation(obs[agent], 3)
        for offset, block in zip(neighbour_offsets(3), blocks, strict=True):
            if 0 <= i + offset < 6:
                assert block[NEIGHBOUR["present"]][0] == 1 and block[NEIGHBOUR["proximity"]][0] == 0
                np.testing.assert_array_equal(block[2:8], 0.0)
                assert block[NEIGHBOUR["obstacle_distance"]][0] == np.float32(0.05)  # the idle reading: its range
            else:
                np.testing.assert_array_equal(block, 0.0)
    env.close()


def test_base_entries_are_the_default_observation_bitwise_on_both_backends():
    for backend in ("pybullet", "kinematic"):
        plain = mdc_env.parallel_env(scenario="blocking_bars", backend=backend, max_cycles=40)
        messaging = mdc_env.parallel_env(scenario="blocking_bars", backend=backend, max_cycles=40, neighbour_hops=2)
        a, _ = plain.reset(seed=4)
        b, _ = messaging.reset(seed=4)
        rng = np.random.default_rng(4)
        for _ in range(40):
            for agent in plain.possible_agents:
                assert b[agent].shape == (54,)
                np.testing.assert_array_equal(split_observation(b[agent], 2)[0], a[agent])
            actions = {agent: rng.uniform(-1, 1, 2) for agent in plain.possible_agents}
            a, ra, *_ = plain.step(actions)
            b, rb, *_ = messaging.step(actions)
            assert ra == rb
            if not plain.agents:
                break
        plain.close()
        messaging.close()


def test_sensing_modules_appear_in_their_neighbours_blocks_and_stay_in_the_space():
    env = mdc_env.parallel_env(scenario="paper_reach", backend="kinematic", neighbour_hops=2)
    obs, _ = env.reset(seed=0, options={"obstacles": [BAR_ABOVE]})
    space = env.observation_space("module_0")
    seen = 0
    for _ in range(6):  # module 0 lifts the arm towards the bar
        obs, *_ = env.step({"module_0": np.array([0.0, 1.0])})
        for i, agent in enumerate(env.possible_agents):
            assert space.contains(obs[agent])
            _, blocks = split_observation(obs[agent], 2)
            for offset, block in zip(neighbour_offsets(2), blocks, strict=True):
                j = i + offset
                if 0 <= j < 6:
                    own = obs[f"module_{j}"]
                    assert block[NEIGHBOUR["proximity"]][0] == own[OBS["proximity"]][0]
                    assert block[NEIGHBOUR["obstacle_distance"]][0] == own[OBS["obstacle_distance"]][0]
                    seen += int(block[NEIGHBOUR["proximity"]][0])
    assert seen > 0
    env.close()


def test_failed_modules_still_send_their_sensor_readings():
    env = mdc_env.parallel_env(scenario="paper_reach", backend="kinematic", neighbour_hops=1)
    env.reset(seed=0, options={"obstacles": [BAR_ABOVE], "failures": [(3, 0.0)]})
    for _ in range(3):
        obs, *_ = env.step({"module_0": np.array([0.0, 1.0])})
    assert obs["module_3"][OBS["healthy"]][0] == 0 and obs["module_3"][OBS["proximity"]][0] == 1
    _, blocks = split_observation(obs["module_2"], 1)
    assert blocks[0][NEIGHBOUR["proximity"]][0] == 1  # +1 of module 2 is the failed module 3
    np.testing.assert_array_equal(blocks[0][NEIGHBOUR["obstacle_distance"]], obs["module_3"][OBS["obstacle_distance"]])
    env.close()


def test_the_layout_depends_on_the_hop_count_only():
    expected = messages.observation_space(2)
    for n in (3, 6, 9):
        env = mdc_env.parallel_env(scenario="random_reach", backend="kinematic", num_modules=n, neighbour_hops=2)
        obs, _ = env.reset(seed=0)
        assert all(env.observation_space(a) == expected for a in env.possible_agents)
        assert {o.shape for o in obs.values()} == {(54,)}
        env.close()


def test_observation_space_bounds_of_the_blocks():
    space = messages.observation_space(1)
    low, high = bounds.module_bounds(bounds.REFERENCE_LIMITS)
    np.testing.assert_array_equal(space.low[:OBS_DIM], low)
    block_low, block_high = space.low[OBS_DIM : OBS_DIM + 9], space.high[OBS_DIM : OBS_DIM + 9]
    np.testing.assert_array_equal(block_low[[0, 1, 8]], 0.0)
    np.testing.assert_array_equal(block_high[[0, 1]], 1.0)
    reach, sensor_range = bounds.REFERENCE_LIMITS.reach, bounds.REFERENCE_LIMITS.sensor_range
    np.testing.assert_allclose(block_high[2:9], [reach] * 3 + [reach + sensor_range] * 3 + [sensor_range])
    np.testing.assert_array_equal(block_low[2:8], -block_high[2:8])
    np.testing.assert_array_equal(space.low[OBS_DIM + 9 :], block_low)


def test_split_observation_returns_views_and_checks_the_size():
    obs = np.arange(2 * 54, dtype=np.float32).reshape(2, 54)
    base, blocks = split_observation(obs, 2)
    assert base.shape == (2, 18) and blocks.shape == (2, 4, 9)
    assert np.shares_memory(blocks, obs) and blocks[1, 3, 8] == obs[1, 53]
    with pytest.raises(ValueError, match="neighbour_hops=1"):
        split_observation(obs, 1)


def test_state_is_unchanged_by_messages():
    a = mdc_env.parallel_env(scenario="random_obstacles", backend="kinematic")
    b = mdc_env.parallel_env(scenario="random_obstacles", backend="kinematic", neighbour_hops=2)
    a.reset(seed=1)
    b.reset(seed=1)
    np.testing.assert_array_equal(a.state(), b.state())
    assert a.state_space == b.state_space


def _episode_digest(env, seed: int, steps: int) -> str:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    digest = hashlib.sha256(b"".join(o.tobytes() for o in obs.values()))
    for _ in range(steps):
        obs, rewards, *_ = env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})
        digest.update(b"".join(o.tobytes() for o in obs.values()))
        digest.update(np.float64(rewards["module_0"]).tobytes())
        if not env.agents:
            break
    env.close()
    return digest.hexdigest()


@pytest.mark.parametrize("backend", ["pybullet", "kinematic"])
def test_zero_hops_is_bitwise_the_default(backend):
    kwargs = {"scenario": "blocking_bars", "backend": backend, "max_cycles": 60}
    default = _episode_digest(mdc_env.parallel_env(**kwargs), 5, 60)
    assert _episode_digest(mdc_env.parallel_env(**kwargs, neighbour_hops=0), 5, 60) == default
    assert _episode_digest(mdc_env.parallel_env(**kwargs, neighbour_hops=1), 5, 60) != default


def test_batched_env_with_zero_hops_is_bitwise_the_default():
    def digest(**kwargs) -> str:
        batch = BatchedArmEnv(3, "blocking_bars", seed=2, max_cycles=15, **kwargs)
        obs, _ = batch.reset()
        out = hashlib.sha256(obs.tobytes())
        rng = np.random.default_rng(0)
        for _ in range(40):
            obs, reward, *_ = batch.step(rng.uniform(-1, 1, (3, 6, 2)))
            out.update(obs.tobytes() + reward.tobytes())
        return out.hexdigest()

    assert digest(neighbour_hops=0) == digest()


def test_batched_env_messages_equal_the_single_env():
    batch = BatchedArmEnv(2, "paper_reach", seed=0, neighbour_hops=2, obstacles=(BAR_ABOVE,))
    batch.reset()
    env = mdc_env.parallel_env(scenario="paper_reach", backend="kinematic", neighbour_hops=2, obstacles=(BAR_ABOVE,))
    env.reset(seed=0)
    actions = np.zeros((2, 6, 2))
    actions[:, 0, 1] = 1.0
    for _ in range(6):
        obs, *_ = batch.step(actions)
        single, *_ = env.step({"module_0": actions[0, 0]})
        assert obs.shape == (2, 6, 54)
        np.testing.assert_allclose(np.stack(list(single.values())), obs[0], rtol=0, atol=1e-6)
    assert obs[0, :, OBS["proximity"]].any()
    env.close()


def test_sb3_vec_envs_take_their_observation_size_from_the_env():
    pytest.importorskip("stable_baselines3")
    from mdc_training.bridge import ModuleVecEnv, make_vec_env

    batched = make_vec_env(2, "random_reach", seed=0, max_cycles=3, neighbour_hops=2)
    assert batched.observation_space.shape == (54,)
    assert batched.reset().shape == (12, 54)
    for _ in range(3):
        obs, _, dones, infos = batched.step(np.zeros((12, 2), dtype=np.float32))
    assert obs.shape == (12, 54) and dones.all() and infos[0]["terminal_observation"].shape == (54,)

    bridge = ModuleVecEnv({"scenario": "random_reach", "backend": "kinematic", "max_cycles": 3, "neighbour_hops": 2}, 2)
    try:
        assert bridge.observation_space.shape == (54,)
        bridge.seed(0)
        assert bridge.reset().shape == (12, 54)
        for _ in range(3):
            obs, _, dones, infos = bridge.step(np.zeros((12, 2), dtype=np.float32))
        assert obs.shape == (12, 54) and dones.all() and infos[0]["terminal_observation"].shape == (54,)
    finally:
        bridge.close()

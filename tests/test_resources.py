"""Resource safety: PyBullet clients are freed on close and on garbage collection, worlds stay apart."""

from __future__ import annotations

import gc
import os

import numpy as np
import pybullet
import pytest

import mdc_env
from mdc_env import Bar, Sphere

#: RSS growth (MB) allowed over 300 envs made, reset, stepped and closed after the warm-up; measured ≈ 1.3 MB
#: (≈ 4.4 kB per env, docs/reliability.md).
RSS_GROWTH_BOUND_MB = 10.0
#: Envs cycled before measuring: RSS steps up once by ≈ 28 MB within the first ~150 envs of a process
#: (allocator pools), then grows slowly.
WARM_UP_ENVS = 150


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def _connected(client_id: int) -> bool:
    return bool(pybullet.getConnectionInfo(physicsClientId=client_id)["isConnected"])


def _open_clients() -> int:
    return sum(_connected(i) for i in range(1024))


def _client_id(env) -> int:
    return env._sim._client._client


def _cycle(seed: int) -> None:
    env = mdc_env.parallel_env(scenario="random_obstacles", max_cycles=5)
    env.reset(seed=seed)
    for _ in range(3):
        env.step({a: np.ones(2) for a in env.agents})
    env.close()


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/statm"), reason="RSS is read from /proc")
def test_300_envs_created_and_closed_leave_no_client_and_bounded_rss():
    clients = _open_clients()
    for seed in range(WARM_UP_ENVS):
        _cycle(seed)
    gc.collect()
    before = _rss_mb()
    for seed in range(300):
        _cycle(seed)
    gc.collect()
    growth = _rss_mb() - before
    assert _open_clients() == clients
    assert growth < RSS_GROWTH_BOUND_MB, f"RSS grew by {growth:.1f} MB over 300 envs"


def test_close_disconnects_the_client_and_is_idempotent(make_env):
    env = make_env()
    env.reset(seed=0)
    client = _client_id(env)
    assert _connected(client)
    env.close()
    assert not _connected(client)
    env.close()
    env.close()
    assert not _connected(client)


def test_garbage_collecting_an_unclosed_env_frees_its_client():
    env = mdc_env.parallel_env(scenario="random_reach")
    env.reset(seed=0)
    env.step({})
    client = _client_id(env)
    assert _connected(client)
    del env
    gc.collect()
    assert not _connected(client)


def test_garbage_collecting_an_unclosed_gymnasium_env_frees_its_client():
    import gymnasium as gym

    env = gym.make("mdc_env/ModularArm-v0")
    env.reset(seed=0)
    client = _client_id(env.unwrapped.parallel)
    del env
    gc.collect()
    assert not _connected(client)


def test_an_env_that_never_reset_opens_no_client():
    clients = _open_clients()
    env = mdc_env.parallel_env()
    assert _open_clients() == clients
    env.close()


def _trajectory(env, steps: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})[0]["module_0"] for _ in range(steps)]


def test_two_envs_in_one_process_never_touch_each_others_world(make_env):
    bar = Bar(start=(0.2, -0.3, 0.25), end=(0.2, 0.3, 0.25), radius=0.02)
    alone = make_env(scenario="random_reach", terminate_on_success=False, obstacles=[bar])
    alone.reset(seed=4)
    reference = _trajectory(alone, 40, seed=1)

    a = make_env(scenario="random_reach", terminate_on_success=False, obstacles=[bar])
    b = make_env(scenario="random_obstacles", num_modules=9, terminate_on_success=False)
    a.reset(seed=4)
    b.reset(seed=5)
    assert _client_id(a) != _client_id(b)
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(2)
    interleaved = []
    for k in range(40):
        # b steps, resets (which rebuilds its world from scratch) and renders between a's steps.
        b.step({x: rng_b.uniform(-1, 1, 2) for x in b.possible_agents})
        if k % 7 == 3:
            b.reset(seed=k, options={"obstacles": [Sphere(center=(0.1, 0.1, 0.3), radius=0.05)]})
        interleaved.append(a.step({x: rng_a.uniform(-1, 1, 2) for x in a.possible_agents})[0]["module_0"])
    b.close()  # closing b leaves a running
    a.step({})
    for x, y in zip(reference, interleaved, strict=True):
        np.testing.assert_array_equal(x, y)

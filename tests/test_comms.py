"""The communication model (``comms=``): off is bitwise today's env; on, messages arrive exactly
``h · latency`` steps later at hop ``h``, dropout keeps the last message and its age, errors name the field."""

from __future__ import annotations

import hashlib
import platform

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mdc_env
from mdc_baselines.mdc import MDCController
from mdc_env import kernels
from mdc_env.comms import (
    MAX_AGE_S,
    CommsConfig,
    latency_steps_for,
    observation_dim,
    parse_comms,
    split_ages,
)
from mdc_env.core import OBS, OBS_DIM
from mdc_env.messages import NEIGHBOUR, NEIGHBOUR_DIM


def _actions(step: int, n: int) -> dict[str, np.ndarray]:
    """A smooth deterministic command per module (sinusoids), the same for every env."""
    phase = np.arange(2 * n).reshape(n, 2)
    rates = 0.7 * np.sin(0.3 * step + phase)
    return {f"module_{i}": rates[i] for i in range(n)}


def rollout_digest(env, seed: int = 5, steps: int = 60, episodes: int = 2) -> str:
    """SHA-256 of every observation, reward and state of ``episodes`` episodes, the first reset seeded
    and the next ones not (so the env's random stream after an episode counts too)."""
    digest = hashlib.sha256()
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed if episode == 0 else None)
        digest.update(b"".join(o.tobytes() for o in obs.values()) + env.state().tobytes())
        for step in range(steps):
            obs, rewards, terms, truncs, _ = env.step(_actions(step, len(env.possible_agents)))
            digest.update(b"".join(o.tobytes() for o in obs.values()) + env.state().tobytes())
            digest.update(np.float64(rewards["module_0"]).tobytes())
            if any(terms.values()) or any(truncs.values()):
                break
    env.close()
    return digest.hexdigest()


DIGEST_KWARGS = dict(scenario="random_obstacles", neighbour_hops=2, backend="kinematic", control_dt=0.05)
#: ``rollout_digest(mdc_env.parallel_env(**DIGEST_KWARGS))`` computed at commit 9794c88, before the models
#: existed, with the compiled kernels on x86-64 Linux (float results may differ in the last bit elsewhere).
DIGEST_BEFORE_THE_MODELS = "e5237805ce02a0a599573e8a9ba574fb4ecbd90dd5201418310fb9f78eb7f958"


@pytest.mark.skipif(
    kernels.compiled is None or platform.machine() != "x86_64", reason="digest recorded with the x86-64 kernels"
)
def test_model_off_is_bitwise_the_env_before_the_models_existed():
    assert rollout_digest(mdc_env.parallel_env(**DIGEST_KWARGS)) == DIGEST_BEFORE_THE_MODELS
    assert rollout_digest(mdc_env.parallel_env(**DIGEST_KWARGS, comms=None, sensors=None)) == DIGEST_BEFORE_THE_MODELS


@pytest.mark.parametrize("backend", ["pybullet", "kinematic"])
def test_model_off_is_bitwise_the_default_and_an_ideal_model_on_is_not(backend):
    kwargs = dict(scenario="random_obstacles", neighbour_hops=1, backend=backend, control_dt=0.05)
    default = rollout_digest(mdc_env.parallel_env(**kwargs), steps=40)
    assert rollout_digest(mdc_env.parallel_env(**kwargs, comms=None, sensors={}), steps=40) == default
    # An ideal link without ages gives the same numbers to rounding, not bitwise: the digest sees it.
    ideal = mdc_env.parallel_env(**kwargs, comms={"observe_age": False})
    assert rollout_digest(ideal, steps=40) != default


def test_an_ideal_link_reproduces_the_exact_observation_to_rounding(make_env):
    exact = make_env(scenario="blocking_bars", neighbour_hops=3, backend="kinematic")
    relayed = make_env(scenario="blocking_bars", neighbour_hops=3, backend="kinematic", comms={"observe_age": False})
    a, _ = exact.reset(seed=3)
    b, _ = relayed.reset(seed=3)
    controller = MDCController(avoidance="chain")  # it drives the arm along the bars
    controller.reset(exact)
    fired = 0
    for _ in range(120):
        for agent in a:
            np.testing.assert_allclose(b[agent], a[agent], atol=1e-6)
        fired += sum(int(o[OBS["proximity"]][0]) for o in a.values())
        actions = controller.act(a)
        a, *_ = exact.step(actions)
        b, *_ = relayed.step(actions)
        if not exact.agents:
            break
    assert fired > 0  # the neighbour blocks carried sensed obstacles, not only idle readings


def test_observation_layout_and_space_with_ages(make_env):
    env = make_env(scenario="random_reach", neighbour_hops=2, comms={"latency_steps": 1})
    space = env.observation_space("module_0")
    assert space.shape == (observation_dim(2, ages=True),) == (18 + 36 + 5,)
    assert np.all(space.low[-5:] == 0.0) and np.all(space.high[-5:] == MAX_AGE_S)
    parallel_api_test(env, num_cycles=20)
    plain = make_env(scenario="random_reach", neighbour_hops=2, comms={"latency_steps": 1, "observe_age": False})
    assert plain.observation_space("module_0") == mdc_env.parallel_env(neighbour_hops=2).observation_space("module_0")


def test_split_ages_tells_the_layouts_apart():
    for hops in range(6):
        with_ages = np.arange(observation_dim(hops, True), dtype=np.float32)
        base, ages = split_ages(with_ages)
        assert base.shape == (observation_dim(hops, False),) and ages.shape == (1 + 2 * hops,)
        assert np.shares_memory(base, with_ages)
        plain, none = split_ages(with_ages[: observation_dim(hops, False)])
        assert none is None and plain.shape == (18 + 18 * hops,)
    with pytest.raises(ValueError, match="18 \\+ 18k or 19 \\+ 20k"):
        split_ages(np.zeros(20))


def _still_arm_env(make_env, latency: int, dropout: float = 0.0, **kwargs):
    """paper_reach's arm, standing still (only module_{N-1} moves when told), with the comms model on."""
    env = make_env(
        scenario="paper_reach",
        terminate_on_success=False,
        comms={"latency_steps": latency, "dropout": dropout},
        backend="kinematic",
        **kwargs,
    )
    return env


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_a_message_sent_at_step_t_reaches_hop_h_at_t_plus_h_latency(make_env, latency):
    # Only the end effector's module turns, so what it sends at step t (its joint angles, ^nP_a, its
    # camera's goal) fixes ^iP_a of every module: module i at hop h must show at step t + h·latency
    # exactly the vector the exact env shows at step t.
    relayed = _still_arm_env(make_env, latency)
    exact = make_env(scenario="paper_reach", terminate_on_success=False, backend="kinematic")
    n = len(exact.possible_agents)
    seen, truth = [relayed.reset(seed=0)[0]], [exact.reset(seed=0)[0]]
    steps = (n - 1) * latency + 12
    for step in range(steps):
        actions = {a: np.zeros(2) for a in exact.agents}
        actions[f"module_{n - 1}"] = np.array([0.8 * np.cos(0.5 * step), 0.6])
        seen.append(relayed.step(actions)[0])
        truth.append(exact.step(actions)[0])
    for hop in range(1, n):
        agent = f"module_{n - 1 - hop}"
        delay = hop * latency
        observed = np.array([o[agent][OBS["ee_position"]] for o in seen])
        expected = np.array([truth[max(t - delay, 0)][agent][OBS["ee_position"]] for t in range(steps + 1)])
        np.testing.assert_allclose(observed, expected, atol=1e-6, err_msg=f"hop {hop}")
        assert not np.allclose(observed[-1], truth[-1][agent][OBS["ee_position"]], atol=1e-4) or latency == 0
        # Without loss the age of what a module holds is its hop count times the latency, at every step.
        ages = np.array([o[agent][-1] for o in seen])
        np.testing.assert_allclose(ages, delay * relayed.control_dt, rtol=1e-6)
    assert all(o[f"module_{n - 1}"][-1] == 0.0 for o in seen)  # the camera's own module: fresh


def test_dropout_keeps_the_last_message_and_counts_its_age(make_env):
    env = _still_arm_env(make_env, latency=1, dropout=0.5)
    n = len(env.possible_agents)
    obs, _ = env.reset(seed=3)
    dt = env.control_dt
    agent = f"module_{n - 2}"  # one hop from the end effector: its age is 1 step plus the steps since delivery
    ages, goals = [obs[agent][-1]], [obs[agent][OBS["goal_position"]]]
    for step in range(200):
        actions = {a: np.zeros(2) for a in env.agents}
        actions[f"module_{n - 1}"] = np.array([0.3 * np.sin(step), 0.0])  # the goal keeps moving in its camera
        obs, *_ = env.step(actions)
        ages.append(obs[agent][-1])
        goals.append(obs[agent][OBS["goal_position"]])
    steps = np.rint(np.array(ages) / dt).astype(int)
    assert steps.min() == 1 and steps.max() > 2  # some messages were lost
    goals = np.array(goals)
    for t in range(1, len(steps)):
        if steps[t] == steps[t - 1] + 1:  # nothing arrived: the module keeps what it had
            np.testing.assert_array_equal(goals[t], goals[t - 1])
        else:  # a message arrived, sent one step ago
            assert steps[t] == 1
    lost = np.mean(steps[1:] > 1)
    assert 0.35 < lost < 0.65  # about half of the messages on the last hop are lost


def test_dropout_noise_is_reproduced_by_the_reset_seed_and_leaves_the_episodes_unchanged(make_env):
    def run(env, seed):
        obs, _ = env.reset(seed=seed)
        out = [np.concatenate(list(obs.values()))]
        for step in range(30):
            obs, *_ = env.step(_actions(step, len(env.possible_agents)))
            out.append(np.concatenate(list(obs.values())))
        return np.array(out)

    kwargs = dict(scenario="random_reach", backend="kinematic", neighbour_hops=2)
    env = make_env(**kwargs, comms={"latency_steps": 1, "dropout": 0.3}, sensors={"camera": True})
    first, again, other = run(env, 7), run(env, 7), run(env, 8)
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    plain = make_env(**kwargs)
    plain.reset(seed=7)
    env.reset(seed=7)
    np.testing.assert_array_equal(env.episode.goal, plain.episode.goal)
    np.testing.assert_array_equal(env.episode.joint_angles, plain.episode.joint_angles)
    env.reset()
    plain.reset()  # unseeded: the next episode drawn is the same with or without the models
    np.testing.assert_array_equal(env.episode.goal, plain.episode.goal)


def test_neighbour_messages_travel_with_the_same_latency(make_env):
    latency = 2
    env = make_env(scenario="blocking_bars", neighbour_hops=3, backend="kinematic", comms={"latency_steps": latency})
    obs, _ = env.reset(seed=1)
    n = len(env.possible_agents)
    for step in range(10):
        obs, *_ = env.step(_actions(step, n))
    dt = env.control_dt
    base_width = observation_dim(3, False)
    for i in range(n):
        o = obs[f"module_{i}"]
        blocks = o[OBS_DIM:base_width].reshape(6, NEIGHBOUR_DIM)
        block_ages = o[base_width + 1 :]
        for slot, offset in enumerate((1, 2, 3, -1, -2, -3)):
            present = 0 <= i + offset < n
            assert blocks[slot, NEIGHBOUR["present"]][0] == float(present)
            expected = abs(offset) * latency * dt if present else 0.0
            assert block_ages[slot] == pytest.approx(expected, rel=1e-6)


def test_quantisation_rounds_transmitted_lengths(make_env):
    step_m = 0.005
    env = make_env(scenario="random_reach", backend="kinematic", comms={"quantisation_m": step_m})
    obs, _ = env.reset(seed=0)
    n = len(env.possible_agents)
    exact = make_env(scenario="random_reach", backend="kinematic")
    reference, _ = exact.reset(seed=0)
    # One hop from the end effector the module receives the end effector's numbers rounded, then maps them.
    # The end effector module's own vectors are never transmitted: exact.
    np.testing.assert_allclose(obs[f"module_{n - 1}"][:6], reference[f"module_{n - 1}"][:6], atol=1e-7)
    errors = [np.abs(obs[a][:6] - reference[a][:6]).max() for a in env.possible_agents[:-1]]
    assert max(errors) > 1e-4  # rounding shows
    hops = np.arange(n - 1, 0, -1)
    assert np.all(np.array(errors) <= hops * np.sqrt(3) * step_m / 2 + 1e-6)  # half a step per coordinate per hop


def test_comms_can_be_changed_between_episodes_with_the_same_layout(make_env):
    env = make_env(scenario="random_reach", backend="kinematic", comms={"latency_steps": 1})
    env.comms = CommsConfig(latency_steps=4)
    obs, _ = env.reset(seed=0)
    assert obs["module_0"][-1] == pytest.approx(5 * 4 * env.control_dt)
    with pytest.raises(ValueError, match="age entries"):
        env.comms = None
    with pytest.raises(ValueError, match="age entries"):
        env.comms = {"observe_age": False}


@pytest.mark.parametrize(
    ("value", "field"),
    [
        ({"latency_steps": -1}, "comms.latency_steps"),
        ({"latency_steps": 1.5}, "comms.latency_steps"),
        ({"dropout": 1.0}, "comms.dropout"),
        ({"dropout": -0.1}, "comms.dropout"),
        ({"dropout": float("nan")}, "comms.dropout"),
        ({"quantisation_m": 0.0}, "comms.quantisation_m"),
        ({"quantisation_m": -1e-3}, "comms.quantisation_m"),
        ({"observe_age": 1}, "comms.observe_age"),
        ({"latency": 2}, "'latency'"),
        ("fast", "comms must be"),
    ],
)
def test_bad_comms_are_refused_in_one_line_naming_the_field(value, field):
    with pytest.raises((ValueError, TypeError)) as error:
        mdc_env.parallel_env(comms=value)
    message = str(error.value)
    assert field in message and "\n" not in message


def test_latency_in_seconds_rounds_to_the_nearest_step():
    assert latency_steps_for(0.0, 0.1) == 0
    assert latency_steps_for(0.14, 0.1) == 1
    assert latency_steps_for(0.15, 0.1) == 2
    assert latency_steps_for(0.25, 0.05) == 5
    with pytest.raises(ValueError, match="latency"):
        latency_steps_for(-0.1, 0.1)


def test_config_round_trips_through_a_mapping():
    config = CommsConfig(latency_steps=2, dropout=0.1, quantisation_m=0.001)
    assert parse_comms(config.as_dict()) == config
    assert parse_comms(None) is None


class _Without:
    """The compiled kernels without one of them, as an older build has them: its numpy reference runs."""

    def __init__(self, compiled, name: str):
        self._compiled, self._name = compiled, name

    def __getattr__(self, name):
        if name == self._name:
            raise AttributeError(name)
        return getattr(self._compiled, name)


def _chain_rollout(latency: int, steps: int = 60) -> np.ndarray:
    env = mdc_env.parallel_env(
        scenario="blocking_bars",
        backend="kinematic",
        neighbour_hops=2,
        comms={"latency_steps": latency, "dropout": 0.3, "quantisation_m": 0.002},
        sensors={"camera": True, "proximity": {"detection_probability": 0.7, "false_positive_rate": 0.3}},
    )
    obs, _ = env.reset(seed=4)
    out = [np.stack(list(obs.values()))]
    for step in range(steps):
        obs, *_ = env.step(_actions(step, len(env.possible_agents)))
        out.append(np.stack(list(obs.values())))
        if not env.agents:
            obs, _ = env.reset()
            out.append(np.stack(list(obs.values())))
    env.close()
    return np.array(out)


@pytest.mark.parametrize("kernel", ["relay", "chain_observations"])
@pytest.mark.parametrize("latency", [0, 2], ids=["relayed at once", "late"])
def test_the_chain_kernels_equal_their_numpy_references_bitwise(monkeypatch, latency, kernel):
    if not kernels.available(kernel):
        pytest.skip("compiled kernels not built")
    compiled = _chain_rollout(latency)
    monkeypatch.setattr(kernels, "compiled", _Without(kernels.compiled, kernel))
    reference = _chain_rollout(latency)
    np.testing.assert_array_equal(compiled, reference)
    blocks = compiled[..., OBS_DIM : OBS_DIM + 4 * NEIGHBOUR_DIM].reshape(*compiled.shape[:2], 4, NEIGHBOUR_DIM)
    assert (blocks[..., NEIGHBOUR["proximity"]] > 0.5).any()  # mapped neighbour readings were compared too
    assert (compiled[..., -5:] > 0).any()  # and message ages

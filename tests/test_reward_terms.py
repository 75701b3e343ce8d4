"""Avoidance reward terms (contact_event, contact_time, clearance) and terminate_on_contact."""

from __future__ import annotations

import hashlib

import gymnasium
import numpy as np
import pytest

import mdc_env
from mdc_env import core
from mdc_env.core import AVOIDANCE_TERMS, DEFAULT_REWARD_WEIGHTS, OBS
from mdc_env.infos import reward_terms
from mdc_env.obstacles import Bar
from mdc_env.vector import BatchedArmEnv

#: Above paper_reach's straight arm (along −x): lifting it with module 0's θy joint touches the bar.
BAR_ABOVE = Bar((-0.4, -0.2, 0.1), (-0.4, 0.2, 0.1), 0.01)
AVOID = {"contact_event": 2.0, "contact_time": 3.0, "clearance": 5.0}
#: Module 0 lifts the arm into the bar, holds it there, lowers it clear, then lifts it back.
LIFT_PLAN = [1.0] * 8 + [-1.0] * 8 + [1.0] * 14


def _lift(value: float) -> dict[str, np.ndarray]:
    return {"module_0": np.array([0.0, value])}


def _bar_env(make_env, backend: str = "kinematic", **kwargs):
    env = make_env(scenario="paper_reach", backend=backend, **kwargs)
    obs, infos = env.reset(seed=0, options={"obstacles": [BAR_ABOVE]})
    return env, obs, infos


def _run_plan(env, plan=LIFT_PLAN):
    steps = []
    for value in plan:
        obs, rewards, terminations, _, infos = env.step(_lift(value))
        steps.append((obs, rewards["module_0"], terminations["module_0"], infos["module_0"]))
        if not env.agents:
            break
    return steps


def test_avoidance_weights_default_to_zero_and_every_term_is_reported():
    assert all(DEFAULT_REWARD_WEIGHTS[name] == 0.0 for name in AVOIDANCE_TERMS)
    assert tuple(DEFAULT_REWARD_WEIGHTS) == core.ALL_REWARD_TERMS
    env = mdc_env.parallel_env(scenario="paper_reach", backend="kinematic")
    _, infos = env.reset(seed=0, options={"obstacles": [BAR_ABOVE]})
    assert tuple(reward_terms(infos["module_0"])) == core.ALL_REWARD_TERMS
    for _, reward, _, info in _run_plan(env):
        terms = reward_terms(info)
        assert tuple(terms) == core.ALL_REWARD_TERMS
        assert all(terms[name] == 0.0 for name in AVOIDANCE_TERMS)
        assert reward == pytest.approx(sum(terms.values()), abs=1e-12)
    env.close()


@pytest.mark.parametrize("backend", ["kinematic", "pybullet"])
def test_terms_follow_the_contacts_and_the_proximity_readings(make_env, backend):
    env, obs, infos = _bar_env(make_env, backend, reward_weights=AVOID)
    dt = env.control_dt
    was_touching = infos["module_0"]["collisions"] > 0
    events = 0
    for obs, reward, _, info in _run_plan(env):
        terms = reward_terms(info)
        touching = info["collisions"] > 0
        assert terms["contact_event"] == -AVOID["contact_event"] * (touching and not was_touching)
        assert terms["contact_time"] == pytest.approx(-AVOID["contact_time"] * dt * touching, abs=1e-15)
        closeness = [o[OBS["proximity"]][0] * (1 - o[OBS["obstacle_distance"]][0] / 0.05) for o in obs.values()]
        assert terms["clearance"] == pytest.approx(-AVOID["clearance"] * dt * np.mean(closeness), rel=1e-5, abs=1e-9)
        assert -AVOID["clearance"] * dt <= terms["clearance"] <= 0.0
        assert reward == pytest.approx(sum(terms.values()), abs=1e-12)
        events += touching and not was_touching
        was_touching = touching
    assert events == 2  # the plan touches the bar twice


def test_avoidance_terms_add_to_the_default_reward_and_leave_the_motion_alone(make_env):
    plain, _, _ = _bar_env(make_env)
    avoiding, _, _ = _bar_env(make_env, reward_weights=AVOID)
    for (obs_a, reward_a, _, info_a), (obs_b, reward_b, _, info_b) in zip(
        _run_plan(plain), _run_plan(avoiding), strict=True
    ):
        for agent in obs_a:
            np.testing.assert_array_equal(obs_a[agent], obs_b[agent])
        extra = sum(reward_terms(info_b)[name] for name in AVOIDANCE_TERMS)
        assert reward_b == pytest.approx(reward_a + extra, abs=1e-12)
        assert {k: reward_terms(info_b)[k] for k in core.REWARD_TERMS} == {
            k: reward_terms(info_a)[k] for k in core.REWARD_TERMS
        }


def test_per_second_terms_do_not_depend_on_the_control_rate(make_env):
    totals = []
    for control_dt in (0.1, 0.05):
        env, _, _ = _bar_env(make_env, control_dt=control_dt, reward_weights={"contact_time": 1.0})
        repeat = round(0.1 / control_dt)
        plan = [v for v in [1.0] * 12 for _ in range(repeat)]  # the same 1.2 s of lifting
        steps = _run_plan(env, plan)
        in_contact = sum(info["collisions"] > 0 for *_, info in steps) * control_dt
        totals.append(sum(reward_terms(info)["contact_time"] for *_, info in steps))
        assert totals[-1] == pytest.approx(-in_contact)
    assert totals[0] == pytest.approx(totals[1], abs=0.11)  # within a step of contact at the coarser rate


def test_terminate_on_contact_ends_the_episode_at_the_first_contact_as_a_failure(make_env):
    env, _, _ = _bar_env(make_env, terminate_on_contact=True)
    steps = _run_plan(env)
    first_contact = next(k for k, (*_, info) in enumerate(steps) if info["collisions"] > 0)
    assert len(steps) == first_contact + 1
    _, _, terminated, info = steps[-1]
    assert terminated and not info["is_success"] and env.agents == []
    free, _, _ = _bar_env(make_env)
    assert len(_run_plan(free)) == len(LIFT_PLAN)  # without the option the episode goes on


def test_terminate_on_contact_reports_no_success_even_at_the_goal(make_env):
    # Every pose is "at the goal" with a 10 m tolerance; success alone does not end the episode here.
    env, _, infos = _bar_env(make_env, terminate_on_contact=True, success_tolerance=10.0, terminate_on_success=False)
    assert infos["module_0"]["is_success"]
    while env.agents:
        _, _, terminations, _, infos = env.step(_lift(1.0))
    assert terminations["module_0"] and infos["module_0"]["collisions"] > 0
    assert all(info["is_success"] is False for info in infos.values())


@pytest.mark.parametrize("bad", [1, "yes", None])
def test_terminate_on_contact_must_be_a_bool(bad):
    with pytest.raises(TypeError, match="terminate_on_contact"):
        mdc_env.parallel_env(scenario="random_reach", backend="kinematic", terminate_on_contact=bad)
    with pytest.raises(TypeError, match="terminate_on_contact"):
        BatchedArmEnv(2, "random_reach", terminate_on_contact=bad)


def test_batched_env_terms_and_contact_termination_equal_the_single_env(make_env):
    kwargs = {"reward_weights": AVOID, "terminate_on_contact": True}
    batch = BatchedArmEnv(2, "paper_reach", seed=0, obstacles=(BAR_ABOVE,), **kwargs)
    batch.reset()
    env, _, _ = _bar_env(make_env, **kwargs)
    actions = np.zeros((2, 6, 2))
    actions[:, 0, 1] = 1.0
    while env.agents:
        _, reward, terminated, _, infos = batch.step(actions)
        _, rewards, terminations, _, single = env.step(_lift(1.0))
        source = infos.get("final_info", infos)
        for name in core.ALL_REWARD_TERMS:
            assert reward_terms(single["module_0"])[name] == pytest.approx(source[f"reward_{name}"][0], abs=1e-12)
        assert rewards["module_0"] == pytest.approx(reward[0], abs=1e-12)
        assert terminations["module_0"] == terminated[0]
    assert terminated.all() and not infos["final_info"]["is_success"].any()
    assert (batch.cycle == 0).all()  # already restarted


def _batched_digest(**kwargs) -> str:
    batch = BatchedArmEnv(3, "blocking_bars", seed=2, max_cycles=25, **kwargs)
    obs, _ = batch.reset()
    digest = hashlib.sha256(obs.tobytes())
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs, reward, terminated, truncated, _ = batch.step(rng.uniform(-1, 1, (3, 6, 2)))
        digest.update(obs.tobytes() + reward.tobytes() + terminated.tobytes() + truncated.tobytes())
    return digest.hexdigest()


def _single_digest(backend: str, **kwargs) -> str:
    env = mdc_env.parallel_env(scenario="blocking_bars", backend=backend, max_cycles=60, **kwargs)
    obs, _ = env.reset(seed=5)
    digest = hashlib.sha256(b"".join(o.tobytes() for o in obs.values()))
    rng = np.random.default_rng(5)
    while env.agents:
        obs, rewards, terminations, _, _ = env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})
        digest.update(b"".join(o.tobytes() for o in obs.values()))
        digest.update(np.float64(rewards["module_0"]).tobytes() + bytes([terminations["module_0"]]))
    env.close()
    return digest.hexdigest()


OFF = {"reward_weights": dict.fromkeys(AVOIDANCE_TERMS, 0.0), "terminate_on_contact": False, "neighbour_hops": 0}


@pytest.mark.parametrize("backend", ["pybullet", "kinematic"])
def test_options_off_are_bitwise_the_default(backend):
    assert _single_digest(backend, **OFF) == _single_digest(backend)


def test_batched_options_off_are_bitwise_the_default():
    assert _batched_digest(**OFF) == _batched_digest()
    assert _batched_digest(reward_weights={"clearance": 1.0}) != _batched_digest()


def test_module_vec_env_episode_statistics_sum_the_terms_and_count_contacts():
    pytest.importorskip("stable_baselines3")
    from mdc_training.bridge import make_vec_env

    kwargs = {"seed": 0, "obstacles": (BAR_ABOVE,), "max_cycles": len(LIFT_PLAN), "reward_weights": AVOID}
    venv = make_vec_env(1, "paper_reach", **kwargs)
    twin = BatchedArmEnv(1, "paper_reach", **kwargs)  # the same arm, read step by step
    venv.reset()
    twin.reset()
    sums = dict.fromkeys(core.ALL_REWARD_TERMS, 0.0)
    events = steps_in_contact = 0
    was_touching = False
    for value in LIFT_PLAN:
        actions = np.zeros((1, 6, 2))
        actions[0, 0, 1] = value
        _, dones, infos = venv.step(actions.reshape(6, 2).astype(np.float32))[1:]
        step_infos = twin.step(actions)[4]
        step_infos = step_infos.get("final_info", step_infos)
        for name in sums:
            sums[name] += float(step_infos[f"reward_{name}"][0])
        touching = bool(step_infos["collisions"][0] > 0)
        events += touching and not was_touching
        steps_in_contact += touching
        was_touching = touching
    assert dones.all()
    episode = infos[0]["episode"]
    assert set(episode) == {"r", "l", "t", "contact_events", "contact_time"} | {f"r_{n}" for n in core.ALL_REWARD_TERMS}
    assert episode["l"] == len(LIFT_PLAN)
    for name, total in sums.items():
        assert episode[f"r_{name}"] == pytest.approx(total, abs=1e-12)
    assert episode["r"] == pytest.approx(sum(sums.values()), abs=1e-9)
    assert episode["contact_events"] == events == 2
    assert episode["contact_time"] == pytest.approx(steps_in_contact * 0.1)
    assert episode["r_contact_event"] == -2 * AVOID["contact_event"]
    assert infos[0]["is_success"] is False
    assert all("episode" not in info for info in infos[1:])


def test_module_vec_env_counts_a_contact_ended_episode_as_no_success():
    pytest.importorskip("stable_baselines3")
    from mdc_training.bridge import make_vec_env

    venv = make_vec_env(1, "paper_reach", seed=0, obstacles=(BAR_ABOVE,), terminate_on_contact=True)
    venv.reset()
    actions = np.zeros((6, 2), dtype=np.float32)
    actions[0, 1] = 1.0
    for _ in range(20):
        _, _, dones, infos = venv.step(actions)
        if dones.any():
            break
    assert dones.all() and not infos[0]["TimeLimit.truncated"]
    assert infos[0]["is_success"] is False
    assert infos[0]["episode"]["contact_events"] == 1 and infos[0]["episode"]["r_contact_event"] == 0.0


def test_gymnasium_views_pass_the_options_through_and_report_every_term():
    env = gymnasium.make(
        "mdc_env/ModularArm-v0",
        scenario="paper_reach",
        backend="kinematic",
        obstacles=(BAR_ABOVE,),
        terminate_on_contact=True,
        reward_weights=AVOID,
        neighbour_hops=2,
    )
    obs, info = env.reset(seed=0)
    assert obs.shape == env.unwrapped.parallel.state().shape  # the centralized view observes state()
    assert tuple(reward_terms(info)) == core.ALL_REWARD_TERMS
    action = np.zeros(12)
    action[1] = 1.0
    for _ in range(20):
        obs, reward, terminated, truncated, info = env.step(action)
        if terminated:
            break
    assert terminated and info["collisions"] > 0 and not info["is_success"]
    assert reward_terms(info)["contact_event"] == -AVOID["contact_event"]
    assert reward == pytest.approx(sum(reward_terms(info).values()), abs=1e-12)
    env.close()

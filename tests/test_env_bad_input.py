"""Bad input raises clear errors and never corrupts the simulation."""

import numpy as np
import pytest

import mdc_env
from mdc_env import Bar, EnvStateError


@pytest.fixture
def env(make_env):
    e = make_env(scenario="random_reach")
    e.reset(seed=0)
    return e


def _q(env):
    return env._sim.joint_state()[0].copy()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_are_rejected_and_leave_the_world_untouched(env, bad):
    before = _q(env)
    with pytest.raises(ValueError, match="module_1.*finite"):
        env.step({"module_1": np.array([0.0, bad])})
    np.testing.assert_array_equal(_q(env), before)
    assert env.time == 0.0
    env.step({"module_1": np.array([0.5, 0.5])})  # the env still works
    assert np.all(np.isfinite(_q(env)))


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((1, 2)), np.zeros(()), [1.0]])
def test_wrong_action_shape_is_rejected(env, bad):
    with pytest.raises(ValueError, match=r"module_0.*shape \(2,\)"):
        env.step({"module_0": bad})


def test_non_numeric_action_is_rejected(env):
    with pytest.raises(TypeError, match="module_0.*numeric"):
        env.step({"module_0": "fast"})


def test_actions_must_be_a_dict(env):
    with pytest.raises(TypeError, match="dict"):
        env.step([np.zeros(2)] * 6)


def test_unknown_agent_is_rejected(env):
    with pytest.raises(ValueError, match="unknown agent 'module_9'"):
        env.step({"module_9": np.zeros(2)})


def test_missing_agents_command_zero_velocity(env):
    before = _q(env)
    env.step({"module_0": np.array([1.0, 0.0])})
    after = _q(env)
    assert after[0, 0] != before[0, 0]
    np.testing.assert_allclose(after[1:], before[1:], atol=1e-12)


def test_out_of_bounds_finite_actions_are_clipped(make_env):
    a, b = make_env(scenario="random_reach"), make_env(scenario="random_reach")
    a.reset(seed=1)
    b.reset(seed=1)
    a.step({"module_3": np.array([7.0, -30.0])})
    b.step({"module_3": np.array([1.0, -1.0])})
    np.testing.assert_array_equal(_q(a), _q(b))


def test_step_before_reset(make_env):
    env = make_env()
    with pytest.raises(EnvStateError, match="before reset"):
        env.step({})
    with pytest.raises(RuntimeError):
        env.step({})
    with pytest.raises(ValueError):
        env.state()


def test_step_after_the_episode_ended(make_env):
    env = make_env(max_cycles=2)
    env.reset(seed=0)
    env.step({})
    env.step({})
    with pytest.raises(EnvStateError, match="episode has ended"):
        env.step({})
    env.reset(seed=0)
    env.step({})  # a new episode works


def test_reset_and_step_after_close(make_env):
    env = make_env()
    env.reset(seed=0)
    env.close()
    with pytest.raises(EnvStateError, match="closed"):
        env.step({})
    with pytest.raises(EnvStateError, match="closed"):
        env.reset(seed=0)
    env.close()  # twice is fine


def test_close_before_reset_is_fine():
    env = mdc_env.parallel_env()
    env.close()
    env.close()


def test_unknown_scenario_and_render_mode():
    with pytest.raises(ValueError, match="scenario must be one of"):
        mdc_env.parallel_env(scenario="paper_rech")
    with pytest.raises(ValueError, match="render_mode must be one of"):
        mdc_env.parallel_env(render_mode="ansi")
    with pytest.raises(ValueError, match="backend must be one of"):
        mdc_env.parallel_env(backend="mujoco")


@pytest.mark.parametrize("goal", [[0.1, 0.2], [[0.1, 0.2, 0.3]], [0, 0, np.nan], "far"])
def test_goal_of_the_wrong_shape_or_value(make_env, goal):
    with pytest.raises(ValueError, match="goal"):
        make_env(goal=goal)
    env = make_env()
    with pytest.raises(ValueError, match="goal"):
        env.reset(seed=0, options={"goal": goal})


@pytest.mark.parametrize(
    "angles, match",
    [(np.zeros((5, 2)), r"shape \(6, 2\)"), (np.zeros(12), r"shape \(6, 2\)"), (np.full((6, 2), np.nan), "finite")],
)
def test_joint_angles_option_of_the_wrong_shape_or_value(make_env, angles, match):
    env = make_env()
    with pytest.raises(ValueError, match=match):
        env.reset(seed=0, options={"joint_angles": angles})


def test_joint_angles_beyond_the_limits_are_rejected(make_env):
    env = make_env(scenario="random_reach", module=mdc_env.HARDWARE_MODULE)
    with pytest.raises(ValueError, match=r"joint_angles\[2, 0\].*limit"):
        angles = np.zeros((6, 2))
        angles[2, 0] = 1.0
        env.reset(seed=0, options={"joint_angles": angles})


def test_options_must_be_a_dict(make_env):
    with pytest.raises(TypeError, match="options"):
        make_env().reset(seed=0, options=[1, 2])


def test_a_misspelt_option_warns_naming_the_known_one(make_env):
    with pytest.warns(UserWarning, match="'gaol' \\(did you mean 'goal'\\?\\) are ignored"):
        make_env().reset(seed=0, options={"gaol": [0, 0, 0]})


def test_pettingzoos_probe_option_and_other_foreign_keys_are_ignored_without_a_warning(make_env, recwarn):
    make_env().reset(seed=0, options={"options": 1, "wrapper_flag": True})  # api_test's probe, a wrapper's key
    assert [str(w.message) for w in recwarn.list] == []


@pytest.mark.parametrize("seed", [-1, 1.5, "0"])
def test_bad_seed(make_env, seed):
    with pytest.raises(ValueError, match="seed"):
        make_env().reset(seed=seed)


@pytest.mark.parametrize(
    "failures, error, match",
    [
        ([(6, 1.0)], ValueError, "module_index"),
        ([(1, -1.0)], ValueError, "time_s"),
        ([(1,)], ValueError, "pair"),
        ([("a", 1.0)], TypeError, "module_index"),
        ("module 1", TypeError, "failures"),
    ],
)
def test_bad_failure_schedules(failures, error, match):
    with pytest.raises(error, match=match):
        mdc_env.parallel_env(failures=failures)


def test_bad_obstacles():
    with pytest.raises(TypeError, match=r"obstacles\[0\]"):
        mdc_env.parallel_env(obstacles=[(0, 0, 0)])
    with pytest.raises(ValueError, match="Bar.radius"):
        Bar(start=(0, 0, 0), end=(1, 0, 0), radius=-1)
    with pytest.raises(ValueError, match="Bar.start"):
        Bar(start=(0, 0), end=(1, 0, 0))


def test_start_pose_inside_an_obstacle_is_rejected(make_env):
    env = make_env(obstacles=[Bar(start=(-0.3, -1, 0), end=(-0.3, 1, 0), radius=0.02)])
    with pytest.raises(ValueError, match="module 2.*penetrates obstacle 0"):
        env.reset(seed=0)


def test_bad_constructor_arguments():
    with pytest.raises(ValueError, match="max_cycles"):
        mdc_env.parallel_env(max_cycles=0)
    with pytest.raises(ValueError, match="success_tolerance"):
        mdc_env.parallel_env(success_tolerance=-0.01)
    with pytest.raises(ValueError, match="reward_weights key"):
        mdc_env.parallel_env(reward_weights={"speed": 1.0})
    with pytest.raises(ValueError, match="control_dt"):
        mdc_env.parallel_env(control_dt=0.0)
    with pytest.raises(ValueError, match="whole multiple"):
        mdc_env.parallel_env(control_dt=0.1, physics_dt=0.03)
    with pytest.raises(ValueError, match="either modules or num_modules"):
        mdc_env.parallel_env(modules=(mdc_env.SIMULATION_MODULE,), num_modules=3)


def test_unknown_agent_space_lookup():
    env = mdc_env.parallel_env()
    with pytest.raises(ValueError, match="unknown agent"):
        env.observation_space("module_6")
    with pytest.raises(ValueError, match="unknown agent"):
        env.action_space(3)
    env.close()


def test_gym_view_rejects_bad_actions():
    import gymnasium as gym

    env = gym.make("mdc_env/ModularArm-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        env.step(np.zeros(11))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.full(12, np.nan))
    env.step(np.full(12, 3.0))  # clipped, still fine
    env.close()

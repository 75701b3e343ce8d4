import numpy as np
import pytest

from mdc_env import SCENARIOS, SIMULATION_MODULE, Sphere, make_scenario
from mdc_env.kinematics import forward_kinematics
from mdc_env.obstacles import link_obstacle_geometry, obstacle_arrays


def _ee(arm, angles):
    return forward_kinematics(angles, arm.lengths)[2]


def test_paper_reach_starts_at_minus_600_mm_with_the_paper_goal():
    s = make_scenario("paper_reach")
    e = s.sample(np.random.default_rng(0))
    assert s.arm.num_modules == 6 and s.arm.lengths.tolist() == pytest.approx([0.1] * 6)
    np.testing.assert_allclose(_ee(s.arm, e.joint_angles), [-0.6, 0, 0], atol=1e-12)
    np.testing.assert_allclose(e.goal, [0.3, 0.3, 0.35])
    assert e.obstacles == () and e.failures == ()


def test_paper_long_third_link_replaces_only_module_2():
    s = make_scenario("paper_long_third_link")
    assert s.arm.lengths.tolist() == pytest.approx([0.1, 0.1, 0.3, 0.1, 0.1, 0.1])


def test_paper_two_bars_start_goal_and_bars():
    s = make_scenario("paper_two_bars")
    e = s.sample(np.random.default_rng(0))
    np.testing.assert_allclose(_ee(s.arm, e.joint_angles), [0.45, 0, 0.386], atol=1e-9)
    np.testing.assert_allclose(e.goal, [0.15, 0, 0.5])
    bars = [(b.start, b.end) for b in e.obstacles]
    assert bars == [((-0.2, -0.3, 0.3), (-0.2, 0.3, 0.3)), ((0.0, -0.3, 0.15), (0.0, 0.3, 0.15))]


@pytest.mark.parametrize("name", SCENARIOS)
def test_every_scenario_samples_valid_episodes(name):
    s = make_scenario(name)
    for seed in range(10):
        e = s.sample(np.random.default_rng(seed))
        assert e.joint_angles.shape == (s.arm.num_modules, 2)
        assert np.all(np.abs(e.joint_angles) <= s.arm.column("joint_limit")[:, None])
        assert np.linalg.norm(e.goal - np.array(s.arm.base_position)) <= s.arm.reach + 1e-9


def test_random_scenarios_are_seeded():
    s = make_scenario("random_obstacles")
    a, b = s.sample(np.random.default_rng(5)), s.sample(np.random.default_rng(5))
    np.testing.assert_array_equal(a.joint_angles, b.joint_angles)
    assert a.obstacles == b.obstacles
    c = s.sample(np.random.default_rng(6))
    assert not np.array_equal(a.joint_angles, c.joint_angles)


def test_random_goals_are_reachable_and_away_from_the_start():
    s = make_scenario("random_reach")
    for seed in range(30):
        e = s.sample(np.random.default_rng(seed))
        assert np.linalg.norm(e.goal - _ee(s.arm, e.joint_angles)) >= 0.1 * s.arm.reach


def test_random_obstacles_clear_the_start_arm_by_the_sensor_range():
    s = make_scenario("random_obstacles")
    counts = []
    for seed in range(30):
        e = s.sample(np.random.default_rng(seed))
        counts.append(len(e.obstacles))
        rot, origins, _ = forward_kinematics(e.joint_angles, s.arm.lengths)
        tips = origins + rot[:, :, 2] * s.arm.lengths[:, None]
        gaps = link_obstacle_geometry(origins, tips, obstacle_arrays(e.obstacles))[0]
        assert np.all(gaps > SIMULATION_MODULE.sensor_range)
    assert 1 <= min(counts) and max(counts) <= 4 and len(set(counts)) > 1


def test_overrides_apply():
    sphere = Sphere(center=(0.2, 0.2, 0.2), radius=0.05)
    s = make_scenario(
        "random_reach", num_modules=9, goal=[0.1, 0.2, 0.3], obstacles=[sphere], failures=[(8, 1.5)], max_cycles=50
    )
    e = s.sample(np.random.default_rng(0))
    assert s.arm.num_modules == 9 and e.joint_angles.shape == (9, 2)
    np.testing.assert_allclose(e.goal, [0.1, 0.2, 0.3])
    assert e.obstacles == (sphere,) and e.failures == ((8, 1.5),) and s.max_cycles == 50


def test_link_failure_follows_the_end_effector_module_when_the_arm_grows():
    assert make_scenario("paper_link_failure", num_modules=8).failures == ((7, 2.0),)


def test_paper_reach_start_pose_works_for_any_module_count():
    s = make_scenario("paper_reach", num_modules=3)
    np.testing.assert_allclose(_ee(s.arm, s.sample(np.random.default_rng(0)).joint_angles), [-0.3, 0, 0], atol=1e-12)


@pytest.mark.parametrize("name", ["paper_two_bars", "paper_two_bars_clear"])
def test_two_bars_start_unreachable_for_a_short_arm_is_rejected_at_construction_saying_why(name):
    with pytest.raises(
        ValueError, match=r"end effector at \[0.45, 0.0, 0.386\] m .*0.593 m from the base.*reaches 0.300 m"
    ):
        make_scenario(name, num_modules=3)


@pytest.mark.parametrize("name", ["paper_two_bars", "paper_two_bars_clear"])
@pytest.mark.parametrize("num_modules", [6, 7, 9, 12, 24, 40])
def test_two_bars_start_is_valid_for_every_arm_that_reaches_it(name, num_modules):
    s = make_scenario(name, num_modules=num_modules)
    e = s.sample(np.random.default_rng(0))
    assert np.all(np.abs(e.joint_angles) <= np.pi)
    np.testing.assert_allclose(_ee(s.arm, e.joint_angles), [0.45, 0, 0.386], atol=1e-9)


def test_two_bars_clear_keeps_the_original_uniformly_bent_start_pose():
    e = make_scenario("paper_two_bars_clear").sample(np.random.default_rng(0))
    assert e.joint_angles[0, 1] == pytest.approx(0.6357575, abs=1e-7)
    assert np.all(e.joint_angles[1:, 1] == e.joint_angles[1, 1]) and np.all(e.joint_angles[:, 0] == 0)


def test_stopping_distance_is_one_late_step_at_full_speed_then_full_braking_on_the_longest_lever():
    from mdc_env.scenarios import stopping_distances

    arm = make_scenario("blocking_bars").arm
    speed, accel = np.radians(40.0), np.radians(200.0)
    stop_angle = speed * 0.05 + speed**2 / (2 * accel)
    np.testing.assert_allclose(stopping_distances(arm, 0.05), stop_angle * 0.1 * np.arange(1, 7))
    assert stopping_distances(arm, 0.05)[-1] == pytest.approx(0.0628, abs=1e-4)


def test_blocking_bars_keep_every_start_link_clear_by_its_stopping_distance():
    from mdc_env.scenarios import blocking_bar_margins

    s = make_scenario("blocking_bars")
    margins = blocking_bar_margins(s.arm)
    assert margins[-1] > SIMULATION_MODULE.sensor_range  # the stopping distance binds on the outer links
    for seed in range(40):
        e = s.sample(np.random.default_rng(seed))
        rot, origins, _ = forward_kinematics(e.joint_angles, s.arm.lengths)
        tips = origins + rot[:, :, 2] * s.arm.lengths[:, None]
        gaps = link_obstacle_geometry(origins, tips, obstacle_arrays(e.obstacles))[0]
        assert np.all(gaps > margins[:, None])


def test_episode_length_is_set_in_seconds_so_every_control_rate_runs_the_same_task():
    s = make_scenario("blocking_bars")
    assert s.max_time_s == 30.0 and s.control_dt == 0.05
    assert s.episode_cycles() == 600 and s.episode_cycles(0.1) == 300 and s.episode_cycles(0.02) == 1500
    assert make_scenario("random_reach").episode_cycles() == 200
    assert make_scenario("random_reach", max_time_s=5.0).episode_cycles(0.05) == 100
    assert make_scenario("random_reach", max_cycles=7).episode_cycles(0.05) == 7
    with pytest.raises(ValueError, match="max_cycles.*max_time_s"):
        make_scenario("random_reach", max_cycles=7, max_time_s=5.0)
    with pytest.raises(ValueError, match="max_time_s"):
        make_scenario("random_reach", max_time_s=0.0)


def _episode_bytes(episode) -> tuple:
    obstacles = [(type(o).__name__, o.start, o.end, o.radius) for o in episode.obstacles]
    return episode.joint_angles.tobytes(), episode.goal.tobytes(), obstacles, episode.failures


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("overrides", [{}, {"num_modules": 9}, {"goal": (0.1, 0.2, 0.3)}], ids=["default", "9", "goal"])
def test_sample_many_draws_bitwise_the_episodes_sample_draws_one_by_one(name, overrides):
    scenario = make_scenario(name, **overrides)
    together = [np.random.default_rng(seed) for seed in range(40)]
    alone = [np.random.default_rng(seed) for seed in range(40)]
    for _ in range(3):  # the generators are left where one-by-one sampling leaves them
        many = scenario.sample_many(together)
        single = [scenario.sample(rng) for rng in alone]
        assert [_episode_bytes(e) for e in many] == [_episode_bytes(e) for e in single]
    assert scenario.sample_many([]) == []


def test_a_scenario_needs_a_sampler():
    from mdc_env.scenarios import Scenario

    with pytest.raises(ValueError, match="sampler"):
        Scenario("nothing", "no sampler", make_scenario("paper_reach").arm)
    custom = Scenario("fixed", "one sampler", make_scenario("paper_reach").arm, lambda rng, arm: _fixed(rng, arm))
    episodes = custom.sample_many([np.random.default_rng(0), np.random.default_rng(1)])
    assert [e.goal.tolist() for e in episodes] == [[0.1, 0.0, 0.5]] * 2


def _fixed(rng, arm):
    return np.zeros((arm.num_modules, 2)), np.array([0.1, 0.0, 0.5]), ()


def test_env_runs_obstacle_scenarios_at_their_control_period_and_episode_time():
    import mdc_env

    env = mdc_env.parallel_env(scenario="blocking_bars", backend="kinematic")
    assert env.control_dt == 0.05 and env.max_cycles == 600
    slower = mdc_env.parallel_env(scenario="blocking_bars", backend="kinematic", control_dt=0.1)
    assert slower.max_cycles == 300
    assert mdc_env.parallel_env(scenario="paper_reach", backend="kinematic").control_dt == 0.1
    env.close()
    slower.close()

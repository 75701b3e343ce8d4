"""paper_two_bars' searched start pose, the old pose kept as paper_two_bars_clear, and the sensor figure."""

import numpy as np
import pytest

from mdc_baselines.evaluate import make_env, run_episode, write_figures
from mdc_baselines.mdc import MDCController
from mdc_baselines.paper_two_bars_search import search, sense_episode, solve_start_pose
from mdc_baselines.plotting import Trajectory, plot_angles
from mdc_env import SIMULATION_MODULE, make_scenario
from mdc_env.kinematics import forward_kinematics
from mdc_env.scenarios import (
    OBSTACLE_CONTROL_DT,
    PAPER_TWO_BARS,
    PAPER_TWO_BARS_SEARCHED_POSE,
    PAPER_TWO_BARS_START,
    uniform_bend_pose,
)

UPPER, LOWER = 0, 1  # PAPER_TWO_BARS: (x=-200, z=300) mm, then (x=0, z=150) mm


def _start(name="paper_two_bars", **overrides):
    scenario = make_scenario(name, **overrides)
    return scenario, scenario.sample(np.random.default_rng(0)).joint_angles


def _end_effector(arm, angles):
    return forward_kinematics(angles, arm.lengths, arm.base_rotation, np.array(arm.base_position))[2]


def test_searched_start_puts_the_end_effector_at_the_paper_start_within_joint_range():
    scenario, angles = _start()
    np.testing.assert_array_equal(angles, PAPER_TWO_BARS_SEARCHED_POSE)
    np.testing.assert_allclose(_end_effector(scenario.arm, angles), PAPER_TWO_BARS_START, rtol=0, atol=1e-9)
    assert np.all(np.abs(angles) <= np.pi)


def test_searched_start_is_outside_both_bars_shells():
    sensing = sense_episode(PAPER_TWO_BARS_SEARCHED_POSE)
    assert sensing.axis_distance[0].min() > SIMULATION_MODULE.sensor_range
    assert not sensing.fired[0].any()


def test_avoidance_off_path_senses_the_lower_bar_with_module_1_and_2_only_and_reaches_the_goal_untouched():
    # Links 2 and 3 of the paper's discussion of fig. 6; the upper bar is not reached (no start found does).
    sensing = sense_episode(PAPER_TWO_BARS_SEARCHED_POSE, backend="kinematic")
    assert sensing.sensed_by() == (frozenset(), frozenset({1, 2}))
    assert sensing.contact_step is None and sensing.time_to_goal == pytest.approx(0.85)
    assert sensing.match_margin() > 0.003  # m: module_2 is 3.8 mm inside the shell, the others clear


def test_paper_two_bars_runs_at_the_obstacle_control_period_and_clear_keeps_the_old_pose_at_0_1_s():
    scenario, angles = _start()
    clear, old = _start("paper_two_bars_clear")
    assert scenario.control_dt == OBSTACLE_CONTROL_DT == 0.05 and clear.control_dt == 0.1
    np.testing.assert_array_equal(old, uniform_bend_pose(clear.arm, PAPER_TWO_BARS_START))
    assert old[0, 1] == pytest.approx(0.6357575, abs=1e-7) and np.all(old[:, 0] == 0)
    assert not np.array_equal(old, angles)
    assert clear.sample(np.random.default_rng(0)).obstacles == PAPER_TWO_BARS


@pytest.mark.parametrize(
    "overrides", [{"num_modules": 7}, {"num_modules": 12}, {"module": SIMULATION_MODULE.with_changes(length=0.11)}]
)
def test_other_arms_start_uniformly_bent_at_the_paper_start(overrides):
    scenario, angles = _start(**overrides)
    np.testing.assert_array_equal(angles, uniform_bend_pose(scenario.arm, PAPER_TWO_BARS_START))
    np.testing.assert_allclose(_end_effector(scenario.arm, angles), PAPER_TWO_BARS_START, rtol=0, atol=1e-9)


def test_a_sensor_range_override_keeps_the_searched_pose():
    _, angles = _start(module=SIMULATION_MODULE.with_changes(sensor_range=0.08))
    np.testing.assert_array_equal(angles, PAPER_TWO_BARS_SEARCHED_POSE)


def test_damped_least_squares_reaches_the_start_from_a_random_pose():
    arm = make_scenario("paper_two_bars").arm
    rng = np.random.default_rng(3)
    pose = solve_start_pose(arm, rng.uniform(-np.pi, np.pi, (6, 2)), PAPER_TWO_BARS_START)
    assert pose is not None and np.all(np.abs(pose) <= np.pi)
    np.testing.assert_allclose(_end_effector(arm, pose), PAPER_TWO_BARS_START, rtol=0, atol=1e-12)


def test_search_is_seeded():
    first = [(c.angles.tobytes(), c.sensing.sensed_by()) for c in search(5, draws=3, refinements=2)]
    again = [(c.angles.tobytes(), c.sensing.sensed_by()) for c in search(5, draws=3, refinements=2)]
    assert first == again and len(first) >= 3


def test_recorded_trajectory_holds_the_sensors_and_the_proximity_figure_is_written(tmp_path):
    env = make_env("paper_two_bars", {"backend": "kinematic", "max_time_s": 2.0})
    try:
        result = run_episode(env, MDCController(avoidance="off"), 0, record=True)
    finally:
        env.close()
    traj = result.trajectory
    assert traj.proximity.shape == (result.steps + 1, 6) and traj.obstacle_distance.shape == (result.steps + 1, 6, 2)
    within = (traj.obstacle_distance <= SIMULATION_MODULE.sensor_range).any(axis=2)
    np.testing.assert_array_equal(traj.proximity, within)  # the env's sensors are the geometry's shells
    assert traj.proximity.any()
    paths = write_figures(traj, tmp_path, "run")
    assert tmp_path / "run_proximity.png" in paths and (tmp_path / "run_proximity.png").stat().st_size > 20_000


def test_a_trajectory_without_sensor_data_still_plots(tmp_path):
    arm = make_scenario("paper_two_bars").arm
    angles = np.repeat(PAPER_TWO_BARS_SEARCHED_POSE[None], 3, axis=0)
    traj = Trajectory(np.arange(3) * 0.05, angles, np.zeros((3, 3)), np.zeros(3), arm, PAPER_TWO_BARS)
    assert traj.proximity is None and traj.obstacle_distance is None
    assert plot_angles(traj, tmp_path / "a.png").exists()
    assert tmp_path / "run_proximity.png" not in write_figures(traj, tmp_path, "run")

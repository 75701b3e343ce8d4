"""The kinematic backend and the batched core: same geometry, exact tracking, no penetration, PyBullet agreement."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mdc_env
from mdc_env import core
from mdc_env.actuators import limit_velocity
from mdc_env.kinematics import forward_kinematics
from mdc_env.obstacles import Bar, Sphere, link_obstacle_geometry, obstacle_arrays
from mdc_env.sim.kinematic import CONTACT_MARGIN, KinematicBatch

PAPER_SCENARIOS = ("paper_reach", "paper_long_third_link", "paper_link_failure", "paper_two_bars")
#: Documented agreement of the end-effector paths of the two backends under MDC (m); measured at most
#: 2.4e-15 (``python -m benchmarks.kinematic_vs_pybullet``).
PATH_TOLERANCE = 1e-6


def _arm(scenario: str = "paper_reach"):
    return mdc_env.make_scenario(scenario).arm


@pytest.mark.parametrize("batch", [5, core._SEQUENTIAL_PRODUCT_MIN_BATCH + 3], ids=["doubling", "sequential"])
def test_batched_frames_equal_forward_kinematics(batch):
    arm = _arm("paper_long_third_link")
    rng = np.random.default_rng(0)
    angles = rng.uniform(-math.pi, math.pi, (batch, arm.num_modules, 2))
    constants = core.ArmConstants.from_arm(arm)
    rotations, origins, ee = core.frames(angles, constants)
    ref = forward_kinematics(angles, arm.lengths, arm.base_rotation, np.array(arm.base_position))
    for got, want in zip((rotations, origins, ee), ref, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_batched_link_gaps_equal_the_reference_segment_distance():
    arm = _arm()
    rng = np.random.default_rng(1)
    constants = core.ArmConstants.from_arm(arm)
    obstacles = [
        Bar(start=(0.1, -0.3, 0.2), end=(0.1, 0.3, 0.2), radius=0.02),
        Sphere(center=(0.0, 0.05, 0.3), radius=0.04),
        Bar(start=(-0.2, 0.0, 0.0), end=(-0.2, 0.0, 0.6), radius=0.01),  # parallel to a straight arm
    ]
    angles = rng.uniform(-1.0, 1.0, (8, arm.num_modules, 2))
    angles[0] = 0.0  # straight up: every link parallel to the third obstacle
    rotations, origins, _ = core.frames(angles, constants)
    batch = core.BatchObstacles.from_lists([obstacles] * 8)
    distance, axis_point, _ = core.link_gaps(rotations, origins, constants, batch)
    tips = origins + rotations[..., :, 2] * arm.lengths[:, None]
    ref_distance, ref_axis_point, _ = link_obstacle_geometry(origins, tips, obstacle_arrays(obstacles))
    np.testing.assert_allclose(distance, ref_distance, atol=1e-12)
    # Closest points are unique except for parallel pairs; compare where the reference is unique.
    np.testing.assert_allclose(axis_point[1:], ref_axis_point[1:], atol=1e-9)


def test_sensed_obstacle_points_equal_the_reference_surface_points_in_module_frames():
    arm = _arm()
    constants = core.ArmConstants.from_arm(arm)
    rng = np.random.default_rng(2)
    obstacles = [Bar(start=(0.05, -0.3, 0.2), end=(0.05, 0.3, 0.25), radius=0.015), Sphere((0.0, 0.06, 0.4), 0.03)]
    angles = rng.uniform(-0.3, 0.3, (16, arm.num_modules, 2))
    batch = core.BatchObstacles.from_lists([obstacles] * 16)
    zeros = np.zeros((16, arm.num_modules))
    r = core.read(angles, angles, zeros, np.zeros((16, 3)), constants, batch)
    assert 0 < r.proximity.sum() < r.proximity.size  # some links sense, some do not
    tips = r.origins + r.rotations[..., :, 2] * arm.lengths[:, None]
    distance, _, surface = link_obstacle_geometry(r.origins, tips, obstacle_arrays(obstacles))
    nearest = distance.argmin(axis=2)
    for k, i in np.argwhere(r.proximity):
        point = surface[k, i, nearest[k, i]]
        expected = r.rotations[k, i].T @ (point - r.origins[k, i])
        np.testing.assert_allclose(r.obstacle_point[k, i], expected, atol=1e-9)
    np.testing.assert_array_equal(r.obstacle_point[~r.proximity], 0.0)


def test_padding_obstacles_are_never_sensed_nor_counted():
    arm = _arm()
    constants = core.ArmConstants.from_arm(arm)
    bar = Bar(start=(0.02, -0.1, 0.15), end=(0.02, 0.1, 0.15), radius=0.01)
    batch = core.BatchObstacles.from_lists([[bar], []])
    angles = np.zeros((2, arm.num_modules, 2))
    r = core.read(angles, angles, np.zeros((2, arm.num_modules)), np.zeros((2, 3)), constants, batch)
    assert r.proximity[0].any() and not r.proximity[1].any()
    assert math.isfinite(r.clearance[0]) and r.clearance[1] == math.inf
    np.testing.assert_array_equal(r.obstacle_distance[1], constants.sensor_range)


def test_kinematic_joints_follow_the_limited_command_exactly(make_env):
    env = make_env(scenario="random_reach", backend="kinematic", max_cycles=50)
    env.reset(seed=3)
    arm = env.arm
    limits = arm.column("joint_limit")[:, None]
    vmax = arm.column("max_velocity")[:, None]
    amax = arm.column("max_acceleration")[:, None]
    rng = np.random.default_rng(0)
    q = env._sim.joint_state()[0]
    qd = np.zeros_like(q)
    while env.agents:
        command = rng.uniform(-1, 1, (arm.num_modules, 2))
        expected_v = limit_velocity(command * vmax, q, qd, limits, vmax, amax, env.control_dt)
        env.step({a: command[i] for i, a in enumerate(env.possible_agents)})
        q_new, qd_new = env._sim.joint_state()
        np.testing.assert_allclose(qd_new, expected_v, atol=1e-12)
        np.testing.assert_allclose(q_new, q + expected_v * env.control_dt, atol=1e-12)
        q, qd = q_new, qd_new


def _push_into_bar(backend: str, steps: int = 30):
    """Swing the straight arm about its base θy joint into a bar at full speed."""
    bar = Bar(start=(0.16, -0.2, 0.25), end=(0.16, 0.2, 0.25), radius=0.02)
    env = mdc_env.parallel_env(
        scenario="paper_reach", backend=backend, obstacles=[bar], max_cycles=steps, terminate_on_success=False
    )
    env.reset(seed=0, options={"joint_angles": np.zeros((6, 2))})
    push = {a: np.zeros(2) for a in env.possible_agents}
    push["module_0"] = np.array([0.0, 1.0])
    clearances, contacts, ee = [], [], []
    while env.agents:
        _, rewards, _, _, infos = env.step(push)
        clearances.append(infos["module_0"]["min_clearance"])
        contacts.append(infos["module_0"]["collisions"])
        ee.append(infos["module_0"]["end_effector"])
        assert rewards["module_0"] <= infos["module_0"]["reward_terms"]["progress"] + 1e-12
    env.close()
    return np.array(clearances), np.array(contacts), np.array(ee)


def test_kinematic_links_stop_at_obstacles_instead_of_passing_through():
    clearance, contacts, _ = _push_into_bar("kinematic")
    assert clearance.min() >= 0.0  # never inside
    assert contacts.sum() > 0 and contacts[-1] > 0  # pressed against the bar, reported as contact
    assert clearance[-1] <= CONTACT_MARGIN


def test_kinematic_and_pybullet_agree_up_to_the_first_contact_of_a_push_into_a_bar():
    kin_clearance, kin_contacts, kin_ee = _push_into_bar("kinematic")
    pb_clearance, pb_contacts, pb_ee = _push_into_bar("pybullet")
    first = int(np.argmax(kin_contacts > 0))
    assert first > 0 and first == int(np.argmax(pb_contacts > 0))  # both touch at the same step
    np.testing.assert_allclose(kin_ee[:first], pb_ee[:first], atol=1e-9)
    # At the contact step the kinematic arm stops at the surface where PyBullet's does.
    assert np.linalg.norm(kin_ee[first] - pb_ee[first]) < 2e-3
    assert pb_clearance.min() > -1e-3  # PyBullet's own penetration stays under 1 mm at the default settings
    # Afterwards they differ by design: PyBullet's torque-limited base motor back-drives the other
    # joints (within their limits) and wraps the arm round the bar; the kinematic arm stays stopped.


@pytest.mark.parametrize(("gap", "touching"), [(0.0005, 1), (0.0009, 1), (0.0015, 0), (0.005, 0)])
def test_kinematic_contact_margin_matches_pybullet(gap, touching):
    radius = 0.05
    sphere = Sphere(center=(0.015 + radius + gap, 0.0, 0.35), radius=radius)
    counts = []
    for backend in ("kinematic", "pybullet"):
        env = mdc_env.parallel_env(scenario="paper_reach", backend=backend, obstacles=[sphere])
        env.reset(seed=0, options={"joint_angles": np.zeros((6, 2))})
        _, _, _, _, infos = env.step({a: np.zeros(2) for a in env.possible_agents})
        counts.append(infos["module_3"]["collisions"])
        env.close()
    assert counts == [touching, touching]


def test_failed_module_holds_still_on_the_kinematic_backend(make_env):
    env = make_env(scenario="paper_link_failure", backend="kinematic", failures=[(5, 0.3)])
    env.reset(seed=0)
    before = None
    for step in range(10):
        env.step({a: np.ones(2) for a in env.agents})
        angles = env._sim.joint_state()[0][5]
        if step >= 3:  # failed from t = 0.3 s
            if before is not None:
                np.testing.assert_array_equal(angles, before)
            before = angles.copy()


@pytest.mark.filterwarnings("ignore:.*reset options.*are ignored")
def test_kinematic_env_passes_the_pettingzoo_parallel_api_test():
    parallel_api_test(mdc_env.parallel_env(scenario="random_obstacles", backend="kinematic", max_cycles=30), 60)


def test_kinematic_env_renders_an_rgb_array(make_env):
    env = make_env(scenario="paper_two_bars", backend="kinematic", render_mode="rgb_array", render_size=(160, 120))
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    assert frame.min() < 200  # something was drawn on the white background


def test_kinematic_batch_rejects_obstacles_of_the_wrong_batch_size():
    batch = KinematicBatch(_arm(), 3)
    with pytest.raises(ValueError, match="3 rows"):
        batch.set_obstacles(core.BatchObstacles.from_lists([[]] * 2))


def _mdc_path(scenario: str, backend: str) -> np.ndarray:
    try:
        from baselines.mdc import MDCController

        policy = MDCController().act
    except ImportError:  # the baseline is optional for this test: a fixed proportional law on ^iP_a/^iP_d
        policy = _proportional_law
    env = mdc_env.parallel_env(scenario=scenario, backend=backend)
    obs, infos = env.reset(seed=0)
    path = [infos["module_0"]["end_effector"]]
    while env.agents:
        obs, _, _, _, infos = env.step(policy(obs))
        path.append(infos["module_0"]["end_effector"])
    env.close()
    return np.array(path)


def _proportional_law(observations):
    actions = {}
    for agent, o in observations.items():
        a, d = o[core.OBS["ee_position"]], o[core.OBS["goal_position"]]
        ex = math.atan2(d[1], d[2]) - math.atan2(a[1], a[2])
        ey = math.atan2(d[0], d[2]) - math.atan2(a[0], a[2])
        ex, ey = (math.remainder(e, 2 * math.pi) for e in (ex, ey))
        actions[agent] = np.clip([-2.0 * ex, 2.0 * ey], -1.0, 1.0)
    return actions


@pytest.mark.parametrize("scenario", PAPER_SCENARIOS)
def test_end_effector_paths_of_pybullet_and_kinematic_agree_on_the_paper_scenarios(scenario):
    pybullet_path = _mdc_path(scenario, "pybullet")
    kinematic_path = _mdc_path(scenario, "kinematic")
    assert pybullet_path.shape == kinematic_path.shape  # same episode length: same success step
    assert np.linalg.norm(pybullet_path - kinematic_path, axis=1).max() <= PATH_TOLERANCE

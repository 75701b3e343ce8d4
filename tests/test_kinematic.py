"""The kinematic backend and the batched core: same geometry, exact tracking, no penetration, sliding contacts,
PyBullet agreement."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mdc_env
from mdc_env import core, kernels
from mdc_env.actuators import limit_velocity
from mdc_env.infos import point, reward_terms
from mdc_env.kinematics import forward_kinematics
from mdc_env.obstacles import Bar, Sphere, link_obstacle_geometry, obstacle_arrays
from mdc_env.sim import kinematic
from mdc_env.sim.kinematic import CONTACT_MARGIN, KinematicBatch

PAPER_SCENARIOS = ("paper_reach", "paper_long_third_link", "paper_link_failure", "paper_two_bars")
#: Documented agreement of the end-effector paths of the two backends under MDC (m); measured at most
#: 2.4e-15 (``python -m benchmarks.kinematic_vs_pybullet``).
PATH_TOLERANCE = 1e-6


def _arm(scenario: str = "paper_reach"):
    return mdc_env.make_scenario(scenario).arm


@pytest.mark.parametrize("batch", [5, 35], ids=["few arms", "many arms"])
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
        ee.append(point(infos["module_0"], "end_effector"))
        assert rewards["module_0"] <= reward_terms(infos["module_0"])["progress"] + 1e-12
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
    # Pressed on, both hold the arm at the bar (the kinematic one HOLD_GAP off it, PyBullet a hair inside).
    assert np.linalg.norm(kin_ee[first:] - pb_ee[first:], axis=1).max() < 2e-3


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
        from mdc_baselines.mdc import MDCController

        policy = MDCController().act
    except ImportError:  # the baseline is optional for this test: a fixed proportional law on ^iP_a/^iP_d
        policy = _proportional_law
    env = mdc_env.parallel_env(scenario=scenario, backend=backend)
    obs, infos = env.reset(seed=0)
    path = [point(infos["module_0"], "end_effector")]
    while env.agents:
        obs, _, _, _, infos = env.step(policy(obs))
        path.append(point(infos["module_0"], "end_effector"))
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


# -- contacts: sliding, no tunnelling, the path actually taken ----------------------------------------------
#: Bar across the straight paper arm's way when its base θy joint turns it towards +x (links 2 and 3 meet it).
_BAR_AHEAD = Bar(start=(0.16, -0.3, 0.25), end=(0.16, 0.3, 0.25), radius=0.01)


def _batch(obstacles: list, angles: np.ndarray, control_dt: float = 0.1, arm=None):
    """A kinematic batch of ``arm`` (the paper's), one row per obstacle list, at ``angles`` ``(B, N, 2)``, recording paths."""
    batch = KinematicBatch(_arm() if arm is None else arm, len(obstacles), control_dt)
    batch.set_obstacles(core.BatchObstacles.from_lists(obstacles))
    batch.set_state(angles, np.zeros_like(angles))
    batch.record_paths = True
    return batch


def _deepest_along_paths(batch: KinematicBatch, samples: int = 24) -> float:
    """Deepest penetration (m, ≥ 0) of any link along the joint-space paths the last step took, finely sampled."""
    deepest = 0.0
    t = np.linspace(0.0, 1.0, samples + 1)[1:, None, None]
    for row in range(batch.batch_size):
        path = batch.step_path(row)
        poses = np.concatenate([path[k] + t * (path[k + 1] - path[k]) for k in range(len(path) - 1)])
        obstacles = batch.obstacles.take(np.zeros(len(poses), dtype=int) + row)
        gaps = core.geometry(poses, batch.constants, obstacles).axis_distance - batch.constants.radii[:, None]
        deepest = max(deepest, float(-gaps.min()))
    return deepest


def _random_pushes(seed: int, arms: int, modules: int = 6, control_dt: float = 0.1, module=mdc_env.SIMULATION_MODULE):
    """Arms at random poses, each with a thin bar and a sphere just ahead of a random link, and full-speed commands."""
    rng = np.random.default_rng(seed)
    arm = mdc_env.uniform_arm(modules, module)
    constants = core.ArmConstants.from_arm(arm)
    angles = rng.uniform(-0.6, 0.6, (arms, arm.num_modules, 2))
    _, origins, ee = core.frames(angles, constants)
    tips = np.concatenate([origins[:, 1:], ee[:, None]], axis=1)
    obstacles = []
    for k in range(arms):
        middle = 0.5 * (origins[k] + tips[k])
        placed = []
        for link, obstacle_radius in zip(rng.integers(0, arm.num_modules, 2), (0.01, 0.03), strict=True):
            # Off the link by its radius, the obstacle's and 5-40 mm, sideways.
            side = rng.normal(size=3)
            axis = tips[k, link] - origins[k, link]
            side -= side.dot(axis) / axis.dot(axis) * axis
            side /= np.linalg.norm(side)
            centre = middle[link] + side * (constants.radii[link] + obstacle_radius + rng.uniform(0.005, 0.04))
            if obstacle_radius == 0.01:
                along = np.cross(side, axis / np.linalg.norm(axis))
                placed.append(Bar(start=tuple(centre - 0.3 * along), end=tuple(centre + 0.3 * along), radius=0.01))
            else:
                placed.append(Sphere(center=tuple(centre), radius=obstacle_radius))
        obstacles.append(placed)
    batch = _batch(obstacles, angles, control_dt, arm)
    keep = (batch.surface_gaps() > 0.0).all(axis=(1, 2))  # a rare draw starts inside: those rows are dropped
    batch = _batch([o for o, ok in zip(obstacles, keep, strict=True) if ok], angles[keep], control_dt, arm)
    signs = rng.choice([-1.0, 1.0], (batch.batch_size, arm.num_modules, 2))
    return batch, signs * constants.max_velocity, rng


@pytest.mark.parametrize(
    ("modules", "control_dt", "module"),
    [
        (6, 0.05, mdc_env.SIMULATION_MODULE),
        (6, 0.1, mdc_env.SIMULATION_MODULE),
        (12, 0.3, mdc_env.SIMULATION_MODULE),
        (4, 0.1, mdc_env.HARDWARE_MODULE),
    ],
    ids=["6-modules-0.05s", "6-modules-0.1s", "12-modules-0.3s", "hardware-0.1s"],
)
def test_no_link_ends_a_step_or_passes_mid_step_more_than_1mm_inside_an_obstacle(modules, control_dt, module):
    batch, signs, rng = _random_pushes(seed=modules, arms=48, modules=modules, control_dt=control_dt, module=module)
    c = batch.constants
    for _ in range(8):
        if rng.random() < 0.3:  # now and then a module turns round
            signs = signs * rng.choice([-1.0, 1.0], signs.shape[:2])[..., None]
        before = batch.angles.copy()
        # Full speed as the actuators allow it (their braking keeps the commanded way within range).
        v = limit_velocity(
            signs, before, batch.velocities, c.joint_limit, c.max_velocity, c.max_acceleration, control_dt
        )
        batch.step(v)
        assert batch.surface_gaps().min() >= -1e-3
        assert _deepest_along_paths(batch) <= 1e-3
        # The reported velocities are the ones achieved, within the speed and range limits.
        np.testing.assert_allclose(batch.velocities, (batch.angles - before) / control_dt, atol=1e-12)
        assert (np.abs(batch.velocities) <= c.max_velocity + 1e-12).all()
        assert (np.abs(batch.angles) <= c.joint_limit + 1e-12).all()
    assert batch.contacts().sum() > 0  # the pushes did reach the obstacles


def test_a_link_pushed_into_a_bar_slides_along_it_instead_of_freezing():
    batch = _batch([[_BAR_AHEAD]], np.zeros((1, 6, 2)))
    vmax = batch.constants.max_velocity[0, 0]
    v = np.zeros((1, 6, 2))
    v[0, 0] = (0.5 * vmax, vmax)  # base θx: sideways, along the bar; base θy: into it
    ee_y, touching = [], []
    for _ in range(20):
        batch.step(v)
        ee_y.append(batch.pose.end_effector[0, 1])
        touching.append(batch.contacts()[0].sum() > 0)
    first = touching.index(True)
    assert first > 0 and all(touching[first:])
    assert 0.0 <= batch.surface_gaps().min() <= CONTACT_MARGIN
    # Pressed against the bar, the arm keeps moving along it at the sideways joint's commanded rate.
    np.testing.assert_array_equal(batch.velocities[0, 0, 0], v[0, 0, 0])
    assert np.abs(np.diff(ee_y[first:])).min() > 0.01  # m per step


def test_modules_beyond_a_touching_link_keep_their_commanded_velocity():
    bar = Bar(start=(0.045, -0.3, 0.15), end=(0.045, 0.3, 0.15), radius=0.01)  # just ahead of link 1
    batch = _batch([[bar]], np.zeros((1, 6, 2)))
    rng = np.random.default_rng(4)
    vmax = batch.constants.max_velocity[0, 0]
    v = np.zeros((1, 6, 2))
    v[0, 0, 1] = vmax  # the base turns link 1 into the bar
    constrained = 0
    for _ in range(6):
        v[0, 2:] = rng.uniform(-vmax, vmax, (4, 2))
        before = batch.angles.copy()
        batch.step(v)
        touching = np.flatnonzero(batch.contacts()[0])
        if touching.size:
            beyond = touching.max() + 1
            np.testing.assert_array_equal(batch.velocities[0, beyond:], v[0, beyond:])
            np.testing.assert_array_equal(batch.angles[0, beyond:], before[0, beyond:] + v[0, beyond:] * 0.1)
            constrained += batch.velocities[0, 0, 1] != v[0, 0, 1]
    assert constrained  # the base gave way to the contact


def test_a_thin_bar_hit_at_full_speed_within_one_step_is_not_passed_through():
    # At a 0.5 s control period the straight arm's top link sweeps 0.2 m in one step, the bar and its own
    # radius only 50 mm: both ends of the step are clear of the bar, the way between them is not.
    bar = Bar(start=(0.1, -0.3, 0.55), end=(0.1, 0.3, 0.55), radius=0.01)
    batch = _batch([[bar]], np.zeros((1, 6, 2)), control_dt=0.5)
    v = np.zeros((1, 6, 2))
    v[0, 0, 1] = batch.constants.max_velocity[0, 0]
    commanded = batch.angles + v * batch.control_dt
    end = core.geometry(commanded, batch.constants, batch.obstacles)
    assert (batch.surface_gaps(end) > CONTACT_MARGIN).all()  # the commanded end is past the bar, clear of it
    batch.step(v)
    assert batch.contacts()[0].sum() > 0
    assert 0.0 <= batch.surface_gaps().min() <= CONTACT_MARGIN
    assert batch.pose.end_effector[0, 0] < 0.1  # stopped on the near side of the bar
    assert _deepest_along_paths(batch) <= 1e-3


def test_a_step_that_passes_near_an_obstacle_without_touching_is_bitwise_the_commanded_one():
    # The base swings the straight arm past a sphere 3 mm from the top link's way.
    sphere = Sphere(center=(0.0, 0.0, 0.6 + 0.015 + 0.02 + 0.003), radius=0.02)
    batch = _batch([[sphere]], np.zeros((1, 6, 2)))
    v = np.zeros((1, 6, 2))
    v[0, 0, 1] = batch.constants.max_velocity[0, 0]
    batch.set_state(np.array([[[0.0, -0.035]] + [[0.0, 0.0]] * 5]), np.zeros((1, 6, 2)))
    start = batch.angles.copy()
    batch.step(v)
    np.testing.assert_array_equal(batch.angles, start + v * batch.control_dt)
    np.testing.assert_array_equal(batch.velocities, v)
    assert batch.contacts().sum() == 0
    assert len(batch.step_path(0)) > 2  # it was swept: the sphere was within reach


def test_locked_modules_never_move_even_where_a_contact_pushes():
    batch, v, _ = _random_pushes(seed=1, arms=32)
    locked = np.zeros(v.shape[:2], dtype=bool)
    locked[:, 0] = True  # the base module, which gives way first otherwise
    held = batch.angles[:, 0].copy()
    gave_way = 0
    for _ in range(6):
        before = batch.angles.copy()
        batch.step(v, locked)
        np.testing.assert_array_equal(batch.angles[:, 0], held)
        np.testing.assert_array_equal(batch.velocities[:, 0], 0.0)
        gave_way += int((batch.velocities[:, 1:] != np.where(locked[..., None], 0.0, v)[:, 1:]).any())
        assert batch.surface_gaps().min() >= -1e-3
        assert (batch.angles != before).any()
    assert gave_way


@pytest.mark.skipif(getattr(kernels.compiled, "contact_sweep", None) is None, reason="compiled kernels not built")
def test_the_compiled_contact_sweep_equals_the_reference():
    batch, v, rng = _random_pushes(seed=2, arms=24)
    locked = rng.random(v.shape[:2]) < 0.1
    v = np.where(locked[..., None], 0.0, v)
    compared = constrained = 0
    for _ in range(5):
        end = core.geometry(batch.angles + v * batch.control_dt, batch.constants, batch.obstacles)
        rows = batch._within_reach(v)
        compiled = batch._sweep(rows, v, locked, end)
        for j, k in enumerate(rows):
            reference = kinematic.sweep_arm(
                batch.angles[k], v[k], locked[k], batch, batch.obstacles.take([k]), batch.pose.take([k]), end.take([k])
            )
            np.testing.assert_allclose(compiled[0][j], reference.angles, rtol=0, atol=1e-12)
            np.testing.assert_allclose(compiled[1][j], reference.velocities, rtol=0, atol=1e-10)
            np.testing.assert_array_equal(compiled[2][j], reference.touched)
            assert compiled[3][j] == reference.constrained
            np.testing.assert_allclose(batch.step_path(k), reference.waypoints, rtol=0, atol=1e-12)
            compared += 1
            constrained += reference.constrained
        batch.step(v, locked)
    assert compared > 40 and constrained > 10


def test_kinematic_and_pybullet_slide_along_a_bar_alike():
    paths = {}
    for backend in ("kinematic", "pybullet"):
        env = mdc_env.parallel_env(
            scenario="paper_reach", backend=backend, obstacles=[_BAR_AHEAD], max_cycles=20, terminate_on_success=False
        )
        env.reset(seed=0, options={"joint_angles": np.zeros((6, 2))})
        push = {a: np.zeros(2) for a in env.possible_agents}
        push["module_0"] = np.array([0.5, 1.0])  # sideways along the bar, and into it
        ee, contacts = [], []
        while env.agents:
            _, _, _, _, infos = env.step(push)
            ee.append(point(infos["module_0"], "end_effector"))
            contacts.append(infos["module_0"]["collisions"])
        env.close()
        paths[backend] = np.array(ee), np.array(contacts)
    (kin_ee, kin_contacts), (pb_ee, pb_contacts) = paths["kinematic"], paths["pybullet"]
    first = int(np.argmax(kin_contacts > 0))
    assert first > 0 and (kin_contacts[first:] > 0).all() and (pb_contacts[first:] > 0).all()
    assert np.linalg.norm(kin_ee[-1] - kin_ee[first]) > 0.1  # slid along the bar, a long way
    assert np.linalg.norm(kin_ee - pb_ee, axis=1).max() < 2e-3


class _WithoutSweep:
    """The compiled kernels without ``contact_sweep``, as an older build has them."""

    def __init__(self, compiled):
        self._compiled = compiled

    def __getattr__(self, name):
        if name == "contact_sweep":
            raise AttributeError(name)
        return getattr(self._compiled, name)


@pytest.mark.skipif(getattr(kernels.compiled, "contact_sweep", None) is None, reason="compiled kernels not built")
def test_without_the_compiled_sweep_the_reference_steps_the_batch_alike(monkeypatch):
    steps = []
    for compiled in (kernels.compiled, _WithoutSweep(kernels.compiled)):
        monkeypatch.setattr(kernels, "compiled", compiled)
        batch, v, _ = _random_pushes(seed=3, arms=12)
        for _ in range(3):
            batch.step(v)
        steps.append((batch.angles.copy(), batch.velocities.copy(), batch.contacts()))
    (angles, velocities, contacts), (ref_angles, ref_velocities, ref_contacts) = steps
    np.testing.assert_allclose(angles, ref_angles, rtol=0, atol=1e-12)
    np.testing.assert_allclose(velocities, ref_velocities, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(contacts, ref_contacts)
    assert contacts.sum() > 0

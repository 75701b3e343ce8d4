"""Physics sanity: pressing into a bar, start poses inside obstacles, motors too weak for the arm."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from mdc_env import HARDWARE_MODULE, SIMULATION_MODULE, Bar, Sphere
from mdc_env.arm import uniform_arm
from mdc_env.env import OBS
from mdc_env.sim.pybullet import PyBulletSim

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import soak  # noqa: E402

#: Deepest link-into-bar penetration (m) accepted while pressing at full command; measured 0.010 mm for one
#: module, 0.11 mm for six and 0.6 mm for twelve (``python benchmarks/soak.py --press``, docs/reliability.md).
PRESS_PENETRATION_BOUND = 0.002
#: Joint speed over max_velocity allowed while pressing: the solver's rounding (measured 1 + 3e-7).
SPEED_SLACK = 1e-5


# Module 0's link touches the bar's surface when tilted by about 0.39 rad; crossing it needs well over 1 rad.
CONTACT_TILT = 0.39


@pytest.mark.parametrize("num_modules", [1, 2])
def test_short_arm_pressed_into_a_bar_at_full_command_stops_without_tunnelling_or_overspeed(num_modules):
    r = soak.press_into_bar(num_modules, all_joints=True)
    assert r["finite"] and r["contact_steps"] >= 90  # it keeps pressing for the whole episode
    assert r["penetration"] <= PRESS_PENETRATION_BOUND
    assert r["base_tilt"] <= CONTACT_TILT + 0.01  # stopped at the bar, not through it
    assert r["speed_ratio"] <= 1.0 + 1e-6


@pytest.mark.parametrize(
    ("num_modules", "all_joints"), [(6, False), (6, True), (12, True)], ids=["6_base_only", "6_every", "12_every"]
)
def test_long_arm_pressed_into_a_bar_keeps_every_joint_within_its_speed_limit(num_modules, all_joints):
    # Every joint pushing makes the motors fight through the bar; the actuators give way, never faster
    # than max_velocity (the PyBullet backend re-solves a substep that would break the limit).
    r = soak.press_into_bar(num_modules, all_joints=all_joints)
    assert r["finite"] and r["contact_steps"] >= 90
    assert r["penetration"] <= PRESS_PENETRATION_BOUND  # no tunnelling
    assert r["base_tilt"] <= CONTACT_TILT + 0.01
    assert r["speed_ratio"] <= 1.0 + SPEED_SLACK


def test_contact_never_drives_a_joint_past_its_range_limit_or_a_braked_module(make_env):
    # ±40° hardware modules swept into a bar at full command while modules 3–5 are failed (braked) from
    # t = 0: the bar pushes on every link, yet no joint leaves its range and the braked ones hold.
    modules = [SIMULATION_MODULE] + [HARDWARE_MODULE.with_changes(length=0.1, max_torque=200.0)] * 5
    bar = Bar(start=(0.06, -0.3, 0.08), end=(0.06, 0.3, 0.08), radius=0.01)
    env = make_env(
        scenario="paper_reach",
        modules=modules,
        obstacles=[bar],
        goal=[0.5, 0.0, 0.05],
        terminate_on_success=False,
        max_cycles=60,
    )
    obs, _ = env.reset(seed=0, options={"joint_angles": np.zeros((6, 2)), "failures": [(3, 0.0), (4, 0.0), (5, 0.0)]})
    start = np.array([obs[a][OBS["joint_angles"]] for a in env.possible_agents])
    limits = env.arm.column("joint_limit")[:, None]
    vmax = env.arm.column("max_velocity")[:, None]
    touched = 0
    for k in range(60):
        sign = 1.0 if k < 40 else -1.0  # press, then pull back past the start
        obs, _, _, _, infos = env.step({a: np.array([sign, sign]) for a in env.possible_agents})
        q = np.array([obs[a][OBS["joint_angles"]] for a in env.possible_agents])
        v = np.array([obs[a][OBS["joint_velocities"]] for a in env.possible_agents])
        touched += infos["module_0"]["collisions"] > 0
        assert np.all(np.abs(q) <= limits + 1e-5)
        assert np.all(np.abs(v) <= vmax * (1.0 + SPEED_SLACK))
        np.testing.assert_allclose(q[3:], start[3:], atol=1e-4)  # the brakes hold against the bar
    assert touched >= 10


def test_start_pose_inside_an_obstacle_is_rejected_at_reset(make_env):
    env = make_env(scenario="paper_reach", num_modules=2, obstacles=[Sphere(center=(0.0, 0.0, 0.15), radius=0.03)])
    with pytest.raises(ValueError, match=r"start pose rejected: module 1's link penetrates obstacle 0"):
        env.reset(seed=0, options={"joint_angles": np.zeros((2, 2))})
    # The same obstacle given at reset is rejected the same way; a clear pose is accepted.
    free = make_env(scenario="paper_reach", num_modules=2, obstacles=[])
    with pytest.raises(ValueError, match="start pose rejected"):
        free.reset(
            seed=0,
            options={"joint_angles": np.zeros((2, 2)), "obstacles": [Bar((0.0, -1, 0.05), (0.0, 1, 0.05), 0.01)]},
        )
    free.reset(seed=0, options={"joint_angles": np.zeros((2, 2)), "obstacles": [Bar((0.2, -1, 0.05), (0.2, 1, 0.05))]})


def test_start_pose_just_touching_an_obstacle_surface_is_rejected_only_when_it_penetrates(make_env):
    radius = SIMULATION_MODULE.radius
    for gap, rejected in ((-1e-4, True), (1e-4, False)):
        sphere = Sphere(center=(radius + 0.02 + gap, 0.0, 0.05), radius=0.02)
        env = make_env(scenario="paper_reach", num_modules=1, obstacles=[sphere])
        if rejected:
            with pytest.raises(ValueError, match="penetrates obstacle 0 by 0.1 mm"):
                env.reset(seed=0, options={"joint_angles": np.zeros((1, 2))})
        else:
            env.reset(seed=0, options={"joint_angles": np.zeros((1, 2))})


def _limit_excess(make_env, modules, steps: int = 60) -> tuple[float, float]:
    env = make_env(scenario="random_reach", modules=modules, max_cycles=steps, terminate_on_success=False)
    env.reset(seed=3)
    vmax = env.arm.column("max_velocity")[:, None]
    limit = env.arm.column("joint_limit")[:, None]
    worst_q = worst_v = -np.inf
    for k in range(steps):
        obs, *_ = env.step({a: np.array([1.0, -1.0]) * (-1) ** k for a in env.possible_agents})
        q = np.array([obs[a][OBS["joint_angles"]] for a in env.possible_agents])
        v = np.array([obs[a][OBS["joint_velocities"]] for a in env.possible_agents])
        worst_q = max(worst_q, float(np.max(np.abs(q) - limit)))
        worst_v = max(worst_v, float(np.max(np.abs(v) - vmax)))
    return worst_q, worst_v


def test_long_heavy_arm_needs_the_documented_torque_to_keep_its_limits(make_env):
    heavy = (SIMULATION_MODULE.with_changes(length=0.4, mass=1.05),) * 16
    # The default 200 N·m cannot switch a 6.4 m, 17 kg arm's velocity within one physics step: it overshoots,
    # as the env warns when it is made.
    with pytest.warns(UserWarning, match="max_torque 200 N·m is below the 527 N·m needed"):
        q_excess, v_excess = _limit_excess(make_env, heavy)
    assert v_excess > 0.05
    need = soak.required_torque(heavy)
    strong = tuple(m.with_changes(max_torque=float(soak.TORQUE_MARGIN * t)) for m, t in zip(heavy, need, strict=True))
    q_excess, v_excess = _limit_excess(make_env, strong)
    assert q_excess <= soak.ANGLE_TOLERANCE and v_excess <= soak.VELOCITY_TOLERANCE


def test_required_torque_grows_with_length_mass_and_module_count():
    base = soak.required_torque((SIMULATION_MODULE,) * 6)
    assert np.all(np.diff(base) < 0)  # the base joint carries the most
    assert soak.required_torque((SIMULATION_MODULE.with_changes(length=0.2),) * 6)[0] > base[0]
    assert soak.required_torque((SIMULATION_MODULE.with_changes(mass=1.0),) * 6)[0] > base[0]
    assert soak.required_torque((SIMULATION_MODULE,) * 7)[0] > base[0]
    assert base[0] < SIMULATION_MODULE.max_torque  # the paper's arm needs no more than the default


@pytest.mark.parametrize("num_modules", [6, 16])
def test_free_space_computed_torques_move_the_arm_exactly_as_the_velocity_motors(make_env, num_modules):
    # Far from obstacles the PyBullet backend drives the joints by inverse-dynamics torques (linear
    # cost in the joints); the velocity motors' LCP is the reference. Random commands, 40 steps.
    trajectories = []
    for computed in (True, False):
        env = make_env(scenario="random_reach", num_modules=num_modules, max_cycles=40, terminate_on_success=False)
        env._sim.computed_torque = computed
        env.reset(seed=5)
        rng = np.random.default_rng(0)
        rows = []
        for _ in range(40):
            env.step({a: rng.uniform(-1, 1, 2) for a in env.possible_agents})
            rows.append(np.concatenate(env._sim.joint_state()))
        trajectories.append(np.array(rows))
        assert env._sim._torque_mode is computed
    np.testing.assert_allclose(trajectories[0], trajectories[1], rtol=0, atol=1e-9)  # rad, rad/s


def test_near_obstacles_computed_torques_move_the_arm_as_the_velocity_motors_until_it_touches(make_env):
    # paper_two_bars keeps its arm within a step's reach of a bar: before any contact the computed
    # torques drive it, with the velocity motors' motion (the reference) to 1e-9 rad.
    trajectories = []
    for computed in (True, False):
        env = make_env(scenario="paper_two_bars", max_cycles=30, terminate_on_success=False)
        env._sim.computed_torque = computed
        env.reset(seed=0)
        t = np.arange(30)[:, None, None] * 0.1
        rates = 0.6 * np.sin(0.8 * t + np.arange(12).reshape(1, 6, 2))
        rows, near = [], 0
        for step in range(30):
            near += env._readings.clearance[0] < env._sim._reach_per_step
            _, _, _, _, infos = env.step({f"module_{i}": rates[step, i] for i in range(6)})
            assert infos["module_0"]["collisions"] == 0
            rows.append(np.concatenate(env._sim.joint_state()))
        assert near == 30 and env._sim._torque_mode is computed
        trajectories.append(np.array(rows))
    np.testing.assert_allclose(trajectories[0], trajectories[1], rtol=0, atol=1e-9)  # rad, rad/s


def test_backend_stepped_without_a_clearance_finds_the_nearby_bar_itself_and_keeps_the_speed_limit():
    # The env passes its clearance to the backend; used on its own, the backend queries PyBullet.
    arm = uniform_arm(6, SIMULATION_MODULE)
    sim = PyBulletSim()
    try:
        sim.build(arm, [Bar(start=(0.06, -0.3, 0.08), end=(0.06, 0.3, 0.08), radius=0.01)])
        sim.set_joint_state(np.zeros((6, 2)), np.zeros((6, 2)))
        vmax = SIMULATION_MODULE.max_velocity
        command = np.tile([0.0, vmax], (6, 1))  # every joint about y at full speed, into the bar
        touched = 0
        for _ in range(60):
            sim.step(command, np.zeros(6, dtype=bool))
            _, v = sim.joint_state()
            assert np.all(np.abs(v) <= vmax * (1.0 + SPEED_SLACK))
            touched += int(sim.contacts().sum() > 0)
        assert touched >= 20 and not sim._torque_mode  # near the bar: velocity motors, limits enforced
    finally:
        sim.close()

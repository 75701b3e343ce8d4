"""The env's reused-buffer workspace gives exactly what the core functions give, for as long as it says."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mdc_env import actuators, core, kernels
from mdc_env.arm import SIMULATION_MODULE, ArmSpec
from mdc_env.obstacles import Bar, Sphere
from mdc_env.workspace import Workspace

OBSTACLES = [
    Bar(start=(0.1, -0.3, 0.2), end=(0.1, 0.3, 0.2), radius=0.02),
    Sphere(center=(0.0, 0.05, 0.3), radius=0.04),
]
WEIGHTS = {"progress": 10.0, "success": 2.0, "collision": 1.5, "action": 0.01}
READING_FIELDS = (
    "angles",
    "velocities",
    "rotations",
    "origins",
    "end_effector",
    "distance",
    "proximity",
    "obstacle_point",
    "obstacle_distance",
    "clearance",
    "contacts",
    "saturated_joints",
)


def _setup(arms: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    constants = core.ArmConstants.from_arm(ArmSpec(modules=(SIMULATION_MODULE,) * 6))
    lists = [OBSTACLES[: (k + 2) % 3] for k in range(arms)]  # 2, 0, 1, 2, … obstacles
    obstacles = core.BatchObstacles.from_lists(lists, count=2)
    goal = rng.uniform(-0.4, 0.4, (arms, 3))
    workspace = Workspace(constants, obstacles, goal, WEIGHTS, 0.02, 0.1)
    return rng, constants, obstacles, goal, workspace


def _state(rng: np.random.Generator, arms: int):
    angles = rng.uniform(-1.2, 1.2, (arms, 6, 2))
    angles[0, :4] = 0.0  # straight up past the sphere: sensed
    angles[0, 5] = (math.pi, -math.pi)  # two joints at their range limit
    return angles, rng.normal(size=(arms, 6, 2)), rng.integers(0, 2, (arms, 6))


def _assert_readings_equal(a: core.Readings, b: core.Readings) -> None:
    for name in READING_FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.fixture(params=["compiled", "numpy"])
def kernel_mode(request, monkeypatch):
    if request.param == "numpy":
        monkeypatch.setattr(kernels, "compiled", None)
    elif kernels.compiled is None:
        pytest.skip("compiled kernels not built")
    return request.param


@pytest.mark.parametrize("arms", [1, 5])
def test_workspace_results_equal_the_core_functions_bitwise(arms, kernel_mode):
    rng, constants, obstacles, goal, workspace = _setup(arms)
    healthy = rng.random((arms, 6)) > 0.3
    previous = workspace.read(*_state(rng, arms))
    readings = workspace.read(*_state(rng, arms))
    reference = core.read(readings.angles, readings.velocities, readings.contacts, goal, constants, obstacles)
    _assert_readings_equal(readings, reference)
    assert readings.proximity.any() and readings.saturated_joints[0] == 2, "the poses must exercise the sensors"

    command = rng.uniform(-1.0, 1.0, (arms, 6, 2))
    expected_v = actuators.limit_velocity(
        command * constants.max_velocity,
        readings.angles,
        readings.velocities,
        constants.joint_limit,
        constants.max_velocity,
        constants.max_acceleration,
        0.1,
        healthy,
    )
    np.testing.assert_array_equal(workspace.limit_velocity(command, readings, healthy), expected_v)

    if arms == 1:  # the observation dict is one arm's (a batch of them is the core function's)
        matrix = core.observation_matrix(readings, goal, healthy, constants)[0]
        observations = workspace.observation_dict(readings, healthy, [f"module_{i}" for i in range(6)])
        np.testing.assert_array_equal(np.stack(list(observations.values())), matrix)
    got = workspace.reward(previous, readings, command)
    expected = core.reward_matrix(previous.distance, readings, command, WEIGHTS, 0.02)
    for a, b in zip(got, expected, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_reading_stays_valid_until_the_second_read_after_it():
    rng, constants, obstacles, goal, workspace = _setup(1)
    first = workspace.read(*_state(rng, 1))
    snapshot = {name: np.copy(getattr(first, name)) for name in READING_FIELDS}
    second = workspace.read(*_state(rng, 1))
    for name, value in snapshot.items():  # the step compares these two
        np.testing.assert_array_equal(getattr(first, name), value, err_msg=name)
    assert not np.array_equal(second.end_effector, first.end_effector)
    if kernels.compiled is not None:  # the buffers alternate: the third read reuses the first's
        third = workspace.read(*_state(rng, 1))
        assert third is first


def test_workspace_single_arm_shapes_are_the_envs():
    """The env passes one arm's command ``(N, 2)`` and gets velocities of that shape back."""
    rng, constants, obstacles, goal, workspace = _setup(1)
    readings = workspace.read(*_state(rng, 1))
    command = rng.uniform(-1.0, 1.0, (6, 2))
    healthy = np.ones(6, dtype=bool)
    velocities = workspace.limit_velocity(command, readings, healthy)
    assert velocities.shape == (6, 2)
    np.testing.assert_array_equal(velocities, workspace.limit_velocity(command[None], readings, healthy[None])[0])
    terms, reward, success = workspace.reward(readings, readings, command)
    assert terms.shape == (1, 4) and reward.shape == (1,) and success.shape == (1,)


def test_workspace_takes_views_and_other_dtypes_through_the_general_path():
    rng, constants, obstacles, goal, workspace = _setup(2)
    angles, velocities, contacts = _state(rng, 2)
    wide = np.zeros((2, 6, 4))
    wide[..., ::2] = angles  # a strided view, as a custom backend might hand over
    velocities, contacts = velocities.astype(np.float32), contacts.astype(np.int32)
    readings = workspace.read(wide[..., ::2], velocities, contacts)
    _assert_readings_equal(readings, core.read(angles, velocities, contacts, goal, constants, obstacles))
    command = rng.uniform(-1.0, 1.0, (2, 6, 2))
    expected = core.reward_matrix(readings.distance, readings, command, WEIGHTS, 0.02)
    for a, b in zip(workspace.reward(readings, readings, command), expected, strict=True):  # int32 contacts
        np.testing.assert_array_equal(a, b)


def test_observation_dict_holds_each_agents_own_row_of_the_observation_matrix(kernel_mode):
    rng, constants, obstacles, goal, workspace = _setup(1)
    readings = workspace.read(*_state(rng, 1))
    healthy = np.array([[True, False, True, True, True, True]])
    agents = [f"module_{i}" for i in range(6)]
    observations = workspace.observation_dict(readings, healthy, agents)
    matrix = core.observation_matrix(readings, goal, healthy, constants)[0]
    assert list(observations) == agents
    for i, agent in enumerate(agents):
        row = observations[agent]
        assert row.dtype == np.float32 and row.shape == (core.OBS_DIM,)
        np.testing.assert_array_equal(row, matrix[i])
    observations["module_0"][:] = 7.0  # each its own array: writing one leaves the others
    assert not np.any(observations["module_1"] == 7.0)


def test_observation_dict_rejects_a_batch_or_a_wrong_agent_count():
    if kernels.compiled is None:
        pytest.skip("compiled kernels not built")
    rng, constants, obstacles, goal, workspace = _setup(2)
    readings = workspace.read(*_state(rng, 2))
    inputs = (*kernels.observation_inputs(readings, goal, np.ones((2, 6), dtype=bool)), constants.observation_constants)
    with pytest.raises(ValueError, match="one arm"):
        kernels.compiled.observations(*inputs, [f"module_{i}" for i in range(6)])
    rng, constants, obstacles, goal, workspace = _setup(1)
    readings = workspace.read(*_state(rng, 1))
    inputs = (*kernels.observation_inputs(readings, goal, np.ones((1, 6), dtype=bool)), constants.observation_constants)
    with pytest.raises(ValueError, match="one agent per module"):
        kernels.compiled.observations(*inputs, ["module_0"])

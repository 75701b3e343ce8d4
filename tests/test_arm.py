import math

import numpy as np
import pytest

from mdc_env.arm import HARDWARE_MODULE, SIMULATION_MODULE, ArmSpec, ModuleSpec, replace_module, uniform_arm


def test_hardware_preset_matches_paper_table_1():
    m = HARDWARE_MODULE
    assert m.length == pytest.approx(0.205)
    assert 2 * m.radius == pytest.approx(0.076)
    assert m.mass == pytest.approx(1.05)
    assert math.degrees(m.joint_limit) == pytest.approx(40.0)
    assert math.degrees(m.max_velocity) == pytest.approx(40.0)
    assert math.degrees(m.max_acceleration) == pytest.approx(200.0)
    assert m.sensor_range == pytest.approx(0.050)


def test_simulation_preset_has_100mm_links_and_180_degree_actuators():
    m = SIMULATION_MODULE
    assert m.length == pytest.approx(0.100)
    assert m.joint_limit == pytest.approx(math.pi)
    assert m.max_velocity == HARDWARE_MODULE.max_velocity
    assert m.max_acceleration == HARDWARE_MODULE.max_acceleration


def test_uniform_arm_and_replace_module():
    arm = uniform_arm(6)
    assert arm.num_modules == 6 and arm.reach == pytest.approx(0.6)
    long = SIMULATION_MODULE.with_changes(length=0.3)
    arm2 = replace_module(arm, 2, long)
    assert arm2.lengths.tolist() == pytest.approx([0.1, 0.1, 0.3, 0.1, 0.1, 0.1])
    assert arm.lengths[2] == pytest.approx(0.1)  # the original is untouched (frozen)
    assert replace_module(arm, -1, long).lengths[-1] == pytest.approx(0.3)


@pytest.mark.parametrize("count", [0, -3])
def test_uniform_arm_rejects_fewer_than_one_module(count):
    with pytest.raises(ValueError, match="num_modules"):
        uniform_arm(count)


@pytest.mark.parametrize("count", [2.5, "6", True])
def test_uniform_arm_rejects_non_integer_counts(count):
    with pytest.raises(TypeError, match="num_modules"):
        uniform_arm(count)


@pytest.mark.parametrize(
    "field", ["length", "radius", "mass", "joint_limit", "max_velocity", "max_acceleration", "sensor_range"]
)
@pytest.mark.parametrize("value", [0.0, -0.1, math.inf, math.nan])
def test_module_spec_rejects_non_positive_or_non_finite_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"ModuleSpec.{field}.*{value}"):
        SIMULATION_MODULE.with_changes(**{field: value})


def test_module_spec_rejects_joint_limit_beyond_pi():
    with pytest.raises(ValueError, match="joint_limit"):
        SIMULATION_MODULE.with_changes(joint_limit=4.0)


def test_module_spec_rejects_non_numbers():
    with pytest.raises(TypeError, match="ModuleSpec.length"):
        SIMULATION_MODULE.with_changes(length="long")


def test_arm_spec_validates_modules_and_base_pose():
    with pytest.raises(ValueError, match="at least 1"):
        ArmSpec(modules=())
    with pytest.raises(TypeError, match=r"modules\[1\]"):
        ArmSpec(modules=(SIMULATION_MODULE, "module"))
    with pytest.raises(ValueError, match="base_position"):
        ArmSpec(modules=(SIMULATION_MODULE,), base_position=(0, 0))
    with pytest.raises(ValueError, match="base_orientation"):
        ArmSpec(modules=(SIMULATION_MODULE,), base_orientation=(0, 0, 0, 2))


def test_replace_module_index_out_of_range():
    with pytest.raises(ValueError, match="index"):
        replace_module(uniform_arm(3), 3, SIMULATION_MODULE)


def test_arm_base_rotation_from_quaternion():
    half = math.sqrt(0.5)
    arm = ArmSpec(modules=(SIMULATION_MODULE,), base_orientation=(half, 0.0, 0.0, half))  # 90° about x
    np.testing.assert_allclose(arm.base_rotation @ [0, 0, 1], [0, -1, 0], atol=1e-12)


def test_module_spec_is_frozen():
    with pytest.raises(AttributeError):
        SIMULATION_MODULE.length = 1.0  # type: ignore[misc]
    assert isinstance(SIMULATION_MODULE, ModuleSpec)


def test_holding_torques_are_gravity_moments_of_the_outstretched_arm():
    arm = ArmSpec(
        modules=(SIMULATION_MODULE.with_changes(length=0.2, mass=1.0), SIMULATION_MODULE.with_changes(mass=2.0))
    )
    g = 9.81
    # Joint 0 carries 1 kg at 0.1 m and 2 kg at 0.25 m; joint 1 carries 2 kg at 0.05 m.
    np.testing.assert_allclose(arm.holding_torques(g), [g * (0.1 + 2 * 0.25), g * 2 * 0.05])

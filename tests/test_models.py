"""The description files in models/: published FR3 numbers, tool, objects (issue 2)."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from forcerft_drake import model_files
from forcerft_drake.stations.kinematics import ArmModel, add_arm_and_tool


def test_generated_files_match_generator():
    for rel, make in model_files.FILES.items():
        assert (model_files.MODELS / rel).read_text() == make(), f"regenerate {rel}"


def test_fr3_limits_and_inertia_are_franka_values():
    plant = MultibodyPlant(0.0)
    arm, _ = add_arm_and_tool(plant)
    plant.Finalize()
    lower = plant.GetPositionLowerLimits()[:7]
    upper = plant.GetPositionUpperLimits()[:7]
    np.testing.assert_allclose(upper, [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159])
    np.testing.assert_allclose(lower, [-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445,
                                       -3.0159])
    np.testing.assert_allclose(plant.GetVelocityUpperLimits()[:7],
                               [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
    context = plant.CreateDefaultContext()
    efforts, reflected = [], []
    for index in plant.GetJointActuatorIndices(arm):
        actuator = plant.get_joint_actuator(index)
        efforts.append(actuator.effort_limit())
        reflected.append(actuator.calc_reflected_inertia(context))
    assert efforts == [87.0] * 4 + [12.0] * 3
    np.testing.assert_allclose(reflected, model_files.REFLECTED_INERTIA)
    masses = [plant.GetBodyByName(f"fr3_link{i}").default_mass() for i in range(1, 8)]
    np.testing.assert_allclose(masses, [m for m, _, _ in model_files.FR3_INERTIALS[1:]])


def test_home_pose_reaches_down_and_ik_round_trips():
    model = ArmModel()
    from forcerft_drake.stations.kinematics import pose_to_vector, vector_to_pose

    target = [0.55, 0.05, 0.2, np.pi, 0.0, 0.3]
    q = model.solve_ik(vector_to_pose(target))
    model.set(q)
    got = pose_to_vector(model.tcp_pose())
    np.testing.assert_allclose(got[:3], target[:3], atol=1e-6)
    R_err = vector_to_pose(target).rotation().inverse() @ model.tcp_pose().rotation()
    assert R_err.ToAngleAxis().angle() < 1e-6


def test_ik_refuses_unreachable_pose():
    from forcerft_drake.stations.kinematics import vector_to_pose

    with pytest.raises(ValueError, match="IK did not converge"):
        ArmModel().solve_ik(vector_to_pose([2.0, 0, 0.2, np.pi, 0, 0]), iterations=50)


def test_gripper_stroke_is_85_mm():
    plant = MultibodyPlant(0.0)
    add_arm_and_tool(plant)
    plant.Finalize()
    for name in ("left_finger_joint", "right_finger_joint"):
        joint = plant.GetJointByName(name)
        assert joint.position_lower_limits()[0] == 0.0
        assert joint.position_upper_limits()[0] == pytest.approx(0.0425)

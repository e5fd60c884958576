"""WristForceTorqueSensor (R1): tool-load compensation, known stiffness, moments about the TCP
in the base frame."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import LinearSpringDamper, RotationalInertia, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from forcerft_drake.stations.ft_sensor import WristForceTorqueSensor

X_TOOL_TCP = RigidTransform([0.0, 0.0, 0.12])
TOOL_MASS = 1.3
TOOL_COM = np.array([0.01, -0.02, 0.05])


X_WORLD_MOUNT = RigidTransform(RollPitchYaw(0.4, -0.3, 1.0), [0.3, 0.1, 0.5])


def sensor_rig(spring_point=None, stretch=0.0, stiffness=500.0, X_world_mount=X_WORLD_MOUNT):
    """World -(weld)- mount -(measuring weld)- tool; optionally a spring from a tool point to a
    world point, stretched by ``stretch`` along world -z."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.001)
    mount = plant.AddRigidBody("mount", SpatialInertia.SolidBoxWithMass(0.5, 0.05, 0.05, 0.05))
    tool = plant.AddRigidBody("tool", SpatialInertia.MakeFromCentralInertia(
        TOOL_MASS, TOOL_COM, RotationalInertia(2e-3, 2e-3, 1e-3)))
    plant.WeldFrames(plant.world_frame(), mount.body_frame(), X_world_mount)
    plant.WeldFrames(mount.body_frame(), tool.body_frame(), RigidTransform([0, 0, 0.04]))
    expected = np.zeros(6)
    if spring_point is not None:
        X_W_tool = X_world_mount @ RigidTransform([0, 0, 0.04])
        p_W = X_W_tool @ np.asarray(spring_point)
        anchor = p_W - np.array([0, 0, 0.1 + stretch])
        plant.AddForceElement(LinearSpringDamper(
            tool, spring_point, plant.world_body(), anchor, 0.1, stiffness, 0.0))
        force = np.array([0, 0, -stiffness * stretch])  # spring pulls the tool down
        p_tcp = (X_W_tool @ X_TOOL_TCP).translation()
        expected = np.concatenate([force, np.cross(p_W - p_tcp, force)])
    plant.Finalize()
    joint = [plant.get_joint(j) for j in plant.GetJointIndices()
             if plant.get_joint(j).child_body().name() == "tool"][0]
    sensor = builder.AddSystem(WristForceTorqueSensor(
        plant, joint.name(), "tool", X_TOOL_TCP, ["tool"]))
    builder.Connect(plant.get_reaction_forces_output_port(), sensor.get_input_port(0))
    builder.Connect(plant.get_body_poses_output_port(), sensor.get_input_port(1))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.01)
    context = sensor.GetMyContextFromRoot(simulator.get_context())
    return sensor.get_output_port().Eval(context), expected


def test_unloaded_tool_reads_zero_after_tool_load_compensation():
    wrench, _ = sensor_rig()
    assert np.linalg.norm(wrench[:3]) < 1e-6
    assert np.linalg.norm(wrench[3:]) < 1e-6


@pytest.mark.parametrize("stretch", [0.01, 0.03])
def test_known_stiffness_gives_expected_force_and_moment_about_tcp(stretch):
    point = np.array([0.03, 0.02, 0.08])  # off the TCP, so the moment is not zero
    wrench, expected = sensor_rig(point, stretch)
    np.testing.assert_allclose(wrench, expected, atol=1e-6)
    assert abs(wrench[2]) == pytest.approx(500.0 * stretch)
    assert np.linalg.norm(wrench[3:]) > 1e-3


def test_first_sample_is_zero_not_minus_tool_weight():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlantSceneGraph(builder, 0.001)
    tool = plant.AddRigidBody("tool", SpatialInertia.SolidBoxWithMass(1.0, 0.05, 0.05, 0.05))
    plant.WeldFrames(plant.world_frame(), tool.body_frame())
    plant.Finalize()
    joint = plant.get_joint(plant.GetJointIndices()[0])
    sensor = builder.AddSystem(
        WristForceTorqueSensor(plant, joint.name(), "tool", RigidTransform(), ["tool"]))
    builder.Connect(plant.get_reaction_forces_output_port(), sensor.get_input_port(0))
    builder.Connect(plant.get_body_poses_output_port(), sensor.get_input_port(1))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    wrench = sensor.get_output_port().Eval(sensor.GetMyContextFromRoot(context))
    np.testing.assert_array_equal(wrench, np.zeros(6))

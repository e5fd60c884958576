"""TcpStateSensor (R1 s_t), RgbaToRgb (R1 images) and WhiteboardMarks (R28 wiping), each
alone in a tiny diagram."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Role
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource
from pydrake.systems.sensors import ImageRgba8U

from forcerft_drake.model_files import ERASER, object_path
from forcerft_drake.stations.cameras import RgbaToRgb
from forcerft_drake.stations.kinematics import (
    X_GRIPPER_TCP,
    ArmModel,
    add_arm_and_tool,
    vector_to_pose,
)
from forcerft_drake.stations.tcp_sensor import TcpStateSensor
from forcerft_drake.tasks.whiteboard import WhiteboardMarks


def test_tcp_state_sensor_reports_pose_and_width():
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    arm, tool = add_arm_and_tool(plant)
    plant.Finalize()
    sensor = builder.AddSystem(TcpStateSensor(plant, "gripper_base", X_GRIPPER_TCP))
    builder.Connect(plant.get_body_poses_output_port(), sensor.get_input_port(0))
    builder.Connect(plant.get_state_output_port(tool), sensor.get_input_port(1))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    target = [0.5, -0.1, 0.3, np.pi, 0.1, -0.4]
    q = ArmModel().solve_ik(vector_to_pose(target))
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant.SetPositions(plant_context, arm, q)
    plant.SetPositions(plant_context, tool, [0.01, 0.015])
    s = sensor.get_output_port().Eval(sensor.GetMyContextFromRoot(context))
    np.testing.assert_allclose(s[:3], target[:3], atol=1e-6)
    R = vector_to_pose(s[:6]).rotation().inverse() @ vector_to_pose(target).rotation()
    assert R.ToAngleAxis().angle() < 1e-6
    assert s[6] == pytest.approx(0.025)


def test_rgba_to_rgb_drops_alpha_only():
    rgba = ImageRgba8U(4, 3)
    data = np.arange(4 * 3 * 4, dtype=np.uint8).reshape(3, 4, 4)
    rgba.mutable_data[:] = data
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(rgba)))
    convert = builder.AddSystem(RgbaToRgb(4, 3))
    builder.Connect(source.get_output_port(), convert.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    rgb = convert.get_output_port().Eval(convert.GetMyContextFromRoot(context))
    np.testing.assert_array_equal(np.asarray(rgb.data), data[:, :, :3])


def marks_rig(press_depth: float, speed: float, duration: float = 0.2):
    """A free eraser launched across the board, felt down; ``press_depth`` is the felt's
    initial penetration (negative: hovering above), so the contact force is real."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(
        time_step=0.002, discrete_contact_approximation="lagged"), builder)
    parser = Parser(plant)
    board = parser.AddModels(str(object_path("whiteboard")))[0]
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("whiteboard", board))
    parser.AddModels(str(object_path("eraser")))
    plant.Finalize()
    inspector = scene_graph.model_inspector()

    def geometry(body, name):
        frame = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(body).index())
        return inspector.GetGeometryIdByName(frame, Role.kProximity, name)

    cells = np.array([[0.0, 0.0], [0.01, 0.0], [0.2, 0.0]])
    marks = builder.AddSystem(WhiteboardMarks(
        plant, cells, geometry("eraser", "eraser::felt"), geometry("whiteboard",
                                                                   "whiteboard::board")))
    builder.Connect(plant.get_contact_results_output_port(), marks.get_input_port(0))
    builder.Connect(plant.get_body_poses_output_port(), marks.get_input_port(1))
    builder.Connect(plant.get_body_spatial_velocities_output_port(), marks.get_input_port(2))
    simulator = Simulator(builder.Build())
    context = simulator.get_mutable_context()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    eraser = plant.GetBodyByName("eraser")
    # Felt down (+z of the eraser frame points down), slightly into the board.
    plant.SetFreeBodyPose(plant_context, eraser, RigidTransform(
        RollPitchYaw(np.pi, 0, 0), [0.0, 0.0, ERASER[2] / 2 - press_depth]))
    plant.SetFreeBodySpatialVelocity(plant_context, eraser,
                                     SpatialVelocity(np.zeros(3), [speed, 0, 0]))
    simulator.AdvanceTo(duration)
    return marks.get_output_port().Eval(marks.GetMyContextFromRoot(context))


def test_marks_cleared_by_pressed_sliding_eraser_only_under_it():
    ink = marks_rig(press_depth=0.002, speed=0.3)
    assert ink[0] < 1.0 and ink[1] < 1.0
    assert ink[2] == 1.0


def test_marks_untouched_by_a_hovering_eraser():
    ink = marks_rig(press_depth=-0.01, speed=0.3, duration=0.05)
    np.testing.assert_array_equal(ink, np.ones(3))

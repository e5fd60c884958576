"""The frozen reward detector (R20): robot observations and perception only; success when
the object was released with its estimated tip at the goal depth on the perceived axis."""

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from forcerft_drake.stations.kinematics import vector_to_pose
from forcerft_drake.tasks import make_task
from forcerft_drake.tasks.insertion import grasp_transform


def _verdict(task_name, tip_height, width_held, width_final):
    from pydrake.systems.analysis import Simulator

    task = make_task(task_name)
    init = task.sample_initial_state(7)
    fixture = init.params["perceived"]["fixture"]
    X = grasp_transform(init.params["perceived"]["grasp"])
    goal_z = init.params["goal_depth_z"] + fixture[2] - init.params["entry_z"]
    # The TCP pose that puts the estimated tip at the requested height on the axis.
    tcp = np.r_[fixture[0], fixture[1], 0.0, np.pi, 0.0, 0.0]
    tip = (vector_to_pose(tcp) @ X).translation()
    tcp[:2] -= tip[:2] - fixture[:2]
    tcp[2] += goal_z + tip_height - tip[2]
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.r_[tcp, width_held]))
    detector = builder.AddSystem(task.make_detector(init))
    builder.Connect(source.get_output_port(), detector.get_input_port())
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.25)
    context = source.GetMyContextFromRoot(simulator.get_mutable_context())
    source.get_mutable_source_value(context).SetFromVector(np.r_[tcp, width_final])
    return detector.get_output_port().Eval(detector.GetMyContextFromRoot(
        simulator.get_context()))[0]


def test_detector_judges_release_depth_and_axis():
    for task in ("plug_insertion", "ring_on_peg"):
        init = make_task(task).sample_initial_state(7)
        held = init.gripper_width
        assert _verdict(task, 0.001, held, 0.085) == 1  # released at the bottom
        assert _verdict(task, 0.015, held, 0.085) == 0  # released on the rim
        assert _verdict(task, 0.001, held, held) == 0  # still holding

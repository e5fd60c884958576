"""CartesianImpedanceController alone in a tiny diagram (R4 acceptance, protective stop)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from forcerft_drake.stations.impedance import (
    STATUS_ACCEPTED,
    STATUS_PROTECTIVE_STOP,
    STATUS_REJECTED,
    STATUS_STOP_CAUSE,
    CartesianImpedanceController,
    StopCause,
)
from forcerft_drake.stations.kinematics import ArmModel, pose_to_vector, vector_to_pose

DT = 0.002
TARGET = np.array([0.55, 0.0, 0.25, np.pi, 0.0, 0.0])


def run_controller(tcp_target, wrench=(0.0,) * 6, gripper=0.04, steps=3, q=None):
    model = ArmModel()
    if q is None:
        q = model.solve_ik(vector_to_pose(TARGET))
    builder = DiagramBuilder()
    controller = builder.AddSystem(CartesianImpedanceController(DT))
    sources = {
        "arm_state": np.concatenate([q, np.zeros(7)]),
        "finger_state": np.array([0.02, 0.02, 0, 0]),
        "tcp_target": np.asarray(tcp_target, float),
        "gripper_target": np.array([gripper]),
        "wrench": np.asarray(wrench, float),
    }
    for name, value in sources.items():
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), controller.GetInputPort(name))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(steps * DT)
    context = controller.GetMyContextFromRoot(simulator.get_context())
    out = {name: controller.GetOutputPort(name).Eval(context)
           for name in ("arm_torque", "finger_desired_state", "command_status")}
    model.set(q, [0.02, 0.02])
    out["gravity"] = model.gravity_torque()
    out["q"] = q
    return out


def test_at_target_and_rest_torque_is_gravity_compensation():
    out = run_controller(TARGET)
    np.testing.assert_allclose(out["arm_torque"], out["gravity"], atol=1e-3)
    np.testing.assert_allclose(out["command_status"][STATUS_ACCEPTED][:6], TARGET)
    assert out["command_status"][STATUS_REJECTED] == 0


def test_displaced_target_pulls_towards_it_with_clipped_force():
    far = TARGET + np.array([0.5, 0, 0, 0, 0, 0])  # 50 cm away: the clip must bound it
    out = run_controller(far, steps=50)
    model = ArmModel()
    model.set(out["q"])
    J = model.tcp_jacobian()
    force = np.linalg.lstsq(J.T, out["arm_torque"] - out["gravity"], rcond=None)[0]
    assert force[3] > 0  # pulls in +x
    assert np.linalg.norm(force[3:]) <= 1000.0 * 0.02 + 1e-6  # K * max error


def test_non_finite_target_is_rejected_and_previous_held():
    out = run_controller([np.nan, 0, 0.2, np.pi, 0, 0])
    status = out["command_status"]
    assert status[STATUS_REJECTED] == 1
    assert np.all(np.isfinite(status[STATUS_ACCEPTED]))
    np.testing.assert_allclose(out["arm_torque"], out["gravity"], atol=1e-3)


def test_gripper_command_is_clamped_to_stroke_and_rate_limited():
    out = run_controller(TARGET, gripper=0.5, steps=1)
    width = out["command_status"][6]
    assert 0.0 <= width <= 0.085
    many = run_controller(TARGET, gripper=0.5, steps=1000)
    assert many["command_status"][6] == pytest.approx(0.085)
    np.testing.assert_allclose(many["finger_desired_state"][:2], [0.0425, 0.0425])


@pytest.mark.parametrize("wrench, cause", [
    ([0, 0, 70.0, 0, 0, 0], StopCause.FORCE),
    ([0, 0, 0, 0, 9.0, 0], StopCause.TORQUE),
])
def test_excess_wrench_latches_a_protective_stop(wrench, cause):
    out = run_controller(TARGET, wrench=wrench, steps=10)
    status = out["command_status"]
    assert status[STATUS_PROTECTIVE_STOP] == 1
    assert status[STATUS_STOP_CAUSE] == cause


def test_leaving_the_workspace_latches_a_protective_stop():
    model = ArmModel()
    q = model.solve_ik(vector_to_pose([0.5, 0.48, 0.3, np.pi, 0, 0]))
    out = run_controller(pose_to_vector(vector_to_pose([0.5, 0.48, 0.3, np.pi, 0, 0])), q=q)
    assert out["command_status"][STATUS_STOP_CAUSE] == StopCause.WORKSPACE

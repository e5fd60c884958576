"""CartesianImpedanceController alone in a tiny diagram (R4 acceptance, protective stop),
both loops: Drake's kinematics in Python and the compiled one (``station.impedance.compiled``,
issue 14)."""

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
    ImpedanceParams,
    StopCause,
)
from forcerft_drake.stations.kinematics import ArmModel, pose_to_vector, vector_to_pose

DT = 0.002
TARGET = np.array([0.55, 0.0, 0.25, np.pi, 0.0, 0.0])


@pytest.fixture(params=[False, True], ids=["python", "compiled"])
def compiled(request):
    return request.param


def run_controller(tcp_target, wrench=(0.0,) * 6, gripper=0.04, steps=3, q=None,
                   compiled=False):
    model = ArmModel()
    if q is None:
        q = model.solve_ik(vector_to_pose(TARGET))
    builder = DiagramBuilder()
    controller = builder.AddSystem(CartesianImpedanceController(
        DT, ImpedanceParams(compiled=compiled)))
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


def test_at_target_and_rest_torque_is_gravity_compensation(compiled):
    out = run_controller(TARGET, compiled=compiled)
    np.testing.assert_allclose(out["arm_torque"], out["gravity"], atol=1e-3)
    np.testing.assert_allclose(out["command_status"][STATUS_ACCEPTED][:6], TARGET)
    assert out["command_status"][STATUS_REJECTED] == 0


def test_displaced_target_pulls_towards_it_with_clipped_force(compiled):
    far = TARGET + np.array([0.5, 0, 0, 0, 0, 0])  # 50 cm away: the clip must bound it
    out = run_controller(far, steps=50, compiled=compiled)
    model = ArmModel()
    model.set(out["q"])
    J = model.tcp_jacobian()
    force = np.linalg.lstsq(J.T, out["arm_torque"] - out["gravity"], rcond=None)[0]
    assert force[3] > 0  # pulls in +x
    assert np.linalg.norm(force[3:]) <= 1000.0 * 0.02 + 1e-6  # K * max error


def test_non_finite_target_is_rejected_and_previous_held(compiled):
    out = run_controller([np.nan, 0, 0.2, np.pi, 0, 0], compiled=compiled)
    status = out["command_status"]
    assert status[STATUS_REJECTED] == 1
    assert np.all(np.isfinite(status[STATUS_ACCEPTED]))
    np.testing.assert_allclose(out["arm_torque"], out["gravity"], atol=1e-3)


def test_gripper_command_is_clamped_to_stroke_and_rate_limited(compiled):
    out = run_controller(TARGET, gripper=0.5, steps=1, compiled=compiled)
    width = out["command_status"][6]
    assert 0.0 <= width <= 0.085
    many = run_controller(TARGET, gripper=0.5, steps=1000, compiled=compiled)
    assert many["command_status"][6] == pytest.approx(0.085)
    np.testing.assert_allclose(many["finger_desired_state"][:2], [0.0425, 0.0425])


@pytest.mark.parametrize("wrench, cause", [
    ([0, 0, 70.0, 0, 0, 0], StopCause.FORCE),
    ([0, 0, 0, 0, 9.0, 0], StopCause.TORQUE),
])
def test_excess_wrench_latches_a_protective_stop(wrench, cause, compiled):
    out = run_controller(TARGET, wrench=wrench, steps=10, compiled=compiled)
    status = out["command_status"]
    assert status[STATUS_PROTECTIVE_STOP] == 1
    assert status[STATUS_STOP_CAUSE] == cause


def test_leaving_the_workspace_latches_a_protective_stop(compiled):
    model = ArmModel()
    q = model.solve_ik(vector_to_pose([0.5, 0.48, 0.3, np.pi, 0, 0]))
    out = run_controller(pose_to_vector(vector_to_pose([0.5, 0.48, 0.3, np.pi, 0, 0])), q=q,
                         compiled=compiled)
    assert out["command_status"][STATUS_STOP_CAUSE] == StopCause.WORKSPACE


@pytest.mark.parametrize("offset", [
    [0.03, -0.02, 0.01, 0.0, 0.0, 0.0],
    [0.0, 0.0, -0.01, 0.2, -0.1, 0.4],  # a turn about every axis: the quaternion algebra
    [0.5, 0.0, 0.0, 0.0, 0.0, 3.0],  # both clips and the reference's speed limits
])
def test_the_compiled_loop_is_the_python_loop_to_round_off(offset):
    """Issue 14: the compiled loop (its own kinematics, quaternion reference) gives the
    Python loop's torques, finger command and status to round-off, step after step."""
    target = TARGET + np.array(offset)
    for steps in (1, 7, 60):
        python = run_controller(target, gripper=0.06, steps=steps)
        fast = run_controller(target, gripper=0.06, steps=steps, compiled=True)
        np.testing.assert_allclose(fast["arm_torque"], python["arm_torque"], rtol=0,
                                   atol=1e-9)
        np.testing.assert_array_equal(fast["finger_desired_state"],
                                      python["finger_desired_state"])
        np.testing.assert_allclose(fast["command_status"], python["command_status"],
                                   rtol=0, atol=1e-12)


def test_construction_loads_the_compiled_step_with_the_types_of_its_own_steps(monkeypatch):
    """Issue 14: the controller calls the compiled step once on made-up arguments when it
    is built, with the types the diagram's steps pass (with and without the wrench check
    and the dynamics update): numba loads the one specialization there, not at a paced
    station's first 2 ms step, and never compiles another in the middle of an episode."""
    import numba

    from forcerft_drake.stations import compiled_impedance

    calls, real = [], compiled_impedance.step

    def step(*args):
        calls.append(tuple(numba.typeof(a) for a in args))
        return real(*args)

    monkeypatch.setattr(compiled_impedance, "step", step)
    run_controller(TARGET + np.array([0.03, 0.0, 0.0, 0.0, 0.0, 0.0]), steps=30,
                   wrench=(1.0, 0.0, 0.0, 0.0, 0.0, 0.0), compiled=True)
    loaded, stepped = set(calls[:2]), set(calls[2:])
    assert len(calls) == 2 + 30 and stepped <= loaded

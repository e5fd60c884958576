"""SimStation: the port contract of DESIGN.md (names, sizes, units: s_t and w_t of R1, the
accepted-command status of R4) and the F/T at rest."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.systems.sensors import ImageRgb8U

from forcerft_drake.stations.impedance import STATUS_SIZE
from forcerft_drake.stations.sim_station import SimStation, StationConfig
from forcerft_drake.tasks import make_task
from forcerft_drake.tasks.base import InitialState, Task


@pytest.fixture(scope="module")
def held_still():
    """Wiping station, eraser held, idle target, 1.5 s simulated."""
    task = make_task("wiping")
    init = task.sample_initial_state(3)
    builder = DiagramBuilder()
    station = builder.AddSystem(SimStation(task, init, StationConfig(camera_width=64,
                                                                     camera_height=48)))
    target = builder.AddSystem(ConstantVectorSource(np.asarray(init.tcp_pose)))
    gripper = builder.AddSystem(ConstantVectorSource([init.gripper_command]))
    builder.Connect(target.get_output_port(), station.GetInputPort("tcp_target"))
    builder.Connect(gripper.get_output_port(), station.GetInputPort("gripper_target"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    station.set_initial_state(simulator.get_mutable_context())
    simulator.Initialize()
    simulator.AdvanceTo(1.5)
    return station, station.GetMyContextFromRoot(simulator.get_context()), init


def test_port_contract(held_still):
    station, context, _ = held_still
    inputs = {station.get_input_port(i).get_name(): station.get_input_port(i).size()
              for i in range(station.num_input_ports())}
    assert inputs == {"tcp_target": 6, "gripper_target": 1}
    sizes = {"tcp_state": 7, "wrench": 6, "command_status": STATUS_SIZE}
    for name, size in sizes.items():
        assert station.GetOutputPort(name).size() == size
    for name in ("camera_ext", "camera_wrist"):
        image = station.GetOutputPort(name).Eval(context)
        assert isinstance(image, ImageRgb8U)
        assert (image.width(), image.height()) == (64, 48)
        assert np.asarray(image.data).shape == (48, 64, 3)
        assert np.asarray(image.data).std() > 5  # a scene, not a blank frame


def test_tcp_state_units_are_metres_radians_and_width(held_still):
    station, context, init = held_still
    s = station.GetOutputPort("tcp_state").Eval(context)
    np.testing.assert_allclose(s[:3], init.tcp_pose[:3], atol=2e-3)  # m, tracking the hold
    assert np.all(np.abs(s[3:6]) <= np.pi + 1e-9)  # rad
    assert s[6] == pytest.approx(init.gripper_width, abs=2e-3)  # m, closed on the eraser


def test_wrench_at_rest_is_only_the_held_object(held_still):
    """Tool load compensated: only the 50 g eraser's weight remains (0.49 N down)."""
    station, context, _ = held_still
    w = station.GetOutputPort("wrench").Eval(context)
    np.testing.assert_allclose(w[:3], [0, 0, -0.05 * 9.81], atol=0.05)


class EmptyTable(Task):
    """Nothing on the table: the station alone."""

    name, instruction, time_limit = "empty", "", 1.0

    def sample_initial_state(self, seed):
        return InitialState(seed, [0.5, 0.0, 0.3, np.pi, 0, 0], 0.085, 0.085)

    def add_scene(self, plant, init):
        return None

    def task_state(self, station, context):
        return {}

    def is_success(self, state):
        return False

    def make_controller(self, kind, init):
        raise NotImplementedError


def empty_station_run(target, duration, sample_every=None):
    task = EmptyTable()
    init = task.sample_initial_state(0)
    builder = DiagramBuilder()
    station = builder.AddSystem(SimStation(task, init, StationConfig(cameras=False)))
    source = builder.AddSystem(ConstantVectorSource(np.asarray(target, float)))
    gripper = builder.AddSystem(ConstantVectorSource([0.085]))
    builder.Connect(source.get_output_port(), station.GetInputPort("tcp_target"))
    builder.Connect(gripper.get_output_port(), station.GetInputPort("gripper_target"))
    simulator = Simulator(builder.Build())
    station.set_initial_state(simulator.get_mutable_context())
    context = station.GetMyContextFromRoot(simulator.get_context())
    samples = []
    t = 0.0
    step = sample_every or duration
    while t < duration - 1e-9:
        t += step
        simulator.AdvanceTo(t)
        samples.append(station.GetOutputPort("tcp_state").Eval(context).copy())
    return station, context, np.array(samples)


def test_empty_gripper_at_rest_reads_zero_within_0_05_newton():
    station, context, _ = empty_station_run([0.5, 0.0, 0.3, np.pi, 0, 0], 1.0)
    w = station.GetOutputPort("wrench").Eval(context)
    assert np.linalg.norm(w[:3]) < 0.05
    assert np.linalg.norm(w[3:]) < 0.005


def test_impedance_tracks_a_5_cm_step_smoothly():
    """Interpolated and critically damped: reaches the target, never overshoots by > 2 mm."""
    _, _, samples = empty_station_run([0.55, 0.0, 0.3, np.pi, 0, 0], 2.0, sample_every=0.02)
    x = samples[:, 0]
    assert x.max() < 0.55 + 0.002
    assert abs(x[-1] - 0.55) < 0.001
    assert np.all(np.abs(samples[:, 1]) < 0.002) and np.all(np.abs(samples[:, 2] - 0.3) < 0.003)
    speeds = np.abs(np.diff(x)) / 0.02
    assert speeds.max() < 0.3  # the reference never moves faster than 0.25 m/s


def test_the_compiled_loop_drives_the_expert_as_the_python_loop():
    """Issue 14: with ``station.impedance.compiled`` the expert's plug insertion follows
    the same path (the loops agree to round-off, so the contact-rich first 3 s end within
    a micrometre of each other)."""
    from forcerft_drake.episode import run_episode
    from forcerft_drake.scenario import DIAGRAMS, load_scenario, scenario_task

    ends = []
    for compiled in (False, True):
        scenario = load_scenario(DIAGRAMS / "plug_insertion.yaml", {
            "controller": "expert", "station.impedance.compiled": compiled,
            "station.cameras": False})
        task = scenario_task(scenario)
        task.time_limit = 3.0
        result, bundle = run_episode(scenario, 1000, task=task)
        station = bundle.station
        assert station.controller.params.compiled is compiled
        ends.append(result.final_task_state["plug_offset_xy"]
                    + [result.final_task_state["plug_bottom_height"]])
    np.testing.assert_allclose(ends[1], ends[0], rtol=0, atol=1e-6)

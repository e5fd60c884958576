"""Whiteboard wiping's scripted corrective operator (R11, R24, R30) and frozen reward detector
(R20): explicit takeover criteria, a correction that wipes, and a detector that judges from the
camera image, the TCP state and the wrench only."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource
from pydrake.systems.sensors import ImageRgb8U

from forcerft_drake.tasks import make_task
from forcerft_drake.tasks.wiping import EraserGrasp
from forcerft_drake.tasks.wiping_detector import WipingDetector
from forcerft_drake.tasks.wiping_operator import MEMORY_SIZE, WipingOperator, WipingOperatorParams

TASK = make_task("wiping")
INIT = TASK.sample_initial_state(1000)
GRASP = EraserGrasp(INIT.params["grasp"])
REST_Z = 0.05  # eraser centre resting on the board
P = WipingOperatorParams()


def _tcp(height_above_rest):
    """TCP state with the eraser centre over the board, ``height_above_rest`` up."""
    return np.r_[GRASP.tcp_for([0.5, 0.0, REST_Z + height_above_rest], 0.0), 0.0]


def _operator(tcp, wrench=(0.0,) * 6, ink=None):
    """The operator on constant inputs; returns (simulator, operator, sources)."""
    strokes = INIT.params["strokes"]
    cells = sum(len(s) for s in strokes)
    builder = DiagramBuilder()
    operator = builder.AddSystem(WipingOperator(tcp, GRASP, strokes, REST_Z, 0.0))
    sources = {}
    for name, value in (("tcp_state", tcp), ("wrench", wrench),
                        ("ink", np.ones(cells) if ink is None else ink)):
        sources[name] = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(sources[name].get_output_port(), operator.GetInputPort(name))
    return Simulator(builder.Build()), operator, sources


def _read(simulator, operator):
    context = operator.GetMyContextFromRoot(simulator.get_context())
    return (operator.GetOutputPort("takeover").Eval(context)[0],
            np.array(operator.GetOutputPort("target").Eval(context)),
            operator.takeover_cause(context), operator.takeovers(context))


def test_fast_approach_to_the_board_triggers_a_takeover_that_lifts():
    simulator, operator, sources = _operator(_tcp(0.03))
    simulator.AdvanceTo(2.05)
    assert _read(simulator, operator)[0] == 0  # hovering still: nothing to correct
    # 1 cm closer to the board within one decision: 10 cm/s down, 2 cm above it.
    context = sources["tcp_state"].GetMyContextFromRoot(simulator.get_mutable_context())
    sources["tcp_state"].get_mutable_source_value(context).SetFromVector(_tcp(0.02))
    simulator.AdvanceTo(2.15)
    takeover, target, cause, count = _read(simulator, operator)
    assert takeover == 1 and cause == "approach" and count == 1
    assert target[2] > _tcp(0.02)[2]  # first off the board, up


def test_excessive_force_after_the_grace_period():
    simulator, operator, _ = _operator(_tcp(0.0), wrench=(0, 0, P.force_limit + 5, 0, 0, 0))
    simulator.AdvanceTo(P.grace - 0.05)
    assert _read(simulator, operator)[0] == 0  # the grace period
    simulator.AdvanceTo(P.grace + 0.05)
    assert _read(simulator, operator)[:1] + _read(simulator, operator)[2:3] == (1, "force")


def test_no_progress_for_the_stall_time():
    simulator, operator, _ = _operator(_tcp(0.03))
    simulator.AdvanceTo(P.stall_time - 0.05)
    assert _read(simulator, operator)[0] == 0
    simulator.AdvanceTo(P.stall_time + 0.05)
    assert _read(simulator, operator)[2] == "stall"


def test_clean_board_not_finished_is_lifted_and_held_to_the_end():
    cells = sum(len(s) for s in INIT.params["strokes"])
    simulator, operator, _ = _operator(_tcp(0.0), ink=np.zeros(cells))
    simulator.AdvanceTo(P.finish_time + 0.05)
    takeover, target, cause, _ = _read(simulator, operator)
    assert takeover == 1 and cause == "finish"
    assert target[2] > _tcp(0.0)[2]  # lifting
    simulator.AdvanceTo(60.0)
    assert _read(simulator, operator)[0] == 1  # never hands a finished board back


# -- the detector -------------------------------------------------------------------------
def _station_image(remove_ink: bool):
    from forcerft_drake.stations.sim_station import SimStation, StationConfig
    from forcerft_drake.tasks.whiteboard import remove_wiped_geometry

    builder = DiagramBuilder()
    station = builder.AddSystem(SimStation(TASK, INIT, StationConfig()))
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    station.set_initial_state(context)
    if remove_ink:
        extras = station.task_extras
        remove_wiped_geometry(station.scene_graph,
                              station.scene_graph.GetMyMutableContextFromRoot(context),
                              station.plant.get_source_id(), extras["ink_geometry"],
                              np.zeros(len(extras["ink_geometry"])), extras["removed_ink"])
    station_context = station.GetMyContextFromRoot(context)
    image = np.array(station.GetOutputPort("camera_ext").Eval(station_context).data)[..., :3]
    return image, np.array(station.GetOutputPort("tcp_state").Eval(station_context))


def test_detector_sees_the_ink_in_the_camera_image_and_not_the_eraser():
    detector = WipingDetector(INIT, (128, 128))
    inked, tcp = _station_image(remove_ink=False)
    clean, _ = _station_image(remove_ink=True)
    assert detector.ink_pixels(inked, tcp[:6]) >= len(detector_cells())  # every cell shows
    assert detector.ink_pixels(clean, tcp[:6]) == 0  # the blue eraser is masked out


def detector_cells():
    return [c for stroke in INIT.params["strokes"] for c in stroke]


def _verdict(image, touch: bool, lift: float, move: float) -> float:
    """Detector verdict after touching the board (or not) and lifting ``lift`` m, then
    moving ``move`` m since its last sample (read at the next sample time, before it)."""
    builder = DiagramBuilder()
    detector = builder.AddSystem(WipingDetector(INIT, (128, 128)))
    tcp = builder.AddSystem(ConstantVectorSource(np.r_[0.5, 0.0, 0.1, np.pi, 0, 0, 0]))
    wrench = builder.AddSystem(ConstantVectorSource(np.r_[0, 0, 8.0 if touch else 0, 0, 0, 0]))
    frame = ImageRgb8U(128, 128)
    frame.mutable_data[:] = image
    camera = builder.AddSystem(ConstantValueSource(AbstractValue.Make(frame)))
    for name, source in (("tcp_state", tcp), ("wrench", wrench), ("camera_ext", camera)):
        builder.Connect(source.get_output_port(), detector.GetInputPort(name))
    simulator = Simulator(builder.Build())
    root = simulator.get_mutable_context()
    simulator.AdvanceTo(0.05)
    for z, t in ((0.1 + lift, 0.25), (0.1 + lift + move, 0.3)):
        tcp.get_mutable_source_value(tcp.GetMyContextFromRoot(root)).SetFromVector(
            np.r_[0.5, 0.0, z, np.pi, 0, 0, 0])
        wrench.get_mutable_source_value(wrench.GetMyContextFromRoot(root)).SetFromVector(
            np.zeros(6))
        simulator.AdvanceTo(t)
    return detector.get_output_port().Eval(detector.GetMyContextFromRoot(root))[0]


@pytest.mark.parametrize("clean, touch, lift, move, expected", [
    (True, True, 0.03, 0.0, 1.0),  # clean, lifted, still: success
    (False, True, 0.03, 0.0, 0.0),  # ink left
    (True, True, 0.005, 0.0, 0.0),  # not lifted
    (True, True, 0.03, 0.002, 0.0),  # still moving (2 cm/s)
    (True, False, 0.03, 0.0, 0.0),  # never touched the board: no height to judge from
])
def test_r20_detector_verdict(clean, touch, lift, move, expected):
    board = np.full((128, 128, 3), (204, 229, 255), np.uint8)
    if not clean:  # one marker pixel on the board, away from the eraser
        from forcerft_drake.stations.cameras import project
        from forcerft_drake.stations.cell import EXTERNAL_CAMERA_FOV, EXTERNAL_CAMERA_POSE

        bx, by, bz = INIT.params["board"]
        u, v = project(EXTERNAL_CAMERA_POSE, EXTERNAL_CAMERA_FOV, 128, 128,
                       [[bx - 0.1, by + 0.15, bz]])[0]
        board[int(round(v)), int(round(u))] = (46, 53, 116)
    assert _verdict(board, touch, lift, move) == expected


def test_a_sweeps_expert_s_operator_corrects_along_the_sweep_lines():
    """With the ink region's sweep lines (the scenario's expert sweeps: docs/prior.md,
    "Session 44") a takeover lifts, comes down at the line end nearest the felt and slides
    pressed along the lines in the expert's boustrophedon order (wiping_passes.sweep_route),
    not back and forth along a stroke. Closed on a kinematic felt that follows the command
    and a board that pushes back at 2000 N/m."""
    from forcerft_drake.tasks.wiping_passes import sweep_route
    from forcerft_drake.tasks.wiping_sweeps import sweep_lines

    lines = sweep_lines(INIT.params["board"][:2], np.array([0.08, 0.12]) / 2)
    cells = sum(len(s) for s in INIT.params["strokes"])
    start_xy = lines[-1][1] + [0.01, 0.02]  # beyond the +x end of the last line
    operator = WipingOperator(_tcp(0.0), GRASP, INIT.params["strokes"], REST_Z, 0.0,
                              lines=lines)
    context = operator.CreateDefaultContext()
    operator.GetInputPort("ink").FixValue(context, np.ones(cells))
    memory = np.zeros(MEMORY_SIZE)
    felt = np.r_[start_xy, REST_Z]
    target, in_control, pressed = None, False, []
    for k in range(int(40.0 / operator.period)):
        t = k * operator.period
        s = np.r_[GRASP.tcp_for(felt, 0.0), 0.0]
        w = np.zeros(6)
        w[2] = 2000.0 * max(0.0, REST_Z - felt[2]) + (5.0 if felt[2] <= REST_Z else 0.0)
        in_control, command = operator.decide(context, t, s, w, in_control,
                                              s if target is None else target, memory)
        target = command
        if in_control:
            felt = GRASP.felt_from_tcp(command)
            felt[2] = max(felt[2], REST_Z - 0.01)
            if felt[2] <= REST_Z:
                pressed.append(felt[:2].copy())
    assert len(pressed) > 50
    route = sweep_route(lines, start_xy)
    assert np.allclose(route[0], lines[-1][1])  # the nearest line, from its nearer end
    # The first pressed point is the route's start; the felt then reaches its waypoints in
    # order, every pressed point on a line or on a crossing between two.
    assert np.linalg.norm(pressed[0] - route[0]) < 0.005
    reached = [min(range(len(pressed)), key=lambda i: np.linalg.norm(pressed[i] - p))
               for p in route[:4]]
    assert reached == sorted(reached)
    assert all(np.linalg.norm(pressed[i] - p) < 0.01
               for i, p in zip(reached, route[:4], strict=True))
    ys = [y for _, (_, y) in lines]
    assert min(ys) - 0.005 <= min(p[1] for p in pressed) and \
        max(p[1] for p in pressed) <= max(ys) + 0.005

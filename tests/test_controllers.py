"""Scripted controllers of the R28 tasks alone in a tiny diagram: they use only the policy's
ports (R1 observations in, absolute TCP targets out), and the expert reacts to the wrist
wrench where the nominal controller does not."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from forcerft_drake.tasks import make_task


def drive(controller, s, w, duration, extra=None, memory=None):
    builder = DiagramBuilder()
    builder.AddSystem(controller)
    for name, value in {"tcp_state": s, "wrench": w, **(extra or {})}.items():
        source = builder.AddSystem(ConstantVectorSource(np.asarray(value, float)))
        builder.Connect(source.get_output_port(), controller.GetInputPort(name))
    simulator = Simulator(builder.Build())
    if memory is not None:
        controller.GetMyMutableContextFromRoot(simulator.get_mutable_context()) \
            .get_mutable_abstract_state(0).set_value(memory)
    simulator.AdvanceTo(duration)
    context = controller.GetMyContextFromRoot(simulator.get_context())
    return (context.get_abstract_state(0).get_value(),
            controller.GetOutputPort("tcp_target").Eval(context),
            controller.GetOutputPort("gripper_target").Eval(context))


def plug_at_rim_state(task, init, controller):
    """A measured TCP state with the plug bottom resting at the socket's rim."""
    x, y, _, _ = init.params["perceived"]["fixture"]
    X = controller.tcp_for([x, y, init.params["entry_z"] + 0.0005])
    from forcerft_drake.stations.kinematics import pose_to_vector

    return np.concatenate([pose_to_vector(X), [init.gripper_width]])


def misaligned_start(task):
    """The first seed's initial state whose tool yaw is > 0.3 rad off the opening's."""
    from forcerft_drake.actions import wrap_angle

    for k in range(100):
        init = task.sample_initial_state(k)
        if abs(wrap_angle(init.tcp_pose[5] - init.params["perceived"]["fixture"][3])) > 0.3:
            return init
    raise AssertionError("no misaligned start in seeds 0-99")


@pytest.mark.parametrize("kind", ["expert", "nominal", "idle"])
def test_outputs_start_at_the_initial_pose_and_grasp(kind):
    task = make_task("plug_insertion")
    init = task.sample_initial_state(0)
    controller = task.make_controller(kind, init)
    context = controller.CreateDefaultContext()  # before the first 10 Hz decision
    np.testing.assert_allclose(controller.GetOutputPort("tcp_target").Eval(context),
                               init.tcp_pose)
    assert controller.GetOutputPort("gripper_target").Eval(context)[0] == init.gripper_command


def test_expert_starts_a_search_when_it_feels_the_rim_nominal_does_not():
    task = make_task("plug_insertion")
    init = task.sample_initial_state(0)
    pressing = np.array([0, 0, 8.0, 0, 0, 0])  # the rim pushes back
    phases = {}
    for kind in ("expert", "nominal"):
        controller = task.make_controller(kind, init)
        s = plug_at_rim_state(task, init, controller)
        descending = {"phase": "descend", "z_cmd": init.params["entry_z"], "t_phase": 0.0}
        memory, _, _ = drive(controller, s, pressing, 1.0, memory=descending)
        phases[kind] = memory["phase"]
    assert phases == {"expert": "search", "nominal": "descend"}


def test_idle_never_moves():
    task = make_task("ring_on_peg")
    init = task.sample_initial_state(2)
    controller = task.make_controller("idle", init)
    s = np.concatenate([init.tcp_pose, [init.gripper_width]])
    _, target, gripper = drive(controller, s, np.array([0, 0, 30.0, 0, 0, 0]), 2.0)
    np.testing.assert_allclose(target, init.tcp_pose)
    assert gripper[0] == init.gripper_command


def test_wiping_expert_regulates_press_force_from_the_wrench():
    task = make_task("wiping")
    init = task.sample_initial_state(0)
    cells = sum(len(s) for s in init.params["strokes"])
    depths = {}
    for fz in (2.0, 25.0):  # too light, too hard
        controller = task.make_controller("expert", init)
        s = np.concatenate([init.tcp_pose, [init.gripper_width]])
        wiping = {"phase": "wipe", "stroke": 0, "z": 0.01, "passes": 0, "leg": 1}
        memory, _, _ = drive(controller, s, [0, 0, fz, 0, 0, 0], 0.25,
                             extra={"ink": np.ones(cells)}, memory=wiping)
        depths[fz] = memory["z"]
    assert depths[2.0] < 0.01 < depths[25.0]  # presses deeper when light, backs off when hard


def test_the_plug_expert_turns_to_the_opening_over_the_socket_in_small_steps():
    """The insertion expert keeps its yaw on the way over and turns to the opening's
    (mod 90 deg) only while it hovers above the socket, where the wrist camera sees the
    socket largest, at most ALIGN_STEP a decision (tasks/insertion.py): the demonstrations
    (R7) then show the turn over many frames, from the states where it is best seen."""
    from forcerft_drake.actions import wrap_angle
    from forcerft_drake.stations.kinematics import pose_to_vector, vector_to_pose
    from forcerft_drake.tasks.insertion import ALIGN_STEP

    task = make_task("plug_insertion")
    init = misaligned_start(task)
    controller = task.make_controller("expert", init)
    s = np.array([*init.tcp_pose, init.gripper_width])
    turns, memory = {"approach": [], "align": []}, {}
    for k in range(80):  # the measured pose follows each command exactly
        phase = memory.get("phase", "approach")
        target, _ = controller.decide(0.1 * k, s, np.zeros(6), memory, None)
        new = np.array([*pose_to_vector(target), s[6]])
        turns[phase].append(abs(wrap_angle(new[5] - s[5])))
        s = new
        if memory["phase"] == "descend":
            break
    assert memory["phase"] == "descend"
    assert max(turns["approach"]) < 0.03  # only the grasp's tilt, no turn toward the socket
    assert len(turns["align"]) >= 6 and max(turns["align"]) <= ALIGN_STEP + 1e-9
    yaw = vector_to_pose(s[:6]).rotation().ToRollPitchYaw().yaw_angle()
    error = wrap_angle(4 * (yaw - init.params["perceived"]["fixture"][3])) / 4
    assert abs(error) < np.deg2rad(0.5)
    hover = controller.obj_from_tcp(s)
    assert np.linalg.norm(hover[:2] - controller.goal_xy) < 0.002  # turned over the opening


def test_the_plug_expert_with_turn_at_start_turns_in_place_before_it_moves():
    """``expert.turn_at: start`` (tasks/insertion.py, TURN_AT): the expert turns the plug to
    the opening's yaw at the initial pose, at most ALIGN_STEP a decision and without
    translating, then approaches with that yaw and descends without a hover turn. Fails on
    the hover expert, which translates first. The demonstrations (R7) then show the turn
    from the initial-state distribution."""
    from forcerft_drake.actions import wrap_angle
    from forcerft_drake.stations.kinematics import pose_to_vector, vector_to_pose
    from forcerft_drake.tasks.insertion import ALIGN_STEP

    task = make_task("plug_insertion")
    task.turn_at = "start"
    init = misaligned_start(task)
    controller = task.make_controller("expert", init)
    s = np.array([*init.tcp_pose, init.gripper_width])
    turns, moves, memory = {"turn": [], "approach": []}, {"turn": [], "approach": []}, {}
    for k in range(120):
        phase = memory.get("phase", "turn")
        target, _ = controller.decide(0.1 * k, s, np.zeros(6), memory, None)
        new = np.array([*pose_to_vector(target), s[6]])
        turns[phase].append(abs(wrap_angle(new[5] - s[5])))
        moves[phase].append(np.linalg.norm(new[:3] - s[:3]))
        s = new
        if memory["phase"] == "descend":
            break
    assert memory["phase"] == "descend"
    assert len(turns["turn"]) >= 6 and max(turns["turn"]) <= ALIGN_STEP + 1e-9
    assert max(moves["turn"]) < 1e-9  # in place
    assert max(turns["approach"]) < 0.03  # the turn is done before the approach
    yaw = vector_to_pose(s[:6]).rotation().ToRollPitchYaw().yaw_angle()
    error = wrap_angle(4 * (yaw - init.params["perceived"]["fixture"][3])) / 4
    assert abs(error) < np.deg2rad(0.5)


def test_expert_turn_at_is_checked_and_reaches_the_task(tmp_path):
    from forcerft_drake.errors import ForceRFTError
    from forcerft_drake.scenario import load_scenario, scenario_task

    scenario = load_scenario("diagrams/plug_insertion.yaml", {"expert.turn_at": "start"})
    assert scenario_task(scenario).turn_at == "start"
    assert scenario_task(load_scenario("diagrams/plug_insertion.yaml")).turn_at == "hover"
    with pytest.raises(ForceRFTError, match="expert.turn_at: 'above' is not one of"):
        load_scenario("diagrams/plug_insertion.yaml", {"expert.turn_at": "above"})
    with pytest.raises(ForceRFTError, match="only plug insertion"):
        load_scenario("diagrams/ring_on_peg.yaml", {"expert.turn_at": "start"})


@pytest.mark.parametrize("recover_height", [None, -0.004])
def test_the_plug_expert_that_skips_its_turn_recovers_from_the_socket_top(recover_height):
    """``expert.skip_turn`` (tasks/insertion.py, LIFT): an expert that skips the hover turn
    descends with its approach yaw until it feels the socket top, lifts by LIFT and turns
    there in place to the opening's yaw, then descends aligned: the demonstrations (R7) then
    hold the state the priors fail in (misaligned on the socket top, docs/prior.md
    "Session 24") with a turn label. The draw is per seed and reproducible.
    ``expert.recover_height`` moves that turn: -4 mm presses the plug into the socket top
    while it turns (session 25)."""
    from forcerft_drake.actions import wrap_angle
    from forcerft_drake.stations.kinematics import pose_to_vector, vector_to_pose
    from forcerft_drake.tasks.insertion import ALIGN_STEP, LIFT

    task = make_task("plug_insertion")
    task.skip_turn = 1.0
    if recover_height is not None:
        task.recover_height = recover_height
    height = LIFT if recover_height is None else recover_height
    init = misaligned_start(task)
    controller = task.make_controller("expert", init)
    assert controller.skip_turn
    s = np.array([*init.tcp_pose, init.gripper_width])
    phases, memory = [], {}
    touch_z = None
    for k in range(400):
        obj = controller.obj_from_tcp(s)
        fz = 10.0 if obj[2] <= init.params["perceived"]["fixture"][2] else 0.0
        target, _ = controller.decide(0.1 * k, s, np.array([0, 0, fz, 0, 0, 0.0]), memory, None)
        new = np.array([*pose_to_vector(target), s[6]])
        phase = memory["phase"]
        if phase == "realign":
            touch_z = touch_z or memory["z_hold"] - height
            assert abs(wrap_angle(new[5] - s[5])) <= ALIGN_STEP + 1e-9
        phases.append(phase)
        s = new
        if phase == "descend" and "realign" in phases:
            break
    assert "align" not in phases and phases.count("realign") >= 6
    first = phases.index("realign")
    assert "descend" in phases[:first]  # went down misaligned first
    yaw = vector_to_pose(s[:6]).rotation().ToRollPitchYaw().yaw_angle()
    error = wrap_angle(4 * (yaw - init.params["perceived"]["fixture"][3])) / 4
    assert abs(error) < np.deg2rad(0.5)
    assert abs(controller.obj_from_tcp(s)[2] - (touch_z + height)) < 1e-6  # turned there
    # The skip is drawn per seed: the default expert never skips.
    assert not make_task("plug_insertion").make_controller("expert", init).skip_turn


def test_the_skipped_turns_descent_is_not_imitable_the_recovery_is():
    """The noise of ``expert.skip_turn`` is the misaligned descent: the commands decided in
    it, up to and including the one issued when the touch is felt, are marked not
    imitable on the controller's ``imitable`` port (R7: the demonstrations keep those frames
    but start no chunk there, prior/demo_data.py); the lift, the turn and the aligned
    descent after it are imitable, as is every command of an expert that does not skip."""
    from pydrake.systems.analysis import Simulator

    task = make_task("plug_insertion")
    task.skip_turn = 1.0
    init = misaligned_start(task)
    controller = task.make_controller("expert", init)
    context = controller.CreateDefaultContext()
    s = plug_at_rim_state(task, init, controller)
    controller.GetInputPort("tcp_state").FixValue(context, s)
    wrench = controller.GetInputPort("wrench").FixValue(context, np.zeros(6))
    descending = {"phase": "descend", "misaligned": True, "approach_yaw": float(s[5]),
                  "z_cmd": init.params["entry_z"] + 0.01, "t_phase": 0.0}
    context.get_mutable_abstract_state(0).set_value(descending)
    simulator = Simulator(controller, context)
    port = controller.GetOutputPort("imitable")
    flags, phases = [], []
    for k, fz in enumerate([0.0, 0.0, 10.0, 0.0, 0.0]):  # the touch felt at the 3rd tick
        wrench.GetMutableData().set_value(np.array([0, 0, fz, 0, 0, 0.0]))
        simulator.AdvanceTo(0.1 * k + 0.05)  # the tick at 0.1 k
        flags.append(port.Eval(context)[0])
        memory = context.get_abstract_state(0).get_value()
        phases.append((memory["phase"], memory.get("misaligned", False)))
    # (The state is held aligned at the rim, so the realign ends at once.)
    assert phases == [("descend", True), ("descend", True), ("realign", True),
                      ("descend", False), ("descend", False)]
    assert flags == [0.0, 0.0, 0.0, 1.0, 1.0]
    plain = task.make_controller("expert", task.sample_initial_state(0))
    assert plain.imitable({"phase": "descend"}) and plain.imitable({"phase": "align"})


@pytest.mark.parametrize("task_name, recover_height",
                         [("ring_on_peg", None), ("ring_on_peg", -0.003),
                          ("plug_insertion", None)])
def test_the_insertion_experts_that_miss_recover_from_the_fixture_top(task_name,
                                                                     recover_height):
    """``expert.miss`` (tasks/insertion.py, MISS_RADII): an expert that misses on purpose
    aims its hover point and its descent the drawn offset off the perceived axis, feels the
    fixture's top there, and moves back over the axis at ``recover_height`` above the touch,
    at most RECENTER_STEP a decision, then descends on the axis: demonstrations (R7) of the
    recovery from where the ring priors fail (on the peg top, off its axis; docs/prior.md
    "Session 26"). The missed approach is marked not imitable on the ``imitable`` port's
    judgement, the recovery is imitable."""
    from forcerft_drake.stations.kinematics import pose_to_vector
    from forcerft_drake.tasks.insertion import LIFT, MISS_RADII, RECENTER_STEP

    task = make_task(task_name)
    task.miss = 1.0
    if recover_height is not None:
        task.recover_height = recover_height
    height = LIFT if recover_height is None else recover_height
    init = task.sample_initial_state(3)
    controller = task.make_controller("expert", init)
    miss = controller.miss
    assert MISS_RADII[0] <= np.linalg.norm(miss) <= task.miss_radius
    axis = np.asarray(init.params["perceived"]["fixture"][:2])
    top = init.params["perceived"]["fixture"][2]
    s = np.array([*init.tcp_pose, init.gripper_width])
    phases, flags, memory = [], [], {}
    for k in range(600):
        obj = controller.obj_from_tcp(s)
        fz = 10.0 if obj[2] <= top else 0.0  # off the axis the top holds the object up
        flags.append(controller.imitable(memory))
        before = memory.get("phase")
        target, _ = controller.decide(0.1 * k, s, np.array([0, 0, fz, 0, 0, 0.0]), memory, None)
        new = np.array([*pose_to_vector(target), s[6]])
        if memory["phase"] == "recenter" and before == "descend":
            # The touch is where the miss aimed, not over the axis.
            np.testing.assert_allclose(obj[:2] - axis, miss, atol=0.002)
            assert memory["z_hold"] == pytest.approx(obj[2] + height)
        if before == "recenter":  # the commands decided in the recovery
            moved = controller.obj_from_tcp(new)
            assert moved[2] == pytest.approx(memory["z_hold"], abs=1e-6)
            # (The measured state is the last command here: a kinematic station.)
            assert np.linalg.norm(moved[:2] - obj[:2]) <= RECENTER_STEP + 1e-6
        phases.append(memory["phase"])
        s = new
        if memory["phase"] == "descend" and "recenter" in phases:
            break
    first = phases.index("recenter")
    assert "descend" in phases[:first] and phases.count("recenter") >= 3
    np.testing.assert_allclose(controller.obj_from_tcp(s)[:2], axis, atol=1e-6)
    # Judged before each decision: the approach and the descent up to the touch are noise.
    assert not any(flags[:first + 1]) and all(flags[first + 1:])
    # Drawn per seed, reproducibly; the default expert never misses.
    assert np.array_equal(task.make_controller("expert", init).miss, miss)
    assert make_task(task_name).make_controller("expert", init).miss is None
    assert task.make_controller("nominal", init).miss is None


def test_sample_miss_draws_per_seed_within_the_radius():
    from forcerft_drake.tasks.insertion import MISS_RADII, sample_miss

    draws = [sample_miss(seed, 0.5, 0.02) for seed in range(200)]
    missed = [np.linalg.norm(d) for d in draws if d is not None]
    assert 70 < len(missed) < 130
    assert min(missed) >= MISS_RADII[0] and max(missed) <= 0.02
    assert draws == [sample_miss(seed, 0.5, 0.02) for seed in range(200)]
    assert all(sample_miss(seed, 0.0, 0.02) is None for seed in range(50))


def test_expert_miss_is_checked():
    from forcerft_drake.errors import ForceRFTError
    from forcerft_drake.scenario import load_scenario, scenario_task

    task = scenario_task(load_scenario("diagrams/ring_on_peg.yaml", {
        "expert.miss": 0.5, "expert.miss_radius": 0.025, "expert.recover_height": -0.003}))
    assert (task.miss, task.miss_radius, task.recover_height) == (0.5, 0.025, -0.003)
    with pytest.raises(ForceRFTError, match=r"expert.miss: must be in \[0, 1\]"):
        load_scenario("diagrams/ring_on_peg.yaml", {"expert.miss": 1.5})
    with pytest.raises(ForceRFTError, match=r"expert.miss_radius: must be in \[0.003, 0.03\]"):
        load_scenario("diagrams/plug_insertion.yaml", {"expert.miss_radius": 0.05})
    with pytest.raises(ForceRFTError, match="expert.miss: only the insertion experts"):
        load_scenario("diagrams/wiping.yaml", {"expert.miss": 0.5})


def test_expert_skip_turn_is_checked():
    from forcerft_drake.errors import ForceRFTError
    from forcerft_drake.scenario import load_scenario, scenario_task

    scenario = load_scenario("diagrams/plug_insertion.yaml", {"expert.skip_turn": 0.5})
    assert scenario_task(scenario).skip_turn == 0.5
    with pytest.raises(ForceRFTError, match=r"expert.skip_turn: must be in \[0, 1\]"):
        load_scenario("diagrams/plug_insertion.yaml", {"expert.skip_turn": 1.5})
    with pytest.raises(ForceRFTError, match="expert.turn_at: hover"):
        load_scenario("diagrams/plug_insertion.yaml",
                      {"expert.skip_turn": 0.5, "expert.turn_at": "start"})


def test_the_wiping_expert_can_take_the_nearest_stroke_next():
    """``expert.stroke_order: nearest`` (tasks/wiping.py, STROKE_ORDERS): the expert first
    wipes the stroke whose nearer pass end is closest to the eraser, from that end, then
    the nearest one with ink left from where it lifted. The default keeps the order the
    scene listed (stroke 0 first, then 1), as every collected demonstration did."""
    from forcerft_drake.tasks.wiping import NOMINAL_BOARD_HEIGHT
    from forcerft_drake.tasks.wiping_passes import stroke_span

    task = make_task("wiping")
    init = next(i for i in map(task.sample_initial_state, range(50))
                if len(i.params["strokes"]) == 3)
    cells = sum(len(x) for x in init.params["strokes"])
    ends = [stroke_span(x) for x in init.params["strokes"]]

    def nearest(xy, candidates):
        return min(((np.linalg.norm(e - xy), k, r) for k in candidates
                    for r, e in enumerate(ends[k])))[1:]

    width = np.array([init.gripper_width])
    s0 = np.r_[init.tcp_pose, width]
    task.stroke_order = "nearest"
    expert = task.make_controller("expert", init)
    first, reverse = nearest(expert.felt_from_tcp(s0)[:2], range(3))
    memory, _, _ = drive(expert, s0, np.zeros(6), 0.05, {"ink": np.ones(cells)})
    assert (memory["stroke"], memory["reverse"]) == (first, bool(reverse))
    assert memory["phase"] == "approach"

    # Lifted off the end of the first stroke, which is clean: the nearest of the other two.
    end = ends[first][0 if reverse else 1]
    hover = NOMINAL_BOARD_HEIGHT + 0.05
    s = np.r_[expert.tcp_for([*end, hover]), width]
    ink = np.ones(cells)
    offsets = np.cumsum([0] + [len(x) for x in init.params["strokes"]])
    ink[offsets[first]:offsets[first + 1]] = 0
    lifted = {"phase": "next", "stroke": first, "reverse": bool(reverse), "visited": [],
              "z": hover}
    memory, _, _ = drive(task.make_controller("expert", init), s, np.zeros(6), 0.05,
                         {"ink": ink}, memory=lifted)
    second, reverse2 = nearest(end, [k for k in range(3) if k != first])
    assert (memory["stroke"], memory["reverse"]) == (second, bool(reverse2))
    assert memory["visited"] == [first]

    task.stroke_order = "listed"
    memory, _, _ = drive(task.make_controller("expert", init), s0, np.zeros(6), 0.05,
                         {"ink": np.ones(cells)})
    assert memory["stroke"] == 0 and not memory.get("reverse", False)


def test_the_wiping_expert_can_slide_pressed_to_the_next_stroke():
    """R28 wiping, ``expert.between_strokes: slide`` (tasks/wiping.py, BETWEEN_STROKES): at
    the end of a clean stroke the expert keeps pressing and slides to the next stroke's
    start, where it wipes again without lifting; after the last stroke it lifts as before.
    The default lifts between strokes, as every earlier demonstration did."""
    from forcerft_drake.tasks.wiping import NOMINAL_BOARD_HEIGHT
    from forcerft_drake.tasks.wiping_passes import stroke_span

    task = make_task("wiping")
    init = next(i for i in map(task.sample_initial_state, range(50))
                if len(i.params["strokes"]) == 3)
    strokes = init.params["strokes"]
    cells = sum(len(x) for x in strokes)
    offsets = np.cumsum([0] + [len(x) for x in strokes])
    width = np.array([init.gripper_width])
    board_z = init.params["board"][2]
    task.stroke_order, task.between_strokes = "nearest", "slide"
    expert = task.make_controller("expert", init)
    # Pressed at the far end of stroke 0, which is clean, on the pass's last leg.
    a, b = stroke_span(strokes[0])
    s = np.r_[expert.tcp_for([*b, board_z + 0.001]), width]
    ink = np.ones(cells)
    ink[offsets[0]:offsets[1]] = 0
    pressing = {"phase": "wipe", "stroke": 0, "reverse": False, "visited": [], "leg": 1,
                "passes": 0, "z": board_z - 0.007, "xy": list(b)}
    memory, target, _ = drive(expert, s, np.array([0, 0, 12.0, 0, 0, 0]), 0.05,
                              {"ink": ink}, memory=pressing)
    assert memory["phase"] == "traverse" and memory["stroke"] != 0
    assert memory["visited"] == [0]
    # Still pressed: the commanded felt height below the board's top, not lifting.
    assert expert.felt_from_tcp(target)[2] < board_z
    # Every stroke clean: it lifts, as with the default.
    pressed = np.array([0, 0, 12.0, 0, 0, 0])
    memory, _, _ = drive(task.make_controller("expert", init), s, pressed, 0.05,
                         {"ink": np.zeros(cells)}, memory=pressing)
    assert memory["phase"] == "next"
    task.between_strokes = "lift"
    memory, _, _ = drive(task.make_controller("expert", init), s,
                         np.array([0, 0, 12.0, 0, 0, 0]), 0.05, {"ink": ink}, memory=pressing)
    assert memory["phase"] == "next" and memory["z"] < NOMINAL_BOARD_HEIGHT + 0.05
    with pytest.raises(ValueError, match="slide with force only"):
        type(expert)(init, use_force=False, between_strokes="slide")


def test_the_wiping_expert_can_finish_at_the_ink_regions_centre():
    """R28 wiping, ``expert.finish: centre`` (tasks/wiping.py, FINISHES): with every stroke
    clean the expert keeps pressing, slides to the ink region's centre (the board's) and
    lifts off there; while any ink is left it does not, and the default lifts where its
    last pass ended."""
    from forcerft_drake.tasks.wiping_passes import stroke_span

    task = make_task("wiping")
    init = next(i for i in map(task.sample_initial_state, range(50))
                if len(i.params["strokes"]) == 2)
    strokes, board = init.params["strokes"], init.params["board"]
    cells = sum(len(x) for x in strokes)
    width = np.array([init.gripper_width])
    task.stroke_order, task.between_strokes, task.finish = "nearest", "slide", "centre"
    expert = task.make_controller("expert", init)
    a, b = stroke_span(strokes[1])
    s = at_b = np.r_[expert.tcp_for([*b, board[2] + 0.001]), width]
    pressed = np.array([0, 0, 12.0, 0, 0, 0])
    last_pass = {"phase": "wipe", "stroke": 1, "reverse": False, "visited": [0], "leg": 1,
                 "passes": 0, "z": board[2] - 0.007, "xy": list(b)}
    memory, target, _ = drive(expert, s, pressed, 0.05, {"ink": np.zeros(cells)},
                              memory=last_pass)
    assert memory["phase"] == "finish"
    # Follow the felt along its commands: pressed all the way, then up from the centre.
    for _ in range(200):
        felt = expert.felt_from_tcp(target)
        if memory["phase"] != "finish":
            break
        assert felt[2] < board[2]
        s = np.r_[expert.tcp_for([*felt[:2], board[2] + 0.001]), width]
        memory, target, _ = drive(task.make_controller("expert", init), s, pressed, 0.05,
                                  {"ink": np.zeros(cells)}, memory=memory)
    assert memory["phase"] == "next"
    np.testing.assert_allclose(expert.felt_from_tcp(s)[:2], board[:2], atol=0.01)
    # With ink left (a stroke that 12 passes did not clean) it lifts where it is.
    ink = np.ones(cells)
    memory, _, _ = drive(task.make_controller("expert", init), at_b, pressed, 0.05,
                         {"ink": ink}, memory={**last_pass, "passes": 11, "visited": [0]})
    assert memory["phase"] == "next"
    task.finish = "in_place"
    memory, _, _ = drive(task.make_controller("expert", init), at_b, pressed, 0.05,
                         {"ink": np.zeros(cells)}, memory=dict(last_pass, visited=[0]))
    assert memory["phase"] == "next"
    with pytest.raises(ValueError, match="centre with force only"):
        type(expert)(init, use_force=False, finish="centre")


def test_the_sweeping_wiping_expert_covers_the_whole_ink_region():
    """R28 wiping, ``expert.wipe: sweeps`` (tasks/wiping_sweeps.py): the lines of a cycle
    put every point of the ink region under the felt's short side (40 mm) and run past
    its ends by the felt's half length, so any text written there is wiped; the route starts
    at the line and end nearer the eraser and alternates direction."""
    from forcerft_drake.tasks.whiteboard import FELT_HALF
    from forcerft_drake.tasks.wiping_sweeps import OVERRUN, sweep_lines

    centre, half = np.array([0.5, -0.01]), np.array([0.04, 0.06])
    lines = sweep_lines(centre, half)
    ys = np.array([a[1] for a, _ in lines])
    assert len(lines) == 4 and np.all(np.diff(ys) <= 2 * FELT_HALF[1])
    assert ys[0] - FELT_HALF[1] <= centre[1] - half[1] and ys[-1] + FELT_HALF[1] >= \
        centre[1] + half[1]
    for a, b in lines:
        assert a[0] == pytest.approx(centre[0] - half[0] - OVERRUN)
        assert b[0] == pytest.approx(centre[0] + half[0] + OVERRUN)
    task = make_task("wiping")
    task.ink_region, task.wipe = (0.08, 0.12), "sweeps"
    init = task.sample_initial_state(3)
    expert = task.make_controller("expert", init)
    start = np.array(init.params["board"][:2]) + [0.05, 0.09]  # beyond the +x, +y corner
    route = np.array(expert._route(start))
    assert route[0][1] == pytest.approx(route.max(axis=0)[1])  # the +y line first
    assert route[0][0] == pytest.approx(route.max(axis=0)[0])  # from its +x end
    assert np.all(np.sign(np.diff(route[::2, 0])) != 0)
    assert [np.sign(route[k + 1, 0] - route[k, 0]) for k in (0, 2)] == [-1, 1]
    # expert.sweep_start: corner: from the -y line's -x end, wherever the eraser starts.
    task.sweep_start = "corner"
    expert = task.make_controller("expert", init)
    for felt_xy in (start, np.array(init.params["board"][:2]) - [0.05, 0.09]):
        route = np.array(expert._route(felt_xy))
        assert route[0] == pytest.approx(route.min(axis=0))
        assert route[1, 0] == pytest.approx(route.max(axis=0)[0])
    with pytest.raises(ValueError, match="nearest or corner"):
        type(expert)(init, expert.grasp, (0.08, 0.12), 0.1, start="far")


def test_the_sweeping_wiping_expert_sweeps_again_while_ink_is_left_then_lifts():
    """R28 wiping, ``expert.wipe: sweeps``: at the end of a cycle, ink left (privileged)
    makes it sweep the lines again in reverse, pressed; a clean board makes it lift off
    where it is, which R28's success needs."""
    task = make_task("wiping")
    task.ink_region, task.wipe = (0.08, 0.12), "sweeps"
    init = task.sample_initial_state(3)
    cells = sum(len(x) for x in init.params["strokes"])
    expert = task.make_controller("expert", init)
    route = [list(p) for p in expert._route(np.array(init.params["board"][:2]))]
    board_z = init.params["board"][2]
    s = np.r_[expert.tcp_for([*route[-1], board_z + 0.001]), [init.gripper_width]]
    pressed = np.array([0, 0, 12.0, 0, 0, 0])
    last_leg = {"phase": "sweep", "route": route, "leg": len(route) - 1, "cycles": 0,
                "z": board_z - 0.007, "xy": route[-1]}
    memory, target, _ = drive(task.make_controller("expert", init), s, pressed, 0.05,
                              {"ink": np.r_[1.0, np.zeros(cells - 1)]}, memory=last_leg)
    assert memory["phase"] == "sweep" and memory["cycles"] == 1 and memory["leg"] == 1
    assert memory["route"] == route[::-1]
    assert expert.felt_from_tcp(target)[2] < board_z  # still pressed
    memory, target, _ = drive(task.make_controller("expert", init), s, pressed, 0.05,
                              {"ink": np.zeros(cells)}, memory=last_leg)
    assert memory["phase"] == "lift" and expert.felt_from_tcp(target)[2] > board_z

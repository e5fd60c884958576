"""The HardwareStation on the loopback cell (issue 12): SimStation's port contract, the
drivers against the fakes, and every fault of item 5 turned into a protective stop within
one decision, the episode failed (R29) and its record closed with the cause (R20). Commands
are accepted or held as R4 says; a takeover device that vanishes stops the cell (R11, R24).
"""

import json
import time
from pathlib import Path

import numpy as np
import pytest

from forcerft_drake.cli import main
from forcerft_drake.episode import build_episode, run_episode, run_paced
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.hardware import fake_franky
from forcerft_drake.hardware import loopback_link as L
from forcerft_drake.hardware.franka import CONNECTION, REFLEX, FrankaArm
from forcerft_drake.hardware.teleop_devices import RecordedReports
from forcerft_drake.scenario import load_scenario
from forcerft_drake.stations.hardware_station import compensate, tool_gravity
from forcerft_drake.stations.impedance import STATUS_PROTECTIVE_STOP, STATUS_STOP_CAUSE
from forcerft_drake.stations.sim_station import SimStation, StationConfig
from forcerft_drake.tasks import make_task

# Paced at real time: the README's command runs them alone, after the parallel suite, so
# that no other busy process shares the cores (issue 14).
pytestmark = pytest.mark.paced

LOOPBACK = Path(__file__).resolve().parents[1] / "diagrams/hardware_loopback/plug_insertion.yaml"


def test_scenario_selects_the_hardware_station_and_names_bad_keys(tmp_path):
    scenario = load_scenario(LOOPBACK)
    assert scenario.station.kind == "hardware" and scenario.station.loopback
    path = tmp_path / "bad.yaml"
    path.write_text("task: plug_insertion\nstation: {kind: hardware, hardware: "
                    "{ft_port: abc}}\n")
    with pytest.raises(ForceRFTError, match=r"station\.hardware\.ft_port: expected an "
                       "integer"):
        load_scenario(path)
    path.write_text("task: plug_insertion\nstation: {kind: sim, loopback: true}\n")
    with pytest.raises(ForceRFTError, match=r"station\.loopback: only a hardware station"):
        load_scenario(path)
    path.write_text("task: plug_insertion\nstation: {kind: hardware}\n")
    with pytest.raises(ForceRFTError, match="camera_ext_serial"):
        load_scenario(path)
    with pytest.raises(ForceRFTError, match=r"station\.hardware\.start_speed_factor: must "
                       r"be in \(0, 0\.2\]"):
        load_scenario(LOOPBACK, {"station.hardware.start_speed_factor": 0.5})


def test_the_defaults_describe_the_simulated_cell():
    """The loopback rehearses the models' cell: the sensor frame and tool load in the
    defaults are the SimStation's (so R1's wrench means the same on both stations)."""
    scenario = load_scenario(LOOPBACK)
    hw = scenario.station.hardware
    task = make_task("plug_insertion")
    init = task.sample_initial_state(0)
    station = SimStation(task, init, StationConfig(cameras=False))
    context = station.CreateDefaultContext()
    station.set_initial_state(context)
    plant = station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    X_sensor = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName("gripper_base"))
    mass, moment = 0.0, np.zeros(3)
    for name in ("gripper_base", "left_finger", "right_finger"):
        body = plant.GetBodyByName(name)
        X = plant.EvalBodyPoseInWorld(plant_context, body)
        mass += body.default_mass()
        moment += body.default_mass() * (X_sensor.inverse() @ (X @ body.default_com()))
    assert hw.tool_mass == pytest.approx(mass)
    np.testing.assert_allclose(hw.tool_com, moment / mass, atol=1e-3)
    from forcerft_drake.stations.kinematics import X_GRIPPER_TCP

    np.testing.assert_allclose(hw.sensor_in_tcp[:3], X_GRIPPER_TCP.inverse().translation())


def test_compensation_recovers_the_contact_wrench_after_a_bias():
    rng = np.random.default_rng(0)
    from pydrake.math import RollPitchYaw

    X_tcp_sensor = np.eye(4)
    X_tcp_sensor[2, 3] = -0.145
    mass, com = 0.925, [0.0, 0.0, 0.0586]
    for _ in range(20):
        X0, X = np.eye(4), np.eye(4)
        X0[:3, :3] = RollPitchYaw([np.pi, 0, 0.3]).ToRotationMatrix().matrix()
        X[:3, :3] = RollPitchYaw(rng.uniform(-0.4, 0.4, 3) + [np.pi, 0, 0]
                                 ).ToRotationMatrix().matrix()
        X[:3, 3] = rng.uniform(0.3, 0.6, 3)
        f_env = rng.normal(size=3) * 5
        m_env_tcp = rng.normal(size=3) * 0.3
        R_s = (X @ X_tcp_sensor)[:3, :3]
        p_ts = (X @ X_tcp_sensor)[:3, 3] - X[:3, 3]
        m_env_sensor = m_env_tcp + np.cross(-p_ts, f_env)
        offset = rng.normal(size=6)
        raw = np.r_[R_s.T @ f_env, R_s.T @ m_env_sensor] + tool_gravity(R_s, mass, com)
        R0 = (X0 @ X_tcp_sensor)[:3, :3]
        at_bias = tool_gravity(R0, mass, com) + offset
        reading = raw + offset - at_bias  # the device subtracts what it read at the bias
        np.testing.assert_allclose(compensate(reading, X, X_tcp_sensor, mass, com, R0),
                                   np.r_[f_env, m_env_tcp], atol=1e-9)


def test_hexe_receiver_preempted_mid_packet_is_no_false_reorder():
    """A receiver thread preempted between taking a packet and judging it (the GIL, with
    the prior's worker thread running) must not judge it after drain() judged newer ones:
    that was a false ``ft_out_of_order`` stop on the loopback."""
    import threading

    from forcerft_drake.hardware.fake_hexe import FakeHexE
    from forcerft_drake.hardware.hexe import HexE

    with FakeHexE(lambda: np.zeros(6)) as fake, HexE("127.0.0.1", fake.port) as sensor:
        handle = sensor._handle

        def preempted(packet):
            if threading.current_thread().name == "hexe-receiver":
                time.sleep(0.004)  # four samples arrive meanwhile
            handle(packet)

        sensor._handle = preempted
        sensor.connect(speed_ms=1)
        deadline = time.perf_counter() + 0.4
        while time.perf_counter() < deadline:
            sensor.drain()
            time.sleep(0.001)
        assert sensor.fault() is None and sensor.dropped_out_of_order == 0
        assert sensor.received > 100


def test_fr3_driver_over_the_franky_stand_in():
    plant = fake_franky.KinematicPlant(speed=1.0)
    fake_franky.register_plant("test-robot", plant)
    try:
        arm = FrankaArm("test-robot", franky=fake_franky, collision_force=55.0,
                        collision_torque=25.0, translational_stiffness=900.0)
        X = arm.connect()
        np.testing.assert_allclose(X, np.eye(4))
        assert plant.collision == (55.0, 25.0)
        assert plant.gains["translational_stiffness"] == 900.0
        target = np.eye(4)
        target[:3, 3] = [0.01, 0.0, 0.02]
        arm.send(target)
        time.sleep(0.05)
        np.testing.assert_allclose(arm.tcp_pose(), target, atol=1e-9)
        assert arm.poll() is None
        plant.reflex = "cartesian_reflex"
        kind, message = arm.poll()
        assert kind == REFLEX and "reflex" in message
        # The next episode's connect recovers first (franky recover_from_errors).
        arm2 = FrankaArm("test-robot", franky=fake_franky)
        arm2.connect()
        assert arm2.recovered and arm2.poll() is None
        plant.frozen = True
        time.sleep(0.15)
        assert arm2.poll()[0] == CONNECTION
    finally:
        fake_franky.unregister_plant("test-robot")
    with pytest.raises(ForceRFTError, match="FR3 at nowhere: libfranka"):
        FrankaArm("nowhere", franky=fake_franky).connect()


def test_the_franky_stand_in_behaves_as_frankys_code_does():
    """franky-control 2.0.0 as its source reads (and as it ran against franky-sim):
    poll_motion is joinMotion(0 ms), True once the motion has ended; set_reference rejects a
    rotation that is not orthonormal (Affine does not normalize its quaternion) and
    CartesianReference takes an Affine only; Robot.stop preempts a torque motion with a
    ControlException that leaves no robot error; a motion runs once; the driver ends its
    motion with a TorqueStopMotion."""
    plant = fake_franky.KinematicPlant(speed=1.0)
    fake_franky.register_plant("test-robot", plant)
    try:
        robot = fake_franky.Robot("test-robot")
        assert robot.poll_motion() and not robot.is_in_control  # nothing runs
        motion = fake_franky.CartesianImpedanceTrackingMotion()
        robot.move(motion, asynchronous=True)
        assert not robot.poll_motion() and robot.is_in_control
        q = 1.001 * np.array([0.0, 0.0, 0.6, 0.8])  # xyzw, not of unit norm
        with pytest.raises(ValueError, match="orthonormal"):
            motion.set_reference(fake_franky.CartesianReference(
                target=fake_franky.Affine([0.0, 0.0, 0.0], q)))
        with pytest.raises(TypeError):
            fake_franky.CartesianReference(target=np.eye(4))
        with pytest.raises(fake_franky.MotionReuseException):
            robot.move(motion, asynchronous=True)
        robot.stop()
        assert not robot.is_in_control
        with pytest.raises(fake_franky.ControlException, match="preempted"):
            robot.poll_motion()
        assert robot.poll_motion() and not robot.has_errors
        assert issubclass(fake_franky.NetworkException, fake_franky.FrankaException)

        arm = FrankaArm("test-robot", franky=fake_franky)
        arm.connect()
        X = np.eye(4)
        X[:3, :3] *= 1 + 1e-5  # a rotation off orthonormal: sent as its unit quaternion
        arm.send(X)
        assert arm.poll() is None
        arm.stop()  # TorqueStopMotion: ends the motion without a preemption
        assert not arm.robot.is_in_control and arm.robot.poll_motion()
        assert not arm.robot.has_errors
        arm.close()
    finally:
        fake_franky.unregister_plant("test-robot")


def test_fr3_driver_moves_to_a_pose_before_the_tracking_starts():
    """R29's start pose through franky's point-to-point CartesianMotion: reached, no faster
    than the speed factor allows, only before the impedance motion; a reflex during it is
    reported as the tracking's are, and the robot then needs the next episode's recovery."""
    import threading

    plant = fake_franky.KinematicPlant(speed=1.0)
    fake_franky.register_plant("test-robot", plant)
    try:
        arm = FrankaArm("test-robot", franky=fake_franky)
        arm.open()
        target = np.eye(4)
        target[:3, 3] = [0.03, -0.02, 0.04]
        began = time.perf_counter()
        assert arm.move_to(target, 0.05) is None
        # The quintic blend's peak speed is 1.875 d / T: within 0.05 of franky's 1.7 m/s.
        assert time.perf_counter() - began >= 1.875 * 0.0539 / (0.05 * 1.7)
        np.testing.assert_allclose(arm.tcp_pose(), target, atol=2e-4)
        arm.start_tracking()
        with pytest.raises(RuntimeError, match="before the impedance tracking"):
            arm.move_to(np.eye(4), 0.05)
        arm.close()

        arm = FrankaArm("test-robot", franky=fake_franky)
        arm.open()
        threading.Timer(0.3, lambda: setattr(plant, "reflex", "cartesian_reflex")).start()
        kind, message = arm.move_to(np.eye(4), 0.05)
        assert kind == REFLEX and "cartesian_reflex" in message
        assert np.linalg.norm(arm.tcp_pose()[:3, 3]) > 0.01  # it stopped on the way
        with pytest.raises(ForceRFTError, match="robot has errors"):
            arm.start_tracking()
    finally:
        fake_franky.unregister_plant("test-robot")


def test_a_start_pose_miss_is_one_line_with_the_distances():
    from forcerft_drake.stations.hardware_station import start_pose_miss

    X = np.eye(4)
    X[:3, 3] = [0.0, 0.0015, 0.0]
    assert start_pose_miss(X, np.eye(4), 0.002, np.radians(1)) is None
    X[:3, 3] = [0.0, 0.003, 0.0]
    miss = start_pose_miss(X, np.eye(4), 0.002, np.radians(1))
    assert miss.count("\n") == 0 and "3.0 mm" in miss and "tolerance 2 mm" in miss
    from pydrake.math import RollPitchYaw

    X = np.eye(4)
    X[:3, :3] = RollPitchYaw(0, 0, np.radians(1.5)).ToRotationMatrix().matrix()
    assert "1.50 deg" in start_pose_miss(X, np.eye(4), 0.002, np.radians(1))


def test_a_real_cell_with_an_absent_robot_fails_before_writing(tmp_path, capsys):
    path = tmp_path / "cell.yaml"
    path.write_text("task: plug_insertion\ncontroller: expert\nstation: {kind: hardware, "
                    "cameras: false, hardware: {robot_host: 127.0.0.1, ft_host: 127.0.0.1, "
                    "ft_port: 9, gripper_port: /dev/no-such-port}}\n")
    out = tmp_path / "out"
    assert main(["run", str(path), "--out", str(out), "--no-replay", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("forcerft: error: ")
    assert "FR3" in err or "HEX-E" in err
    assert not out.exists()


# -- on the loopback cell -------------------------------------------------------------------
def run_until(scenario_overrides=None, inject=None, at=0.5, until=1.6, operator=None,
              controller="expert", ft_timeout=0.25):
    """A short paced loopback episode; ``inject(station)`` at ``at`` s. Returns the
    station, the status and the stop time.

    The cell's fake sensor streams from another process: on a loaded 2-core machine it can
    miss the hardware default's 20 ms. A test whose fault is not the F/T timeout widens it
    (``ft_timeout``), so that only the fault under test can latch first."""
    overrides = {"controller": controller, "station.hardware.ft_timeout": ft_timeout,
                 **(scenario_overrides or {})}
    scenario = load_scenario(LOOPBACK, overrides)
    task = make_task("plug_insertion")
    task.time_limit = until
    return run_paced(scenario, task, inject, at)


def test_loopback_station_keeps_the_port_contract_and_runs_the_expert():
    scenario = load_scenario(LOOPBACK, {"controller": "expert"})
    task = make_task("plug_insertion")
    sim = SimStation(task, task.sample_initial_state(0), scenario.station)
    bundle = build_episode(scenario, 0, task=task)
    hw = bundle.station
    for kind in ("input", "output"):
        count = getattr(sim, f"num_{kind}_ports")()
        names = {getattr(sim, f"get_{kind}_port")(i).get_name() for i in range(count)}
        hw_names = {getattr(hw, f"get_{kind}_port")(i).get_name()
                    for i in range(getattr(hw, f"num_{kind}_ports")())}
        assert names == hw_names  # the privileged held_object_pose included, in loopback
    station, status, t, _ = run_until(until=1.5)
    assert status[STATUS_PROTECTIVE_STOP] == 0, station.faults
    timing = station.timing()
    assert timing["decisions"] >= 14
    assert station.devices is None  # closed
    # The F/T bytes crossed a UDP socket: the wrench came from the HEX-E driver.


FAULTS = {
    # name: (inject, expected cause)
    "ft_pause": (lambda s: s.inject(L.F_FT_PAUSE, 0.5), "ft_timeout"),
    "ft_reorder": (lambda s: s.inject(L.F_FT_REORDER, 1), "ft_out_of_order"),
    "ft_status": (lambda s: s.inject(L.F_FT_STATUS, 0x20), "ft_status"),
    "ft_saturated": (lambda s: s.inject(L.F_FT_SATURATE, 1), "ft_out_of_range"),
    "robot_reflex": (lambda s: s.inject(L.F_ROBOT_REFLEX, 1), "robot_reflex"),
    "robot_connection": (lambda s: s.inject(L.F_ROBOT_DISCONNECT, 1), "robot_connection"),
    "gripper_timeout": (lambda s: s.inject(L.F_GRIPPER_SILENT, 1), "gripper"),
    "gripper_fault": (lambda s: s.inject(L.F_GRIPPER_FAULT, 0x0E), "gripper"),
}


@pytest.mark.parametrize("fault", sorted(FAULTS))
def test_each_fault_is_a_protective_stop_within_one_decision(fault):
    inject, cause = FAULTS[fault]
    station, status, t, injected = run_until(
        inject=inject, at=0.5, until=1.2, ft_timeout=0.02 if fault == "ft_pause" else 0.25)
    from forcerft_drake.stations.impedance import StopCause

    assert status[STATUS_PROTECTIVE_STOP] == 1
    assert StopCause.NAMES[int(status[STATUS_STOP_CAUSE])] == cause, station.faults
    latched = [f for f in station.faults if f["latched"]][0]
    # Detected within one decision (100 ms) of the injection, in simulated and wall time;
    # the gripper's Modbus timeout (loopback: 0.5 s) and the stand-in's connection timeout
    # (0.1 s) come on top of it.
    allowance = 0.1 + {"gripper_timeout": 0.5 + 0.05, "robot_connection": 0.1}.get(fault, 0.0)
    assert latched["t"] - injected["t"] <= allowance + 1e-6
    assert latched["wall"] - injected["wall"] <= allowance + 0.05


def test_stale_camera_frames_hold_the_decision_then_stop():
    station, status, t, injected = run_until(
        inject=lambda s: s.inject(L.F_CAMERA_FREEZE, 1), at=0.5, until=2.5)
    from forcerft_drake.stations.impedance import StopCause

    assert StopCause.NAMES[int(status[STATUS_STOP_CAUSE])] == "camera_stale"
    latched = [f for f in station.faults if f["latched"]][0]
    # The last frame is up to one render period (0.1 s) older than the freeze; it is stale
    # 200 ms after it was rendered, and the stop follows 1 s of stale frames.
    assert 1.2 - 0.1 - 0.02 <= latched["t"] - injected["t"] <= 1.2 + 0.1


# The paced tests run the shipped force prior in real time: its 64-90 ms chunks (more on a
# loaded machine) are computed in the MotionPrior's worker thread, off the station's ticks.
# That thread takes a core, and on a loaded 2-core machine the gripper fake's Modbus round
# trips then reach 0.4 s (docs/hardware.md): tests whose fault is not the gripper's widen
# its timeout, as they widen the F/T's.
PACED_PRIOR = "force_prior"
PRIOR_OVERRIDES = {"controller": PACED_PRIOR, "station.hardware.gripper_timeout": 2.0}


def test_the_prior_is_never_queried_on_stale_frames(monkeypatch):
    """Item 2 (R4, R20): once the newest camera frame is older than camera_max_age the
    MotionPrior takes no observation; the decision holds, and the station stops after
    camera_stale_stop of stale frames, as for any controller."""
    from forcerft_drake.systems.motion_prior import MotionPrior

    observed, priors = [], []
    observe = MotionPrior._observe

    def recording(self, context):
        observed.append(time.perf_counter())
        priors.append(self)
        return observe(self, context)

    monkeypatch.setattr(MotionPrior, "_observe", recording)
    station, status, t, injected = run_until(
        PRIOR_OVERRIDES, inject=lambda s: s.inject(L.F_CAMERA_FREEZE, 1),
        at=0.5, until=2.5, controller=PACED_PRIOR)
    from forcerft_drake.stations.impedance import StopCause

    assert StopCause.NAMES[int(status[STATUS_STOP_CAUSE])] == "camera_stale"
    max_age = load_scenario(LOOPBACK).station.hardware.camera_max_age
    # The last frame arrived before the freeze, so from max_age after it every frame is
    # stale (a few ms of slack for the poll that checked just before).
    stale_from = injected["wall"] + max_age + 0.01
    assert observed and observed[0] < injected["wall"]  # it was queried before
    assert [w - injected["wall"] for w in observed if w > stale_from] == []
    assert priors[0].stale_holds > 0  # requests came, and were held
    assert station.timing()["prior"]["stale_frame_holds"] == priors[0].stale_holds


def test_a_vanished_operator_device_stops_the_cell(monkeypatch):
    calls = {"n": 0}

    class Vanishing(RecordedReports):
        def __call__(self):
            calls["n"] += 1
            if calls["n"] > 5:
                raise OSError("device disconnected")
            return super().__call__()

    from forcerft_drake import episode

    monkeypatch.setattr(episode, "open_operator_device",
                        lambda section: Vanishing([(np.zeros(6), (0, 0))]))
    station, status, t, _ = run_until({**PRIOR_OVERRIDES, "operator.kind": "spacemouse"},
                                      until=1.5, controller=PACED_PRIOR)
    from forcerft_drake.stations.impedance import StopCause

    assert StopCause.NAMES[int(status[STATUS_STOP_CAUSE])] == "operator_device"


def test_a_fault_closes_the_record_with_its_cause(tmp_path):
    """R20/R29: the MCAP of a faulted episode is complete, ends in protective_stop with the
    cause, and carries the decision-loop timing; the episode failed."""
    from forcerft_drake.records import read_episode

    holder = {}
    scenario = load_scenario(LOOPBACK, PRIOR_OVERRIDES)
    task = make_task("plug_insertion")
    task.time_limit = 2.0

    def progress(t):
        if t >= 0.9 and "done" not in holder:
            holder["station"].inject(L.F_FT_PAUSE, 0.5)
            holder["done"] = True

    result, bundle = run_episode(
        scenario, 0, task=task, record_path=tmp_path / "episode.mcap", progress=progress,
        add_systems=lambda builder, station, controller: holder.setdefault("station",
                                                                            station))
    assert not result.success and result.protective_stop
    assert result.stop_cause == "ft_timeout"
    # The first chunk of a cold start (the prior's first inference, on a loaded machine)
    # can come after the fault, so the record may hold no decision yet; it must still
    # carry the timing, however many decisions there were.
    assert "decisions" in result.timing
    path = tmp_path / "episode.mcap"
    assert path.is_file() and not (tmp_path / "episode.mcap.part").exists()
    record = read_episode(path)
    assert record.outcome["terminal"] == "protective_stop"
    assert record.outcome["stop_cause"] == "ft_timeout"
    assert "timing" in record.metadata
    assert json.loads(record.metadata["timing"]["decisions"]) == result.timing["decisions"]


# -- R20's annotation and R29's reset with a human operator (issue 12) ----------------------
class Verdicts:
    """A human operator's annotation and prompts, as TeleopOperator offers them."""

    def __init__(self, annotation=None, answer=None):
        self._annotation, self.answer = annotation, answer
        self.prompts = []

    def annotation(self):
        return self._annotation

    def prompt_annotation(self):
        self.prompts.append("annotation")
        self._annotation = self.answer
        return self.answer

    def prompt_reset(self):
        self.prompts.append("reset")
        return True


def test_a_real_cells_outcome_is_the_operators_annotation():
    """R20: without privileged state a real cell's success is the operator's verdict; a
    failure ends the episode for a reset (R29); a stop fails it unasked."""
    from forcerft_drake.stations.hardware_station import HardwareReferee

    assert not HardwareReferee().is_success({}) and not HardwareReferee().called_off()
    assert HardwareReferee().final_success(False, False) is False
    assert HardwareReferee(Verdicts(True)).is_success({})
    assert HardwareReferee(Verdicts(False)).called_off()
    asked = Verdicts(None, answer=True)
    assert HardwareReferee(asked, release=lambda: asked.prompts.append("released")
                           ).final_success(False, False) is True
    assert asked.prompts == ["released", "annotation"]  # the robot stopped, then asked
    stopped = Verdicts(None, answer=True)
    assert HardwareReferee(stopped).final_success(False, True) is False
    assert stopped.prompts == []


def test_a_real_cell_waits_for_the_scene_reset_before_it_connects(monkeypatch):
    from pydrake.math import RigidTransform

    from forcerft_drake.stations.hardware_station import HardwareStation
    from forcerft_drake.stations.kinematics import pose_to_vector

    scenario = load_scenario(LOOPBACK)
    task = make_task("plug_insertion")
    init = task.sample_initial_state(0)
    events, starts = [], []
    operator = Verdicts()
    for loopback, expected in ((False, ["reset", "connect"]), (True, ["connect"])):
        station = HardwareStation(task, init, scenario.station, scenario.station.hardware,
                                  loopback=loopback)
        station.attach_operator(operator)

        def connect(start=None):
            events.append("connect")
            starts.append(start)

        monkeypatch.setattr(station, "connect", connect)
        operator.prompts, events[:] = events, []  # one list, in call order
        station.set_initial_state(None)
        assert events == expected
        # ... and then moves to the seed's start pose, the simulation's (R29)
        np.testing.assert_allclose(pose_to_vector(RigidTransform(starts[-1])), init.tcp_pose,
                                   atol=1e-12)


def test_a_failure_annotation_ends_the_loopback_episode_for_a_reset(monkeypatch, tmp_path):
    """The operator's n (button 3) mid-episode: the episode ends at once, failed, its
    record's terminal is a reset (R20, R21, R29)."""
    from forcerft_drake import episode
    from forcerft_drake.records import read_episode

    idle = (np.zeros(6), (0, 0, 0, 0))
    failure = (np.zeros(6), (0, 0, 0, 1))
    monkeypatch.setattr(episode, "open_operator_device",
                        lambda section: RecordedReports([idle] * 8 + [failure]))
    scenario = load_scenario(LOOPBACK, {**PRIOR_OVERRIDES, "operator.kind": "keyboard",
                                        "station.hardware.ft_timeout": 0.25})
    task = make_task("plug_insertion")
    task.time_limit = 5.0
    result, _ = run_episode(scenario, 0, task=task, record_path=tmp_path / "e.mcap")
    assert not result.success and result.reset_needed and not result.protective_stop
    assert result.duration < 2.0
    record = read_episode(tmp_path / "e.mcap")
    assert record.outcome["terminal"] == "reset" and record.outcome["operator_success"] is False


# -- R29's start pose on the loopback (issue 12) --------------------------------------------
START_OFFSET = [0.03, -0.02, 0.03, 0.0, 0.0, 0.1]  # m, rad: the reset left the robot here
# Only the fault under test may latch: a gripper Modbus round trip on this loaded machine
# can take 0.5 s (docs/hardware.md), so these widen its timeout as the prior's tests do.
START_OVERRIDES = {"station.hardware.loopback_start_offset": START_OFFSET,
                   "station.hardware.gripper_timeout": 2.0}


def follow_the_cell(monkeypatch, inject=None, after=0.005):
    """The loopback robot's TCP poses from the cell's start, read off the link as franky's
    state would be; ``inject(station)`` once, when the TCP has moved ``after`` m."""
    import threading

    from forcerft_drake.stations.hardware_station import HardwareStation

    poses, pending = [], [inject]
    start_cell = HardwareStation._start_cell

    def starting(station):
        started = start_cell(station)

        def follow():
            while station._processes:
                X = station._link.read_robot()[L.R_POSE].reshape(4, 4)
                poses.append(X)
                moved = np.linalg.norm(X[:3, 3] - poses[0][:3, 3])
                if pending[0] is not None and moved > after:
                    pending.pop()(station)
                    pending.append(None)
                time.sleep(0.002)

        threading.Thread(target=follow, name="test-follow-cell", daemon=True).start()
        return started

    monkeypatch.setattr(HardwareStation, "_start_cell", starting)
    return poses


def test_the_robot_starts_each_trial_from_the_sampled_start_pose(monkeypatch):
    """R29's same initialization protocol on the cell: the loopback robot starts a few cm
    and 6 deg from the seed's sampled TCP pose (as a reset leaves it), and is at that
    pose, within 2 mm / 1 deg, at the first decision; the station reports where it ended."""
    from forcerft_drake.stations.hardware_station import HardwareStation, pose_error
    from forcerft_drake.stations.kinematics import vector_to_pose

    first = []
    read_tcp = HardwareStation.read_tcp
    monkeypatch.setattr(HardwareStation, "read_tcp", lambda self: first.append(
        read_tcp(self)) or first[-1])  # the first read is the first decision's state
    poses = follow_the_cell(monkeypatch)
    station, status, t, _ = run_until(START_OVERRIDES, until=0.5)
    assert status[STATUS_PROTECTIVE_STOP] == 0, station.faults
    X_start = vector_to_pose(make_task("plug_insertion").sample_initial_state(0).tcp_pose
                             ).GetAsMatrix4()
    distance, angle = pose_error(poses[0], X_start)
    assert distance > 0.04 and angle > np.radians(5)  # where the cell started
    distance, angle = pose_error(first[0], X_start)
    assert distance <= 0.002 and angle <= np.radians(1)
    report = station.start_pose
    assert report["error_mm"] <= 2.0 and report["error_deg"] <= 1.0
    assert report["wall"] < station.ticks[0][1]  # before the first decision
    assert station.timing()["start_pose"]["reached"] == report["reached"]


def test_a_reflex_during_the_move_to_the_start_pose_is_a_protective_stop(monkeypatch):
    """A franky reflex while the robot moves to R29's start pose: the trial fails with a
    protective stop and its cause (robot_reflex) at the first tick, before any decision,
    instead of starting where the robot braked."""
    from forcerft_drake.stations.impedance import StopCause

    follow_the_cell(monkeypatch, inject=lambda s: s.inject(L.F_ROBOT_REFLEX, 1))
    station, status, t, _ = run_until(START_OVERRIDES, until=1.0)
    assert status[STATUS_PROTECTIVE_STOP] == 1
    assert StopCause.NAMES[int(status[STATUS_STOP_CAUSE])] == "robot_reflex"
    latched = [f for f in station.faults if f["latched"]][0]
    assert latched["t"] == 0.0 and latched["detail"].startswith("moving to the start pose")
    assert "injected_reflex" in station.stop_detail()
    assert station.start_pose["error_mm"] > 2.0  # it braked on the way

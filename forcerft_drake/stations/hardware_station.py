"""HardwareStation: the real cell (FR3 + HEX-E + 2F-85 + two cameras) behind SimStation's
port contract, so the same controller diagram runs on it (issue 12, DESIGN.md).

Inputs ``tcp_target`` (6) and ``gripper_target`` (1); outputs ``tcp_state`` (7), ``wrench``
(6: force and moment about the TCP, base frame, tool load compensated, as the simulated
sensor's), ``camera_ext`` and ``camera_wrist`` (ImageRgb8U of the station's size) and
``command_status`` (stations.impedance layout). In loopback it also exports the cell's
privileged outputs (``held_object_pose``, ``ink``) for the scripted operators.

One LeafSystem, ``HardwareInterface``, talks to the drivers of ``hardware/`` at the
station's step. Each tick it reads the robot, the newest F/T sample and the gripper, checks
them, and then either accepts the 10 Hz target (R4: finite; the accepted target is
reported) and moves the impedance reference towards it at the station's speed limits, as
the simulated controller does, or latches a protective stop with its cause:
- the station's own checks of SimStation: force, torque, workspace box, joint limits;
- F/T: no accepted sample for ``ft_timeout`` (20 ms), a packet out of order, a non-zero
  status, a reading at the sensor's range;
- the robot: a reflex or control exception, a lost connection;
- the gripper: a Modbus timeout or a fault bit;
- cameras older than ``camera_max_age`` hold the decision (targets are rejected and the last
  accepted one is held, R4; the attached MotionPrior is not queried on them); after
  ``camera_stale_stop`` of it, a stop;
- a watched device (the human operator's) that is gone: takeover is impossible, so stop;
- anything a driver raises: a stop, never an exception out of the simulator.
A stop holds the robot where it is. Every detected fault is logged with its wall-clock time
(``faults``) for the fault-injection benchmark. A stop fails the trial (R29).

Its decision-tick publisher records the wall-clock lateness of every 10 Hz tick: the
episode runner paces the diagram at Drake's realtime rate 1.0 and reports the jitter and
overruns (``timing``).

The episode attaches the controller's MotionPrior (``attach_prior``: its chunks are computed
in a worker thread, gated on ``frames_fresh``) and a human operator (``attach_operator``: its
success/failure annotation is a real cell's outcome, R20, and it confirms each reset, R29).

``connect()`` opens every device (a wrong address or an absent device is one ForceRFTError
line, before anything moves); ``set_initial_state`` calls it, so the episode runner treats
both stations alike; ``close()`` releases them. With ``loopback`` the devices are the fakes
of a ``stations.loopback_cell`` process whose SimStation is the world.

R29's "same initialization protocol": ``set_initial_state`` then moves the TCP to the
episode's sampled start pose (``init.tcp_pose``, the simulation's seeded state) with
franky's point-to-point motion at ``start_speed_factor``, before the impedance tracking and
the first decision; the gripper stays as the reset left it (the object in the hand). The
pose reached is reported (``start_pose`` in ``timing``); a fault during the move, or a
pose farther than ``start_tolerance``/``start_angle_tolerance`` from the target, is a
protective stop latched at the first tick (``robot_reflex``, ``robot_connection``,
``start_pose``): the trial fails with its cause instead of starting elsewhere.
"""

from __future__ import annotations

import gc
import time
import traceback
from types import SimpleNamespace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.sensors import ImageRgb8U

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.stations.hardware_config import HardwareConfig
from forcerft_drake.stations.impedance import (
    STATUS_ACCEPTED,
    STATUS_PROTECTIVE_STOP,
    STATUS_REJECTED,
    STATUS_SIZE,
    STATUS_STOP_CAUSE,
    StopCause,
    _quat,
    _step_towards,
)
from forcerft_drake.stations.kinematics import pose_to_vector, vector_to_pose

DECISION_PERIOD = 0.1  # s (R17)
LOOPBACK_HOST = "loopback"
_FT_CAUSES = {"ft_order": StopCause.FT_ORDER, "ft_status": StopCause.FT_STATUS,
              "ft_range": StopCause.FT_RANGE}


def _pose_matrix(pose6) -> np.ndarray:
    return vector_to_pose(pose6).GetAsMatrix4()


def pose_error(X: np.ndarray, X_target: np.ndarray) -> tuple[float, float]:
    """(m, rad) from ``X_target`` to ``X`` (4x4 poses)."""
    X_error = RigidTransform(X_target).inverse() @ RigidTransform(X)
    return (float(np.linalg.norm(X[:3, 3] - X_target[:3, 3])),
            float(X_error.rotation().ToAngleAxis().angle()))


def start_pose_miss(X: np.ndarray, X_target: np.ndarray, tolerance: float,
                    angle_tolerance: float) -> str | None:
    """None within tolerance of R29's start pose; else the stop's one-line cause."""
    distance, angle = pose_error(X, X_target)
    if distance <= tolerance and angle <= angle_tolerance:
        return None
    return (f"the TCP stopped {1000 * distance:.1f} mm / {np.degrees(angle):.2f} deg from "
            f"the start pose (tolerance {1000 * tolerance:g} mm / "
            f"{np.degrees(angle_tolerance):.2g} deg)")


class Devices(SimpleNamespace):
    """The opened drivers: arm, ft, gripper, cameras (list, may be empty), link (loopback)."""


def _cross(a, b) -> np.ndarray:
    """3-vector cross product; np.cross costs ~40 us a call, this runs every station tick."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def tool_gravity(R_base_sensor: np.ndarray, mass: float, com) -> np.ndarray:
    """The tool's weight as the sensor reads it (sensor frame, about its origin)."""
    f = R_base_sensor[2] * (-9.81 * mass)  # R^T (0, 0, -m g)
    return np.r_[f, _cross(com, f)]


def compensate(reading, X_base_tcp: np.ndarray, X_tcp_sensor: np.ndarray, mass: float, com,
               R_bias: np.ndarray | None) -> np.ndarray:
    """R1's wrench from a biased HEX-E reading: the change of the tool's weight since the
    bias removed, then moved to the TCP and expressed in the base frame (the simulated
    sensor's convention: what the environment exerts on the tool)."""
    X_sensor = X_base_tcp @ X_tcp_sensor
    R = X_sensor[:3, :3]
    w = np.asarray(reading, dtype=float) - tool_gravity(R, mass, com)
    if R_bias is not None:
        w = w + tool_gravity(R_bias, mass, com)
    f, m = R @ w[:3], R @ w[3:]
    return np.r_[f, m + _cross(X_sensor[:3, 3] - X_base_tcp[:3, 3], f)]


def _start_without_main(process) -> None:
    """Start a spawned process without re-running the parent's ``__main__`` in it: the
    cell's entry point lives in this package, and a user's unguarded script (no ``if
    __name__ == "__main__"``) would otherwise be executed again in the child."""
    import sys

    main = sys.modules["__main__"]
    saved = {key: main.__dict__[key] for key in ("__file__", "__spec__")
             if key in main.__dict__}
    try:
        main.__dict__.pop("__file__", None)
        main.__spec__ = None
        process.start()
    finally:
        main.__dict__.update(saved)
        if "__spec__" not in saved:
            del main.__spec__


class HardwareInterface(LeafSystem):
    def __init__(self, station: HardwareStation, time_step: float, params, image_size,
                 extra_outputs: dict[str, int]):
        super().__init__()
        self._station = station
        self._params = params
        self.time_step = time_step
        width, height = image_size
        self._tcp_target = self.DeclareVectorInputPort("tcp_target", 6)
        self._gripper_target = self.DeclareVectorInputPort("gripper_target", 1)
        self._status_index = self.DeclareDiscreteState(STATUS_SIZE)
        self._measured_index = self.DeclareDiscreteState(13)  # tcp_state (7), wrench (6)
        self._reference_index = self.DeclareDiscreteState(8)  # x y z, quaternion wxyz, stale
        self.DeclareStateOutputPort("command_status", self._status_index)
        tickets = {self.discrete_state_ticket(self._measured_index)}
        self.DeclareVectorOutputPort("tcp_state", 7, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._measured_index).value()[:7]), tickets)
        self.DeclareVectorOutputPort("wrench", 6, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._measured_index).value()[7:]), tickets)
        for index, name in enumerate(("camera_ext", "camera_wrist")):
            self.DeclareAbstractOutputPort(
                name, lambda w=width, h=height: AbstractValue.Make(ImageRgb8U(w, h)),
                lambda c, o, i=index: self._image(i, o), {self.time_ticket()})
        for name, size in extra_outputs.items():
            self.DeclareVectorOutputPort(name, size, lambda c, o, n=name: o.SetFromVector(
                station.privileged(n)), {self.time_ticket()})
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update)
        self.period = time_step
        self.DeclarePeriodicPublishEvent(DECISION_PERIOD, 0.0, self._tick)

    def _image(self, index: int, output) -> None:
        cameras = self._station.devices.cameras if self._station.devices else []
        if index < len(cameras):
            image, _ = cameras[index].latest()
            output.get_mutable_value().mutable_data[:] = image

    def _initialize(self, context, discrete_state):
        station = self._station
        X = station.read_tcp()
        width = station.read_width()
        status = np.zeros(STATUS_SIZE)
        status[STATUS_ACCEPTED] = np.r_[pose_to_vector(RigidTransform(X)), width]
        quat = RigidTransform(X).rotation().ToQuaternion().wxyz()
        discrete_state.set_value(self._status_index, status)
        discrete_state.set_value(self._reference_index, np.r_[X[:3, 3], quat, 0.0])
        discrete_state.set_value(self._measured_index, np.r_[
            pose_to_vector(RigidTransform(X)), width, np.zeros(6)])
        if station.start_fault is not None:  # the move to the start pose failed (R29)
            station.latch(status, *station.start_fault, context.get_time())
            discrete_state.set_value(self._status_index, status)

    def _update(self, context, discrete_state):
        status = context.get_discrete_state(self._status_index).value().copy()
        reference = context.get_discrete_state(self._reference_index).value().copy()
        measured = context.get_discrete_state(self._measured_index).value().copy()
        try:
            measured, status, reference = self._station.tick(
                context.get_time(), self._tcp_target.Eval(context),
                float(self._gripper_target.Eval(context)[0]), status, reference, measured)
        except Exception as error:  # noqa: BLE001 - no fault may crash the process
            detail = traceback.format_exception_only(error)[-1].strip()
            self._station.latch(status, StopCause.DRIVER, detail, context.get_time())
        discrete_state.set_value(self._status_index, status)
        discrete_state.set_value(self._reference_index, reference)
        discrete_state.set_value(self._measured_index, measured)

    def _tick(self, context):
        self._station.ticks.append((context.get_time(), time.perf_counter()))


class HardwareStation(Diagram):
    """The real cell, or (``loopback``) the drivers against the loopback cell's fakes."""

    realtime = True  # the episode runner paces it at Drake's realtime rate 1.0

    def __init__(self, task, init, config, hardware: HardwareConfig | None = None,
                 loopback: bool = False, meshcat=None):
        super().__init__()
        self.task, self.init, self.config = task, init, config
        self.hardware = hardware or HardwareConfig()
        self.loopback = loopback
        self.visualizer = None  # a real cell has no Meshcat scene to replay
        self.devices: Devices | None = None
        self.ticks: list[tuple[float, float]] = []
        self.faults: list[dict] = []
        self._watchdogs: list[tuple[str, object]] = []
        self._prior = None  # the controller's MotionPrior (attach_prior)
        self._operator = None  # a human operator (attach_operator)
        self._processes: list = []
        self._stale_since = None
        self._sent_once = False
        self.start_pose: dict | None = None  # the move to R29's start pose: where it ended
        self.start_fault: tuple[int, str] | None = None  # its stop, latched at the first tick
        self._last_privileged = {}
        hw = self.hardware
        self._X_tcp_sensor = _pose_matrix(hw.sensor_in_tcp)
        self._X_ee_tcp = _pose_matrix(hw.ee_to_tcp)
        self._R_bias = None
        from forcerft_drake.stations.kinematics import ArmModel

        model = ArmModel()
        self._q_lower, self._q_upper = model.arm_q_lower, model.arm_q_upper
        extra = {}
        if loopback:  # the scripted operators' privileged inputs, from the cell
            parts = self._privileged_sizes(task, init)
            extra = {name: size for name, size in parts.items()}
        builder = DiagramBuilder()
        self.period = self.hardware.loop_period
        interface = builder.AddSystem(HardwareInterface(
            self, self.period, config.impedance,
            (config.camera_width, config.camera_height), extra))
        interface.set_name("hardware_interface")
        self.interface = interface
        for name in ("tcp_target", "gripper_target"):
            builder.ExportInput(interface.GetInputPort(name), name)
        for name in ("tcp_state", "wrench", "camera_ext", "camera_wrist", "command_status",
                     *extra):
            builder.ExportOutput(interface.GetOutputPort(name), name)
        builder.BuildInto(self)
        self.set_name("hardware_station" + ("_loopback" if loopback else ""))

    @staticmethod
    def _privileged_sizes(task, init) -> dict[str, int]:
        sizes = {"held_object_pose": 6}
        strokes = init.params.get("strokes") if isinstance(init.params, dict) else None
        if strokes is not None:
            sizes = {"ink": sum(len(s) for s in strokes)}
        elif task.held_object is None:
            sizes = {}
        return sizes

    # -- devices ----------------------------------------------------------------------------
    def watch(self, name: str, alive) -> None:
        """Stop when ``alive()`` turns false (e.g. the human operator's device: without it
        no takeover is possible, issue 12 item 5)."""
        self._watchdogs.append((name, alive))

    def attach_prior(self, motion_prior) -> None:
        """The controller's MotionPrior on this station (issue 12): it queries the policy
        only on camera frames within ``camera_max_age`` (else the decision holds, as the
        station holds targets for stale frames), its chunk latencies join ``timing()``,
        and ``close()`` waits for a chunk still being computed."""
        motion_prior.set_frame_check(self.frames_fresh)
        self._prior = motion_prior

    def attach_operator(self, operator) -> None:
        """The human operator's device (R11, R20, R29): its annotation ends the episode
        (the referees), and on a real cell ``set_initial_state`` first waits for its
        "scene reset" and the end of an episode without an annotation asks for one."""
        self._operator = operator

    def frames_fresh(self) -> bool:
        """Every camera's newest frame is at most ``camera_max_age`` old (no cameras: the
        priors' blind variants, always fresh)."""
        cameras = self.devices.cameras if self.devices is not None else []
        now = time.perf_counter()
        return all(now - camera.stamp() <= self.hardware.camera_max_age
                   for camera in cameras)

    def connect(self, start: np.ndarray | None = None) -> Devices:
        """Open every device, or fail with one line before anything moves. With ``start``
        (X_base_tcp), then move the TCP there before the impedance tracking starts (R29);
        the F/T bias follows, at rest at the start pose."""
        if self.devices is not None:
            return self.devices
        self.start_pose = self.start_fault = None
        import sys

        # The drivers' receiver threads must not wait the default 5 ms for the GIL while
        # the diagram computes: the F/T watchdog allows 20 ms between samples.
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)
        # A full garbage collection walks every object the loaded prior and the diagram
        # hold (~470k with the force prior: 0.15-0.35 s here), a stall of the paced loop;
        # what exists before the episode is moved out of the collector's reach.
        gc.freeze()
        self._gc_frozen = True
        hw, config = self.hardware, self.config
        from forcerft_drake.hardware.franka import FrankaArm
        from forcerft_drake.hardware.hexe import HexE
        from forcerft_drake.hardware.robotiq import Robotiq2F85

        franky, robot_host, ft_host, ft_port, gripper_port = None, hw.robot_host, \
            hw.ft_host, hw.ft_port, hw.gripper_port
        link = None
        opened = []
        try:
            if self.loopback:
                link, ft_port, gripper_port = self._start_cell()
                from forcerft_drake.hardware import fake_franky
                from forcerft_drake.hardware.loopback_link import LinkPlant

                franky, robot_host, ft_host = fake_franky, LOOPBACK_HOST, "127.0.0.1"
                fake_franky.register_plant(LOOPBACK_HOST, LinkPlant(link))
            # After the loopback's processes are spawned (the devices set their own) and
            # before the drivers start their threads, which inherit it.
            if hw.realtime_priority:
                from forcerft_drake.hardware.realtime import set_fifo

                self._scheduling = set_fifo(hw.realtime_priority)
            p = config.impedance
            arm = FrankaArm(robot_host, franky=franky,
                            translational_stiffness=p.translational_stiffness,
                            rotational_stiffness=p.rotational_stiffness,
                            max_translation_error=p.max_translation_error,
                            max_rotation_error=p.max_rotation_error,
                            collision_force=hw.collision_force,
                            collision_torque=hw.collision_torque, X_ee_tcp=self._X_ee_tcp)
            arm.open()
            opened.append(arm)
            ft = HexE(ft_host, ft_port, timeout=0.5, force_range=hw.ft_force_range,
                      torque_range=hw.ft_torque_range)
            ft.connect(hw.ft_speed_ms, hw.ft_filter)
            opened.append(ft)
            gripper = Robotiq2F85(gripper_port, device_id=hw.gripper_device_id,
                                  timeout=hw.gripper_timeout,
                                  poll_period=hw.gripper_poll_period,
                                  speed=hw.gripper_speed, force=hw.gripper_force)
            gripper.connect()
            opened.append(gripper)
            cameras = self._open_cameras(link)
            opened.extend(cameras)
            if start is not None:
                self._move_to_start(arm, np.asarray(start, dtype=float))
            if self.start_fault is None or self.start_fault[0] == StopCause.START_POSE:
                arm.start_tracking()  # after a reflex franky refuses it: the robot brakes
            if hw.ft_bias_at_start:
                ft.bias()
                self._R_bias = (arm.tcp_pose() @ self._X_tcp_sensor)[:3, :3]
                self._wait_for_bias(ft)
        except BaseException:
            for device in reversed(opened):
                device.close()
            self._stop_cell()
            raise
        self.devices = Devices(arm=arm, ft=ft, gripper=gripper, cameras=cameras, link=link)
        return self.devices

    def _move_to_start(self, arm, X_start: np.ndarray) -> None:
        """R29's start pose, reached or not: the report, and the stop to latch if not."""
        hw = self.hardware
        began, X_from = time.perf_counter(), arm.tcp_pose()
        problem = arm.move_to(X_start, hw.start_speed_factor)
        X = arm.tcp_pose()
        distance, angle = pose_error(X, X_start)
        self.start_pose = {
            "target": pose_to_vector(RigidTransform(X_start)).tolist(),
            "from": pose_to_vector(RigidTransform(X_from)).tolist(),
            "reached": pose_to_vector(RigidTransform(X)).tolist(),
            "error_mm": 1000 * distance, "error_deg": float(np.degrees(angle)),
            "seconds": time.perf_counter() - began, "wall": time.perf_counter()}
        if problem is not None:
            kind, detail = problem
            cause = StopCause.CONNECTION if kind == "connection" else StopCause.REFLEX
            self.start_fault = (cause, f"moving to the start pose: {detail}")
            return
        miss = start_pose_miss(X, X_start, hw.start_tolerance, hw.start_angle_tolerance)
        if miss is not None:
            self.start_fault = (StopCause.START_POSE, miss)

    def _wait_for_bias(self, ft) -> None:
        # The device applies a command within a few milliseconds (OnRobot's client waits
        # 5 ms); samples from before it still carry the old zero.
        deadline = time.perf_counter() + 0.5
        while time.perf_counter() < deadline:
            time.sleep(0.005)
            sample = ft.latest()
            if sample is not None and np.all(np.abs(sample.wrench) < 0.05):
                return

    def _open_cameras(self, link) -> list:
        config, hw = self.config, self.hardware
        if not config.cameras:
            return []
        from forcerft_drake.hardware.cameras import LoopbackCamera, RealSenseCamera

        if link is not None:
            cameras = [LoopbackCamera(link, 0), LoopbackCamera(link, 1)]
        else:
            cameras = [RealSenseCamera(serial, config.camera_width, config.camera_height,
                                       hw.camera_fps)
                       for serial in (hw.camera_ext_serial, hw.camera_wrist_serial)]
        opened = []
        try:
            for camera in cameras:
                camera.connect()
                opened.append(camera)
        except BaseException:
            for camera in opened:
                camera.close()
            raise
        return cameras

    def _start_cell(self):
        """The loopback world: the cell (a SimStation) and the devices (the fakes), each in
        a process of its own; returns the link and the fakes' addresses."""
        import multiprocessing

        from forcerft_drake.hardware.loopback_link import LoopbackLink, run_devices
        from forcerft_drake.stations.loopback_cell import run_cell

        context = multiprocessing.get_context("spawn")
        config = self.config
        link = LoopbackLink(context, (config.camera_width, config.camera_height)
                            if config.cameras else None)
        self._link = link
        cell_end, cell_child = context.Pipe()
        devices_end, devices_child = context.Pipe()
        self._processes = [
            context.Process(target=run_cell, name="forcerft-loopback-cell", daemon=True,
                            args=(self.task, self.init, config, self.hardware, link,
                                  cell_child)),
            context.Process(target=run_devices, name="forcerft-loopback-devices",
                            daemon=True, args=(link, float(self.init.gripper_width),
                                               devices_child,
                                               self.hardware.realtime_priority))]
        for process in self._processes:
            _start_without_main(process)
        timeout = self.hardware.loopback_start_timeout
        messages = []
        for name, end in (("cell", cell_end), ("devices", devices_end)):
            if not end.poll(timeout):
                self._stop_cell()
                raise ForceRFTError(f"the loopback {name} did not start within {timeout:g} s")
            message = end.recv()
            if message[0] != "ready":
                self._stop_cell()
                raise ForceRFTError(f"the loopback {name} failed: {message[1]}")
            messages.append(message)
        _, ft_port, gripper_port = messages[1]
        self._wait_for_camera(link)
        return link, ft_port, gripper_port

    def _wait_for_camera(self, link) -> None:
        if link.image_size is None:
            return
        link.camera_wanted.value = time.perf_counter()
        deadline = time.perf_counter() + 10.0
        while link.image_stamps[2] < 1 and time.perf_counter() < deadline:
            link.camera_wanted.value = time.perf_counter()
            time.sleep(0.01)

    def _stop_cell(self) -> None:
        if not self._processes:
            return
        from forcerft_drake.hardware import fake_franky

        fake_franky.unregister_plant(LOOPBACK_HOST)
        self._link.shutdown()
        for process in self._processes:
            if process.pid is None:  # never started (its start failed)
                continue
            process.join(timeout=5.0)
            if process.is_alive():
                process.terminate()
                process.join(timeout=2.0)
        self._processes = []

    def close(self) -> None:
        if self._prior is not None and hasattr(self._prior, "finish"):
            self._prior.finish()
        if self.devices is not None:
            d = self.devices
            for device in (*d.cameras, d.gripper, d.ft, d.arm):
                try:
                    device.close()
                except Exception:  # noqa: BLE001 - release everything that can be
                    pass
            self.devices = None
        self._stop_cell()
        if getattr(self, "_scheduling", None) is not None:
            from forcerft_drake.hardware.realtime import restore

            restore(self._scheduling)
            self._scheduling = None
        if getattr(self, "_gc_frozen", False):
            gc.unfreeze()
            self._gc_frozen = False
        if getattr(self, "_switch_interval", None) is not None:
            import sys

            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None

    def set_initial_state(self, context) -> None:
        """The real world is where it is: connect to it (SimStation's call, so the episode
        runner treats both stations alike). On a real cell with a human operator, first
        wait for the operator to confirm the scene is back in its initial state (R29); the
        loopback cell starts from its own. Then move the TCP to the sampled start pose, the
        simulation's for the same seed (R29's same initialization protocol)."""
        if not self.loopback and hasattr(self._operator, "prompt_reset"):
            self._operator.prompt_reset()
        self.connect(start=_pose_matrix(self.init.tcp_pose))

    def inject(self, index: int, value: float = 1.0) -> None:
        """Rehearse a fault in the loopback cell (``loopback_link.F_*``), from the cell's
        start on: a fault during the move to the start pose included."""
        if not self._processes:
            raise RuntimeError("faults can be injected in a running loopback cell only")
        self._link.set_fault(index, value)

    # -- reads ------------------------------------------------------------------------------
    def read_tcp(self) -> np.ndarray:
        return self.devices.arm.tcp_pose()

    def read_width(self) -> float:
        width = self.devices.gripper.width()
        return float(self.init.gripper_width if width is None else width)

    def privileged(self, name: str) -> np.ndarray:
        """A loopback-only output of the cell's plant (never given to a policy)."""
        if self.devices is not None and self.devices.link is not None:
            self._last_privileged = self.devices.link.read_privileged()
        value = self._last_privileged.get(name)
        if value is None:
            size = self._privileged_sizes(self.task, self.init)[name]
            return np.zeros(size) if name != "held_object_pose" else np.asarray(
                self.init.objects.get(self.task.held_object, np.zeros(6)), dtype=float)
        return np.asarray(value, dtype=float)

    def referee(self, task):
        """The privileged outcome reads of the episode runner (R28, R29)."""
        return (LoopbackReferee(self) if self.loopback
                else HardwareReferee(self._operator, release=self.close))

    # -- the loop ---------------------------------------------------------------------------
    def latch(self, status, cause: int, detail: str, t: float) -> None:
        self.faults.append({"t": t, "wall": time.perf_counter(), "cause":
                            StopCause.NAMES[cause], "detail": detail,
                            "latched": bool(status[STATUS_PROTECTIVE_STOP] < 0.5)})
        if status[STATUS_PROTECTIVE_STOP] < 0.5:
            status[STATUS_PROTECTIVE_STOP] = 1.0
            status[STATUS_STOP_CAUSE] = cause
            if self.devices is not None:
                try:  # hold where the robot is
                    self.devices.arm.send(self.devices.arm.tcp_pose())
                except Exception:  # noqa: BLE001 - a robot that is gone holds by itself
                    pass

    def stop_detail(self) -> str:
        latched = [f for f in self.faults if f["latched"]]
        return latched[0]["detail"] if latched else ""

    def _check(self, now: float, X: np.ndarray, q, wrench, stale_for: float):
        """(cause, detail) of the first fault found, or None."""
        d, hw, p = self.devices, self.hardware, self.config.impedance
        problem = d.arm.poll()
        if problem is not None:
            kind, detail = problem
            return (StopCause.CONNECTION if kind == "connection" else StopCause.REFLEX), \
                detail
        fault = d.ft.fault()
        if fault is not None:
            return _FT_CAUSES[fault[0]], fault[1]
        sample = d.ft.latest()
        if sample is None or now - sample.received > hw.ft_timeout:
            d.ft.drain()
            sample = d.ft.latest()
        if sample is None or now - sample.received > hw.ft_timeout:
            age = np.inf if sample is None else now - sample.received
            return StopCause.FT_TIMEOUT, f"no F/T sample for {1000 * age:.0f} ms"
        fault = d.gripper.fault()
        if fault is not None:
            return StopCause.GRIPPER, f"{fault[0]}: {fault[1]}"
        if stale_for >= hw.camera_stale_stop:
            return StopCause.CAMERA, f"camera frames stale for {stale_for:.2f} s"
        for name, alive in self._watchdogs:
            if not alive():
                return StopCause.OPERATOR, f"{name} is gone: takeover is impossible"
        if np.linalg.norm(wrench[:3]) > p.max_force:
            return StopCause.FORCE, f"|f| = {np.linalg.norm(wrench[:3]):.1f} N"
        if np.linalg.norm(wrench[3:]) > p.max_torque:
            return StopCause.TORQUE, f"|m| = {np.linalg.norm(wrench[3:]):.2f} N m"
        position = X[:3, 3]
        if np.any(position < p.workspace_lower) or np.any(position > p.workspace_upper):
            return StopCause.WORKSPACE, f"TCP at {np.round(position, 3).tolist()}"
        if q is not None and (np.any(q < self._q_lower) or np.any(q > self._q_upper)):
            return StopCause.JOINT_LIMIT, "joint limit"
        return None

    def _camera_staleness(self, now: float) -> tuple[bool, float]:
        cameras = self.devices.cameras
        if not cameras:
            return False, 0.0
        stale = any(now - camera.stamp() > self.hardware.camera_max_age
                    for camera in cameras)
        if not stale:
            self._stale_since = None
            return False, 0.0
        if self._stale_since is None:
            self._stale_since = now
        return True, now - self._stale_since

    def tick(self, t, target, gripper_target, status, reference, measured):
        """One step of the station: read, check, accept and command (see the module)."""
        d, p = self.devices, self.config.impedance
        now = time.perf_counter()
        X = d.arm.tcp_pose()
        q = d.arm.joint_positions()
        sample = d.ft.latest()
        wrench = measured[7:]
        if sample is not None:
            wrench = compensate(sample.wrench, X, self._X_tcp_sensor, self.hardware.tool_mass,
                                self.hardware.tool_com, self._R_bias)
        width = self.read_width()
        stale, stale_for = self._camera_staleness(now)
        stopped = status[STATUS_PROTECTIVE_STOP] > 0.5
        if not stopped:
            problem = self._check(now, X, q, wrench, stale_for)
            if problem is not None:
                self.latch(status, problem[0], problem[1], t)
                stopped = True
                reference = np.r_[X[:3, 3], RigidTransform(X).rotation().ToQuaternion(
                ).wxyz(), 0.0]
        if not stopped:
            target = np.asarray(target, dtype=float)
            if np.all(np.isfinite(target)) and not stale:
                status[STATUS_ACCEPTED.start:STATUS_ACCEPTED.start + 6] = target
                status[STATUS_REJECTED] = 0.0
            else:
                status[STATUS_REJECTED] = 1.0  # hold the previous accepted target (R4)
            if np.isfinite(gripper_target) and not stale:
                status[6] = float(np.clip(gripper_target, 0.0, d.gripper.stroke))
            X_reference = RigidTransform(_quat(reference[3:7]), reference[:3])
            X_target = RigidTransform(RollPitchYaw(status[3:6]), status[:3])
            X_reference = _step_towards(X_reference, X_target,
                                        p.max_reference_speed * self.period,
                                        p.max_reference_angular_speed * self.period)
            new = np.r_[X_reference.translation(),
                        X_reference.rotation().ToQuaternion().wxyz(), 0.0]
            if not np.array_equal(new, reference) or not self._sent_once:
                d.arm.send(X_reference.GetAsMatrix4())  # franky holds an unchanged one
                self._sent_once = True
            reference = new
            d.gripper.set_width(status[6])
        measured = np.r_[pose_to_vector(RigidTransform(X)), width, wrench]
        return measured, status, reference

    # -- timing -----------------------------------------------------------------------------
    def timing(self) -> dict:
        """Decision-loop timing of the paced run: the lateness of each 10 Hz tick after
        the wall clock's schedule, and overruns (a tick later than a whole period)."""
        extra = {} if self._prior is None else {"prior": self._prior.timing()}
        if self.start_pose is not None:
            extra["start_pose"] = {k: v for k, v in self.start_pose.items() if k != "wall"}
        if len(self.ticks) < 2:
            return {"decisions": len(self.ticks), **extra}
        t = np.array([tick[0] for tick in self.ticks])
        wall = np.array([tick[1] for tick in self.ticks])
        lateness = (wall - wall[0]) - (t - t[0])
        lateness -= min(0.0, lateness.min())
        intervals = np.diff(wall)
        deviation = np.abs(intervals - np.diff(t))
        return {"decisions": len(t), "period_s": DECISION_PERIOD,
                "lateness_ms": {"p50": 1000 * float(np.percentile(lateness, 50)),
                                "p99": 1000 * float(np.percentile(lateness, 99)),
                                "max": 1000 * float(lateness.max())},
                "jitter_ms": {"p50": 1000 * float(np.percentile(deviation, 50)),
                              "p99": 1000 * float(np.percentile(deviation, 99)),
                              "max": 1000 * float(deviation.max())},
                "overruns": int(np.sum(lateness > DECISION_PERIOD)),
                "faults": [{k: v for k, v in f.items() if k != "wall"} for f in self.faults],
                **extra}


def _annotation(operator) -> bool | None:
    return operator.annotation() if hasattr(operator, "annotation") else None


class LoopbackReferee:
    """The episode's outcome from the loopback cell's simulated plant. A human operator's
    failure annotation ends the episode (rehearsing the real cell's); success stays the
    plant's privileged predicate."""

    def __init__(self, station: HardwareStation):
        self._station = station

    def called_off(self) -> bool:
        return _annotation(self._station._operator) is False

    def final_success(self, success: bool, stopped: bool) -> bool:
        return success

    def _state(self) -> dict:
        station = self._station
        if station.devices is not None and station.devices.link is not None:
            station._last_privileged = station.devices.link.read_privileged()
        return station._last_privileged

    def after_advance(self, context) -> None:
        return None  # the cell runs its task's after_advance on its own plant

    def task_state(self, context) -> dict:
        return dict(self._state().get("task_state", {}))

    def is_success(self, state: dict) -> bool:
        return bool(self._state().get("success", False))

    def grasp_offset(self, context):
        state = self._state()
        return np.asarray(state.get("grasp_offset", np.zeros(3))), float(
            state.get("speed", 0.0))


class HardwareReferee:
    """A real cell has no privileged state: the outcome is the human operator's annotation
    (R20). A success annotation ends the episode a success, a failure one ends it for a
    reset (R29); without one it runs to a stop or the time limit, and ``final_success``
    asks the operator. Without a human operator nothing succeeds."""

    def __init__(self, operator=None, release=None):
        self._operator = operator
        self._release = release  # the station's close(): the robot's motion stopped

    def after_advance(self, context) -> None:
        return None

    def task_state(self, context) -> dict:
        return {}

    def is_success(self, state: dict) -> bool:
        return _annotation(self._operator) is True

    def called_off(self) -> bool:
        return _annotation(self._operator) is False

    def final_success(self, success: bool, stopped: bool) -> bool:
        """The verdict after the episode: a protective stop fails it (R29) unasked; an
        unannotated one waits for the operator's answer. The diagram no longer runs, and
        with it the station's watchdogs: the robot's motion is stopped before the wait."""
        if stopped:
            return False
        if _annotation(self._operator) is None and hasattr(self._operator,
                                                            "prompt_annotation"):
            if self._release is not None:
                self._release()
            self._operator.prompt_annotation()
        return _annotation(self._operator) is True

    def grasp_offset(self, context):
        return None, 0.0

"""The loopback cell: a SimStation in its own process, paced to wall-clock time, behind
fakes that speak the real devices' protocols (issue 12, item 4).

- the HEX-E: ``FakeHexE`` on 127.0.0.1 streams the SimStation's contact wrench as the
  sensor would measure it (sensor frame, about the sensor's origin, the tool's weight
  included, a zero offset of its own) over a real UDP socket;
- the 2F-85: ``FakeRobotiq``, pymodbus's RTU server on a pseudo-terminal; a position request
  becomes the SimStation's ``gripper_target``, the status reports its fingers;
  (both run in a third process, ``loopback_link.run_devices``, fed through the link, so
  their answers never wait for a plant step);
- the FR3: the robot's side of the franky stand-in on the ``LoopbackLink``: the reference
  becomes the SimStation's ``tcp_target`` (its impedance controller, with the motion's
  gains, is franky's), its protective stop and franky's collision threshold are reflexes;
- the cameras: the SimStation's renders, at ``loopback_camera_fps`` while someone reads.

It also publishes the task's privileged state (success predicate, grasp, the scripted
operator's inputs) for the episode's referee, which a real cell does not have.

The plant advances in chunks of a few milliseconds towards the wall clock; if it cannot
keep up (a loaded machine) it lags, and the lag is published: the robot looks slow, as a
real one never would, but no device stops talking.
"""

import time
import traceback

import numpy as np

CHUNK = 0.004  # s of simulated time per advance: inputs and outputs refresh this often
PRIVILEGED_PERIOD = 0.05  # s between task-state publications
GRAVITY = np.array([0.0, 0.0, -9.81])
REFLEX_OF_STOP = {1: 1, 2: 1, 3: 3, 4: 4}  # StopCause -> loopback_link.REFLEX_NAMES code
INJECTED_REFLEX, COLLISION_REFLEX = 9, 1


def _cross(a, b):
    return np.cross(a, b)


def displaced(init, held_object: str, offset):
    """``init`` with the TCP, and the object in its hand, moved by ``offset`` (x y z in the
    base frame, r p y about the TCP): where an operator's reset may leave the robot."""
    import dataclasses

    from forcerft_drake.stations.kinematics import pose_to_vector, vector_to_pose

    offset = np.asarray(offset, dtype=float)
    if not np.any(offset):
        return init
    X_tcp = vector_to_pose(init.tcp_pose)
    X_new = X_tcp @ vector_to_pose(np.r_[0.0, 0.0, 0.0, offset[3:]])
    X_new.set_translation(X_new.translation() + offset[:3])
    objects = dict(init.objects)
    if held_object in objects:  # the grasp travels with the hand
        X_object = X_new @ X_tcp.inverse() @ vector_to_pose(objects[held_object])
        objects[held_object] = pose_to_vector(X_object).tolist()
    return dataclasses.replace(init, tcp_pose=pose_to_vector(X_new).tolist(),
                               objects=objects)


class Cell:
    def __init__(self, task, init, config, hardware, link):
        from pydrake.math import RigidTransform, RollPitchYaw
        from pydrake.systems.analysis import Simulator

        from forcerft_drake.stations.kinematics import X_GRIPPER_TCP
        from forcerft_drake.stations.sim_station import TOOL_BODIES, SimStation

        init = displaced(init, task.held_object, hardware.loopback_start_offset)
        self.task, self.init, self.link, self.hardware = task, init, link, hardware
        self._RigidTransform, self._RollPitchYaw = RigidTransform, RollPitchYaw
        self.station = SimStation(task, init, config)
        self.simulator = Simulator(self.station)
        self.context = self.simulator.get_mutable_context()
        self.station.set_initial_state(self.context)
        self.station_context = self.station.GetMyMutableContextFromRoot(self.context)
        self.plant = self.station.plant
        self.plant_context = self.plant.GetMyContextFromRoot(self.context)
        self._tcp_target = np.asarray(init.tcp_pose, dtype=float)
        self._gripper_target = float(init.gripper_command)
        self.station.GetInputPort("tcp_target").FixValue(self.station_context,
                                                         self._tcp_target)
        self.station.GetInputPort("gripper_target").FixValue(self.station_context,
                                                             [self._gripper_target])
        self.simulator.Initialize()
        self._tool = [self.plant.GetBodyByName(name) for name in TOOL_BODIES]
        self._tool_mass = sum(body.default_mass() for body in self._tool)
        self._sensor_body = self.plant.GetBodyByName("gripper_base")  # the HEX-E's frame
        self._X_tcp_sensor = X_GRIPPER_TCP.inverse()
        self._ports = {name: self.station.GetOutputPort(name) for name in
                       ("tcp_state", "wrench", "command_status")}
        self._extra = [name for name in ("held_object_pose", "ink")
                       if self.station.HasOutputPort(name)]
        self._cameras = config.cameras and link.image_size is not None
        self._width = float(init.gripper_width)
        self._reflex = 0
        self._seq = self._recover = 0
        self._collision_force = np.inf
        self._next_privileged = self._next_render = 0.0
        self._next_after_advance = 0.1
        self.lag = 0.0
        self.publish()

    # -- one chunk --------------------------------------------------------------------------
    def apply_commands(self) -> bool:
        from forcerft_drake.hardware import loopback_link as L

        command = self.link.read_command()
        if command[L.C_STOP] > 0.5:
            return False
        if command[L.C_RECOVER] != self._recover:
            self._recover = command[L.C_RECOVER]
            if self._reflex == INJECTED_REFLEX or self._reflex == COLLISION_REFLEX:
                self._reflex = 0  # the simulated controller's own stop stays latched
        gains = command[L.C_GAINS]
        if gains[0] > 0:
            params = self.station.controller.params
            params.translational_stiffness, params.rotational_stiffness = gains[:2]
            params.max_translation_error, params.max_rotation_error = gains[2:4]
        if command[L.C_COLLISION][0] > 0:
            self._collision_force = command[L.C_COLLISION][0]
        if command[L.C_SEQ] != self._seq and not self._reflex:
            self._seq = command[L.C_SEQ]
            X = command[L.C_REFERENCE].reshape(4, 4)
            pose = self._RigidTransform(X)
            self._tcp_target = np.r_[pose.translation(),
                                     self._RollPitchYaw(pose.rotation()).vector()]
        gripper = self.link.gripper_target.value
        if np.isfinite(gripper):
            self._gripper_target = gripper
        if self._reflex:  # a reflex brakes the robot where it is
            self._tcp_target = self._ports["tcp_state"].Eval(self.station_context)[:6]
        self.station.GetInputPort("tcp_target").FixValue(self.station_context,
                                                         self._tcp_target)
        self.station.GetInputPort("gripper_target").FixValue(self.station_context,
                                                             [self._gripper_target])
        faults = np.asarray(self.link.faults[:])
        if faults[L.F_ROBOT_REFLEX] > 0 and not self._reflex:
            self._reflex = INJECTED_REFLEX
            self.link.set_fault(L.F_ROBOT_REFLEX, 0.0)
        return True

    def publish(self) -> None:
        from forcerft_drake.hardware import loopback_link as L
        from forcerft_drake.stations.impedance import STATUS_PROTECTIVE_STOP, STATUS_STOP_CAUSE

        ctx = self.station_context
        s = self._ports["tcp_state"].Eval(ctx)
        w = self._ports["wrench"].Eval(ctx)
        status = self._ports["command_status"].Eval(ctx)
        self._width = float(s[6])
        if not self._reflex and status[STATUS_PROTECTIVE_STOP] > 0.5:
            self._reflex = REFLEX_OF_STOP.get(int(status[STATUS_STOP_CAUSE]), 1)
        if not self._reflex and np.linalg.norm(w[:3]) > self._collision_force:
            self._reflex = COLLISION_REFLEX
        X_tcp = self._RigidTransform(self._RollPitchYaw(s[3:6]), s[:3])
        raw = self._sensor_reading(X_tcp, w)
        q = self.plant.GetPositions(self.plant_context, self.station.arm)
        self.link.publish_robot(self.context.get_time(), X_tcp.GetAsMatrix4(), q,
                                self._reflex, self._width, raw,
                                alive=self.link.faults[L.F_ROBOT_DISCONNECT] <= 0)

    def _sensor_reading(self, X_tcp, w) -> np.ndarray:
        """What the HEX-E measures: the contact wrench on the tool plus the tool's weight,
        about the sensor's origin, in the sensor frame (SimStation's wrench is compensated
        and taken about the TCP in the base frame)."""
        X_sensor = X_tcp @ self._X_tcp_sensor
        p_s, p_t = X_sensor.translation(), X_tcp.translation()
        mass_moment = np.zeros(3)
        for body in self._tool:
            X = self.plant.EvalBodyPoseInWorld(self.plant_context, body)
            mass_moment += body.default_mass() * (X @ body.default_com())
        weight = self._tool_mass * GRAVITY
        f = w[:3] + weight
        m_tcp = w[3:] + _cross(mass_moment / self._tool_mass - p_t, weight)
        m_sensor = m_tcp + _cross(p_t - p_s, f)
        R = X_sensor.rotation().matrix().T
        return np.r_[R @ f, R @ m_sensor]

    def publish_privileged(self, wall: float) -> None:
        task, station, context = self.task, self.station, self.context
        offset, speed = task.grasp_offset(station, context)
        state = task.task_state(station, context)
        data = {"task_state": state, "success": bool(task.is_success(state)),
                "grasp_offset": [float(v) for v in offset], "speed": float(speed),
                "t": float(context.get_time()), "lag": float(self.lag), "wall": wall}
        for name in self._extra:
            data[name] = [float(v) for v in self.station.GetOutputPort(name).Eval(
                self.station_context)]
        self.link.publish_privileged(data)

    def render(self, wall: float) -> None:
        from forcerft_drake.hardware import loopback_link as L

        if (not self._cameras or wall < self._next_render
                or wall - self.link.camera_wanted.value > 1.0
                or self.link.faults[L.F_CAMERA_FREEZE] > 0):
            return
        self._next_render = wall + 1.0 / self.hardware.loopback_camera_fps
        ctx = self.station_context
        ext = np.asarray(self.station.GetOutputPort("camera_ext").Eval(ctx).data)
        wrist = np.asarray(self.station.GetOutputPort("camera_wrist").Eval(ctx).data)
        self.link.publish_images(ext, wrist, time.perf_counter())

    def run(self) -> None:
        wall0, t0 = time.perf_counter(), self.context.get_time()
        while True:
            if not self.apply_commands():
                return
            now = time.perf_counter()
            behind = t0 + (now - wall0) - self.context.get_time()
            if behind < CHUNK / 2:
                time.sleep(min(CHUNK / 2, CHUNK / 2 - behind))
                continue
            self.lag = max(0.0, behind - CHUNK)
            self.simulator.AdvanceTo(self.context.get_time() + min(behind, CHUNK))
            t = self.context.get_time()
            if t >= self._next_after_advance:
                self.task.after_advance(self.station, self.context)
                self._next_after_advance = t + 0.1
            self.publish()
            wall = time.perf_counter()
            self.render(wall)
            if wall >= self._next_privileged:
                self.publish_privileged(wall)
                self._next_privileged = wall + PRIVILEGED_PERIOD

    def close(self) -> None:
        return None


def run_cell(task, init, config, hardware, link, connection) -> None:
    """The cell process's entry point: build, report the fakes' addresses, run until the
    station asks it to stop. An error goes back to the station as one line."""
    from forcerft_drake.hardware.realtime import default_scheduling

    # A child inherits its parent thread's policy: spawned from a real-time thread (a
    # process under `chrt -f`, or one where libfranka raised its thread), the cell, which
    # needs about a core, would hold one and starve the fakes (docs/hardware.md).
    default_scheduling()
    cell = None
    try:
        cell = Cell(task, init, config, hardware, link)
        cell.publish_privileged(time.perf_counter())
        connection.send(("ready",))
        cell.run()
    except Exception as error:  # noqa: BLE001 - reported to the station, not raised here
        detail = traceback.format_exc(limit=3).strip().splitlines()[-1]
        try:
            connection.send(("error", f"{type(error).__name__}: {error}" or detail))
        except OSError:
            pass
    finally:
        if cell is not None:
            cell.close()

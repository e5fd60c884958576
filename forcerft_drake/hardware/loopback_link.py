"""Shared memory between the station's process and the loopback cell's process (issue 12,
item 4): the robot's side of the franky stand-in, the rendered camera frames, the cell's
privileged task state, and the fault switches of the rehearsal.

The F/T sensor and the gripper do not use it: their bytes go over a UDP socket and a serial
line. What goes through here is what franky's C++ library and the cameras' USB would carry.
Every block is a ``multiprocessing`` array with its own lock; the link is created in the
station's process and handed to the cell's ``Process`` at start.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

# Robot state, cell -> station.
R_ALIVE, R_TIME = 0, 1
R_POSE = slice(2, 18)  # end-effector pose, 4x4 row-major
R_Q = slice(18, 25)
R_REFLEX = 25  # 0, or a code of REFLEX_NAMES
R_WIDTH = 26
R_RAW = slice(27, 33)  # the HEX-E's raw reading (sensor frame, tool weight included)
ROBOT_SIZE = 33
# Commands, station -> cell.
C_SEQ = 0
C_REFERENCE = slice(1, 17)  # 4x4 row-major
C_GAINS = slice(17, 21)  # translational, rotational stiffness, translation, rotation clip
C_COLLISION = slice(21, 23)  # force (N), torque (N m)
C_RECOVER = 23  # counter
C_STOP = 24  # 1: the cell shuts down
COMMAND_SIZE = 25
# Fault switches of the rehearsal, station (tests, scripts) -> cell.
F_FT_PAUSE, F_FT_REORDER, F_FT_STATUS, F_FT_SATURATE = 0, 1, 2, 3
F_GRIPPER_SILENT, F_GRIPPER_FAULT = 4, 5
F_ROBOT_REFLEX, F_ROBOT_DISCONNECT, F_CAMERA_FREEZE = 6, 7, 8
FAULT_SIZE = 9
REFLEX_NAMES = {1: "cartesian_reflex", 2: "force_torque_limit_violation",
                3: "cartesian_position_limits_violation", 4: "joint_position_limits_violation",
                9: "injected_reflex"}
PRIVILEGED_BYTES = 1 << 16


class LoopbackLink:
    def __init__(self, context, image_size: tuple[int, int] | None):
        self.robot = context.Array("d", ROBOT_SIZE)
        self.command = context.Array("d", COMMAND_SIZE)
        self.faults = context.Array("d", FAULT_SIZE)
        self.privileged = context.Array("c", PRIVILEGED_BYTES)
        self.image_size = image_size  # (width, height) or None without cameras
        width, height = image_size or (1, 1)
        self.images = context.Array("B", 2 * height * width * 3)
        self.image_stamps = context.Array("d", 3)  # ext, wrist (perf_counter), counter
        self.camera_wanted = context.Value("d", 0.0)
        self.gripper_target = context.Value("d", float("nan"))  # devices -> cell

    # -- the cell's side --------------------------------------------------------------------
    def publish_robot(self, t: float, pose: np.ndarray, q, reflex: int, width: float,
                      raw=None, alive: bool = True) -> None:
        with self.robot.get_lock():
            r = np.frombuffer(self.robot.get_obj())
            if alive:
                r[R_ALIVE] += 1
                r[R_TIME] = t
                r[R_POSE] = np.asarray(pose).reshape(-1)
                r[R_Q] = q
                r[R_REFLEX] = reflex
            r[R_WIDTH] = width
            if raw is not None:
                r[R_RAW] = raw

    # -- the devices' side ------------------------------------------------------------------
    def raw_wrench(self) -> np.ndarray:
        with self.robot.get_lock():
            return np.frombuffer(self.robot.get_obj())[R_RAW].copy()

    def width(self) -> float:
        return self.robot[R_WIDTH]

    def read_command(self) -> np.ndarray:
        with self.command.get_lock():
            return np.frombuffer(self.command.get_obj()).copy()

    def publish_privileged(self, data: dict) -> None:
        raw = json.dumps(data).encode()
        if len(raw) >= PRIVILEGED_BYTES:
            raise ValueError("privileged state too large for the link")
        with self.privileged.get_lock():
            self.privileged.get_obj()[:len(raw) + 1] = raw + b"\0"

    def publish_images(self, ext: np.ndarray, wrist: np.ndarray, stamp: float) -> None:
        with self.images.get_lock():
            buffer = np.frombuffer(self.images.get_obj(), dtype=np.uint8)
            half = buffer.size // 2
            buffer[:half] = ext.reshape(-1)
            buffer[half:] = wrist.reshape(-1)
        with self.image_stamps.get_lock():
            stamps = np.frombuffer(self.image_stamps.get_obj())
            stamps[:2] = stamp
            stamps[2] += 1

    def fault(self, index: int) -> float:
        return self.faults[index]

    # -- the station's side -----------------------------------------------------------------
    def read_robot(self) -> np.ndarray:
        with self.robot.get_lock():
            return np.frombuffer(self.robot.get_obj()).copy()

    def write_reference(self, matrix) -> None:
        with self.command.get_lock():
            c = np.frombuffer(self.command.get_obj())
            c[C_REFERENCE] = np.asarray(matrix, dtype=float).reshape(-1)
            c[C_SEQ] += 1

    def write(self, index, values) -> None:
        with self.command.get_lock():
            np.frombuffer(self.command.get_obj())[index] = values

    def read_privileged(self) -> dict:
        with self.privileged.get_lock():
            raw = bytes(self.privileged.get_obj()).split(b"\0", 1)[0]
        return json.loads(raw) if raw else {}

    def read_image(self, index: int) -> tuple[np.ndarray, float]:
        """Camera ``index`` (0 ext, 1 wrist) as (height, width, 3) and its render time."""
        self.camera_wanted.value = time.perf_counter()
        width, height = self.image_size
        with self.images.get_lock():
            buffer = np.frombuffer(self.images.get_obj(), dtype=np.uint8)
            half = buffer.size // 2
            image = buffer[index * half:(index + 1) * half].reshape(height, width, 3).copy()
        return image, self.image_stamps[index]

    def set_fault(self, index: int, value: float) -> None:
        self.faults[index] = value

    def shutdown(self) -> None:
        self.write(C_STOP, 1.0)


class LinkPlant:
    """The franky stand-in's plant (``fake_franky``) on the link: a SimStation in the
    loopback cell, whose impedance controller runs with the motion's gains."""

    def __init__(self, link: LoopbackLink):
        self.link = link

    def state(self):
        r = self.link.read_robot()
        code = int(r[R_REFLEX])
        reflex = REFLEX_NAMES.get(code, f"reflex_{code}") if code else ""
        return r[R_ALIVE], r[R_POSE].reshape(4, 4), r[R_Q], reflex

    def send_reference(self, matrix) -> None:
        self.link.write_reference(matrix)

    def configure(self, gains: dict) -> None:
        clip_t = gains.get("translational_error_clip") or [0.0]
        clip_r = gains.get("rotational_error_clip") or [0.0]
        self.link.write(C_GAINS, [gains["translational_stiffness"],
                                  gains["rotational_stiffness"], max(clip_t), max(clip_r)])

    def set_collision(self, force: float, torque: float) -> None:
        self.link.write(C_COLLISION, [force, torque])

    def recover(self) -> None:
        with self.link.command.get_lock():
            self.link.command[C_RECOVER] += 1


def run_devices(link: LoopbackLink, width: float, connection, priority: int = 0) -> None:
    """The loopback devices' process: the HEX-E and 2F-85 fakes, fed by the cell's plant
    through the link. Apart from the plant's process so that their answers never wait for
    a plant step (a real sensor and gripper run on their own hardware). ``priority``: the
    station's ``realtime_priority`` (0: the default scheduler, at a raised nice)."""
    import sys

    from forcerft_drake.hardware.fake_hexe import FakeHexE
    from forcerft_drake.hardware.fake_robotiq import FakeRobotiq

    sys.setswitchinterval(0.0002)  # two server threads and this loop: answer promptly
    ft = gripper = None
    try:
        if priority:  # before the fakes' threads start, so that they inherit it
            from forcerft_drake.hardware.realtime import loopback_priority, set_fifo

            set_fifo(loopback_priority(priority))
        else:  # a real sensor and gripper have hardware of their own: keep ahead of jobs
            try:
                os.nice(-10)
            except OSError:
                pass
        ft = FakeHexE(link.raw_wrench, offset=SENSOR_OFFSET)

        def target(value: float) -> None:
            link.gripper_target.value = value

        gripper = FakeRobotiq(activated=True, width=width, width_source=link.width,
                              target_sink=target)
        connection.send(("ready", ft.port, gripper.client_port))
        while link.command[C_STOP] < 0.5:
            faults = np.asarray(link.faults[:])
            if faults[F_FT_PAUSE] > 0:
                ft.pause(faults[F_FT_PAUSE])
                link.set_fault(F_FT_PAUSE, 0.0)
            if faults[F_FT_REORDER] > 0:
                ft.reorder()
                link.set_fault(F_FT_REORDER, 0.0)
            ft.status = int(faults[F_FT_STATUS])
            ft.saturate = faults[F_FT_SATURATE] > 0
            gripper.silent = faults[F_GRIPPER_SILENT] > 0
            gripper.fault = int(faults[F_GRIPPER_FAULT])
            time.sleep(0.002)
    except Exception as error:  # noqa: BLE001 - reported to the station as one line
        try:
            connection.send(("error", f"{type(error).__name__}: {error}"))
        except OSError:
            pass
    finally:
        for device in (ft, gripper):
            if device is not None:
                device.close()


SENSOR_OFFSET = np.array([0.8, -1.1, 2.3, 0.03, -0.02, 0.01])  # a HEX-E's own zero offset

"""Robotiq 2F-85 over Modbus RTU with pymodbus (issue 12, item 2).

The register map (DESIGN.md, "Hardware facts"; Robotiq's Modbus RTU examples): device id 9,
115200 baud 8N1. The robot writes three holding registers at 1000 (function 16): byte 0 the
action request (rACT bit 0, rGTO bit 3), byte 3 the position request (0 open .. 255 closed),
byte 4 the speed, byte 5 the force. It reads three at 2000 (function 3): byte 0 the gripper
status (gACT bit 0, gGTO bit 3, gSTA bits 4-5, gOBJ bits 6-7), byte 2 the fault (gFLT, low
nibble), byte 3 the position request echo, byte 4 the position, byte 5 the current.
Activation writes zeros, then rACT, and polls until gSTA = 3 (the gripper opens and closes
fully while it activates: do it with the gripper empty).

``Robotiq2F85`` polls the status and sends changed targets on its own thread, so the control
loop never waits on the serial line; a request that times out or a non-zero gFLT latches a
fault, which the station turns into a protective stop (issue 12, item 5).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from forcerft_drake.errors import ForceRFTError

DEVICE_ID = 9
BAUDRATE = 115200
ACTION_REGISTER = 1000  # 0x03E8
STATUS_REGISTER = 2000  # 0x07D0
RACT, RGTO = 0x01, 0x08
STROKE = 0.085  # m between the pads fully open (2F-85)
GRIPPER_TIMEOUT, GRIPPER_FAULT = "gripper_timeout", "gripper_fault"


def width_to_count(width: float, stroke: float = STROKE) -> int:
    """Position request of an opening: linear over the stroke, 0 = open, 255 = closed
    (calibrate per gripper: docs/hardware.md)."""
    return int(round(min(max(1.0 - width / stroke, 0.0), 1.0) * 255))


def count_to_width(count: int, stroke: float = STROKE) -> float:
    return stroke * (1.0 - count / 255.0)


def encode_command(position: int, speed: int = 255, force: int = 255, activate: bool = True,
                   go: bool = True) -> list[int]:
    action = (RACT if activate else 0) | (RGTO if go else 0)
    return [action << 8, position & 0xFF, ((speed & 0xFF) << 8) | (force & 0xFF)]


def decode_command(registers) -> dict:
    r0, r1, r2 = registers
    action = r0 >> 8
    return {"rACT": action & RACT, "rGTO": (action & RGTO) >> 3, "position": r1 & 0xFF,
            "speed": r2 >> 8, "force": r2 & 0xFF}


@dataclass
class GripperStatus:
    gACT: int
    gGTO: int
    gSTA: int  # 3: activation complete
    gOBJ: int  # 0 moving, 1/2 object detected opening/closing, 3 at the requested position
    fault: int  # gFLT
    position_request: int
    position: int
    current: int
    received: float = 0.0  # time.perf_counter() of the answer

    @property
    def activated(self) -> bool:
        return self.gSTA == 3

    def width(self, stroke: float = STROKE) -> float:
        return count_to_width(self.position, stroke)


def encode_status(status: GripperStatus) -> list[int]:
    byte0 = (status.gACT & 1) | ((status.gGTO & 1) << 3) | ((status.gSTA & 3) << 4) | (
        (status.gOBJ & 3) << 6)
    return [byte0 << 8, ((status.fault & 0xFF) << 8) | (status.position_request & 0xFF),
            ((status.position & 0xFF) << 8) | (status.current & 0xFF)]


def decode_status(registers, received: float = 0.0) -> GripperStatus:
    r0, r1, r2 = registers
    byte0 = r0 >> 8
    return GripperStatus(gACT=byte0 & 1, gGTO=(byte0 >> 3) & 1, gSTA=(byte0 >> 4) & 3,
                         gOBJ=(byte0 >> 6) & 3, fault=(r1 >> 8) & 0x0F,
                         position_request=r1 & 0xFF, position=r2 >> 8, current=r2 & 0xFF,
                         received=received)


class Robotiq2F85:
    def __init__(self, port: str, *, device_id: int = DEVICE_ID, baudrate: int = BAUDRATE,
                 timeout: float = 0.1, poll_period: float = 0.02, stroke: float = STROKE,
                 speed: int = 255, force: int = 128, activation_timeout: float = 5.0):
        self.port, self.device_id, self.baudrate = port, device_id, baudrate
        self.timeout, self.poll_period, self.stroke = timeout, poll_period, stroke
        self.speed, self.force = speed, force
        self.activation_timeout = activation_timeout
        self._client = None
        self._lock = threading.Lock()
        self._status: GripperStatus | None = None
        self._target: int | None = None
        self._sent: int | None = None
        self._fault: tuple[str, str] | None = None
        self._running = False
        self._thread = None
        self.requests = self.timeouts = 0

    # -- Modbus -----------------------------------------------------------------------------
    def _read(self) -> GripperStatus | None:
        from pymodbus.exceptions import ModbusException

        try:
            response = self._client.read_holding_registers(
                STATUS_REGISTER, count=3, device_id=self.device_id)
        except ModbusException:
            return None
        self.requests += 1
        if response.isError() or len(response.registers) != 3:
            return None
        return decode_status(response.registers, time.perf_counter())

    def _write(self, registers) -> bool:
        from pymodbus.exceptions import ModbusException

        try:
            response = self._client.write_registers(ACTION_REGISTER, registers,
                                                    device_id=self.device_id)
        except ModbusException:
            return False
        self.requests += 1
        return not response.isError()

    def connect(self, activate: bool = True) -> GripperStatus:
        """Open the serial line, read the status and activate if needed; an absent or mute
        gripper is one ForceRFTError line."""
        try:
            from pymodbus import FramerType
            from pymodbus.client import ModbusSerialClient
        except ImportError:
            raise ForceRFTError("the 2F-85 needs pymodbus and pyserial: pip install "
                                "'forcerft_drake[hardware]'") from None
        self._client = ModbusSerialClient(self.port, framer=FramerType.RTU,
                                          baudrate=self.baudrate, bytesize=8, parity="N",
                                          stopbits=1, timeout=self.timeout, retries=0)
        if not self._client.connect():
            self._client = None
            raise ForceRFTError(f"2F-85 on {self.port}: cannot open the serial port")
        status = self._read()
        if status is None:
            self.close()
            raise ForceRFTError(f"2F-85 on {self.port}: no answer from Modbus device "
                                f"{self.device_id} within {self.timeout:g} s")
        if not status.activated:
            if not activate:
                self.close()
                raise ForceRFTError(f"2F-85 on {self.port}: not activated")
            status = self._activate()
        with self._lock:
            self._status = status
            self._target = self._sent = None
        self._running = True
        self._thread = threading.Thread(target=self._poll, name="robotiq-poller",
                                        daemon=True)
        self._thread.start()
        return status

    def _activate(self) -> GripperStatus:
        if not (self._write([0, 0, 0]) and self._write([RACT << 8, 0, 0])):
            self.close()
            raise ForceRFTError(f"2F-85 on {self.port}: the activation request failed")
        deadline = time.monotonic() + self.activation_timeout
        while time.monotonic() < deadline:
            status = self._read()
            if status is not None and status.activated:
                return status
            time.sleep(0.05)
        self.close()
        raise ForceRFTError(f"2F-85 on {self.port}: not activated after "
                            f"{self.activation_timeout:g} s")

    def _poll(self) -> None:
        while self._running:
            started = time.perf_counter()
            with self._lock:
                target = self._target
            if target is not None and target != self._sent:
                if self._write(encode_command(target, self.speed, self.force)):
                    self._sent = target
                else:
                    self._latch(GRIPPER_TIMEOUT, "no answer to a command")
            status = self._read()
            if status is None:
                self.timeouts += 1
                self._latch(GRIPPER_TIMEOUT, f"no status within {self.timeout:g} s")
            else:
                with self._lock:
                    self._status = status
                if status.fault:
                    self._latch(GRIPPER_FAULT, f"gFLT 0x{status.fault:02x}")
            time.sleep(max(0.0, self.poll_period - (time.perf_counter() - started)))

    def _latch(self, kind: str, detail: str) -> None:
        with self._lock:
            if self._fault is None:
                self._fault = (kind, detail)

    # -- what the station uses --------------------------------------------------------------
    def set_width(self, width: float) -> None:
        with self._lock:
            self._target = width_to_count(width, self.stroke)

    def status(self) -> GripperStatus | None:
        with self._lock:
            return self._status

    def width(self) -> float | None:
        status = self.status()
        return None if status is None else status.width(self.stroke)

    def fault(self) -> tuple[str, str] | None:
        with self._lock:
            return self._fault

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def __enter__(self) -> Robotiq2F85:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

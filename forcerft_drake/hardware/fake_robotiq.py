"""A 2F-85 on a pseudo-terminal: pymodbus's own RTU serial server with the gripper's
register map (``hardware.robotiq``), for rehearsal without a gripper and for the tests
(issue 12, item 4).

Transport: **Modbus RTU over a serial line**, not over TCP. Two pseudo-terminals are joined
by a byte pump (a null-modem cable, as ``socat`` would make one); the server opens one end,
the driver the other (``client_port``, a ``/dev/pts/N`` path), so the driver runs the very
serial client it runs on a USB-RS485 adapter.

The finger opening follows the position request at the commanded speed (or, in loopback,
comes from ``width_source()``, the simulated fingers; the request goes to ``target_sink``).
Faults to rehearse (issue 12, item 5): ``silent`` (requests go unanswered: the driver times
out) and ``fault`` (a gFLT code in every status).
"""

from __future__ import annotations

import asyncio
import os
import pty
import select
import threading
import time
import tty
from collections.abc import Callable

from forcerft_drake.hardware.robotiq import (
    ACTION_REGISTER,
    BAUDRATE,
    DEVICE_ID,
    STATUS_REGISTER,
    STROKE,
    GripperStatus,
    count_to_width,
    decode_command,
    encode_status,
    width_to_count,
)

SPEED_RANGE = (0.02, 0.15)  # m/s of the 2F-85 at speed byte 0 and 255
ACTIVATION_TIME = 0.2  # s (a real one takes seconds; the rehearsal needs no more)


class NullModem:
    """Two pseudo-terminals whose masters are joined by a pump thread."""

    def __init__(self):
        self._masters, self._slaves = [], []
        for _ in range(2):
            master, slave = pty.openpty()
            tty.setraw(slave)
            self._masters.append(master)
            self._slaves.append(slave)  # kept open so the pty survives reopening
        self.ports = tuple(os.ttyname(s) for s in self._slaves)
        self._running = True
        self._thread = threading.Thread(target=self._pump, name="null-modem", daemon=True)
        self._thread.start()

    def _pump(self) -> None:
        a, b = self._masters
        while self._running:
            readable, _, _ = select.select([a, b], [], [], 0.05)
            for source, sink in ((a, b), (b, a)):
                if source in readable:
                    try:
                        os.write(sink, os.read(source, 4096))
                    except OSError:
                        return

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=1.0)
        for fd in self._masters + self._slaves:
            os.close(fd)


class FakeRobotiq:
    def __init__(self, *, activated: bool = False, width: float = STROKE,
                 width_source: Callable[[], float] | None = None,
                 target_sink: Callable[[float], None] | None = None,
                 device_id: int = DEVICE_ID, stroke: float = STROKE):
        from pymodbus import FramerType
        from pymodbus.server import ModbusSerialServer
        from pymodbus.simulator import DataType, SimData, SimDevice

        self.stroke = stroke
        self._width_source, self._target_sink = width_source, target_sink
        self._lock = threading.Lock()
        self._activated_at = 0.0 if activated else None
        self._act = 1 if activated else 0
        self._go = 1 if activated else 0
        self._request = width_to_count(width, stroke)
        self._speed = 255
        self._width = width
        self._moved_at = time.perf_counter()
        self.silent = False
        self.fault = 0
        self.commands: list[dict] = []
        self._modem = NullModem()
        server_port, self.client_port = self._modem.ports
        device = SimDevice(id=device_id, simdata=[
            SimData(ACTION_REGISTER, count=3, values=0, datatype=DataType.REGISTERS),
            SimData(STATUS_REGISTER, count=3, values=0, datatype=DataType.REGISTERS)],
            action=self._action)
        self._loop = asyncio.new_event_loop()
        started = threading.Event()

        async def run():
            # pymodbus binds its transport to the loop running at construction.
            self._server = ModbusSerialServer(device, port=server_port, baudrate=BAUDRATE,
                                              framer=FramerType.RTU)
            started.set()
            await self._server.serve_forever()

        def serve():
            asyncio.set_event_loop(self._loop)
            self._loop.run_until_complete(run())

        self._thread = threading.Thread(target=serve, name="fake-robotiq", daemon=True)
        self._thread.start()
        started.wait(5.0)
        time.sleep(0.05)  # the serial transport opens right after the loop starts

    # -- the gripper ------------------------------------------------------------------------
    def _current_width(self, now: float) -> float:
        if self._width_source is not None:
            return float(self._width_source())
        goal = count_to_width(self._request, self.stroke) if self._go else self._width
        speed = SPEED_RANGE[0] + (SPEED_RANGE[1] - SPEED_RANGE[0]) * self._speed / 255
        step = speed * (now - self._moved_at)
        self._width += max(-step, min(step, goal - self._width))
        self._moved_at = now
        return self._width

    def status(self) -> GripperStatus:
        now = time.perf_counter()
        with self._lock:
            width = self._current_width(now)
            activating = self._act and self._activated_at is not None
            done = activating and now - self._activated_at >= ACTIVATION_TIME
            position = width_to_count(width, self.stroke)
            arrived = abs(position - self._request) <= 1
            return GripperStatus(gACT=self._act, gGTO=self._go,
                                 gSTA=3 if done else (1 if activating else 0),
                                 gOBJ=3 if arrived else 0, fault=self.fault,
                                 position_request=self._request, position=position,
                                 current=0)

    async def _action(self, function_code, start_address, address, count, registers,
                      set_values):
        if self.silent:
            await asyncio.sleep(1.0)  # longer than any client timeout: no answer in time
            return None
        offset = address - start_address
        if set_values is not None and address == ACTION_REGISTER and len(set_values) == 3:
            command = decode_command(set_values)
            self.commands.append(command)
            with self._lock:
                self._current_width(time.perf_counter())
                if command["rACT"] and not self._act:
                    self._activated_at = time.perf_counter()
                self._act = command["rACT"]
                if not self._act:
                    self._activated_at = None
                self._go = command["rGTO"]
                self._request, self._speed = command["position"], command["speed"]
            if self._target_sink is not None and command["rGTO"]:
                self._target_sink(count_to_width(command["position"], self.stroke))
        elif set_values is None and address == STATUS_REGISTER:
            registers[offset:offset + 3] = encode_status(self.status())[:count]
        return None

    def close(self) -> None:
        async def stop():
            await self._server.shutdown()

        try:
            asyncio.run_coroutine_threadsafe(stop(), self._loop).result(timeout=2.0)
        except Exception:  # noqa: BLE001 - a server that already stopped
            pass
        self._thread.join(timeout=2.0)
        self._modem.close()

    def __enter__(self) -> FakeRobotiq:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

"""OnRobot HEX-E wrist force/torque sensor over its Ethernet DAQ UDP protocol (R1).

Written by hand: no package speaks it. The wire format (DESIGN.md, "Hardware facts", and
OnRobot's own example client):
- requests to UDP port 49152, 8 bytes big-endian: ``u16 0x1234, u16 command, u32 data``;
  commands stop (0x0000), start streaming (0x0002, data = number of samples, 0 = until
  stopped), bias (0x0042, data 0xFF on / 0x00 off), filter (0x0081, 0 none, 1 500 Hz,
  2 150 Hz, 3 50 Hz, 4 15 Hz, 5 5 Hz, 6 1.5 Hz) and speed (0x0082, data = ms between
  samples: 1000 / data Hz);
- responses, 36 bytes big-endian: ``u32 sequence, u32 sample counter, u32 status, i32 Fx Fy
  Fz Tx Ty Tz``; force = counts / 10000 N, torque = counts / 100000 N m; a non-zero status
  is an error.

``HexE`` streams on a receiver thread and keeps the newest accepted sample with its arrival
time. It latches the faults the station turns into a protective stop (issue 12, item 5):
a packet whose sequence goes backwards (dropped, and latched as out of order), a non-zero
status, a value at or beyond the sensor's range. A gap longer than the station's timeout is
judged by the caller from ``latest().received``. Nothing here raises once streaming runs:
a dead sensor shows as an old sample, never as an exception in the control loop.
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from dataclasses import dataclass

import numpy as np

from forcerft_drake.errors import ForceRFTError

PORT = 49152
HEADER = 0x1234
CMD_STOP, CMD_START, CMD_BIAS, CMD_FILTER, CMD_SPEED = 0x0000, 0x0002, 0x0042, 0x0081, 0x0082
BIAS_ON, BIAS_OFF = 0xFF, 0x00
FORCE_DIV, TORQUE_DIV = 10000.0, 100000.0
REQUEST = struct.Struct(">HHI")
RESPONSE = struct.Struct(">III6i")
SCALE = np.array([FORCE_DIV] * 3 + [TORQUE_DIV] * 3)
INT32 = 2**31 - 1

# Latched fault kinds (the station maps them to its stop causes).
FAULT_ORDER, FAULT_STATUS, FAULT_RANGE = "ft_order", "ft_status", "ft_range"


def encode_request(command: int, data: int = 0) -> bytes:
    return REQUEST.pack(HEADER, command, data)


def decode_request(packet: bytes) -> tuple[int, int]:
    """(command, data) of an 8-byte request; ValueError if it is not one."""
    if len(packet) != REQUEST.size:
        raise ValueError(f"a request is {REQUEST.size} bytes, got {len(packet)}")
    header, command, data = REQUEST.unpack(packet)
    if header != HEADER:
        raise ValueError(f"bad header 0x{header:04x}")
    return command, data


def encode_response(sequence: int, sample: int, status: int, wrench) -> bytes:
    """36 bytes of a response; the wrench (N, N m) is rounded to counts and clipped to the
    int32 range as the sensor's fixed-point format would be."""
    counts = np.clip(np.rint(np.asarray(wrench, dtype=float) * SCALE), -INT32 - 1, INT32)
    return RESPONSE.pack(sequence & 0xFFFFFFFF, sample & 0xFFFFFFFF, status & 0xFFFFFFFF,
                         *(int(c) for c in counts))


@dataclass
class FtSample:
    sequence: int
    sample: int
    status: int
    wrench: np.ndarray  # fx fy fz (N) tx ty tz (N m), sensor frame, as the sensor sends it
    received: float  # time.perf_counter() at arrival

    def to_dict(self) -> dict:
        fx, fy, fz, tx, ty, tz = (float(v) for v in self.wrench)
        return {"fx": fx, "fy": fy, "fz": fz, "tx": tx, "ty": ty, "tz": tz,
                "sequence": self.sequence, "sample": self.sample, "status": self.status}


def decode_response(packet: bytes, received: float | None = None) -> FtSample:
    if len(packet) != RESPONSE.size:
        raise ValueError(f"a response is {RESPONSE.size} bytes, got {len(packet)}")
    sequence, sample, status, *counts = RESPONSE.unpack(packet)
    return FtSample(sequence, sample, status, np.asarray(counts, dtype=float) / SCALE,
                    time.perf_counter() if received is None else received)


def _behind(sequence: int, last: int) -> bool:
    """Whether ``sequence`` comes before ``last`` (u32 arithmetic, wrap-safe)."""
    return 0 < ((last - sequence) & 0xFFFFFFFF) < 2**31


class HexE:
    """A streaming HEX-E. ``connect`` sets speed and filter, starts streaming and waits for
    the first sample; an unanswered sensor is one ForceRFTError line (issue 12: a wrong
    address or an absent device fails before anything moves)."""

    def __init__(self, host: str, port: int = PORT, *, timeout: float = 0.5,
                 force_range: float = 200.0, torque_range: float = 10.0):
        self.host, self.port, self.timeout = host, port, timeout
        self.force_range, self.torque_range = force_range, torque_range
        self._socket: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self._receiving = threading.Lock()
        self._running = False
        self._latest: FtSample | None = None
        self._fault: tuple[str, str] | None = None
        self.received = self.dropped_out_of_order = self.status_errors = 0
        self.out_of_range = 0
        self.latencies: list[float] | None = None  # arrival times, when a benchmark asks

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def connect(self, speed_ms: int = 1, filter_code: int = 0) -> FtSample:
        """Open the socket, configure, start streaming; returns the first sample."""
        try:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.connect((self.host, self.port))
        except (OSError, UnicodeError) as error:
            raise ForceRFTError(f"HEX-E at {self.address}: {error.strerror or error}"
                                ) from None
        sock.settimeout(self.timeout)
        self._socket = sock
        first = None
        try:
            for command, data in ((CMD_STOP, 0), (CMD_SPEED, speed_ms),
                                  (CMD_FILTER, filter_code), (CMD_START, 0)):
                sock.send(encode_request(command, data))
            first = self._receive_first()
        except OSError as error:
            detail = error.strerror or type(error).__name__
            first = None
        else:
            detail = f"no answer within {self.timeout:g} s"
        if first is None:
            self.close()
            raise ForceRFTError(f"HEX-E at {self.address}: {detail} (is it powered and "
                                "wired? check with forcerft probe-ft)")
        self._accept(first)
        self._running = True
        self._thread = threading.Thread(target=self._receive, name="hexe-receiver",
                                        daemon=True)
        self._thread.start()
        return first

    def _receive_first(self) -> FtSample | None:
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            try:
                packet = self._socket.recv(64)
            except TimeoutError:
                return None
            try:
                return decode_response(packet)
            except ValueError:
                continue  # not a response (a stray datagram): keep waiting
        return None

    def command(self, command: int, data: int = 0) -> None:
        if self._socket is not None:
            try:
                self._socket.send(encode_request(command, data))
            except OSError:
                pass  # a dead link shows as a stale sample, judged by the station

    def bias(self, on: bool = True) -> None:
        """The sensor's own bias: it subtracts the reading at this moment from the samples
        that follow (OnRobot's client waits 5 ms for a command to take effect)."""
        self.command(CMD_BIAS, BIAS_ON if on else BIAS_OFF)

    def _accept(self, sample: FtSample) -> None:
        fault = None
        if sample.status != 0:
            self.status_errors += 1
            fault = (FAULT_STATUS, f"status 0x{sample.status:08x}")
        w = sample.wrench
        if (not np.all(np.isfinite(w)) or np.any(np.abs(w[:3]) >= self.force_range)
                or np.any(np.abs(w[3:]) >= self.torque_range)):
            self.out_of_range += 1
            fault = fault or (FAULT_RANGE, "reading at or beyond the sensor's range "
                              f"({self.force_range:g} N, {self.torque_range:g} N m)")
        with self._lock:
            if fault is not None and self._fault is None:
                self._fault = fault
            if fault is None:
                self._latest = sample
            self.received += 1

    def _handle(self, packet: bytes) -> None:
        """Judge and keep one packet; the caller holds ``_receiving``."""
        now = time.perf_counter()
        try:
            sample = decode_response(packet, now)
        except ValueError:
            return
        if self.latencies is not None:
            self.latencies.append((sample.sequence, now))
        last = self._latest
        if last is not None and _behind(sample.sequence, last.sequence):
            self.dropped_out_of_order += 1
            with self._lock:
                if self._fault is None:
                    self._fault = (FAULT_ORDER, f"sequence {sample.sequence} after "
                                   f"{last.sequence}")
            return
        if last is not None and sample.sequence == last.sequence:
            return
        self._accept(sample)

    def _receive(self) -> None:
        # A packet is taken from the socket and judged under one lock, by this thread or
        # by drain(): a thread preempted between the two (the GIL, a busy core) would
        # otherwise judge its older packet after drain() had judged newer ones, a false
        # out-of-order fault. The wait for data is outside the lock, so drain() never
        # waits for it.
        sock = self._socket
        while self._running:
            try:
                ready = select.select([sock], [], [], 0.05)[0]
            except (OSError, ValueError):  # closed under us
                return
            if not ready:
                continue
            with self._receiving:
                try:
                    packet = sock.recv(64, socket.MSG_DONTWAIT)
                except BlockingIOError:
                    continue  # drain() took it
                except OSError:
                    if not self._running:
                        return
                    packet = None
                if packet is not None:
                    self._handle(packet)
            if packet is None:
                time.sleep(0.005)  # ICMP unreachable from a vanished sensor: keep trying

    def drain(self) -> None:
        """Process what waits in the socket now, in the caller's thread: before judging a
        gap, so that a receiver thread that was not scheduled is not taken for a silent
        sensor."""
        sock = self._socket
        if sock is None:
            return
        with self._receiving:
            # A zero-timeout poll first: on a socket with a timeout, recv() itself would
            # wait for the timeout when nothing is there.
            while select.select([sock], [], [], 0)[0]:
                try:
                    packet = sock.recv(64, socket.MSG_DONTWAIT)
                except OSError:
                    return
                self._handle(packet)

    def latest(self) -> FtSample | None:
        with self._lock:
            return self._latest

    def fault(self) -> tuple[str, str] | None:
        """The first latched fault (kind, detail), or None."""
        with self._lock:
            return self._fault

    def clear_fault(self) -> None:
        with self._lock:
            self._fault = None

    def close(self) -> None:
        self._running = False
        if self._socket is not None:
            try:
                self._socket.send(encode_request(CMD_STOP))
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> HexE:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def probe(host: str, port: int = PORT, samples: int = 10, timeout: float = 1.0,
          speed_ms: int = 1, filter_code: int = 0):
    """Yield ``samples`` samples of a HEX-E (``forcerft probe-ft``); ForceRFTError if it
    does not answer. Samples are read in order of arrival, out-of-order ones included, so
    that a wiring problem shows as it is."""
    sensor = HexE(host, port, timeout=timeout, force_range=np.inf, torque_range=np.inf)
    first = sensor.connect(speed_ms, filter_code)
    sensor._running = False  # read synchronously here rather than on the thread
    sensor._thread.join(timeout=1.0)
    try:
        yield first
        sock = sensor._socket
        sock.settimeout(timeout)
        for _ in range(samples - 1):
            try:
                packet = sock.recv(64)
            except (TimeoutError, OSError):
                raise ForceRFTError(f"HEX-E at {sensor.address}: streaming stopped (no "
                                    f"sample within {timeout:g} s)") from None
            try:
                yield decode_response(packet)
            except ValueError:
                continue
    finally:
        sensor.close()

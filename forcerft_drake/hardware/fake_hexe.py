"""A HEX-E on the loopback interface: a UDP server speaking the Ethernet DAQ protocol of
``hardware.hexe`` (issue 12, item 4), for rehearsal without a sensor and for the tests.

It answers the same requests (stop, start with a sample count, bias, filter, speed) and
streams 36-byte responses to the address that sent the last request, at 1000 / speed Hz on
its own thread. The readings come from ``source()``: the raw sensor-frame wrench (N, N m),
e.g. a SimStation's contact wrench with the tool's weight (stations.loopback_cell). The
bias command subtracts the reading at that moment, as the device does.

Faults to rehearse (issue 12, item 5), each set from any thread: ``pause(seconds)`` stops
the stream, ``reorder()`` sends the next two packets swapped, ``status`` is sent in every
packet while non-zero, ``saturate`` replaces the readings by the sensor's full scale.
``sent`` keeps (sequence, send time) when ``log_sends`` is set, for latency benchmarks.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from collections.abc import Callable

import numpy as np

from forcerft_drake.hardware.hexe import (
    BIAS_ON,
    CMD_BIAS,
    CMD_FILTER,
    CMD_SPEED,
    CMD_START,
    CMD_STOP,
    INT32,
    SCALE,
    decode_request,
    encode_response,
)


class FakeHexE:
    def __init__(self, source: Callable[[], np.ndarray] | None = None, host: str = "127.0.0.1",
                 port: int = 0, offset=None, log_sends: bool = False):
        self._source = source or (lambda: np.zeros(6))
        # A sensor's own zero offset, which only a bias removes.
        self._offset = np.zeros(6) if offset is None else np.asarray(offset, dtype=float)
        self._bias = np.zeros(6)
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._socket.bind((host, port))
        self.host, self.port = self._socket.getsockname()
        self.speed_ms, self.filter_code = 10, 4  # the device's defaults until configured
        self._client = None
        self._remaining = 0  # samples left to stream; -1 until stopped
        self._sequence = self._sample = 0
        self._lock = threading.Lock()
        self._running = True
        self.paused_until = 0.0
        self.status = 0
        self.saturate = False
        self._reorder = False
        self.log_sends = log_sends
        self.sent: list[tuple[int, float]] = []
        self.requests: list[tuple[int, int]] = []
        self._thread = threading.Thread(target=self._serve, name="fake-hexe", daemon=True)
        self._thread.start()

    # -- faults -----------------------------------------------------------------------------
    def pause(self, seconds: float) -> None:
        self.paused_until = time.perf_counter() + seconds

    def reorder(self) -> None:
        self._reorder = True

    # -- the device -------------------------------------------------------------------------
    def reading(self) -> np.ndarray:
        if self.saturate:
            return np.r_[np.full(3, (INT32 - 1) / SCALE[0]), np.full(3, (INT32 - 1) / SCALE[3])]
        return np.asarray(self._source(), dtype=float) + self._offset - self._bias

    def _handle(self, packet: bytes, address) -> None:
        try:
            command, data = decode_request(packet)
        except ValueError:
            return  # the device ignores what it does not understand
        self.requests.append((command, data))
        with self._lock:
            self._client = address
            if command == CMD_START:
                self._remaining = data if data > 0 else -1
            elif command == CMD_STOP:
                self._remaining = 0
            elif command == CMD_BIAS:
                self._bias = (np.asarray(self._source(), dtype=float) + self._offset
                              if data == BIAS_ON else np.zeros(6))
            elif command == CMD_SPEED and data > 0:
                self.speed_ms = data
            elif command == CMD_FILTER:
                self.filter_code = data

    def _serve(self) -> None:
        next_send = time.perf_counter()
        held = None  # a packet kept back to be sent after its successor (reorder)
        while self._running:
            now = time.perf_counter()
            wait = max(0.0, next_send - now) if self._remaining else 0.05
            readable, _, _ = select.select([self._socket], [], [], wait)
            if readable:
                try:
                    packet, address = self._socket.recvfrom(64)
                except OSError:
                    if not self._running:
                        return
                    continue
                self._handle(packet, address)
                continue
            if not self._remaining or self._client is None:
                next_send = time.perf_counter()
                continue
            period = self.speed_ms / 1000.0
            now = time.perf_counter()
            # The sample counter runs at the sensor's rate; a late send skips samples.
            self._sample += max(1, round((now - next_send) / period) + 1)
            next_send = max(next_send + period, now)
            if now < self.paused_until:
                continue
            self._sequence += 1
            packet = encode_response(self._sequence, self._sample, self.status,
                                     self.reading())
            if self._reorder and held is None:
                held, self._reorder = packet, False
                continue
            self._send(packet, now)
            if held is not None:
                self._send(held, now)
                held = None
            if self._remaining > 0:
                self._remaining -= 1

    def _send(self, packet: bytes, now: float) -> None:
        try:
            self._socket.sendto(packet, self._client)
        except OSError:
            return  # the client went away; the device keeps streaming into the void
        if self.log_sends:
            self.sent.append((int.from_bytes(packet[:4], "big"), time.perf_counter()))

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=1.0)
        self._socket.close()

    def __enter__(self) -> FakeHexE:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

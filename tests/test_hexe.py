"""The HEX-E driver against the loopback fake over a real UDP socket (issue 12, items 2-5;
R1: the wrist wrench every policy input sees)."""

import json
import time

import numpy as np
import pytest

from forcerft_drake.cli import main
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.hardware.fake_hexe import FakeHexE
from forcerft_drake.hardware.hexe import (
    CMD_BIAS,
    CMD_SPEED,
    CMD_START,
    FAULT_ORDER,
    FAULT_RANGE,
    FAULT_STATUS,
    RESPONSE,
    HexE,
    decode_request,
    decode_response,
    encode_request,
    encode_response,
)

WRENCH = np.array([1.25, -2.5, 10.0, 0.125, -0.0625, 0.03125])


def wait_for(predicate, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.002)
    return False


def test_wire_format_is_the_ethernet_daq_one():
    # 8-byte big-endian request: 0x1234, command, data (OnRobot's example client).
    assert encode_request(CMD_START, 0) == bytes.fromhex("1234000200000000")
    assert encode_request(CMD_BIAS, 0xFF) == bytes.fromhex("12340042000000ff")
    assert decode_request(bytes.fromhex("1234008200000002")) == (CMD_SPEED, 2)
    with pytest.raises(ValueError):
        decode_request(bytes.fromhex("4321000200000000"))
    # 36-byte response; force counts / 10000 = N, torque counts / 100000 = N m.
    packet = encode_response(7, 9, 0, WRENCH)
    assert len(packet) == RESPONSE.size == 36
    assert packet[12:16] == (12500).to_bytes(4, "big", signed=True)
    assert packet[24:28] == (12500).to_bytes(4, "big", signed=True)
    sample = decode_response(packet)
    assert (sample.sequence, sample.sample, sample.status) == (7, 9, 0)
    np.testing.assert_allclose(sample.wrench, WRENCH, atol=1e-5)


def test_streams_the_fake_readings_at_the_requested_rate():
    with FakeHexE(lambda: WRENCH) as fake, HexE("127.0.0.1", fake.port) as sensor:
        first = sensor.connect(speed_ms=2)
        np.testing.assert_allclose(first.wrench, WRENCH, atol=1e-5)
        assert fake.speed_ms == 2
        start, before = time.perf_counter(), sensor.received
        time.sleep(0.3)
        count, elapsed = sensor.received - before, time.perf_counter() - start
        # 500 Hz: one sample per 2 ms of the time that really passed (a loaded machine
        # sleeps longer than asked, and may lose a few samples, never send extra ones).
        assert 0.66 * elapsed / 0.002 <= count <= elapsed / 0.002 + 5
        latest = sensor.latest()
        assert time.perf_counter() - latest.received < 0.05
        assert sensor.fault() is None


def test_bias_zeroes_the_reading_including_the_sensor_offset():
    reading = WRENCH.copy()
    with FakeHexE(lambda: reading, offset=[0.5, 0.5, -1.0, 0.01, 0, 0]) as fake, \
            HexE("127.0.0.1", fake.port) as sensor:
        sensor.connect()
        np.testing.assert_allclose(sensor.latest().wrench, WRENCH + [0.5, 0.5, -1, .01, 0, 0],
                                   atol=1e-4)
        sensor.bias()
        assert wait_for(lambda: np.allclose(sensor.latest().wrench, 0, atol=1e-4))
        reading[2] += 3.0  # a push after the bias shows as it is
        assert wait_for(lambda: abs(sensor.latest().wrench[2] - 3.0) < 1e-4)


def test_no_answer_is_one_line_before_anything_streams():
    with FakeHexE() as fake:
        port = fake.port
    with pytest.raises(ForceRFTError, match=r"HEX-E at 127\.0\.0\.1:\d+: .*probe-ft"):
        HexE("127.0.0.1", port, timeout=0.3).connect()
    with pytest.raises(ForceRFTError, match="HEX-E at no.such.host.invalid"):
        HexE("no.such.host.invalid", 49152, timeout=0.3).connect()


@pytest.mark.parametrize("fault", ["order", "status", "range"])
def test_faults_are_latched_and_bad_samples_never_accepted(fault):
    """Issue 12 item 5: out-of-order packets, a non-zero status, a saturated reading."""
    with FakeHexE(lambda: WRENCH) as fake, HexE("127.0.0.1", fake.port) as sensor:
        sensor.connect()
        time.sleep(0.02)
        assert sensor.fault() is None
        if fault == "order":
            fake.reorder()
        elif fault == "status":
            fake.status = 0x40
        else:
            fake.saturate = True
        assert wait_for(lambda: sensor.fault() is not None)
        kind, _ = sensor.fault()
        assert kind == {"order": FAULT_ORDER, "status": FAULT_STATUS, "range": FAULT_RANGE}[
            fault]
        latest = sensor.latest()
        assert latest.status == 0 and np.allclose(latest.wrench, WRENCH, atol=1e-5)
        if fault == "order":
            assert sensor.dropped_out_of_order == 1


def test_a_pause_shows_as_an_old_sample():
    with FakeHexE(lambda: WRENCH) as fake, HexE("127.0.0.1", fake.port) as sensor:
        sensor.connect()
        time.sleep(0.02)
        fake.pause(0.15)
        time.sleep(0.08)
        assert time.perf_counter() - sensor.latest().received > 0.05
        assert wait_for(lambda: time.perf_counter() - sensor.latest().received < 0.01, 1.0)


def test_probe_ft_prints_json_samples(capsys):
    with FakeHexE(lambda: WRENCH) as fake:
        assert main(["probe-ft", "--host", "127.0.0.1", "--port", str(fake.port),
                     "--samples", "5", "--json"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 5
    rows = [json.loads(line) for line in lines]
    assert [r["sequence"] for r in rows] == sorted(r["sequence"] for r in rows)
    assert set(rows[0]) >= {"fx", "fy", "fz", "tx", "ty", "tz", "sequence", "status"}
    assert rows[0]["fz"] == pytest.approx(10.0) and rows[0]["status"] == 0


def test_probe_ft_without_an_answer_exits_2_with_one_line(capsys):
    with FakeHexE() as fake:
        port = fake.port
    assert main(["probe-ft", "--host", "127.0.0.1", "--port", str(port), "--timeout",
                 "0.3"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and captured.err.startswith("forcerft: error: HEX-E")

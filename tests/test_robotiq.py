"""The 2F-85 driver against pymodbus's RTU serial server on a pseudo-terminal null modem
(issue 12, items 2, 4 and 5)."""

import time

import pytest

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.hardware.fake_robotiq import FakeRobotiq
from forcerft_drake.hardware.robotiq import (
    GRIPPER_FAULT,
    GRIPPER_TIMEOUT,
    Robotiq2F85,
    count_to_width,
    decode_command,
    decode_status,
    encode_command,
    encode_status,
    width_to_count,
)


def wait_for(predicate, timeout=3.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return False


def test_register_layout_matches_robotiqs_examples():
    # "close with full speed and force": 09 10 03 E8 00 03 06 | 09 00 00 FF FF FF
    assert encode_command(0xFF, 0xFF, 0xFF) == [0x0900, 0x00FF, 0xFFFF]
    assert decode_command([0x0900, 0x00FF, 0xFFFF]) == {
        "rACT": 1, "rGTO": 1, "position": 255, "speed": 255, "force": 255}
    # "closing complete": 09 03 06 | B9 00 00 FF BD 00
    status = decode_status([0xB900, 0x00FF, 0xBD00])
    assert (status.gACT, status.gGTO, status.gSTA, status.gOBJ) == (1, 1, 3, 2)
    assert (status.fault, status.position_request, status.position) == (0, 0xFF, 0xBD)
    assert encode_status(status) == [0xB900, 0x00FF, 0xBD00]
    assert width_to_count(0.085) == 0 and width_to_count(0.0) == 255
    assert count_to_width(width_to_count(0.02)) == pytest.approx(0.02, abs=0.0004)


def test_activation_and_a_move_over_the_serial_line():
    with FakeRobotiq(activated=False, width=0.085) as fake:
        with Robotiq2F85(fake.client_port, poll_period=0.01) as gripper:
            status = gripper.connect()
            assert status.activated
            # Zeros first, then rACT (Robotiq's activation sequence).
            assert [c["rACT"] for c in fake.commands[:2]] == [0, 1]
            gripper.set_width(0.03)
            assert wait_for(lambda: abs(gripper.width() - 0.03) < 0.001)
            assert fake.commands[-1]["rGTO"] == 1
            assert gripper.fault() is None


def test_absent_gripper_is_one_line():
    with pytest.raises(ForceRFTError, match="2F-85 on /dev/no-such-port: cannot open"):
        Robotiq2F85("/dev/no-such-port").connect()
    with FakeRobotiq(activated=True) as fake:
        fake.silent = True
        with pytest.raises(ForceRFTError, match="no answer from Modbus device 9"):
            Robotiq2F85(fake.client_port, timeout=0.1).connect()


@pytest.mark.parametrize("fault", ["timeout", "fault_bit"])
def test_timeouts_and_fault_bits_are_latched(fault):
    """Issue 12 item 5: a Modbus timeout or a gFLT code becomes a latched fault."""
    with FakeRobotiq(activated=True) as fake, \
            Robotiq2F85(fake.client_port, timeout=0.1, poll_period=0.01) as gripper:
        gripper.connect()
        time.sleep(0.05)
        assert gripper.fault() is None
        if fault == "timeout":
            fake.silent = True
        else:
            fake.fault = 0x0E  # overcurrent
        assert wait_for(lambda: gripper.fault() is not None, 2.0)
        kind, detail = gripper.fault()
        assert kind == (GRIPPER_TIMEOUT if fault == "timeout" else GRIPPER_FAULT)
        if fault == "fault_bit":
            assert "0x0e" in detail

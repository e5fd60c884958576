"""Human demonstrations (issue 15 item 3): the teleop controller, where the TeleopOperator's
target is the command through the SafetyFilter (R4), and `forcerft collect-demos` with a
human demonstrator, on the simulated station and on the paced loopback cell, in the expert
demonstrations' LeRobotDataset v3 format. Only episodes the human annotates a success are
kept (R20's keys, R30); bad input is one line and nothing is written."""

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from forcerft_drake import episode
from forcerft_drake.cli import main
from forcerft_drake.demos import collect_demos, dataset_features
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.hardware.teleop_devices import RecordedReports
from forcerft_drake.scenario import OperatorSection, Scenario, load_scenario
from forcerft_drake.systems.safety_filter import SafetyLimits
from forcerft_drake.systems.teleop_operator import TeleopOperator

ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = ROOT / "diagrams/hardware_loopback/plug_insertion.yaml"
IDLE = (np.zeros(6), (0, 0, 0, 0))
RIGHT = (np.r_[1.0, 0, 0, 0, 0, 0], (0, 0, 0, 0))  # full deflection along base x
SUCCESS = (np.zeros(6), (0, 0, 1, 0))  # y / button 2
FAILURE = (np.zeros(6), (0, 0, 0, 1))  # n / button 3


def _frames(dataset: Path) -> pd.DataFrame:
    files = sorted((dataset / "data").rglob("*.parquet"))
    return pd.concat(pd.read_parquet(path) for path in files)


def test_direct_teleop_is_in_control_from_the_start_and_ignores_held_buttons():
    """The demonstrator drives from the first decision, from the initial command (the
    SafetyFilter's first reference), never hands back (no takeover toggles), and a button
    already down at the first report is no press (R20)."""
    initial = np.array([0.5, 0.0, 0.2, np.pi, 0.0, 0.0, 0.0])
    measured = initial + [0.01, 0, 0, 0, 0, 0, 0.02]
    held = (np.zeros(6), (1, 0, 1, 0))  # takeover and success held from before
    operator = TeleopOperator(initial, RecordedReports([held, held, RIGHT, (np.zeros(6),
                                                                           (1, 0, 0, 0))]),
                              direct=True)
    builder = DiagramBuilder()
    builder.AddSystem(operator)
    for name, value in (("tcp_state", measured), ("wrench", np.zeros(6))):
        builder.Connect(builder.AddSystem(ConstantVectorSource(value)).get_output_port(),
                        operator.GetInputPort(name))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.35)
    context = operator.GetMyContextFromRoot(simulator.get_context())
    target = operator.GetOutputPort("target").Eval(context)
    assert operator.GetOutputPort("takeover").Eval(context)[0] == 1
    assert target[0] == pytest.approx(initial[0] + 0.05 * 0.1)  # one decision of RIGHT
    np.testing.assert_array_equal(target[1:], initial[1:])  # not the measured gripper
    assert operator.annotation() is None and operator.takeovers() == 0


def test_teleop_needs_a_human_device_and_a_hardware_station_a_human(tmp_path, capsys):
    with pytest.raises(ForceRFTError, match=r"yaml: operator\.kind: the teleop controller is "
                       "driven by a human device"):
        load_scenario(LOOPBACK, {"controller": "teleop", "operator.kind": "scripted"})
    for argv, message in (
            ([str(LOOPBACK)], "a hardware station has no scripted expert"),
            ([str(LOOPBACK), "--set", "controller=teleop"], "operator.kind: the teleop "
             "controller is driven by a human device (spacemouse or keyboard), not none"),
            ([str(LOOPBACK), "--operator", "keyboard", "--fixture-error", "0.001"],
             "only the scripted expert perceives a fixture")):
        out = tmp_path / "demos"
        assert main(["collect-demos", *argv, "--episodes", "1", "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and message in err, err
        assert not out.exists()


def test_an_absent_device_is_one_line_and_nothing_is_written(tmp_path, capsys, monkeypatch):
    def absent(section):
        raise ForceRFTError("no SpaceMouse found (pyspacemouse.open() failed)")

    monkeypatch.setattr(episode, "open_operator_device", absent)
    out = tmp_path / "demos"
    assert main(["collect-demos", "--task", "plug_insertion", "--operator", "spacemouse",
                 "--episodes", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no SpaceMouse" in err and not out.exists()


def test_teleoperated_demonstrations_in_simulation(tmp_path, monkeypatch):
    """On the SimStation: a failure annotation discards the attempt, a success annotation
    keeps it (R30); the action is the SafetyFilter's accepted command (R4), here clamped
    to its per-decision step, labelled as the expert's (the response one frame later);
    the plant's own verdict is recorded beside the annotation."""
    reports = [IDLE, FAILURE, IDLE] + [IDLE] * 2 + [RIGHT] * 2 + [IDLE] * 3 + [SUCCESS]
    monkeypatch.setattr(episode, "open_operator_device",
                        lambda section: RecordedReports(reports))
    limits = SafetyLimits()
    scenario = Scenario(task="plug_insertion", controller="teleop", limits=limits,
                        operator=OperatorSection(kind="keyboard", max_speed=0.4))
    out = tmp_path / "demos"
    summary = collect_demos(scenario, 1, out, first_seed=3)
    assert summary.seeds_failed == [3] and summary.seeds_kept == [4]
    assert summary.demonstrator == "keyboard" and summary.plant_success == {"4": False}
    info = json.loads((out / "meta" / "info.json").read_text())
    expected = dataset_features(128, 128)
    assert {k: info["features"][k]["shape"] for k in expected} == {
        k: list(v["shape"]) for k, v in expected.items()}
    assert info["fps"] == 30 and info["total_episodes"] == 1
    frames = _frames(out)
    action = np.stack(frames["action"].values)
    steps = np.diff(action[:, 0])
    # 4 cm a decision asked twice; accepted 3 cm at most a decision (R4's
    # limits.max_translation_step) until it caught up, once per 10 Hz decision: every
    # third frame at 30 Hz.
    moved = np.flatnonzero(steps > 1e-6)
    step = limits.max_translation_step
    np.testing.assert_allclose(steps[moved], [step, step, 0.08 - 2 * step], atol=1e-6)
    assert set(np.diff(moved)) == {3}
    change = action - action[0]
    change[:, 3:6] = np.angle(np.exp(1j * change[:, 3:6]))  # roll at +-pi is one pose
    np.testing.assert_allclose(change[:, 1:], 0.0, atol=1e-5)  # only x moved
    state = np.stack(frames["observation.state"].values)
    assert state[-1, 0] - state[0, 0] > 0.03  # the TCP followed
    saved = json.loads((out / "forcerft_demos.json").read_text())
    assert saved["task"] == "plug_insertion" and saved["station"]["kind"] == "sim"
    assert saved["fixture_error"] is None


@pytest.mark.paced
def test_collect_demos_on_the_paced_loopback_cell(tmp_path, monkeypatch, capsys):
    """End to end through the hardware code path (R20, R29, R30): recorded device reports
    move the TCP along x and press the success key; `forcerft collect-demos` writes one
    episode in the expert's format, and `forcerft check-dataset` accepts it."""
    reports = [IDLE] * 2 + [RIGHT] * 5 + [IDLE, SUCCESS]
    monkeypatch.setattr(episode, "open_operator_device",
                        lambda section: RecordedReports(reports))
    out = tmp_path / "demos"
    # The loaded machine's widened watchdogs of tests/test_hardware_station.py.
    assert main(["collect-demos", str(LOOPBACK), "--operator", "keyboard", "--episodes", "1",
                 "--out", str(out), "--quiet", "--set", "station.hardware.ft_timeout=0.25",
                 "--set", "station.hardware.gripper_timeout=2.0"]) == 0
    assert "1 demonstrations (keyboard) from 1 attempts" in capsys.readouterr().out
    saved = json.loads((out / "forcerft_demos.json").read_text())
    assert saved["seeds_kept"] == [0] and saved["station"]["kind"] == "loopback"
    assert json.loads((out / "meta" / "info.json").read_text())["robot_type"] == "fr3_loopback"
    frames = _frames(out)
    action = np.stack(frames["action"].values)
    assert action[-1, 0] - action[0, 0] == pytest.approx(5 * 0.05 * 0.1, abs=1e-6)
    state = np.stack(frames["observation.state"].values)
    assert state[-1, 0] - state[0, 0] > 0.005  # the cell's TCP followed
    assert np.isfinite(np.stack(frames["observation.wrench"].values)).all()
    assert main(["check-dataset", str(out)]) == 0
    assert "ok for the force prior: 1 episode(s)" in capsys.readouterr().out


class _Demonstrator:
    """The TeleopOperator's verdict interface, with a prompt answered ``answer``."""

    def __init__(self, annotation=None, answer=None, alive=True):
        self._annotation, self.answer, self.alive, self.asked = annotation, answer, alive, 0

    def annotation(self):
        return self._annotation

    def device_alive(self):
        return self.alive

    def prompt_annotation(self):
        self.asked += 1
        self._annotation = self.answer
        return self.answer


def test_the_demonstrators_annotation_is_the_outcome_on_every_station():
    """R20, R30: y succeeds and n calls the episode off whatever the plant says; the real
    cell's unannotated end is asked; a protective stop fails unasked; a vanished device
    ends the demonstration."""
    from forcerft_drake.episode import DemonstrationReferee
    from forcerft_drake.stations.hardware_station import HardwareReferee

    class Plant:  # a simulated plant's predicate, not met
        def is_success(self, state):
            return False

    assert DemonstrationReferee(Plant(), _Demonstrator(True)).is_success({})
    assert DemonstrationReferee(Plant(), _Demonstrator(False)).called_off()
    assert DemonstrationReferee(Plant(), _Demonstrator(alive=False)).called_off()
    assert not DemonstrationReferee(Plant(), _Demonstrator()).called_off()
    assert DemonstrationReferee(Plant(), _Demonstrator()).final_success(False, False) is False
    human = _Demonstrator(answer=True)
    cell = DemonstrationReferee(HardwareReferee(human), human)
    assert not cell.is_success({}) and cell.final_success(False, False) and human.asked == 1
    stopped = _Demonstrator(answer=True)
    assert DemonstrationReferee(HardwareReferee(stopped), stopped).final_success(
        False, True) is False and stopped.asked == 0

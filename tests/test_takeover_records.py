"""A takeover on the simulated station, recorded (R11, R20, R21, R24): the ForceRFT
controller with a HumanArbiter and a scripted operator window, written to MCAP, read back
and turned into replay - modes, segments and boundaries as expected."""

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from test_human_arbiter import WindowOperator
from test_prior_controller import STATS, AimAt

from forcerft_drake.controller import ForceRFTController
from forcerft_drake.episode import add_recorder
from forcerft_drake.records import read_episode
from forcerft_drake.rl.replay import autonomous_transitions, human_corrections
from forcerft_drake.stations.sim_station import SimStation, StationConfig
from forcerft_drake.tasks import make_task


def test_takeover_and_release_are_recorded_as_segments(tmp_path):
    task = make_task("plug_insertion")
    init = task.sample_initial_state(2002)
    initial = np.r_[init.tcp_pose, init.gripper_command]
    prior = AimAt(np.r_[np.asarray(init.tcp_pose[:3]) + [0.0, 0.0, 0.03], init.tcp_pose[3:],
                        0.0])
    builder = DiagramBuilder()
    config = StationConfig()
    station = builder.AddSystem(SimStation(task, init, config))
    controller = builder.AddSystem(ForceRFTController(
        prior, init, 0.002, operator=WindowOperator(initial, 0.5, 0.9)))
    for name in ("tcp_state", "wrench", "camera_ext", "camera_wrist"):
        builder.Connect(station.GetOutputPort(name), controller.GetInputPort(name))
    for name in ("tcp_target", "gripper_target"):
        builder.Connect(controller.GetOutputPort(name), station.GetInputPort(name))
    path = tmp_path / "takeover.mcap"
    recorder = add_recorder(builder, station, controller, path, {}, config)
    simulator = Simulator(builder.Build())
    station.set_initial_state(simulator.get_mutable_context())
    simulator.AdvanceTo(1.5)
    recorder.finish(1.5, {"detector_success": False, "operator_success": False,
                          "terminal": "timeout", "details": {}})

    record = read_episode(path)
    modes = [(d["mode"], d["segment"], round(d["t_selection"], 2)) for d in record.decisions]
    human = [m for m in modes if m[0] == "human"]
    assert [m[2] for m in human] == [0.5, 0.6, 0.7, 0.8]  # the operator's decisions
    assert all(m[1] == 1 for m in human)
    before = [m for m in modes if m[1] == 0]
    assert before[-1][2] == 0.4  # the actor's decision at 0.5 was overridden: not recorded
    after = [m for m in modes if m[1] == 2]
    assert after and after[0][2] >= 1.0  # a fresh chunk first, then the actor decides
    causes = [s["cause"] for s in record.segments]
    assert causes == ["takeover", "release", "timeout"]
    transitions = autonomous_transitions(record, STATS)
    assert sum(t["beta"] == 0 for t in transitions) == 2  # takeover and timeout boundaries
    corrections = human_corrections(record, STATS, 0.05)
    assert len(corrections) == 4
    first_human = record.decisions[len(before)]
    assert np.allclose(first_human["proposed"][:3], init.tcp_pose[:3], atol=0.05)

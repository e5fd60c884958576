"""A takeover on the simulated station, recorded (R11, R20, R21, R24): the ForceRFT
controller with a HumanArbiter and a scripted operator window, written to MCAP, read back
and turned into replay - modes, segments and boundaries as expected."""

import numpy as np
from test_human_arbiter import WindowOperator
from test_prior_controller import STATS, closed_loop

from forcerft_drake.records import read_episode
from forcerft_drake.rl.replay import autonomous_transitions, human_corrections
from forcerft_drake.tasks import make_task


def test_takeover_and_release_are_recorded_as_segments(tmp_path):
    task = make_task("plug_insertion")
    init = task.sample_initial_state(2002)
    path = tmp_path / "takeover.mcap"
    operator = WindowOperator(np.r_[init.tcp_pose, init.gripper_command], 0.5, 0.9)
    simulator, _, _, _, recorder, init = closed_loop(2002, [0.0, 0.0, 0.03], operator,
                                                     record=path)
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

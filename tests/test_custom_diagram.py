"""The Python API example (scripts/custom_diagram.py): a user's own Operator subclass
behind the HumanArbiter (R11), tested alone on constant inputs, and the whole script."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "custom_diagram.py"


def test_the_example_operator_alone_takes_over_in_its_window_only(script_module):
    s = np.r_[0.5, 0.0, 0.2, np.pi, 0.0, 0.0, 0.04]
    builder = DiagramBuilder()
    example = script_module("custom_diagram")
    operator = builder.AddSystem(example.LiftOperator(s, start=0.5, stop=1.0, lift=0.02))
    for name, value in (("tcp_state", s), ("wrench", np.zeros(6))):
        source = builder.AddSystem(ConstantVectorSource(value))
        builder.Connect(source.get_output_port(), operator.GetInputPort(name))
    simulator = Simulator(builder.Build())

    def takeover_and_target(t):
        simulator.AdvanceTo(t)
        context = operator.GetMyContextFromRoot(simulator.get_context())
        return (operator.GetOutputPort("takeover").Eval(context)[0],
                operator.GetOutputPort("target").Eval(context))

    assert takeover_and_target(0.45)[0] == 0
    control, target = takeover_and_target(0.75)
    assert control == 1 and target[2] == pytest.approx(0.22)  # lifted from the pose
    assert takeover_and_target(1.25)[0] == 0


@pytest.mark.slow
def test_the_example_runs(tmp_path):
    done = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr
    assert "3. own operator: mode at 1.9 s human" in done.stdout
    assert (tmp_path / "own_operator_diagram.svg").read_text().count("human_arbiter")

"""The forcerft command: bad input is one line and a non-zero exit, nothing is overwritten;
`run` writes the summary, the replay and the diagram."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from forcerft_drake.cli import main

REPO = Path(__file__).resolve().parents[1]
PLUG = str(REPO / "diagrams" / "plug_insertion.yaml")


def error_line(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize("content, message", [
    ("task: [plug\n", "malformed YAML at line"),
    ("task: plug_in_hole\n", "task: 'plug_in_hole' is not one of"),
    ("task: plug_insertion\ncontroler: expert\n", "controler: unknown key"),
    ("task: plug_insertion\nstation:\n  impedance:\n    stifness: 3\n",
     "station.impedance.stifness: unknown key"),
    ("task: plug_insertion\nstation:\n  time_step: 0.05\n", "station.time_step: must be"),
    ("task: plug_insertion\nstation:\n  contact_approximation: tamsi\n", "sap, lagged or"),
    ("task: plug_insertion\nstation:\n  camera_width: wide\n",
     "station.camera_width: expected an integer, got 'wide'"),
    ("task: plug_insertion\nstation:\n  impedance:\n    max_force: [1]\n",
     "station.impedance.max_force: expected a number"),
    ("task: plug_insertion\nstation:\n  impedance:\n    workspace_lower: [0, 1]\n",
     "station.impedance.workspace_lower: must be 3 numbers"),
    ("task: plug_insertion\nstation:\n  kind: moon\n", "station.kind: 'moon' is not one of"),
    ("- just\n- a list\n", "expected a mapping"),
    ("controller: expert\n", "task: required"),
    ("task: plug_insertion\noperator:\n  kind: human\n", "operator.kind: 'human' is not"),
    ("task: plug_insertion\noperator: scripted\n", "operator: expected a mapping"),
    ("task: plug_insertion\ncontroller: expert\noperator:\n  kind: scripted\n",
     "takes over from a prior controller"),
    ("task: plug_insertion\ncontroller: force_prior\nactor:\n  checkpoint: [1]\n",
     "actor.checkpoint: expected a string or null"),
    ("task: plug_insertion\ncontroller: smolvla_sft\nactor:\n  checkpoint: runs/x\n",
     "force_prior controller only"),
    ("task: plug_insertion\nlimits:\n  cone_angle: -1\n", "limits.cone_angle: must be > 0"),
    ("task: plug_insertion\nprior_latency: 0.05\n", "prior_latency: unknown key"),
])
def test_bad_scenarios_are_one_line_errors(tmp_path, capsys, content, message):
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(content)
    out = tmp_path / "out"
    assert message in error_line(capsys, ["run", str(scenario), "--out", str(out)])
    assert not out.exists()


def test_missing_scenario_file(tmp_path, capsys):
    assert "not found" in error_line(capsys, ["draw", str(tmp_path / "none.yaml")])


@pytest.mark.parametrize("argv, message", [
    (["--set", "station.impedance.max_force=abc"],
     "station.impedance.max_force: expected a number, got 'abc'"),
    (["--set", "station.bogus=1"], "station.bogus: unknown key"),
    (["--set", "nothing"], "expected KEY=VALUE"),
    (["--set", "seed.x=1"], "seed.x: seed is not a section"),
    (["--set", "prior.noise_scale=2"], "prior.noise_scale: must be in [0, 1], got 2"),
    (["--controller", "expert", "--operator", "scripted"], "takes over from a prior"),
])
def test_bad_overrides_are_one_line_errors(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    assert message in error_line(capsys, ["run", PLUG, "--out", str(out), *argv])
    assert not out.exists()


def test_an_absent_spacemouse_is_one_line(tmp_path, capsys):
    """R11's human operator on a machine without the device (or without pyspacemouse)."""
    out = tmp_path / "out"
    err = error_line(capsys, ["run", PLUG, "--operator", "spacemouse", "--out", str(out)])
    assert "SpaceMouse" in err or "pyspacemouse" in err
    assert not out.exists()
    err = error_line(capsys, ["run", PLUG, "--operator", "keyboard", "--out", str(out)])
    assert "terminal" in err and not out.exists()


def test_unwritable_output_directory(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("keep me")
    err = error_line(capsys, ["run", PLUG, "--out", str(blocker / "sub")])
    assert "not writable" in err
    assert blocker.read_text() == "keep me"


def test_existing_output_is_never_overwritten(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("earlier result")
    assert "not empty" in error_line(capsys, ["run", PLUG, "--out", str(out)])
    assert (out / "summary.json").read_text() == "earlier result"
    figure = tmp_path / "graph.svg"
    figure.write_text("earlier figure")
    assert "already exists" in error_line(capsys, ["draw", PLUG, "--out", str(figure)])
    assert figure.read_text() == "earlier figure"


def test_help_everywhere():
    for argv in (["--help"], ["run", "--help"], ["draw", "--help"], ["evaluate", "--help"],
                 ["online", "--help"], ["collect-demos", "--help"]):
        done = subprocess.run([sys.executable, "-m", "forcerft_drake.cli", *argv],
                              capture_output=True, text=True)
        assert done.returncode == 0 and "usage: forcerft" in done.stdout


def test_draw_renders_svg_and_png(tmp_path):
    assert main(["draw", PLUG, "--controller", "expert", "--out", str(tmp_path / "d.svg")]) == 0
    svg = (tmp_path / "d.svg").read_text()
    assert "<svg" in svg and "sim_station" in svg and "expert_controller" in svg
    assert main(["draw", PLUG, "--controller", "expert", "--out", str(tmp_path / "d.png")]) == 0
    assert (tmp_path / "d.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_run_writes_summary_replay_and_diagram(tmp_path):
    out = tmp_path / "episode"
    assert main(["run", PLUG, "--controller", "expert", "--seed", "1", "--out", str(out),
                 "--quiet", "--set", "station.impedance.max_force=55"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    settings = summary["scenario_settings"]  # the scenario as loaded, overrides applied
    assert settings["station"]["impedance"]["max_force"] == 55.0
    assert settings["controller"] == "expert" and settings["seed"] == 1
    assert summary["success"] is True and summary["protective_stop"] is False
    assert 0 < summary["duration"] < 60
    assert summary["final_task_state"]["plug_bottom_height"] < 0.002
    assert abs(summary["final_task_state"]["plug_yaw_error_deg"]) < 3  # square in square
    html = (out / "replay.html").read_text()
    assert html.startswith("<!DOCTYPE html>") or "<html" in html[:200]
    assert "<svg" in (out / "diagram.svg").read_text()


def test_a_diagram_renders_as_pydot_renders_its_parsed_graph():
    """render_graphviz hands pydot the DOT text as it is (no pyparsing round trip, ~2 s of
    the main command's start): the same SVG bytes as pydot's parse-then-create, and a
    one-line error for text that is not a graph."""
    import pydot

    from forcerft_drake.errors import ForceRFTError
    from forcerft_drake.render import dot_program, render_graphviz

    source = 'digraph _1 {\n rankdir=LR;\n a [label="plant"];\n b [label="prior"];\n a -> b;\n}\n'
    parsed = pydot.graph_from_dot_data(source)[0].create(prog=dot_program(), format="svg")
    assert render_graphviz(source, "svg") == parsed
    assert render_graphviz(source, "png")[:4] == b"\x89PNG"
    with pytest.raises(ForceRFTError, match="graphviz description"):
        render_graphviz("not a graph", "svg")
    with pytest.raises(ForceRFTError, match="could not render"):
        render_graphviz("digraph { a -> }", "svg")

"""The typed scenario (issue 11): one document drives run, draw, evaluate, collect-demos and
online; flags and --set override single keys; paths resolve against the file or the working
directory; the shipped files load to the documented defaults."""

import dataclasses
import json
from pathlib import Path

import pytest

from forcerft_drake import cli
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.scenario import (
    DIAGRAMS,
    Scenario,
    default_scenario,
    load_scenario,
    parse_override,
)
from forcerft_drake.systems.safety_filter import SafetyLimits


def test_the_shipped_scenarios_load_to_the_defaults():
    for path in sorted(DIAGRAMS.glob("*.yaml")):
        scenario = load_scenario(path)
        assert scenario.name == path.stem
        assert scenario.limits == SafetyLimits()  # R4's limits, as documented
        assert scenario.operator.kind == ("scripted" if "operator" in path.stem else "none")
        defaults = Scenario(task=scenario.task, controller="force_prior", name=path.stem,
                            operator=scenario.operator)
        assert scenario == defaults, path  # every key written in a file is its default


def test_overrides_apply_to_single_keys_after_the_file(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("task: ring_on_peg\nstation:\n  impedance:\n    max_force: 50\n")
    scenario = load_scenario(path, {"station.impedance.max_force": 40,
                                    "limits.cone_angle": 0.3, "evaluation.episodes": 3})
    assert scenario.station.impedance.max_force == 40.0
    assert scenario.station.impedance.max_torque == 8.0  # the rest of the section stays
    assert scenario.limits.cone_angle == 0.3 and scenario.evaluation.episodes == 3
    assert parse_override("limits.workspace_lower=[0.3, -0.3, 0.0]") == (
        "limits.workspace_lower", [0.3, -0.3, 0.0])
    with pytest.raises(ForceRFTError, match="evaluation.episodes: must be > 0"):
        load_scenario(path, {"evaluation.episodes": 0})


def test_checkpoint_paths_follow_the_file_and_the_command_line(tmp_path, monkeypatch):
    (tmp_path / "sub").mkdir()
    path = tmp_path / "sub" / "s.yaml"
    path.write_text("task: plug_insertion\ncontroller: force_prior\nprior:\n"
                    "  checkpoint: ../ckpt\n")
    assert load_scenario(path).prior.checkpoint == str(tmp_path / "ckpt")
    monkeypatch.chdir(tmp_path / "sub")
    overridden = load_scenario(path, {"prior.checkpoint": "mine"})
    assert overridden.prior.checkpoint == str(tmp_path / "sub" / "mine")


def test_task_shorthand_picks_the_shipped_scenario():
    assert default_scenario("wiping") == DIAGRAMS / "wiping.yaml"
    assert default_scenario("wiping", operator=True) == DIAGRAMS / "wiping_operator.yaml"
    with pytest.raises(ForceRFTError, match="unknown task"):
        default_scenario("juggling")


def test_evaluation_defaults_come_from_the_scenario(monkeypatch, tmp_path):
    """R29's protocol: evaluate runs the scenario's evaluation section unless a flag says
    otherwise."""
    from forcerft_drake import evaluation

    seen = {}

    def fake_episode(args):
        scenario, seed, actor, records = args
        seen.setdefault("seeds", []).append(seed)
        seen["controller"] = scenario.controller
        return {"seed": seed, "success": True, "protective_stop": False, "timed_out": False}

    monkeypatch.setattr(evaluation, "_episode", fake_episode)
    path = tmp_path / "s.yaml"
    path.write_text("task: plug_insertion\nevaluation:\n  episodes: 3\n  first_seed: 2000\n")
    assert cli.main(["evaluate", str(path), "--out", str(tmp_path / "a.json"),
                     "--quiet"]) == 0
    assert seen["seeds"] == [2000, 2001, 2002] and seen["controller"] == "expert"
    seen.clear()
    assert cli.main(["evaluate", str(path), "--out", str(tmp_path / "b.json"), "--quiet",
                     "--episodes", "2", "--first-seed", "7"]) == 0
    assert seen["seeds"] == [7, 8]
    report = json.loads((tmp_path / "b.json").read_text())
    assert report["scenario_settings"]["evaluation"]["first_seed"] == 7


def test_online_runs_from_a_scenario(monkeypatch, tmp_path):
    """`forcerft online SCENARIO`: the scenario's online section, limits and prior reach
    the run (R30); --task is shorthand for the task's operator scenario."""
    from test_online import SyntheticRunner

    from forcerft_drake import online

    made = []

    def runner(scenario):
        made.append(scenario)
        return SyntheticRunner()

    monkeypatch.setattr(online, "simulated_runner", runner)
    out = tmp_path / "run"
    assert cli.main(["online", "--task", "plug_insertion", "--out", str(out), "--quiet",
                     "--budget-minutes", "0.2",
                     "--set", "online.first_episode_seed=7000"]) == 0
    assert made[0].name == "plug_insertion_operator" and made[0].operator.kind == "scripted"
    metrics = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [m["seed"] for m in metrics] == [7000]
    latest = (out / "checkpoints" / "latest").read_text().strip()
    saved = json.loads((out / "checkpoints" / latest / "config.json").read_text())
    assert saved["first_episode_seed"] == 7000 and saved["budget_minutes"] == 0.2
    assert saved["limits"] == dataclasses.asdict(SafetyLimits())


@pytest.mark.parametrize("argv, message", [
    (["online", "--out", "X"], "give a scenario file"),
    (["online", str(DIAGRAMS / "plug_insertion.yaml"), "--out", "X"],
     "online learning needs an operator"),
    (["online", str(DIAGRAMS / "plug_insertion_operator.yaml"), "--task", "wiping",
      "--out", "X"], "is for task plug_insertion, not wiping"),
    (["collect-demos", "--task", "juggling", "--out", "X"], "unknown task"),
    (["collect-demos", "--task", "wiping", "--set", "expert.stroke_order=random", "--out",
      "X"], "expert.stroke_order: 'random' is not one of listed, nearest"),
    (["collect-demos", "--task", "plug_insertion", "--set", "expert.stroke_order=nearest",
      "--out", "X"], "expert.stroke_order: only the wiping expert wipes"),
    (["collect-demos", "--task", "wiping", "--set", "expert.between_strokes=hop", "--out",
      "X"], "expert.between_strokes: 'hop' is not one of lift, slide"),
    (["collect-demos", "--task", "ring_on_peg", "--set", "expert.between_strokes=slide",
      "--out", "X"], "expert.between_strokes: only the wiping expert wipes"),
    (["collect-demos", "--task", "wiping", "--set", "expert.finish=corner", "--out",
      "X"], "expert.finish: 'corner' is not one of in_place, centre"),
    (["collect-demos", "--task", "plug_insertion", "--set", "expert.finish=centre",
      "--out", "X"], "expert.finish: only the wiping expert wipes"),
    (["collect-demos", "--task", "wiping", "--set", "expert.wipe=spiral", "--out", "X"],
     "expert.wipe: 'spiral' is not one of strokes, sweeps"),
    (["collect-demos", "--task", "ring_on_peg", "--set", "expert.wipe=sweeps", "--out", "X"],
     "expert.wipe: only the wiping expert wipes"),
    (["collect-demos", "--task", "wiping", "--set", "expert.wipe=sweeps", "--set",
      "expert.between_strokes=slide", "--out", "X"],
     "expert.wipe: sweeps takes no stroke_order, between_strokes or finish"),
    (["collect-demos", "--task", "wiping", "--set", "expert.sweep_start=middle", "--out",
      "X"], "expert.sweep_start: 'middle' is not one of nearest, corner"),
    (["collect-demos", "--task", "wiping", "--set", "expert.sweep_start=corner", "--out",
      "X"], "expert.sweep_start: only for wipe: sweeps"),
    (["collect-demos", "--task", "plug_insertion", "--set", "scene.ink_region=[0.1, 0.1]",
      "--out", "X"], "scene.ink_region: only the wiping board has ink"),
    (["collect-demos", "--task", "wiping", "--set", "scene.ink_region=[0.03, 0.1]",
      "--out", "X"], "scene.ink_region: x must be in [0.06, 0.4] m"),
    (["collect-demos", "--task", "wiping", "--set", "scene.ink_region=[0.1]",
      "--out", "X"], "scene.ink_region: expected [x, y] in m"),
    (["collect-demos", "--task", "ring_on_peg", "--set", "expert.skip_turn=0.5",
      "--out", "X"], "expert.skip_turn: only plug insertion's hover turn"),
    (["collect-demos", "--task", "plug_insertion", "--set", "expert.recover_height=-0.004",
      "--out", "X"],
     "expert.recover_height: only the recovery of a skipped turn or a missed approach"),
    (["collect-demos", "--task", "plug_insertion", "--set", "expert.skip_turn=0.5", "--set",
      "expert.recover_height=-0.02", "--out", "X"],
     "expert.recover_height: must be in [-0.006, 0.01] m"),
    (["train-prior", "--dataset", "X", "--out", "X", "--recovery-weight", "0"],
     "--recovery-weight and --recovery-seconds must be > 0"),
    (["train-prior", "--dataset", "X", "--out", "X", "--final-seconds", "-1"],
     "--final-weight and --final-seconds must be > 0"),
    (["train-prior", "--dataset", "X", "--out", "X", "--approach-weight", "0"],
     "--approach-weight must be > 0"),
    (["train-prior", "--dataset", "X", "--out", "X", "--correction-weight", "-2"],
     "--correction-weight must be > 0"),
])
def test_online_and_demos_refuse_bad_input_in_one_line(tmp_path, capsys, argv, message):
    argv = [str(tmp_path / a) if a == "X" else a for a in argv]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not Path(tmp_path / "X").exists()


def test_evaluate_writes_records_on_request(monkeypatch, tmp_path, capsys):
    """--records DIR: one MCAP record per episode (R20), for prior controllers only."""
    from forcerft_drake import episode

    paths = []

    def fake_run(scenario, seed, actor=None, record_path=None, **_):
        paths.append(record_path)

        class Result:
            def to_dict(self):
                return {"seed": seed, "success": False, "protective_stop": False,
                        "timed_out": True}

        return Result(), None

    monkeypatch.setattr(episode, "run_episode", fake_run)
    monkeypatch.setattr(cli, "_preflight", lambda scenario, devices=True: None)
    plug = str(DIAGRAMS / "plug_insertion.yaml")
    assert cli.main(["evaluate", plug, "--episodes", "2", "--out", str(tmp_path / "e.json"),
                     "--records", str(tmp_path / "rec"), "--quiet"]) == 0
    assert paths == [tmp_path / "rec" / "episode_01000.mcap",
                     tmp_path / "rec" / "episode_01001.mcap"]
    assert cli.main(["evaluate", plug, "--controller", "expert", "--out",
                     str(tmp_path / "x.json"), "--records", str(tmp_path / "r2")]) == 2
    assert "need a prior controller" in capsys.readouterr().err


def test_an_interrupted_evaluation_resumes_with_its_finished_episodes(monkeypatch, tmp_path,
                                                                      capsys):
    """R29's 30 trials take up to an hour here: each finished episode is kept in OUT.part,
    a kill loses at most the one running, and --resume runs only the rest."""
    from forcerft_drake import evaluation

    ran, stop_at = [], {"seed": 2002}

    def fake_episode(args):
        _, seed, _, _ = args
        if seed == stop_at["seed"]:
            raise KeyboardInterrupt
        ran.append(seed)
        return {"seed": seed, "success": seed % 2 == 0, "protective_stop": False,
                "timed_out": seed % 2 == 1}

    monkeypatch.setattr(evaluation, "_episode", fake_episode)
    path = tmp_path / "s.yaml"
    path.write_text("task: plug_insertion\nevaluation:\n  episodes: 4\n  first_seed: 2000\n")
    out = tmp_path / "e.json"
    assert cli.main(["evaluate", str(path), "--out", str(out), "--quiet"]) == 130
    part = evaluation.progress_path(out)
    assert not out.exists() and len(part.read_text().splitlines()) == 3  # header + 2
    with part.open("a") as handle:
        handle.write('{"seed": 2002, "succ')  # the line a kill cut off
    assert cli.main(["evaluate", str(path), "--out", str(out), "--quiet"]) == 2
    assert "--resume continues it" in capsys.readouterr().err
    assert cli.main(["evaluate", str(path), "--out", str(out), "--quiet", "--episodes",
                     "5", "--resume"]) == 2  # other seeds
    assert "other seeds" in capsys.readouterr().err
    stop_at["seed"] = None
    assert cli.main(["evaluate", str(path), "--out", str(out), "--quiet", "--jobs", "1",
                     "--resume"]) == 0
    assert ran == [2000, 2001, 2002, 2003] and not part.exists()
    report = json.loads(out.read_text())
    assert report["seeds"] == [2000, 2001, 2002, 2003] and report["successes"] == 2
    assert cli.main(["evaluate", str(path), "--out", str(tmp_path / "f.json"), "--quiet",
                     "--resume"]) == 2
    assert "no interrupted evaluation" in capsys.readouterr().err

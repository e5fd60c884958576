"""Bad input to the prior commands (issue 3): a dataset with missing features, a checkpoint of
the wrong policy type or action size, a missing backbone directory - one line naming the
problem, exit code 2, nothing created or overwritten."""

import json
import shutil

import pytest
from test_cli import error_line
from test_prior_controller import STATS


@pytest.fixture(scope="module")
def untrained(tmp_path_factory):
    """Untrained force and SFT checkpoints with statistics, as train-prior writes them."""
    from forcerft_drake.prior.factory import make_policy, make_prior_config, save_policy

    root = tmp_path_factory.mktemp("priors")
    for use_force, name in ((True, "force"), (False, "sft")):
        save_policy(make_policy(make_prior_config(use_force=use_force)), root / name)
        STATS.save(root / name)
    return root


def _scenario(tmp_path, prior, controller="force_prior"):
    path = tmp_path / "scenario.yaml"
    path.write_text(f"task: plug_insertion\ncontroller: {controller}\nprior:\n"
                    f"  checkpoint: {prior}\n")
    return str(path)


def test_dataset_with_missing_features(plug_demos, tmp_path, capsys):
    broken = tmp_path / "broken"
    shutil.copytree(plug_demos, broken)
    info = json.loads((broken / "meta" / "info.json").read_text())
    del info["features"]["observation.images.wrist"]
    (broken / "meta" / "info.json").write_text(json.dumps(info))
    out = tmp_path / "ckpt"
    err = error_line(capsys, ["train-prior", "--dataset", str(broken), "--out", str(out)])
    assert "lacks feature(s) observation.images.wrist" in err
    assert not out.exists()
    err = error_line(capsys, ["train-prior", "--dataset", str(tmp_path / "nothing"),
                              "--out", str(out)])
    assert "not a LeRobotDataset" in err and not out.exists()


def test_checkpoint_of_the_wrong_type_or_action_size(untrained, tmp_path, capsys):
    out = tmp_path / "run"
    err = error_line(capsys, ["run", _scenario(tmp_path, untrained / "sft"), "--out", str(out)])
    assert "smolvla checkpoint, not a force_prior prior" in err
    wrong = tmp_path / "wrong_size"
    shutil.copytree(untrained / "force", wrong)
    config = json.loads((wrong / "config.json").read_text())
    config["output_features"]["action"]["shape"] = [6]
    (wrong / "config.json").write_text(json.dumps(config))
    err = error_line(capsys, ["run", _scenario(tmp_path, wrong), "--out", str(out)])
    assert "action feature has shape (6,), expected (7,)" in err
    other = tmp_path / "other_type"
    shutil.copytree(untrained / "force", other)
    config = json.loads((other / "config.json").read_text())
    config["type"] = "act"
    (other / "config.json").write_text(json.dumps(config))
    err = error_line(capsys, ["run", _scenario(tmp_path, other), "--out", str(out)])
    assert "policy type 'act'" in err
    assert not out.exists()


def test_missing_backbone_directory(untrained, tmp_path, capsys):
    moved = tmp_path / "moved"
    shutil.copytree(untrained / "force", moved)
    config = json.loads((moved / "config.json").read_text())
    config["vlm_model_name"] = "models/smolvlm2_missing"
    (moved / "config.json").write_text(json.dumps(config))
    err = error_line(capsys, ["run", _scenario(tmp_path, moved), "--out",
                              str(tmp_path / "run")])
    assert "backbone directory not found" in err and "smolvlm2_missing" in err


def test_train_prior_never_overwrites(untrained, plug_demos, capsys):
    weights = (untrained / "force" / "model.safetensors").read_bytes()
    err = error_line(capsys, ["train-prior", "--dataset", str(plug_demos), "--out",
                              str(untrained / "force")])
    assert "already holds a trained prior" in err
    assert (untrained / "force" / "model.safetensors").read_bytes() == weights


def test_controller_choices_are_the_scenario_controllers():
    """The literals that keep --help and scenario loading light agree with their sources."""
    import dataclasses

    from forcerft_drake import controller, scenario
    from forcerft_drake.cli import CONTROLLER_CHOICES
    from forcerft_drake.online import OnlineConfig
    from forcerft_drake.rl.checkpoints import VARIANTS
    from forcerft_drake.tasks import CONTROLLERS

    assert CONTROLLER_CHOICES == list(scenario.ALL_CONTROLLERS)
    assert scenario.PRIOR_CONTROLLERS == controller.PRIOR_CONTROLLERS
    assert scenario.TELEOP_CONTROLLER == controller.TELEOP_CONTROLLER
    assert scenario.SCRIPTED_CONTROLLERS == tuple(CONTROLLERS)
    assert scenario.VARIANTS == tuple(VARIANTS)
    assert scenario.PriorSection().latency == controller.DEFAULT_LATENCY
    online = {f.name: f.default for f in dataclasses.fields(OnlineConfig) if f.name != "task"}
    assert online == dataclasses.asdict(scenario.OnlineSection())


def test_bad_actor_checkpoint(untrained, tmp_path, capsys):
    """--actor: not an online checkpoint, or on a controller without a residual actor, is
    one line and exit 2, and nothing is written."""
    out = tmp_path / "eval.json"
    scenario = _scenario(tmp_path, untrained / "force")
    err = error_line(capsys, ["evaluate", scenario, "--episodes", "1", "--out", str(out),
                              "--actor", str(tmp_path)])
    assert "not an online checkpoint" in err
    err = error_line(capsys, ["evaluate", _scenario(tmp_path, untrained / "sft", "smolvla_sft"),
                              "--out", str(out), "--actor", str(tmp_path)])
    assert "force_prior controller only" in err
    assert not out.exists()

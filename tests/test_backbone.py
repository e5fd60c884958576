"""The tiny local SmolVLM2-style backbone of the prior (R5, R8; DESIGN.md facts)."""

import json
import runpy

import pytest
from transformers import AutoConfig, AutoProcessor

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.prior.backbone import (
    BACKBONE_FILES,
    REPO_ROOT,
    TINY_BACKBONE,
    backbone_geometry,
    build_tiny_backbone,
    resolve_backbone,
)
from forcerft_drake.tasks import TASKS

COMMITTED = REPO_ROOT / TINY_BACKBONE


def comparable(path):
    """File content, with config.json's transformers version left out (it names the writer, not
    the backbone)."""
    if path.name == "config.json":
        config = json.loads(path.read_text())
        config.pop("transformers_version", None)
        return config
    return path.read_bytes()


def test_r5_generator_reproduces_the_committed_backbone(tmp_path):
    """R5: scripts/generate_backbone.py writes exactly the committed models/smolvlm2_tiny."""
    script = runpy.run_path(str(REPO_ROOT / "scripts" / "generate_backbone.py"))
    assert script["main"]([str(tmp_path)]) == 0
    assert sorted(p.name for p in COMMITTED.iterdir()) == sorted(BACKBONE_FILES)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(BACKBONE_FILES)
    for name in BACKBONE_FILES:
        assert comparable(tmp_path / name) == comparable(COMMITTED / name), name


def test_r5_backbone_loads_offline_and_knows_the_task_words():
    """R5/R28: the backbone loads from its directory with no hub; each task instruction (with
    SmolVLA's newline) is one token per word, and other instructions need no <unk>."""
    path = resolve_backbone(TINY_BACKBONE)
    processor = AutoProcessor.from_pretrained(path)
    config = AutoConfig.from_pretrained(path)
    tokenizer = processor.tokenizer
    assert config.model_type == "smolvlm" and config.text_config.vocab_size == len(tokenizer)
    assert tokenizer.fake_image_token_id is not None and tokenizer.global_image_token_id is not None
    for task in TASKS.values():
        ids = tokenizer(f"{task.instruction}\n")["input_ids"]
        assert len(ids) == len(task.instruction.split()) + 1, task.instruction
    other = "pick up the small blue cube and place it carefully into the drawer\n"
    ids = tokenizer(other)["input_ids"]
    assert tokenizer.unk_token_id not in ids and len(ids) <= 16
    assert tokenizer.decode(ids) == other
    assert backbone_geometry(TINY_BACKBONE) == {"num_layers": config.text_config.num_hidden_layers,
                                                "image_size": config.vision_config.image_size}


def test_r5_resolve_backbone_rules(tmp_path):
    """R5: repository-relative directories resolve to absolute paths, local-looking names that
    are no directory fail with one line, hub ids pass through unchanged."""
    assert resolve_backbone(TINY_BACKBONE) == str(COMMITTED.resolve())
    assert resolve_backbone(str(COMMITTED)) == str(COMMITTED.resolve())
    for missing in ("models/no_such_backbone", "./nowhere", "../nowhere", str(tmp_path / "x")):
        with pytest.raises(ForceRFTError, match="backbone directory not found: ") as error:
            resolve_backbone(missing)
        assert "\n" not in str(error.value)
    hub_id = "HuggingFaceTB/SmolVLM2-500M-Video-Instruct"
    assert resolve_backbone(hub_id) == hub_id
    assert backbone_geometry(hub_id) is None


def test_build_tiny_backbone_rejects_an_impossible_patch_grid(tmp_path):
    """R5: the image must split into a patch grid that pixel shuffle can merge."""
    with pytest.raises(ValueError, match="patch_size"):
        build_tiny_backbone(tmp_path, image_size=60)


def test_the_shipped_station_backbone_is_what_a_fresh_prior_starts_from():
    """models/smolvlm2_station: the geometry of STATION_GEOMETRY, float32 weights, its
    pretraining report with held-out errors, and a fresh prior built on it carries exactly
    those weights (factory.make_policy)."""
    import torch
    from safetensors.torch import load_file

    from forcerft_drake.prior.backbone import REPO_ROOT, STATION_BACKBONE, STATION_GEOMETRY
    from forcerft_drake.prior.factory import make_policy, make_prior_config

    root = REPO_ROOT / STATION_BACKBONE
    config = json.loads((root / "config.json").read_text())
    vision, text = config["vision_config"], config["text_config"]
    assert (vision["image_size"], vision["patch_size"], vision["hidden_size"],
            vision["num_hidden_layers"]) == tuple(STATION_GEOMETRY[k] for k in (
                "image_size", "patch_size", "vision_width", "vision_layers"))
    assert (text["hidden_size"], text["num_hidden_layers"]) == (
        STATION_GEOMETRY["text_width"], STATION_GEOMETRY["text_layers"])
    report = json.loads((root / "pretrain.json").read_text())
    assert report["held_out"]["fixture_lateral_mm_near"]["plug_insertion"]["n"] > 0
    weights = load_file(str(root / "model.safetensors"))
    assert all(v.dtype == torch.float32 for v in weights.values())
    assert (root / "model.safetensors").stat().st_size < 60e6
    vlm = make_policy(make_prior_config(use_force=True, backbone=STATION_BACKBONE)
                      ).model.vlm_with_expert.vlm.state_dict()
    assert all(torch.equal(vlm[k], weights[k]) for k in weights)

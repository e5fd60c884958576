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

"""The tiny local SmolVLM2-style backbone of the prior (R5, R8; DESIGN.md "Facts").

The Hugging Face hub cannot be reached from these machines, so SmolVLA is built from a local
directory given as ``vlm_model_name``: a ``SmolVLMConfig`` (a small SigLIP-style vision tower and a
small Llama text model), the processor configuration and a byte-level BPE tokenizer trained here
with ``tokenizers``. No weights are shipped: SmolVLA builds the VLM from its config
(``load_vlm_weights=False``) and SFT trains every part of it.

``TINY_BACKBONE`` is stored in policy configs as written, relative to the repository root, so a
checkpoint keeps working in a clone elsewhere; ``resolve_backbone`` turns it into a path only when
a model is built. A hub id such as ``HuggingFaceTB/SmolVLM2-500M-Video-Instruct`` passes through
unchanged, so a real pretrained backbone stays selectable where the hub is available.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import forcerft_drake
from forcerft_drake.errors import ForceRFTError

REPO_ROOT = Path(forcerft_drake.__file__).resolve().parents[1]
TINY_BACKBONE = "models/smolvlm2_tiny"
# The backbone pretrained on the station's renders (prior/pretrain.py): the cameras' 128 px
# with 8 px patches (a patch is ~14 mm of the socket top seen from 5 cm, see prior/corpus.py)
# and pixel shuffle 2, so 64 tokens per image; wider and deeper than the tiny one.
STATION_BACKBONE = "models/smolvlm2_station"
STATION_GEOMETRY = dict(image_size=128, patch_size=8, scale_factor=2, vision_width=96,
                        vision_layers=4, text_width=128, text_layers=4, text_heads=4,
                        text_kv_heads=2, text_ffn=384)

# The file names written by ``build_tiny_backbone`` (the committed copy must hold exactly these).
BACKBONE_FILES = ("config.json", "processor_config.json", "tokenizer.json", "tokenizer_config.json")

# Special tokens of SmolVLM2's tokenizer that SmolVLA and SmolVLMProcessor look up by name
# (SmolVLA reads ``fake_image_token_id`` and ``global_image_token_id`` from the tokenizer).
_PAD, _BOS, _EOS, _UNK = "<pad>", "<|im_start|>", "<end_of_utterance>", "<|endoftext|>"
_IMAGE_TOKENS = {
    "fake_image_token": "<fake_token_around_image>",
    "image_token": "<image>",
    "global_image_token": "<global-img>",
    "end_of_utterance_token": _EOS,
}
_SPECIAL_TOKENS = (_UNK, _BOS, "<|im_end|>", _PAD, "<fake_token_around_image>", "<image>",
                   "<global-img>", _EOS, "<video>")

# Generic English words of manipulation instructions, so that instructions other than the three
# tasks' still split into whole-word tokens rather than single bytes.
GENERIC_WORDS = (
    "a an the this that these those it its them there here and or but not no with without "
    "to into onto on in inside out outside of off from for at by up down over under above below "
    "near next left right front back top bottom side middle center between through around along "
    "pick place put set insert remove take grasp grab hold release drop lift lower raise move "
    "push pull slide turn rotate twist open close press wipe clean erase scrub rub stack unstack "
    "fold pour fill empty hang plug unplug connect attach screw unscrew align fit seat mount "
    "cover uncover flip shake reach touch stop go return bring give carry hand "
    "robot arm gripper hand finger tool object item thing part piece "
    "plug socket ring peg board whiteboard marker eraser sponge cloth towel table desk shelf "
    "box bin tray drawer door lid cap cup mug bowl plate bottle can jar block cube ball cylinder "
    "hole slot pin rod stick handle knob button switch cable wire hook rack holder container "
    "red green blue yellow black white orange purple pink brown gray grey small large big little "
    "long short tall flat round square first second third last other same all each both one two "
    "three then until after before again slowly carefully gently firmly quickly fully halfway "
    "please now is are be should must can will text ink dirt surface edge corner"
).split()

_INSTRUCTION_REPEATS = 50  # weight the task instructions so their words become single tokens


def _corpus() -> list[str]:
    from forcerft_drake.tasks import TASKS

    instructions = [TASKS[name].instruction for name in sorted(TASKS)]
    # SmolVLA's processor appends "\n" to every task (NewLineTaskProcessorStep).
    lines = [f"{text}\n" for text in instructions] * _INSTRUCTION_REPEATS
    lines += [" ".join(GENERIC_WORDS[i:i + 8]) + "\n" for i in range(0, len(GENERIC_WORDS), 8)]
    lines += [f"{word}\n" for word in GENERIC_WORDS]
    return lines


def _train_tokenizer(vocab_size: int):
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tokenizer = Tokenizer(models.BPE())
    # Byte-level like SmolLM's tokenizer: any text (newline included) tokenizes without <unk>.
    tokenizer.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tokenizer.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=list(_SPECIAL_TOKENS),
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(),
                                  show_progress=False)
    tokenizer.train_from_iterator(_corpus(), trainer)
    return PreTrainedTokenizerFast(tokenizer_object=tokenizer, bos_token=_BOS, eos_token=_EOS,
                                   pad_token=_PAD, unk_token=_UNK, model_max_length=512,
                                   extra_special_tokens=dict(_IMAGE_TOKENS))


def build_tiny_backbone(out_dir: str | Path, image_size: int = 64, patch_size: int = 8,
                        scale_factor: int = 2, vision_width: int = 64, vision_layers: int = 2,
                        text_width: int = 96, text_layers: int = 4, text_heads: int = 4,
                        text_kv_heads: int = 2, text_ffn: int = 256, vocab_size: int = 1024,
                        max_positions: int = 512) -> Path:
    """Write the tiny backbone (config, processor config, tokenizer) into ``out_dir``.

    Deterministic: the same arguments give byte-identical files. Each image becomes
    ``(image_size / patch_size / scale_factor)²`` prefix tokens (16 with the defaults).
    """
    from transformers import (
        SmolVLMConfig,
        SmolVLMImageProcessor,
        SmolVLMProcessor,
        SmolVLMVideoProcessor,
    )

    grid = image_size // patch_size
    if image_size % patch_size or grid % scale_factor:
        raise ValueError(f"image_size {image_size} must be a multiple of patch_size {patch_size} "
                         f"with a patch grid divisible by scale_factor {scale_factor}")
    if text_width % text_heads or (text_width // text_heads) % 2:
        raise ValueError(f"text_width {text_width} must split into {text_heads} heads of even size")
    tokenizer = _train_tokenizer(vocab_size)
    tokens_per_image = (grid // scale_factor) ** 2
    # No image splitting: SmolVLA embeds each camera image as one tile of image_size².
    size = {"longest_edge": image_size}
    processor = SmolVLMProcessor(
        SmolVLMImageProcessor(size=size, max_image_size=size, do_image_splitting=False),
        tokenizer,
        SmolVLMVideoProcessor(size=size, max_image_size=size),
        image_seq_len=tokens_per_image)
    text_config = dict(
        model_type="llama", vocab_size=len(tokenizer), hidden_size=text_width,
        intermediate_size=text_ffn, num_hidden_layers=text_layers, num_attention_heads=text_heads,
        num_key_value_heads=text_kv_heads, head_dim=text_width // text_heads,
        max_position_embeddings=max_positions, rms_norm_eps=1e-5, tie_word_embeddings=False,
        pad_token_id=tokenizer.pad_token_id, bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id)
    vision_config = dict(
        hidden_size=vision_width, intermediate_size=2 * vision_width,
        num_hidden_layers=vision_layers, num_attention_heads=max(1, vision_width // 16),
        image_size=image_size, patch_size=patch_size)
    config = SmolVLMConfig(
        text_config=text_config, vision_config=vision_config, scale_factor=scale_factor,
        image_token_id=tokenizer.convert_tokens_to_ids(_IMAGE_TOKENS["image_token"]),
        pad_token_id=tokenizer.pad_token_id)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # Written apart first, so that a file transformers adds or renames is noticed rather than
    # mixed with whatever the target directory already holds.
    with tempfile.TemporaryDirectory() as scratch:
        processor.save_pretrained(scratch)
        config.save_pretrained(scratch)
        written = sorted(p.name for p in Path(scratch).iterdir())
        if written != sorted(BACKBONE_FILES):
            raise RuntimeError(f"transformers wrote {written}, expected {sorted(BACKBONE_FILES)}")
        for name in BACKBONE_FILES:
            shutil.copyfile(Path(scratch) / name, out / name)
    return out


def resolve_backbone(name: str) -> str:
    """Where SmolVLA should load the backbone ``name`` from.

    A directory ``REPO_ROOT / name`` (or an absolute directory) gives its absolute path. A name
    that looks like a local path (absolute, or starting with ``models/``, ``./``, ``../``) but is no
    directory raises ForceRFTError; anything else is a hub id and is returned unchanged.
    """
    local = REPO_ROOT / name  # an absolute name replaces REPO_ROOT
    if local.is_dir():
        return str(local.resolve())
    if Path(name).is_absolute() or name.startswith(("models/", "./", "../")):
        raise ForceRFTError(f"backbone directory not found: {local}")
    return name


def backbone_geometry(name: str) -> dict[str, int] | None:
    """Depth and image size of a local backbone (what SmolVLA's ``num_vlm_layers`` and
    ``resize_imgs_with_padding`` must be set to); None for a hub id, whose config is not read."""
    path = Path(resolve_backbone(name))
    if not path.is_dir():
        return None
    config_file = path / "config.json"
    if not config_file.is_file():
        raise ForceRFTError(f"backbone directory has no config.json: {path}")
    config = json.loads(config_file.read_text())
    try:
        return {"num_layers": int(config["text_config"]["num_hidden_layers"]),
                "image_size": int(config["vision_config"]["image_size"])}
    except (KeyError, TypeError, ValueError):
        raise ForceRFTError(f"{config_file}: not a SmolVLM config (needs text_config and "
                            "vision_config)") from None

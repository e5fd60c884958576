"""Pretraining the prior's vision-language backbone on the station's own renders (issue 10).

SmolVLA's published prior starts from SmolVLM2, pretrained on web-scale images; R7's 10,000
SFT updates of batch 4 presume that. Nothing can be downloaded here, so the stand-in is a
SmolVLM2-style backbone pretrained on a corpus the project renders itself
(``prior/corpus.py``): randomized scenes of all three tasks, no demonstration actions.

**Objective.** From both camera images and the task's instruction, through exactly the code
path SmolVLA runs at inference (``embed_prefix`` and the VLM layers of
``vlm_with_expert.forward``), the prefix features P_i (the VLM's final-norm outputs) must
regress the scene's geometry: where the fixture is relative to the TCP (in the TCP frame
and in base-frame axes), its yaw relative to the tool (modulo the task's symmetry), the TCP
pose, the in-hand offset of the held object, the gripper opening and the ink left on the
board. A small attention-pooling readout (learned queries over P_i) feeds an MLP head;
the readout is discarded after pretraining, so everything the prior later uses must sit in
P_i and in the VLM's layers, whose keys and values SmolVLA's action expert attends to.
The loss is the smooth-L1 error of the standardized targets over the entries that apply
to a sample's task (L1 beyond ~1 mm of fixture offset, so millimetres still pull), plus a
dense keypoint term on the image tokens of P_i: for the fixture and the TCP in the external
image and the fixture and the held object in the wrist image (``corpus.KEYPOINTS``, pixels
fixed by the labels), a softmax over the camera's tokens must pick the token the point
falls in (cross-entropy) and that token must regress the point's offset within it (L1).
This is the spatial-softmax keypoint objective of visuomotor pretraining (Levine et al.
2016) on a transformer's tokens; without it, a first run of 1,000 updates with only the
global readout left the fixture 13-22 mm off (docs/prior.md).
Augmentation: photometric only (brightness, contrast, colour gain and pixel noise per
image), as the labels are geometric.

The state token that SmolVLA appends to the prefix is given a zero (mean) state here, so the
backbone cannot read the answer from proprioception and must see it.

**Output.** A SmolVLM checkpoint directory (``config.json``, ``model.safetensors``, the
processor and tokenizer files of the untrained backbone it started from, and
``pretrain.json`` with the objective, the corpus and the held-out errors). ``factory``
loads its weights into a fresh prior; the weights are float32 so that SFT checkpoints load
exactly.

**Long job.** Resumable from atomic checkpoints (weights, optimizer, generators, counters)
every ``checkpoint_every`` updates, with a tqdm progress bar.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from forcerft_drake.actions import wrap_angle
from forcerft_drake.errors import ForceRFTError
from forcerft_drake.outputs import CHECKPOINTS, publish_checkpoint, start_or_resume
from forcerft_drake.prior.backbone import BACKBONE_FILES, build_tiny_backbone

TRAINING_DIR = CHECKPOINTS
STATE_FILE = "state.pt"
PRETRAIN_FILE = "pretrain.json"
WEIGHTS_FILE = "model.safetensors"


@dataclass
class PretrainConfig:
    updates: int = 8_000
    batch_size: int = 32
    peak_lr: float = 5e-4
    warmup: int = 300
    final_lr: float = 1e-5
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    checkpoint_every: int = 250
    eval_every: int = 500
    eval_samples: int = 600
    queries: int = 8
    keypoint_weight: float = 1.0
    # Share of each batch drawn from the samples near a fixture (``is_near``); 0 samples the
    # corpus uniformly. The prior's millimetres are made there, and they are ~1/3 of it.
    near_fraction: float = 0.0
    # Weight of the dense yaw loss (``yaw_loss``); 0 leaves it out (and the probe without
    # its head, as the shipped backbone was trained).
    yaw_weight: float = 0.0
    seed: int = 0
    # Photometric augmentation (per image): brightness +-, contrast +-, colour gain +-, noise.
    augment: dict = field(default_factory=lambda: {"brightness": 0.08, "contrast": 0.15,
                                                   "gain": 0.08, "noise": 0.02})


def learning_rate(step: int, config: PretrainConfig) -> float:
    """Linear warm-up, then cosine decay to ``final_lr`` at the last update."""
    from forcerft_drake.prior.sft import warmup_cosine

    return warmup_cosine(step, config.peak_lr, config.warmup, config.updates,
                         config.final_lr)


class BackboneProbe(nn.Module):
    """A plain SmolVLA's prefix path (vision encoder, connector, VLM layers) plus a readout.

    Only ``vlm`` (the SmolVLM) is kept after pretraining. The action expert and the state
    projection are built with the SmolVLA but take no part (their weights never change).
    """

    def __init__(self, backbone: str, target_dim: int, queries: int = 8,
                 dense_yaw: bool = False):
        super().__init__()
        from forcerft_drake.prior.factory import make_policy, make_prior_config

        self.policy = make_policy(make_prior_config(use_force=False, backbone=backbone))
        vlm = self.vlm
        # lerobot freezes the VLM's last layer and final norm (its expert never reads their
        # output); the readout reads exactly that output, so everything of the VLM trains.
        for p in self.policy.parameters():
            p.requires_grad_(False)
        for p in vlm.parameters():
            p.requires_grad_(True)
        for p in vlm.lm_head.parameters():  # unused: the prefix is never decoded to text
            p.requires_grad_(False)
        width = vlm.config.text_config.hidden_size
        heads = vlm.config.text_config.num_attention_heads
        self.queries = nn.Parameter(torch.randn(queries, width) * 0.02)
        self.pool = nn.MultiheadAttention(width, heads, batch_first=True)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Sequential(nn.Linear(queries * width, 512), nn.SiLU(),
                                  nn.Linear(512, target_dim))
        from forcerft_drake.prior.corpus import KEYPOINTS

        vision = vlm.config.vision_config
        self.grid = vision.image_size // vision.patch_size // vlm.config.scale_factor
        self.image_size = vision.image_size
        # Per camera: a logit and a (column, row) offset for each of its keypoints.
        self.cameras = ("ext", "wrist")
        self.keypoint_slots = [[k for k, (_, cam) in enumerate(KEYPOINTS) if cam == camera]
                               for camera in self.cameras]
        self.keypoint_heads = nn.ModuleList(nn.Linear(width, 3 * len(slots))
                                            for slots in self.keypoint_slots)
        # The fixture's token in the wrist image regresses sin, cos of k x its relative yaw
        # (``yaw_loss``): the square plug enters only within ~3 deg, and this puts the yaw
        # at one known token of P_i, where the action expert's attention can find it.
        self.yaw_head = nn.Linear(width, 2) if dense_yaw else None

    @property
    def vlm(self) -> nn.Module:
        return self.policy.model.vlm_with_expert.vlm

    def trainable(self) -> list[nn.Parameter]:
        return [p for p in self.parameters() if p.requires_grad]

    def prefix(self, images: dict[str, Tensor], tasks: list[str]) -> tuple[Tensor, Tensor]:
        """P_i (B, L, D) and its padding mask, as SmolVLA computes them for ``images``."""
        from lerobot.policies.smolvla.modeling_smolvla import make_att_2d_masks

        from forcerft_drake.prior.processor_force_smolvla import prepare_batch

        policy = self.policy
        size = len(tasks)
        state_dim = policy.config.robot_state_feature.shape[0]
        raw = {**images, "observation.state": torch.zeros(size, state_dim), "task": tasks}
        batch = prepare_batch(policy, raw)
        imgs, img_masks = policy.prepare_images(batch)
        state = policy.prepare_state(batch)
        from lerobot.utils.constants import OBS_LANGUAGE_ATTENTION_MASK, OBS_LANGUAGE_TOKENS

        model = policy.model
        embs, pad, att = model.embed_prefix(imgs, img_masks, batch[OBS_LANGUAGE_TOKENS],
                                            batch[OBS_LANGUAGE_ATTENTION_MASK], state=state)
        outputs, _ = model.vlm_with_expert.forward(
            attention_mask=make_att_2d_masks(pad, att),
            position_ids=torch.cumsum(pad, dim=1) - 1, past_key_values=None,
            inputs_embeds=[embs, None], use_cache=True)  # prefill: as at inference
        return outputs[0], pad

    def forward(self, images: dict[str, Tensor], tasks: list[str]
                ) -> tuple[Tensor, Tensor, Tensor, Tensor | None]:
        """The global targets (B, T), per keypoint (``corpus.KEYPOINTS``) the logits over
        its camera's tokens (B, K, n) and the offsets within each token (B, K, n, 2, in
        token units from the token's centre), and with ``dense_yaw`` each wrist token's
        (sin, cos) of the fixture's relative yaw (B, n, 2; else None)."""
        features, pad = self.prefix(images, tasks)
        queries = self.queries[None].expand(features.shape[0], -1, -1)
        pooled, _ = self.pool(queries, features, features, key_padding_mask=~pad,
                              need_weights=False)
        n = self.grid * self.grid
        logits, offsets = [None] * 4, [None] * 4
        for c, (slots, head) in enumerate(zip(self.keypoint_slots, self.keypoint_heads,
                                              strict=True)):
            # P_i begins with the cameras' image tokens, in config order (embed_prefix).
            out = head(features[:, c * n:(c + 1) * n])  # (B, n, 3 * k)
            for j, k in enumerate(slots):
                logits[k] = out[..., 3 * j]
                offsets[k] = out[..., 3 * j + 1:3 * j + 3]
        wrist = self.cameras.index("wrist")
        yaw = (None if self.yaw_head is None
               else self.yaw_head(features[:, wrist * n:(wrist + 1) * n]))
        return (self.head(self.norm(pooled).flatten(1)), torch.stack(logits, 1),
                torch.stack(offsets, 1), yaw)

    def token_of(self, uv: Tensor) -> tuple[Tensor, Tensor]:
        """The token index of 128 px pixel coordinates (..., 2) and the offset from its
        centre in token units; pixels scale to the backbone's image size as SmolVLA's
        resize does."""
        from forcerft_drake.prior.corpus import IMAGE_SIZE

        cell = IMAGE_SIZE / self.grid
        scaled = (uv + 0.5) / cell  # continuous token coordinates, (0, grid)
        index = scaled.floor().clamp(0, self.grid - 1)
        token = (index[..., 1] * self.grid + index[..., 0]).long()
        return token, scaled - index - 0.5

    def keypoint_pixels(self, logits: Tensor, offsets: Tensor) -> Tensor:
        """Predicted pixels (B, K, 2): the most likely token's centre plus its offset."""
        from forcerft_drake.prior.corpus import IMAGE_SIZE

        token = logits.argmax(-1)
        offset = torch.gather(offsets, 2, token[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
        index = torch.stack([token % self.grid, token // self.grid], -1).float()
        return (index + 0.5 + offset) * (IMAGE_SIZE / self.grid) - 0.5


def augment(images: Tensor, generator: torch.Generator, settings: dict) -> Tensor:
    """Photometric jitter of (B, 3, H, W) images in [0, 1]; geometry is left alone."""
    b = images.shape[0]

    def uniform(scale, *shape):
        return (torch.rand(b, *shape, generator=generator) * 2 - 1) * scale

    mean = images.mean(dim=(1, 2, 3), keepdim=True)
    contrast = 1 + uniform(settings["contrast"], 1, 1, 1)
    gain = 1 + uniform(settings["gain"], 3, 1, 1)
    out = (images - mean) * contrast + mean
    out = out * gain + uniform(settings["brightness"], 1, 1, 1)
    out = out + torch.randn(images.shape, generator=generator) * settings["noise"]
    return out.clamp(0.0, 1.0)


def _batch_images(ext: np.ndarray, wrist: np.ndarray) -> dict[str, Tensor]:
    from forcerft_drake.prior.demo_data import IMAGE_KEYS

    return {IMAGE_KEYS[0]: torch.from_numpy(ext).permute(0, 3, 1, 2).float() / 255.0,
            IMAGE_KEYS[1]: torch.from_numpy(wrist).permute(0, 3, 1, 2).float() / 255.0}


# -- the corpus in memory ---------------------------------------------------------------------
class CorpusArrays:
    """One split of a rendered corpus (``prior/corpus.py``) held in memory as uint8 images."""

    def __init__(self, corpus_dir: Path, split: str):
        from forcerft_drake.prior.corpus import load_corpus
        from forcerft_drake.tasks import TASKS

        data = load_corpus(corpus_dir, split=split)
        self.ext, self.wrist = data["ext"], data["wrist"]
        self.targets = data["targets"].astype(np.float32)
        self.mask = data["mask"].astype(bool)
        self.task = data["task"].astype(int)
        self.layout = data["layout"]
        from forcerft_drake.prior.corpus import keypoints

        self.uv, self.uv_valid = keypoints(self.targets, self.mask, data["ext_jitter"])
        self.uv = np.nan_to_num(self.uv).astype(np.float32)
        lo, hi = self.layout["fixture_in_tcp"]
        self.near = np.flatnonzero(is_near(self.targets[:, lo:hi])
                                   & self.mask[:, lo:hi].all(1))
        self.task_names = list(data["task_names"])
        self.instructions = [TASKS[name].instruction for name in self.task_names]
        self.size = len(self.task)
        if self.size == 0:
            raise ForceRFTError(f"{corpus_dir}: the {split} split is empty")

    def sample(self, rng: np.random.Generator, size: int, near_fraction: float) -> np.ndarray:
        """Indices of one batch: ``round(near_fraction * size)`` of them near a fixture."""
        near = int(round(near_fraction * size)) if len(self.near) else 0
        picked = rng.integers(0, self.size, size - near)
        if near:
            picked = np.concatenate([picked, self.near[rng.integers(0, len(self.near), near)]])
        return picked

    def standardizer(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-column mean and std over the entries that apply (masked)."""
        t, m = self.targets, self.mask
        count = np.maximum(m.sum(0), 1)
        mean = (t * m).sum(0) / count
        std = np.sqrt((((t - mean) * m) ** 2).sum(0) / count)
        return mean, np.where(std > 1e-6, std, 1.0)

    def batch(self, indices) -> tuple[dict[str, Tensor], list[str], np.ndarray, np.ndarray]:
        indices = np.sort(np.asarray(indices))
        return (_batch_images(self.ext[indices], self.wrist[indices]),
                [self.instructions[k] for k in self.task[indices]],
                self.targets[indices], self.mask[indices])

    def keypoint_batch(self, indices) -> tuple[Tensor, Tensor]:
        indices = np.sort(np.asarray(indices))
        return torch.from_numpy(self.uv[indices]), torch.from_numpy(self.uv_valid[indices])


HUBER_BETA = 0.02  # std units: quadratic only below ~1 mm of the fixture's lateral spread


def masked_loss(prediction: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """Smooth-L1 of standardized targets over the entries that apply.

    The fixture spreads over ~+-8 cm, so a 1 mm error is ~0.02 std: a squared error would
    stop pulling long before millimetres; an L1-like loss keeps the same pull down to there."""
    error = torch.nn.functional.smooth_l1_loss(prediction, target, reduction="none",
                                               beta=HUBER_BETA) * mask
    return error.sum() / mask.sum().clamp(min=1)


def keypoint_loss(probe: BackboneProbe, logits: Tensor, offsets: Tensor, uv: Tensor,
                  valid: Tensor) -> Tensor:
    """Cross-entropy of the token each keypoint falls in plus the L1 error of its offset
    within that token, averaged over the keypoints that are known and in view."""
    token, offset = probe.token_of(uv)
    ce = torch.nn.functional.cross_entropy(logits.flatten(0, 1), token.flatten(),
                                           reduction="none").view(token.shape)
    chosen = torch.gather(offsets, 2, token[..., None, None].expand(-1, -1, 1, 2))[:, :, 0]
    l1 = (chosen - offset).abs().sum(-1)
    return ((ce + l1) * valid).sum() / valid.sum().clamp(min=1)


FIXTURE_AT_WRIST = 2  # index of ("fixture", "wrist") in corpus.KEYPOINTS (a test checks)


def yaw_loss(probe: BackboneProbe, yaw: Tensor, uv: Tensor, visible: Tensor,
             target: Tensor, mask: Tensor, yaw_cols: slice) -> Tensor:
    """L1 of the (sin, cos) of k x the fixture's relative yaw read at the token the
    fixture falls in in the wrist image, over the samples where it is in view and the
    fixture has a yaw (k > 0). In raw units: 1 deg of plug yaw moves sin(4 dyaw) by up
    to 0.07, so an L1 keeps pulling down to a degree."""
    token, _ = probe.token_of(uv[:, FIXTURE_AT_WRIST])
    read = torch.gather(yaw, 1, token[:, None, None].expand(-1, 1, 2))[:, 0]
    valid = (visible[:, FIXTURE_AT_WRIST] & mask[:, yaw_cols].all(1)).float()
    error = (read - target[:, yaw_cols]).abs().sum(-1)
    return (error * valid).sum() / valid.sum().clamp(min=1)


def yaw_error_deg(predicted_sin_cos: np.ndarray, true_sin_cos: np.ndarray,
                  symmetry: np.ndarray) -> np.ndarray:
    """|yaw error| in degrees of the fixture's yaw modulo its symmetry k, from (sin, cos)
    of k x the relative yaw."""
    predicted = np.arctan2(predicted_sin_cos[:, 0], predicted_sin_cos[:, 1])
    truth = np.arctan2(true_sin_cos[:, 0], true_sin_cos[:, 1])
    return np.rad2deg(np.abs(wrap_angle(predicted - truth))) / np.maximum(symmetry, 1)


# -- checkpoints --------------------------------------------------------------------------------
def _save_checkpoint(out: Path, step: int, probe: BackboneProbe, optimizer, sampler,
                     generator: torch.Generator, extra: dict) -> None:
    def write(directory: Path) -> None:
        torch.save({"step": step, "probe": probe.state_dict(),
                    "optimizer": optimizer.state_dict(), "torch_rng": torch.get_rng_state(),
                    "augment_rng": generator.get_state(),
                    "sampler": sampler.bit_generator.state, **extra}, directory / STATE_FILE)

    publish_checkpoint(out, step, STATE_FILE, write)


# -- evaluation -----------------------------------------------------------------------------------
NEAR_LATERAL = 0.02  # m: "near the fixture" = within 20 mm laterally ...
NEAR_HEIGHT = 0.08  # m: ... and at most 80 mm above it (the prior's final approach)


def is_near(fixture_in_tcp: np.ndarray) -> np.ndarray:
    """Rows (N, 3) of the fixture relative to the TCP that count as near the fixture."""
    return ((np.linalg.norm(fixture_in_tcp[:, :2], axis=1) <= NEAR_LATERAL)
            & (np.abs(fixture_in_tcp[:, 2]) <= NEAR_HEIGHT))


@torch.no_grad()
def evaluate(probe: BackboneProbe, data: CorpusArrays, mean: np.ndarray, std: np.ndarray,
             samples: int | None = None, batch_size: int = 50) -> dict:
    """Held-out errors in physical units: the median absolute error per target group, and
    the fixture error in the TCP frame, lateral (x, y) and vertical (z), near and far from
    the fixture."""
    probe.eval()
    count = data.size if samples is None else min(samples, data.size)
    indices = np.linspace(0, data.size - 1, count).round().astype(int)
    predictions, pixels, dense = [], [], []
    for start in range(0, count, batch_size):
        images, tasks, _, _ = data.batch(indices[start:start + batch_size])
        global_out, logits, offsets, yaw = probe(images, tasks)
        predictions.append(global_out.numpy() * std + mean)
        pixels.append(probe.keypoint_pixels(logits, offsets).numpy())
        if yaw is not None:  # read at the token the probe itself locates the fixture in
            token = logits[:, FIXTURE_AT_WRIST].argmax(-1)
            dense.append(yaw[torch.arange(len(token)), token].numpy())
    probe.train()
    predicted = np.concatenate(predictions)
    pixel_error = np.linalg.norm(np.concatenate(pixels) - data.uv[indices], axis=-1)
    truth, mask = data.targets[indices], data.mask[indices]
    report: dict = {"samples": int(count), "median_abs_error": {}}
    for name, (lo, hi) in data.layout.items():
        cols = slice(lo, hi)
        applies = mask[:, cols].all(1)
        if applies.any():
            error = np.abs(predicted[applies, cols] - truth[applies, cols])
            report["median_abs_error"][name] = [float(v) for v in np.median(error, 0)]
    lo, hi = data.layout["fixture_in_tcp"]
    rel = truth[:, lo:hi]
    lateral = np.linalg.norm(predicted[:, lo:lo + 2] - rel[:, :2], axis=1)
    vertical = np.abs(predicted[:, lo + 2] - rel[:, 2])  # the board's height for wiping
    near = is_near(rel)
    for label, rows in (("near", near), ("far", ~near)):
        for k, task in enumerate(data.task_names):
            pick = rows & (data.task[indices] == k) & mask[:, lo:hi].all(1)
            if pick.any():
                for kind, error in (("lateral", lateral), ("vertical", vertical)):
                    report.setdefault(f"fixture_{kind}_mm_{label}", {})[task] = _spread(
                        error[pick] * 1e3)
    from forcerft_drake.prior.corpus import GEOMETRY, KEYPOINTS

    # The fixture's yaw modulo its symmetry, in degrees: the square plug enters within ~3.
    lo, hi = data.layout["fixture_yaw"]
    symmetry = np.array([GEOMETRY[name].symmetry for name in data.task_names])[
        data.task[indices]]
    readouts = {"global": predicted[:, lo:hi]}
    if dense:
        readouts["dense"] = np.concatenate(dense)
    for source, values in readouts.items():
        error = yaw_error_deg(values, truth[:, lo:hi], symmetry)
        for label, rows in (("near", near), ("all", np.ones_like(near))):
            for k, task in enumerate(data.task_names):
                pick = rows & (data.task[indices] == k) & mask[:, lo:hi].all(1)
                if pick.any():
                    report.setdefault(f"fixture_yaw_deg_{source}_{label}", {})[task] = \
                        _spread(error[pick])

    for k, (point, camera) in enumerate(KEYPOINTS):
        for label, rows in (("near", near), ("all", np.ones_like(near))):
            pick = rows & data.uv_valid[indices, k]
            if pick.any():
                report.setdefault(f"keypoint_px_{label}", {})[f"{point}@{camera}"] = \
                    _spread(pixel_error[pick, k])
    return report


def _spread(errors: np.ndarray) -> dict:
    return {"median": float(np.median(errors)), "p90": float(np.percentile(errors, 90)),
            "n": int(len(errors))}


# -- the job ------------------------------------------------------------------------------
def _with_defaults(saved: dict) -> dict:
    """A checkpoint's settings with the PretrainConfig fields added since it was written
    at their defaults, which reproduce the objective it was trained with (yaw_weight 0:
    no dense yaw loss), so that such a run resumes."""
    defaults = asdict(PretrainConfig())
    config = {**{k: v for k, v in defaults.items() if k not in saved["config"]},
              **saved["config"]}
    return {**saved, "config": config}


def pretrain_backbone(corpus_dir: Path, out: Path, config: PretrainConfig,
                      geometry: dict | None = None, resume: bool = False,
                      progress: bool = True, log=print, init_from: Path | None = None
                      ) -> dict:
    """Pretrain a backbone of ``geometry`` (``backbone.STATION_GEOMETRY`` by default) on the
    corpus; returns the final report. ``out`` must be new, or with ``resume`` an unfinished
    run of the same configuration. The finished backbone directory is ``out`` itself.

    ``init_from`` (a backbone directory, e.g. an earlier run's) continues training its
    weights under this run's schedule, with a fresh readout; its geometry is the one used."""
    from tqdm import tqdm

    from forcerft_drake.prior.backbone import STATION_GEOMETRY

    started = time.perf_counter()
    out, corpus_dir = Path(out), Path(corpus_dir)
    if init_from is not None:
        init_from = Path(init_from)
        geometry = _backbone_geometry(init_from)
    geometry = dict(STATION_GEOMETRY if geometry is None else geometry)
    checkpoint = start_or_resume(out, WEIGHTS_FILE, STATE_FILE, resume,
                                 "a pretrained backbone")
    train, val = CorpusArrays(corpus_dir, "train"), CorpusArrays(corpus_dir, "val")
    # JSON-shaped, so that the copy in a checkpoint compares equal after a reload.
    settings = json.loads(json.dumps({"config": asdict(config), "geometry": geometry,
                                      "corpus": str(corpus_dir), "layout": train.layout,
                                      "init_from": None if init_from is None
                                      else str(init_from)}))
    untrained = out / TRAINING_DIR / "untrained_backbone"
    if checkpoint is not None:
        state = torch.load(checkpoint / STATE_FILE, weights_only=False)
        if _with_defaults(state["settings"]) != settings:
            raise ForceRFTError(f"{out}: --resume with a different configuration, geometry "
                                "or corpus")
    else:
        shutil.rmtree(untrained, ignore_errors=True)
        if init_from is None:
            build_tiny_backbone(untrained, **geometry)
        else:  # factory loads a local backbone's weights file into the fresh prior
            untrained.mkdir(parents=True)
            for name in (*BACKBONE_FILES, WEIGHTS_FILE):
                shutil.copyfile(init_from / name, untrained / name)
    torch.manual_seed(config.seed)
    sampler = np.random.default_rng(config.seed)
    generator = torch.Generator().manual_seed(config.seed + 1)
    probe = BackboneProbe(str(untrained), train.targets.shape[1], config.queries,
                          dense_yaw=config.yaw_weight > 0)
    yaw_cols = slice(*train.layout["fixture_yaw"])
    optimizer = torch.optim.AdamW(probe.trainable(), lr=config.peak_lr,
                                  weight_decay=config.weight_decay)
    mean, std = train.standardizer()
    start, losses, evaluations = 0, [], []
    if checkpoint is not None:
        probe.load_state_dict(state["probe"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        generator.set_state(state["augment_rng"])
        sampler.bit_generator.state = state["sampler"]
        start, losses = state["step"], list(state["losses"])
        evaluations = list(state["evaluations"])
        log(f"resuming {out} at update {start}")
    mean_t, std_t = torch.from_numpy(mean), torch.from_numpy(std)
    probe.train()
    step_times = []
    with tqdm(total=config.updates, initial=start, unit="update",
              disable=not progress) as bar:
        for step in range(start, config.updates):
            tick = time.perf_counter()
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(step, config)
            picked = train.sample(sampler, config.batch_size, config.near_fraction)
            images, tasks, target, mask = train.batch(picked)
            uv, visible = train.keypoint_batch(picked)
            images = {k: augment(v, generator, config.augment) for k, v in images.items()}
            raw, mask = torch.from_numpy(target), torch.from_numpy(mask)
            target = (raw - mean_t) / std_t
            predicted, logits, offsets, yaw = probe(images, tasks)
            loss = (masked_loss(predicted, target, mask)
                    + config.keypoint_weight * keypoint_loss(probe, logits, offsets, uv,
                                                              visible))
            if yaw is not None:
                loss = loss + config.yaw_weight * yaw_loss(probe, yaw, uv, visible, raw,
                                                           mask, yaw_cols)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(probe.trainable(), config.grad_clip)
            optimizer.step()
            losses.append(float(loss.detach()))
            step_times.append(time.perf_counter() - tick)
            bar.update(1)
            done = step + 1
            if done % 25 == 0:
                bar.set_postfix(loss=f"{np.mean(losses[-100:]):.4f}")
            if done % config.eval_every == 0 and done < config.updates:
                report = evaluate(probe, val, mean, std, config.eval_samples)
                evaluations.append({"update": done, **report})
                log(f"update {done}: held-out fixture lateral error near (mm) "
                    f"{_near_summary(report)}")
            if done % config.checkpoint_every == 0 and done < config.updates:
                _save_checkpoint(out, done, probe, optimizer, sampler, generator,
                                 {"settings": settings, "losses": losses,
                                  "evaluations": evaluations})
    report = evaluate(probe, val, mean, std)
    summary = {
        "objective": "masked smooth-L1 of standardized scene targets from P_i (see "
                     "forcerft_drake/prior/pretrain.py)",
        **settings, "train_samples": train.size, "val_samples": val.size,
        "target_mean": mean.tolist(), "target_std": std.tolist(),
        "final_loss_mean_last_200": float(np.mean(losses[-200:])),
        "held_out": report, "evaluations": evaluations,
        "update_time_median_s": float(np.median(step_times)) if step_times else None,
        "updates_this_run": len(step_times), "wall_time_s": time.perf_counter() - started}
    export_backbone(probe, untrained, out, summary)
    shutil.rmtree(out / TRAINING_DIR, ignore_errors=True)
    return summary


def _backbone_geometry(directory: Path) -> dict:
    """The geometry of a pretrained backbone directory, from its pretrain.json."""
    report = directory / PRETRAIN_FILE
    missing = [n for n in (*BACKBONE_FILES, WEIGHTS_FILE) if not (directory / n).is_file()]
    if missing or not report.is_file():
        raise ForceRFTError(f"{directory}: not a pretrained backbone (missing "
                            f"{', '.join(missing or [PRETRAIN_FILE])})")
    return dict(json.loads(report.read_text())["geometry"])


def _near_summary(report: dict) -> str:
    near = report.get("fixture_lateral_mm_near", {})
    text = ", ".join(f"{task} {v['median']:.2f}" for task, v in near.items()) or "-"
    wrist = report.get("keypoint_px_near", {}).get("fixture@wrist")
    text += f"; wrist fixture keypoint {wrist['median']:.2f} px" if wrist else ""
    for source in ("global", "dense"):
        yaw = report.get(f"fixture_yaw_deg_{source}_near", {}).get("plug_insertion")
        text += f"; plug yaw ({source}) {yaw['median']:.2f} deg" if yaw else ""
    return text


def export_backbone(probe: BackboneProbe, untrained: Path, out: Path, summary: dict) -> None:
    """Write the SmolVLM checkpoint (float32) with the untrained backbone's processor and
    tokenizer files; the weights file goes last, as it marks the backbone complete."""
    from forcerft_drake.outputs import write_atomic

    scratch = out / TRAINING_DIR / ".export.tmp"
    shutil.rmtree(scratch, ignore_errors=True)
    probe.vlm.save_pretrained(scratch, safe_serialization=True)
    for name in BACKBONE_FILES:
        if name != "config.json":
            shutil.copyfile(untrained / name, out / name)
    shutil.copyfile(scratch / "config.json", out / "config.json")
    write_atomic(out / PRETRAIN_FILE, json.dumps(summary, indent=1))
    os.replace(scratch / WEIGHTS_FILE, out / WEIGHTS_FILE)
    shutil.rmtree(scratch, ignore_errors=True)

"""Supervised fine-tuning of the prior (R7): conditional flow matching on 50-step chunks of
demonstration actions relative to the request state (R3, R5), normalized with frozen
demonstration statistics (R2), plus the routing regularizers of the force fusion.

10,000 updates, batch 4, AdamW at peak 1e-4 with 500 linear warm-up updates and a cosine
decay to 2.5e-6. Checkpoints (policy, optimizer, schedule, random generators, counters) are
written to a temporary directory and renamed into place, so a crash leaves either the
previous or the new checkpoint, never half of one; ``resume`` continues from the newest.
"""

from __future__ import annotations

import math
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from forcerft_drake.errors import ForceRFTError
from forcerft_drake.outputs import CHECKPOINTS, publish_checkpoint, start_or_resume
from forcerft_drake.prior.backbone import TINY_BACKBONE
from forcerft_drake.prior.demo_data import (
    DemoChunks,
    PriorStats,
    dataset_task,
    first_correction_episode,
    open_demos,
)

TRAINING_DIR = CHECKPOINTS
STATE_FILE = "training_state.pt"
FINAL_MARKER = "model.safetensors"


@dataclass
class SFTConfig:
    use_force: bool = True
    steps: int = 10_000
    batch_size: int = 4
    peak_lr: float = 1e-4
    warmup_steps: int = 500
    final_lr: float = 2.5e-6
    checkpoint_every: int = 500
    seed: int = 0
    # A plain SmolVLA checkpoint (directory or hub id) to start from instead of a fresh prior
    # (``forcerft_drake.prior.init_from``); part of the configuration, so --resume repeats it.
    init_from: str | None = None
    # The backbone a fresh prior starts from (a repository-relative directory or a hub id).
    backbone: str = TINY_BACKBONE
    # lerobot's default for a pretrained VLM; issue 10 measures the prior both ways.
    freeze_vision_encoder: bool = False
    # A peak learning rate of its own for the force gate alpha (a deviation from R7 when
    # set; docs/prior.md): at 1e-4 AdamW moves alpha by at most ~1e-4 an update.
    gate_lr: float | None = None
    # Chunks that start within recovery_seconds after injected noise (the frames a
    # demonstrator marked not imitable, DemoChunks.recovering) are drawn recovery_weight
    # times as often as the others: a deviation from R7's uniform draw when not 1
    # (docs/prior.md, "Session 26"). At 1 the draw is bit-identical to before.
    recovery_weight: float = 1.0
    recovery_seconds: float = 2.0
    # Chunks that start within final_seconds before their demonstration's last contact
    # (DemoChunks.finishing: how the demonstrator finishes, wiping's final lift off a clean
    # board, docs/prior.md "Session 35") are drawn final_weight times as often: the same
    # kind of deviation from R7; the two weights multiply where both apply.
    final_weight: float = 1.0
    final_seconds: float = 1.0
    # Chunks that start at or before their demonstration's first contact (DemoChunks.
    # approaching: the approach to where it touches, a fifth of the sweeps' frames; docs/prior.md
    # "Session 37") are drawn approach_weight times as often; the same kind of deviation.
    approach_weight: float = 1.0
    # Chunks that start in a collect-corrections dataset's takeover episodes (DemoChunks.
    # correcting: the operator acting from the prior's own states, docs/prior.md "Session
    # 44") are drawn correction_weight times as often; the same kind of deviation. The
    # other weights multiply with it where they apply.
    correction_weight: float = 1.0


# Settings added after the first checkpoints were written: what those runs used.
_OLDER_RUNS = {"init_from": None, "backbone": TINY_BACKBONE, "freeze_vision_encoder": False,
               "gate_lr": None, "recovery_weight": 1.0, "recovery_seconds": 2.0,
               "final_weight": 1.0, "final_seconds": 1.0, "approach_weight": 1.0,
               "correction_weight": 1.0}


_WEIGHTS = ("recovery_weight", "final_weight", "approach_weight", "correction_weight")


def start_weights(demos: DemoChunks, config: SFTConfig,
                  first_correction: int | None = None) -> np.ndarray | None:
    """The probability of each of ``demos.starts`` being drawn, or None for R7's uniform
    draw. ``first_correction``: the first takeover episode of a collect-corrections dataset
    (demo_data.first_correction_episode)."""
    if all(getattr(config, name) == 1.0 for name in _WEIGHTS):
        return None
    for name in (*_WEIGHTS, "recovery_seconds", "final_seconds"):
        if getattr(config, name) <= 0:
            raise ForceRFTError(f"--{name.replace('_', '-')} must be > 0, got "
                                f"{getattr(config, name):g}")
    weights = np.ones(len(demos.starts))
    if config.recovery_weight != 1.0:
        recovering = demos.recovering(config.recovery_seconds)
        if not recovering.any():
            raise ForceRFTError("--recovery-weight: the demonstrations mark no injected noise "
                                "(no frame has imitable 0), so there is no recovery to weight")
        weights[recovering] *= config.recovery_weight
    if config.final_weight != 1.0:
        weights[demos.finishing(config.final_seconds)] *= config.final_weight
    if config.approach_weight != 1.0:
        weights[demos.approaching()] *= config.approach_weight
    if config.correction_weight != 1.0:
        correcting = demos.correcting(first_correction)
        if not correcting.any():
            raise ForceRFTError("--correction-weight: the dataset holds no takeover episode "
                                "(it is not a collect-corrections dataset with corrections)")
        weights[correcting] *= config.correction_weight
    return weights / weights.sum()


def warmup_cosine(step: int, peak: float, warmup: int, total: int, final: float) -> float:
    """Linear warm-up to ``peak`` over ``warmup`` steps, then cosine decay to ``final`` at
    step ``total``."""
    if step < warmup:
        return peak * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return final + 0.5 * (peak - final) * (1 + math.cos(math.pi * progress))


def learning_rate(step: int, config: SFTConfig) -> float:
    """R7: 500 linear warm-up updates to 1e-4, cosine decay to 2.5e-6 at the last one."""
    return warmup_cosine(step, config.peak_lr, config.warmup_steps, config.steps,
                         config.final_lr)


GATE_PARAMETER = "model.force_cross_attention.alpha"


def _optimizer(policy, config: SFTConfig):
    """AdamW (R7); with ``gate_lr`` the gate alpha is a group of its own whose rate follows
    the same schedule scaled by gate_lr / peak_lr, without weight decay pulling it to 0."""
    c = policy.config
    named = [(n, p) for n, p in policy.named_parameters() if p.requires_grad]
    groups = [{"params": [p for n, p in named if config.gate_lr is None
                          or n != GATE_PARAMETER], "lr_scale": 1.0}]
    if config.gate_lr is not None:
        gate = [p for n, p in named if n == GATE_PARAMETER]
        if not gate:
            raise ForceRFTError("--gate-lr needs the force prior (no gate to train)")
        groups.append({"params": gate, "lr_scale": config.gate_lr / config.peak_lr,
                       "weight_decay": 0.0})
    return torch.optim.AdamW(groups, lr=config.peak_lr, betas=tuple(c.optimizer_betas),
                             eps=c.optimizer_eps, weight_decay=c.optimizer_weight_decay)


def _save_prior(directory: Path, policy, stats: PriorStats, extra: dict | None = None) -> None:
    """The prior's files: statistics (forcerft_prior.json, and lerobot's pipelines carrying
    them, R2, R3), then config and weights, whose weights file marks the prior complete."""
    from forcerft_drake.prior.factory import save_policy
    from forcerft_drake.prior.processor_force_smolvla import save_prior_processors

    stats.save(directory, extra)
    save_prior_processors(policy.config, stats, directory)
    save_policy(policy, directory)


def _save_checkpoint(out: Path, step: int, policy, optimizer, sampler, config: SFTConfig,
                     stats: PriorStats, losses: list[float]) -> None:
    def write(directory: Path) -> None:
        _save_prior(directory, policy, stats)
        torch.save({"step": step, "optimizer": optimizer.state_dict(),
                    "torch_rng": torch.get_rng_state(),
                    "sampler": sampler.bit_generator.state, "losses": losses,
                    "config": asdict(config)}, directory / STATE_FILE)

    publish_checkpoint(out, step, STATE_FILE, write)


def train_prior(dataset_dir: Path, out: Path, config: SFTConfig, resume: bool = False,
                progress: bool = True, log=print) -> dict:
    """Train one prior; returns a summary with timings. ``out`` must be new (or, with
    ``resume``, an unfinished run of the same configuration)."""
    from tqdm import tqdm

    from forcerft_drake.prior.factory import load_policy, make_policy, make_prior_config
    from forcerft_drake.prior.processor_force_smolvla import prepare_batch

    started = time.perf_counter()
    out = Path(out)
    checkpoint = start_or_resume(out, FINAL_MARKER, STATE_FILE, resume, "a trained prior")
    demos = DemoChunks(open_demos(dataset_dir))
    first_correction = first_correction_episode(dataset_dir)
    weights = start_weights(demos, config, first_correction)
    task = dataset_task(dataset_dir)
    torch.manual_seed(config.seed)
    sampler = np.random.default_rng(config.seed)
    if checkpoint is None:
        stats = demos.statistics(task)
        if config.init_from is None:
            policy = make_policy(make_prior_config(
                use_force=config.use_force, backbone=config.backbone,
                freeze_vision_encoder=config.freeze_vision_encoder))
        else:
            from forcerft_drake.prior.init_from import init_from_smolvla

            policy = init_from_smolvla(config.init_from, use_force=config.use_force, log=log)
        optimizer = _optimizer(policy, config)
        start, losses = 0, []
    else:
        state = torch.load(checkpoint / STATE_FILE, weights_only=False)
        saved = {**_OLDER_RUNS, **state["config"]}
        if saved["init_from"] != config.init_from:
            # The checkpoint holds the weights, so the source is not read again; the flag must
            # still name the run's source, like every other setting of --resume.
            def origin(name):
                return f"--init-from {name}" if name else "a fresh prior (no --init-from)"

            raise ForceRFTError(f"{out}: the interrupted run started from "
                                f"{origin(saved['init_from'])}, this command from "
                                f"{origin(config.init_from)}; --resume continues from the run's "
                                "checkpoint, so repeat its --init-from (or none if it had none)")
        if saved != asdict(config):
            raise ForceRFTError(f"{out}: --resume with a different configuration "
                                f"({state['config']} != {asdict(config)})")
        stats = PriorStats.load(checkpoint)
        policy = load_policy(checkpoint)
        policy.train()
        optimizer = _optimizer(policy, config)
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        sampler.bit_generator.state = state["sampler"]
        start, losses = state["step"], list(state["losses"])
        log(f"resuming {out} at update {start}")
    policy.train()
    out.mkdir(parents=True, exist_ok=True)
    clip = policy.config.optimizer_grad_clip_norm
    step_times = []
    with tqdm(total=config.steps, initial=start, unit="update", disable=not progress) as bar:
        for step in range(start, config.steps):
            tick = time.perf_counter()
            for group in optimizer.param_groups:
                group["lr"] = learning_rate(step, config) * group.get("lr_scale", 1.0)
            # = integers(0, size) when every frame is a start (bit-identical to before).
            if weights is None:
                drawn = sampler.integers(0, len(demos.starts), config.batch_size)
            else:
                drawn = sampler.choice(len(demos.starts), config.batch_size, p=weights)
            indices = demos.starts[drawn]
            batch = prepare_batch(policy, demos.batch(indices, stats))
            loss, info = policy.forward(batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), clip)
            optimizer.step()
            losses.append(float(loss.detach()))
            step_times.append(time.perf_counter() - tick)
            bar.update(1)
            if step % 50 == 0:
                bar.set_postfix(loss=f"{np.mean(losses[-50:]):.4f}")
            done = step + 1
            if done % config.checkpoint_every == 0 and done < config.steps:
                _save_checkpoint(out, done, policy, optimizer, sampler, config, stats, losses)
    policy.eval()
    summary = {"dataset": str(dataset_dir), "task": task, "config": asdict(config),
               "frames": demos.size, "chunk_starts": len(demos.starts),
               "recovering_starts": int(demos.recovering(config.recovery_seconds).sum()),
               "finishing_starts": int(demos.finishing(config.final_seconds).sum()),
               "approaching_starts": int(demos.approaching().sum()),
               "correcting_starts": int(demos.correcting(first_correction).sum()),
               "final_loss_mean_last_500": float(np.mean(losses[-500:])),
               "update_time_median_s": float(np.median(step_times)) if step_times else None,
               "updates_this_run": len(step_times),
               "update_time_total_s": float(np.sum(step_times)),
               "wall_time_s": time.perf_counter() - started}
    _save_prior(out, policy, stats, {"use_force": config.use_force, "training": summary})
    shutil.rmtree(out / TRAINING_DIR, ignore_errors=True)
    return summary

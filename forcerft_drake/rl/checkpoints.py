"""Checkpoint I/O of the online learner (R30): the variants, atomic learner checkpoints and
the residual actor that ``forcerft run/evaluate --actor`` loads.

A checkpoint is a directory ``<root>/<name>`` holding ``state.pt`` (networks, optimizers,
schedule and whatever the caller adds) and ``config.json``. It is written to a temporary
directory, fsynced and renamed, and ``<root>/latest`` names the newest, so a kill at any point
leaves the previous checkpoint intact.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import torch

from forcerft_drake.errors import ForceRFTError

VARIANTS = {  # R30
    "forcerft": {"lambda_q": 0.1, "mask": "full"},
    "residual-imitation": {"lambda_q": 0.0, "mask": "full"},
    "no-dw": {"lambda_q": 0.1, "mask": "no_dw"},
    "no-wrist": {"lambda_q": 0.1, "mask": "no_wrist"},
}
CHECKPOINTS = "checkpoints"
_NETWORKS = ("actor", "critics", "target_actor", "target_critics", "actor_optimizer",
             "critic_optimizer", "schedule")


def save_learner_state(root: Path, name: str, learner, extra: dict, config: dict) -> Path:
    """Write the learner's networks, optimizers and schedule plus ``extra`` as checkpoint
    ``name`` under ``root`` and point ``latest`` at it; returns its directory."""
    from forcerft_drake.outputs import write_atomic

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    torch.save({key: getattr(learner, key).state_dict() for key in _NETWORKS} | extra,
               tmp / "state.pt")
    (tmp / "config.json").write_text(json.dumps(config, indent=2))
    with open(tmp / "state.pt", "rb") as handle:
        os.fsync(handle.fileno())
    target = root / name
    shutil.rmtree(target, ignore_errors=True)
    os.replace(tmp, target)
    write_atomic(root / "latest", name)
    return target


def load_learner_state(root: Path, learner, config: dict) -> dict:
    """Load the newest checkpoint under ``root`` into ``learner`` and return its whole state
    (the caller's extras included); it must have been saved with the same ``config``."""
    root = Path(root)
    marker = root / "latest"
    if not marker.is_file():
        raise ForceRFTError(f"{root.parent}: nothing to resume (no checkpoint)")
    path = root / marker.read_text().strip()
    if json.loads((path / "config.json").read_text()) != config:
        raise ForceRFTError(f"{root.parent}: --resume with a different configuration")
    state = torch.load(path / "state.pt", weights_only=False)
    for key in _NETWORKS:
        getattr(learner, key).load_state_dict(state[key])
    return state


def checkpoint_dir(path) -> Path:
    """``path`` itself, or the checkpoint a run directory's ``latest`` names."""
    path = Path(path)
    if (path / CHECKPOINTS / "latest").is_file():
        path = path / CHECKPOINTS / (path / CHECKPOINTS / "latest").read_text().strip()
    return path


def load_actor(path) -> tuple[dict, str]:
    """The residual actor of an online checkpoint (or of a run directory's ``latest``) and
    the input mask of its variant, for ``forcerft run/evaluate --actor``."""
    path = checkpoint_dir(path)
    if not (path / "state.pt").is_file() or not (path / "config.json").is_file():
        raise ForceRFTError(f"{path}: not an online checkpoint (no state.pt and config.json)")
    try:
        variant = json.loads((path / "config.json").read_text())["variant"]
        actor = torch.load(path / "state.pt", weights_only=False, map_location="cpu")["actor"]
    except (OSError, ValueError, KeyError, RuntimeError) as error:
        raise ForceRFTError(f"{path}: unreadable online checkpoint ({error})") from None
    if variant not in VARIANTS:
        raise ForceRFTError(f"{path}: unknown variant {variant!r}")
    return actor, VARIANTS[variant]["mask"]


def export_actor(source, dest) -> Path:
    """Write the residual actor of checkpoint ``source`` (or of a run directory's
    ``latest``) alone to the new directory ``dest``: ``state.pt`` with only ``actor`` (about
    0.3 MB, where the learner's checkpoint is 3-4 MB with its critics and optimizers) and the
    checkpoint's ``config.json`` unchanged. ``load_actor`` reads it as it reads the
    checkpoint, so it is what a trained actor ships as (models/actors/) and what a kept
    reproduction evaluates. Written to a temporary directory and renamed; an existing
    ``dest`` is refused, never overwritten."""
    source, dest = checkpoint_dir(source), Path(dest)
    actor, _ = load_actor(source)  # refuses what is not an online checkpoint
    if dest.exists():
        raise ForceRFTError(f"{dest}: exists; not overwritten")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    torch.save({"actor": actor}, tmp / "state.pt")
    shutil.copyfile(source / "config.json", tmp / "config.json")
    with open(tmp / "state.pt", "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(tmp, dest)
    return dest


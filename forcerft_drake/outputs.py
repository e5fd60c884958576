"""Writing results without ever losing what is already there."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from forcerft_drake.errors import ForceRFTError


def fresh_directory(path: Path) -> Path:
    """Create ``path`` (must be absent or empty) and check that it is writable."""
    path = Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise ForceRFTError(f"output directory {path} already exists and is not empty")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=path, delete=True)
        probe.close()
    except OSError as error:
        raise ForceRFTError(f"output directory {path} is not writable: "
                            f"{error.strerror or error}") from None
    return path


def fresh_file(path: Path) -> Path:
    """Check that ``path`` does not exist and that its directory is writable."""
    path = Path(path)
    if path.exists():
        raise ForceRFTError(f"output file {path} already exists")
    parent = path.parent if str(path.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=parent, delete=True)
        probe.close()
    except OSError as error:
        raise ForceRFTError(f"cannot write {path}: {error.strerror or error}") from None
    return path


def write_atomic(path: Path, data: bytes | str) -> None:
    """Write to a temporary file beside ``path`` and rename it into place."""
    path = Path(path)
    payload = data.encode() if isinstance(data, str) else data
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(payload)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


# -- checkpoints of long jobs (SFT, pretraining) ---------------------------------------------
CHECKPOINTS, LATEST = "training", "latest"


def latest_checkpoint(out: Path, state_file: str) -> Path | None:
    """The checkpoint ``out/training/latest`` names, if it is complete (has ``state_file``)."""
    marker = Path(out) / CHECKPOINTS / LATEST
    if not marker.is_file():
        return None
    path = Path(out) / CHECKPOINTS / marker.read_text().strip()
    return path if (path / state_file).is_file() else None


def start_or_resume(out: Path, final_file: str, state_file: str, resume: bool,
                    holds: str) -> Path | None:
    """The checkpoint a long job continues from (None: it starts afresh), after the checks
    every such job makes: a finished ``out`` is never touched, ``resume`` needs a
    checkpoint, and a fresh start needs ``out`` absent or empty."""
    out = Path(out)
    if (out / final_file).exists():
        raise ForceRFTError(f"{out} already holds {holds}")
    checkpoint = latest_checkpoint(out, state_file) if resume else None
    if resume and checkpoint is None:
        raise ForceRFTError(f"{out}: nothing to resume (no {CHECKPOINTS}/{LATEST})")
    if not resume and out.exists() and any(out.iterdir()):
        raise ForceRFTError(f"output directory {out} already exists and is not empty "
                            "(use --resume to continue an interrupted run)")
    return checkpoint


def publish_checkpoint(out: Path, step: int, state_file: str, write) -> None:
    """``write(directory)`` fills a fresh temporary directory, which is renamed into place
    as ``step_NNNNNN``; then ``latest`` names it and the previous checkpoint goes. A crash
    leaves the previous or the new checkpoint, never half of one."""
    import shutil

    root = Path(out) / CHECKPOINTS
    root.mkdir(parents=True, exist_ok=True)
    name = f"step_{step:06d}"
    tmp = root / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    write(tmp)
    os.replace(tmp, root / name)
    previous = latest_checkpoint(out, state_file)
    write_atomic(root / LATEST, name)
    if previous is not None and previous.name != name:
        shutil.rmtree(previous, ignore_errors=True)


def content_hash(path: Path) -> str:
    """SHA-256 of a file, or of a directory's files (their relative paths and bytes, in
    sorted order): a checkpoint's identity, whatever it is called or where it lies."""
    import hashlib

    path = Path(path)
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    digest = hashlib.sha256()
    for file in files:
        digest.update(str(file.relative_to(path) if file != path else file.name).encode())
        digest.update(b"\0")
        with open(file, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


def package_version() -> str:
    """The installed forcerft_drake version (records and reports say what made them)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("forcerft_drake")
    except PackageNotFoundError:
        return "unknown"

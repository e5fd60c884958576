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

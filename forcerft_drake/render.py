"""Diagram graphs rendered through pydot with a ``dot`` program."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pydot

from forcerft_drake.errors import ForceRFTError


def dot_program() -> str:
    """Graphviz's ``dot`` if installed, else the pip-installed ``graphviz-pure``."""
    for name in ("dot", "graphviz-pure"):
        found = shutil.which(name) or shutil.which(name, path=str(Path(sys.executable).parent))
        if found:
            return found
    raise ForceRFTError("no dot program found: install graphviz or graphviz-pure")


def render_graphviz(dot_source: str, fmt: str) -> bytes:
    if fmt not in ("svg", "png"):
        raise ForceRFTError(f"unsupported diagram format {fmt!r} (use .svg or .png)")
    graphs = pydot.graph_from_dot_data(dot_source)
    if not graphs:
        raise ForceRFTError("could not parse the diagram's graphviz description")
    return graphs[0].create(prog=dot_program(), format=fmt)

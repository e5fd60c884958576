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


class _DotSource(pydot.Dot):
    """A graph given as DOT text, rendered by pydot as it is. ``pydot.graph_from_dot_data``
    would parse it first with pyparsing only for ``create`` to write it back: ~2 s of every
    ``run``'s start for its depth-2 episode diagram (README, "Simulation speed")."""

    def __init__(self, source: str):
        super().__init__()
        self._source = source

    def to_string(self, indent="", indent_level=1) -> str:
        return self._source


def render_graphviz(dot_source: str, fmt: str) -> bytes:
    if fmt not in ("svg", "png"):
        raise ForceRFTError(f"unsupported diagram format {fmt!r} (use .svg or .png)")
    if not dot_source.lstrip().startswith(("digraph", "graph", "strict")):
        raise ForceRFTError("could not parse the diagram's graphviz description")
    try:
        return _DotSource(dot_source).create(prog=dot_program(), format=fmt)
    except AssertionError as error:  # pydot's report of a dot program that failed
        raise ForceRFTError(f"the dot program could not render the diagram: "
                            f"{str(error).splitlines()[0] if str(error) else ''}") from None

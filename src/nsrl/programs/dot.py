"""Graphviz DOT form of a state machine, and PNG rendering through the ``dot`` program.

The DOT text is built with the standard library only, like the rest of
:mod:`nsrl.programs`: modes are boxes labelled with their name and action function, the
start pseudo-mode is a filled dot and the end pseudo-mode a double circle (the ``m_s`` and
``m_e`` of thesis Figure 1-3), and each transition is an arrow labelled with its guard.
Outgoing edges carry their tie-break rank (``1:``, ``2:`` ...) when a mode has several,
because the switching rule prefers lower-ranked targets on equal guard values (eq. 3.1).

Rendering needs the Graphviz ``dot`` executable (Debian/Ubuntu package ``graphviz``);
without it :func:`render_png` raises :class:`GraphvizMissingError`.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from nsrl.errors import UserInputError
from nsrl.programs.statemachine import END, START, Mode, StateMachine, guard_to_text, mode_to_text


class GraphvizMissingError(UserInputError):
    """The Graphviz ``dot`` executable is not installed."""


class RenderError(UserInputError):
    """``dot`` ran but could not write the image (bad path, unwritable directory, ...)."""


def _quote(text: str) -> str:
    """A DOT double-quoted string in which newlines become (centred) line breaks."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def _mode_label(mode: Mode, machine: StateMachine) -> str:
    # One line per action component keeps affine modes readable.
    lines = [mode.name]
    for j, action in enumerate(machine.action_names):
        row = None if mode.weights is None else (mode.weights[j],)
        component = Mode(mode.name, (mode.bias[j],), row)
        lines.append(mode_to_text(component, machine.feature_names, (action,)))
    return "\n".join(lines)


def _node_id(name: str) -> str:
    # Modes get a prefix so that no mode name can collide with the pseudo-mode nodes.
    return name if name in (START, END) else f"mode:{name}"


def to_dot(machine: StateMachine, graph_name: str = "policy") -> str:
    """The machine as a Graphviz ``digraph`` (a string ending in a newline)."""
    lines = [
        f"digraph {_quote(graph_name)} {{",
        "  rankdir=LR;",
        '  node [fontname="Helvetica", fontsize=11];',
        '  edge [fontname="Helvetica", fontsize=10];',
        f'  {_quote(START)} [label="", xlabel={_quote(START)}, shape=point, width=0.15];',
    ]
    for mode in machine.modes:
        lines.append(f"  {_quote(_node_id(mode.name))} [label={_quote(_mode_label(mode, machine))}, "
                     "shape=box, style=rounded];")
    if any(t.target == END for t in machine.transitions):
        lines.append(f"  {_quote(END)} [label={_quote(END)}, shape=doublecircle, "
                     "fontsize=9, width=0.3];")
    for source in (START,) + machine.mode_names:
        edges = machine.outgoing(source)
        for rank, edge in enumerate(edges, start=1):
            guard = guard_to_text(edge.guard, machine.feature_names)
            label = f"{rank}: {guard}" if len(edges) > 1 else guard
            lines.append(f"  {_quote(_node_id(edge.source))} -> {_quote(_node_id(edge.target))} "
                         f"[label={_quote(label)}];")
    lines.append("}")
    return "\n".join(lines) + "\n"


def dot_executable() -> str | None:
    """Path of the Graphviz ``dot`` program, or ``None`` when it is not installed."""
    return shutil.which("dot")


def render_png(machine: StateMachine, path: str | Path, timeout: float = 60.0) -> Path:
    """Draw the machine to a PNG file with Graphviz ``dot``; returns the path written."""
    dot = dot_executable()
    if dot is None:
        raise GraphvizMissingError(
            "cannot render PNG: the Graphviz 'dot' program is not installed "
            "(apt-get install graphviz); the DOT text (nsrl show --dot) needs no Graphviz"
        )
    path = Path(path)
    result = subprocess.run([dot, "-Tpng", "-o", str(path)], input=to_dot(machine).encode(),
                            capture_output=True, timeout=timeout, check=False)
    if result.returncode != 0:
        reason = result.stderr.decode(errors="replace").strip().splitlines()
        raise RenderError(f"dot could not write {str(path)!r}: "
                          f"{reason[0] if reason else f'exit status {result.returncode}'}")
    return path

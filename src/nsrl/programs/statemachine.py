"""State-machine policies as plain data (thesis §3.1.1).

A state machine has modes, each with an action function (constant, or affine in the
features), and switching conditions ("guards") between ordered pairs of modes, from a start
pseudo-mode, and into an end pseudo-mode. Guards are Boolean trees over inequality atoms
on the feature vector; a guard's *value* is real: an atom's value is its affine form divided
by the L2 norm of its weights, ``and`` takes the minimum and ``or`` the maximum of its
children. A guard holds when its value is ≥ 0.

Switching rule (thesis eq. 3.1): in mode ``m`` the machine moves to the target of the
outgoing guard with the largest value if that value is ≥ 0, ties broken by the fixed target
order (modes by index, then ``end``); otherwise it stays. The start pseudo-mode always
switches on the first step.

This module imports neither JAX nor NumPy: a policy can be loaded, printed, edited and run
(see :mod:`nsrl.programs.interpreter`) with the standard library alone.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

from nsrl.errors import UserInputError

FORMAT = "nsrl.statemachine/1"
START = "start"
END = "end"


class PolicyFormatError(UserInputError):
    """A policy file or object is malformed; the message names the offending field."""


# ------------------------------------------------------------------------------- guards
@dataclass(frozen=True)
class Threshold:
    """Axis-aligned atom ``x[feature] <= threshold`` or ``x[feature] >= threshold``."""

    feature: int
    op: str  # "<=" or ">="
    threshold: float

    def value(self, features: list[float] | tuple[float, ...]) -> float:
        x = features[self.feature]
        return self.threshold - x if self.op == "<=" else x - self.threshold


@dataclass(frozen=True)
class Linear:
    """General linear atom ``weights · x + bias >= 0``; its value is normalised by ‖weights‖."""

    weights: tuple[float, ...]
    bias: float

    def value(self, features: list[float] | tuple[float, ...]) -> float:
        norm = math.sqrt(sum(w * w for w in self.weights))
        return (sum(w * x for w, x in zip(self.weights, features)) + self.bias) / norm


@dataclass(frozen=True)
class And:
    children: tuple["Guard", ...]

    def value(self, features: list[float] | tuple[float, ...]) -> float:
        return min(c.value(features) for c in self.children)


@dataclass(frozen=True)
class Or:
    children: tuple["Guard", ...]

    def value(self, features: list[float] | tuple[float, ...]) -> float:
        return max(c.value(features) for c in self.children)


Guard = Union[Threshold, Linear, And, Or]


def guard_depth(guard: Guard) -> int:
    """Number of Boolean levels: an atom has depth 1, ``and(atom, atom)`` depth 2."""
    if isinstance(guard, (And, Or)):
        return 1 + max(guard_depth(c) for c in guard.children)
    return 1


def guard_atoms(guard: Guard) -> list[Threshold | Linear]:
    """All atoms of a guard, left to right."""
    if isinstance(guard, (And, Or)):
        return [a for c in guard.children for a in guard_atoms(c)]
    return [guard]


# -------------------------------------------------------------------------------- modes
@dataclass(frozen=True)
class Mode:
    """A mode's action function: ``action = bias + weights @ features``.

    ``weights`` is ``None`` for a constant mode (the grammar every benchmark here uses;
    proportional controllers live in the environments' action maps).
    """

    name: str
    bias: tuple[float, ...]
    weights: tuple[tuple[float, ...], ...] | None = None

    def action(self, features: list[float] | tuple[float, ...]) -> list[float]:
        if self.weights is None:
            return list(self.bias)
        return [
            b + sum(w * x for w, x in zip(row, features)) for b, row in zip(self.bias, self.weights)
        ]


@dataclass(frozen=True)
class Transition:
    """A switching condition ``source → target`` (``start`` / ``end`` for the pseudo-modes)."""

    source: str
    target: str
    guard: Guard


@dataclass(frozen=True)
class StateMachine:
    """A deterministic state-machine policy ⟨modes, action functions, guards, start, end⟩."""

    modes: tuple[Mode, ...]
    transitions: tuple[Transition, ...]
    feature_names: tuple[str, ...]
    action_names: tuple[str, ...]
    env: str | None = None
    provenance: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        _validate(self)

    # -- structure -----------------------------------------------------------------------
    @property
    def num_modes(self) -> int:
        return len(self.modes)

    @property
    def mode_names(self) -> tuple[str, ...]:
        return tuple(m.name for m in self.modes)

    def mode_index(self, name: str) -> int:
        """Index of a mode; ``start`` is ``num_modes`` as a source, ``end`` as a target."""
        if name in (START, END):
            return self.num_modes
        return self.mode_names.index(name)

    def outgoing(self, source: str) -> list[Transition]:
        """Outgoing transitions of ``source`` in tie-break order (modes by index, end last)."""
        edges = [t for t in self.transitions if t.source == source]
        return sorted(edges, key=lambda t: self.mode_index(t.target))

    def guard(self, source: str, target: str) -> Guard | None:
        for t in self.transitions:
            if t.source == source and t.target == target:
                return t.guard
        return None

    def max_guard_depth(self) -> int:
        return max((guard_depth(t.guard) for t in self.transitions), default=0)

    # -- editing -------------------------------------------------------------------------
    def replace_mode(self, name: str, bias: list[float] | tuple[float, ...]) -> "StateMachine":
        """A copy with mode ``name``'s constant action set to ``bias``."""
        modes = tuple(
            Mode(m.name, tuple(float(b) for b in bias), m.weights) if m.name == name else m
            for m in self.modes
        )
        return StateMachine(modes, self.transitions, self.feature_names, self.action_names,
                            self.env, dict(self.provenance))

    def replace_guard(self, source: str, target: str, guard: Guard) -> "StateMachine":
        """A copy with the guard ``source → target`` replaced in place (or added at the end)."""
        edge = Transition(source, target, guard)
        if self.guard(source, target) is None:
            transitions = self.transitions + (edge,)
        else:
            transitions = tuple(edge if (t.source, t.target) == (source, target) else t for t in self.transitions)
        return StateMachine(self.modes, transitions, self.feature_names, self.action_names, self.env,
                            dict(self.provenance))

    # -- serialisation ---------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"format": FORMAT}
        if self.env is not None:
            out["env"] = self.env
        out["features"] = list(self.feature_names)
        out["actions"] = list(self.action_names)
        out["modes"] = [_mode_to_dict(m) for m in self.modes]
        out["transitions"] = [
            {"from": t.source, "to": t.target, "guard": _guard_to_dict(t.guard, self.feature_names)}
            for t in self.transitions
        ]
        if self.provenance:
            out["provenance"] = self.provenance
        return out

    def to_json(self, indent: int = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent) + "\n"

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json())

    @classmethod
    def from_dict(cls, data: Any) -> "StateMachine":
        return _from_dict(data)

    @classmethod
    def from_json(cls, text: str) -> "StateMachine":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise PolicyFormatError(f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}") from None
        return _from_dict(data)

    @classmethod
    def load(cls, path: str | Path) -> "StateMachine":
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise PolicyFormatError(f"cannot read policy file {str(path)!r}: {exc.strerror}") from None
        return cls.from_json(text)


# ------------------------------------------------------------------------- serialisation
def _mode_to_dict(mode: Mode) -> dict[str, Any]:
    if mode.weights is None:
        return {"name": mode.name, "action": list(mode.bias)}
    return {"name": mode.name, "action": {"bias": list(mode.bias), "weights": [list(r) for r in mode.weights]}}


def _guard_to_dict(guard: Guard, feature_names: tuple[str, ...]) -> dict[str, Any]:
    if isinstance(guard, Threshold):
        return {"feature": feature_names[guard.feature], "op": guard.op, "threshold": guard.threshold}
    if isinstance(guard, Linear):
        return {"linear": {"weights": list(guard.weights), "bias": guard.bias}}
    key = "and" if isinstance(guard, And) else "or"
    return {key: [_guard_to_dict(c, feature_names) for c in guard.children]}


def _require(cond: bool, where: str, message: str) -> None:
    if not cond:
        raise PolicyFormatError(f"{where}: {message}")


def _number(value: Any, where: str) -> float:
    _require(isinstance(value, (int, float)) and not isinstance(value, bool), where,
             f"expected a number, got {value!r}")
    _require(math.isfinite(value), where, f"expected a finite number, got {value!r}")
    return float(value)


def _numbers(value: Any, where: str, length: int | None = None) -> tuple[float, ...]:
    _require(isinstance(value, list), where, f"expected a list of numbers, got {value!r}")
    if length is not None:
        _require(len(value) == length, where, f"expected {length} numbers, got {len(value)}")
    return tuple(_number(v, f"{where}[{i}]") for i, v in enumerate(value))


def _names(value: Any, where: str) -> tuple[str, ...]:
    _require(isinstance(value, list) and len(value) > 0 and all(isinstance(v, str) for v in value),
             where, "expected a non-empty list of names")
    _require(len(set(value)) == len(value), where, "names must be unique")
    return tuple(value)


def _guard_from_dict(data: Any, features: tuple[str, ...], where: str) -> Guard:
    _require(isinstance(data, dict), where, f"expected an object, got {data!r}")
    if "and" in data or "or" in data:
        key = "and" if "and" in data else "or"
        children = data[key]
        _require(isinstance(children, list) and len(children) >= 2, f"{where}.{key}",
                 "expected a list of at least two guards")
        parsed = tuple(_guard_from_dict(c, features, f"{where}.{key}[{i}]") for i, c in enumerate(children))
        return And(parsed) if key == "and" else Or(parsed)
    if "linear" in data:
        lin = data["linear"]
        _require(isinstance(lin, dict), f"{where}.linear", "expected an object with weights and bias")
        weights = _numbers(lin.get("weights"), f"{where}.linear.weights", len(features))
        _require(any(w != 0.0 for w in weights), f"{where}.linear.weights", "all weights are zero")
        return Linear(weights, _number(lin.get("bias"), f"{where}.linear.bias"))
    _require("feature" in data, where, "expected 'feature'/'op'/'threshold', 'linear', 'and' or 'or'")
    feat = data["feature"]
    if isinstance(feat, bool) or not isinstance(feat, (str, int)):
        raise PolicyFormatError(f"{where}.feature: expected a feature name or index, got {feat!r}")
    if isinstance(feat, str):
        _require(feat in features, f"{where}.feature",
                 f"unknown feature {feat!r}; known: {', '.join(features)}")
        index = features.index(feat)
    else:
        _require(0 <= feat < len(features), f"{where}.feature",
                 f"feature index {feat} out of range (the policy has {len(features)} features)")
        index = feat
    op = data.get("op")
    _require(op in ("<=", ">="), f"{where}.op", f"expected '<=' or '>=', got {op!r}")
    return Threshold(index, op, _number(data.get("threshold"), f"{where}.threshold"))


def _from_dict(data: Any) -> StateMachine:
    _require(isinstance(data, dict), "policy", "expected a JSON object")
    fmt = data.get("format")
    _require(fmt is not None, "format", f"missing; expected {FORMAT!r}")
    _require(isinstance(fmt, str) and fmt.startswith("nsrl.statemachine/"), "format",
             f"not a state-machine policy ({fmt!r})")
    _require(fmt == FORMAT, "format", f"unsupported version {fmt!r}; this nsrl reads {FORMAT!r}")
    features = _names(data.get("features"), "features")
    actions = _names(data.get("actions"), "actions")
    raw_modes = data.get("modes")
    _require(isinstance(raw_modes, list) and len(raw_modes) > 0, "modes", "expected a non-empty list")
    modes = []
    for i, m in enumerate(raw_modes):
        where = f"modes[{i}]"
        _require(isinstance(m, dict), where, "expected an object")
        name = m.get("name")
        _require(isinstance(name, str) and name != "", f"{where}.name", "expected a non-empty name")
        act = m.get("action")
        if isinstance(act, dict):
            bias = _numbers(act.get("bias"), f"{where}.action.bias", len(actions))
            rows = act.get("weights")
            _require(isinstance(rows, list) and len(rows) == len(actions), f"{where}.action.weights",
                     f"expected {len(actions)} rows of {len(features)} numbers")
            weights = tuple(_numbers(r, f"{where}.action.weights[{j}]", len(features)) for j, r in enumerate(rows))
            modes.append(Mode(name, bias, weights))
        else:
            modes.append(Mode(name, _numbers(act, f"{where}.action", len(actions))))
    raw_edges = data.get("transitions")
    _require(isinstance(raw_edges, list), "transitions", "expected a list")
    transitions = []
    for i, t in enumerate(raw_edges):
        where = f"transitions[{i}]"
        _require(isinstance(t, dict), where, "expected an object")
        for key in ("from", "to"):
            _require(isinstance(t.get(key), str), f"{where}.{key}", "expected a mode name")
        transitions.append(Transition(t["from"], t["to"], _guard_from_dict(t.get("guard"), features, f"{where}.guard")))
    env = data.get("env")
    _require(env is None or isinstance(env, str), "env", "expected an environment name")
    provenance = data.get("provenance", {})
    _require(isinstance(provenance, dict), "provenance", "expected an object")
    return StateMachine(tuple(modes), tuple(transitions), features, actions, env, provenance)


def _validate(sm: StateMachine) -> None:
    names = sm.mode_names
    _require(len(names) > 0, "modes", "a state machine needs at least one mode")
    _require(len(set(names)) == len(names), "modes", "mode names must be unique")
    _require(not ({START, END} & set(names)), "modes", f"{START!r} and {END!r} are reserved names")
    n_feat, n_act = len(sm.feature_names), len(sm.action_names)
    for i, m in enumerate(sm.modes):
        _require(len(m.bias) == n_act, f"modes[{i}].action", f"expected {n_act} numbers")
        if m.weights is not None:
            _require(len(m.weights) == n_act and all(len(r) == n_feat for r in m.weights),
                     f"modes[{i}].action.weights", f"expected {n_act}×{n_feat} numbers")
    seen = set()
    for i, t in enumerate(sm.transitions):
        where = f"transitions[{i}]"
        _require(t.source == START or t.source in names, f"{where}.from", f"unknown mode {t.source!r}")
        _require(t.target == END or t.target in names, f"{where}.to", f"unknown mode {t.target!r}")
        _require(t.source != t.target, where, "a mode cannot switch to itself")
        _require(not (t.source == START and t.target == END), where, "start cannot go straight to end")
        _require((t.source, t.target) not in seen, where, f"duplicate transition {t.source} → {t.target}")
        seen.add((t.source, t.target))
        for atom in guard_atoms(t.guard):
            if isinstance(atom, Threshold):
                _require(0 <= atom.feature < n_feat, f"{where}.guard", f"feature index {atom.feature} out of range")
            else:
                _require(len(atom.weights) == n_feat, f"{where}.guard", f"linear atom needs {n_feat} weights")
    _require(any(t.source == START for t in sm.transitions), "transitions",
             "no transition leaves 'start': the machine can never enter a mode")


# ------------------------------------------------------------------------------ text form
def _fmt(x: float) -> str:
    return f"{x:.3g}" if abs(x) < 1e-3 and x != 0 else f"{x:.2f}"


def guard_to_text(guard: Guard, feature_names: tuple[str, ...]) -> str:
    """Human-readable guard, e.g. ``d1 ≤ 0.31`` or ``(θ̇ ≥ 0.03 ∧ θ̇ ≥ 0.15)``."""
    if isinstance(guard, Threshold):
        op = "≤" if guard.op == "<=" else "≥"
        return f"{feature_names[guard.feature]} {op} {_fmt(guard.threshold)}"
    if isinstance(guard, Linear):
        terms = " + ".join(f"{_fmt(w)}·{n}" for w, n in zip(guard.weights, feature_names) if w != 0)
        return f"{terms} + {_fmt(guard.bias)} ≥ 0"
    joiner = " ∧ " if isinstance(guard, And) else " ∨ "
    return "(" + joiner.join(guard_to_text(c, feature_names) for c in guard.children) + ")"


def mode_to_text(mode: Mode, feature_names: tuple[str, ...], action_names: tuple[str, ...]) -> str:
    parts = []
    for j, name in enumerate(action_names):
        expr = _fmt(mode.bias[j])
        if mode.weights is not None:
            terms = [f"{_fmt(w)}·{f}" for w, f in zip(mode.weights[j], feature_names) if w != 0]
            if terms:
                expr = " + ".join(terms) + f" + {expr}"
        parts.append(f"{name} = {expr}")
    return ", ".join(parts)


def to_text(sm: StateMachine) -> str:
    """The machine as text, in the spirit of thesis Figure 1-3."""
    title = f"state machine for {sm.env}" if sm.env else "state machine"
    lines = [f"{title}: {sm.num_modes} modes; features {', '.join(sm.feature_names)}", "modes:"]
    width = max(len(n) for n in sm.mode_names)
    for m in sm.modes:
        lines.append(f"  {m.name:<{width}}  {mode_to_text(m, sm.feature_names, sm.action_names)}")
    lines.append("switching (largest guard value ≥ 0 wins; ties go to the lower-numbered target):")
    for source in (START,) + sm.mode_names:
        for t in sm.outgoing(source):
            lines.append(f"  {t.source} → {t.target}  if  {guard_to_text(t.guard, sm.feature_names)}")
    return "\n".join(lines)

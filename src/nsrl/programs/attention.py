"""Attention programs as plain data (thesis §3.2.2, §7.3, §7.6).

An attention program decides whom each agent listens to. For one round of communication
it is a list of ``K`` rules; applied to receiver ``i`` each rule picks at most one sender
``j`` from the list ``ℓ`` of the other agents, and the program's selection is the union of
the rules' picks, so the in-degree is at most ``K`` by construction. The two rule forms are

* ``argmax(map(F, filter(B, ℓ)))`` — among the senders that pass the filter ``B``, the one
  with the highest score ``F`` (deterministic);
* ``random(filter(B, ℓ))`` — a uniformly random sender among those that pass ``B``.

A rule whose filter passes nobody picks nobody. Filters are linear predicates
``⟨θ, φ(x_i, r_ij)⟩ + θ₀ ≥ 0`` or the ``and``/``or`` of two of them (Boolean depth 2); maps
are linear scores ``⟨θ, φ⟩ + θ₀``. ``φ`` is one of the two feature maps of §7.6
(:class:`FeatureMap`): *polar* encodes every 2-D vector of the agent's own observation and
of its observation of the sender by the scaled vector, its norm and its angle; *quadratic*
adds the four products of the agent's first own vector with the relative vector.

Tasks with several rounds of attention (unlabeled goals) have one rule list per round
(thesis §3.2.4); a round given as ``None`` keeps the transformer's soft attention.

Randomness of ``random`` rules is a counter-based hash (:func:`draw`) of a per-step seed,
the receiver, the rule and the candidate sender: both executors draw identical numbers, and
a run is reproducible from the step seeds alone.

On disk a program is JSON of format ``nsrl.attention/1``; :func:`to_text` prints it in the
style of thesis Figure 1-4d. Like :mod:`nsrl.programs.statemachine`, this module uses only
the standard library; :mod:`nsrl.programs.attention_executor` runs programs batched in JAX
and :mod:`nsrl.programs.attention_interpreter` runs them in plain Python.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nsrl.errors import UserInputError

FORMAT = "nsrl.attention/1"
RULE_KINDS = ("argmax", "random")
FILTER_OPS = ("single", "and", "or")
FEATURE_KINDS = ("polar", "quadratic")
_MASK32 = 0xFFFFFFFF


class AttentionFormatError(UserInputError):
    """An attention-program file or object is malformed; the message names the field."""


# ------------------------------------------------------------------------- feature maps
@dataclass(frozen=True)
class FeatureMap:
    """The feature map ``φ(x_i, r_ij)`` of thesis §7.6.

    ``node_vectors`` names the 2-D vectors the agent's own observation is made of, in
    order (formation tasks: ``("g",)``, the vector to the goal; unlabeled goals: the
    position and the ten goal vectors); ``edge_vector`` names the relative observation of
    the other agent. For every vector ``v`` the *polar* map has ``v/scale``,
    ``‖v‖/norm_scale`` and ``atan2(v_y, v_x)/π`` (the constants of the original code);
    *quadratic* appends ``(s_x o_x, s_x o_y, s_y o_x, s_y o_y)/scale²`` for the first own
    vector ``s`` and the relative vector ``o``.
    """

    kind: str = "polar"
    node_vectors: tuple[str, ...] = ("g",)
    edge_vector: str = "o"
    scale: float = 15.0
    norm_scale: float = 20.0

    def __post_init__(self) -> None:
        if self.kind not in FEATURE_KINDS:
            raise AttentionFormatError(f"features.kind: {self.kind!r} is not one of {', '.join(FEATURE_KINDS)}")
        if not self.node_vectors:
            raise AttentionFormatError("features.node_vectors: at least one vector is needed")
        if not (self.scale > 0 and self.norm_scale > 0):
            raise AttentionFormatError("features.scale and features.norm_scale must be positive")

    @property
    def node_dim(self) -> int:
        """Length of the node observation this map expects."""
        return 2 * len(self.node_vectors)

    @property
    def dim(self) -> int:
        """Length of ``φ``."""
        return 4 * (len(self.node_vectors) + 1) + (4 if self.kind == "quadratic" else 0)

    def names(self) -> list[str]:
        """A short name for every feature, used by :func:`to_text`."""
        names: list[str] = []
        for v in (*self.node_vectors, self.edge_vector):
            names += [f"{v}x", f"{v}y", f"|{v}|", f"∠{v}"]
        if self.kind == "quadratic":
            s, o = self.node_vectors[0], self.edge_vector
            names += [f"{s}x·{o}x", f"{s}x·{o}y", f"{s}y·{o}x", f"{s}y·{o}y"]
        return names

    def python(self, node: list[float] | tuple[float, ...], edge: list[float] | tuple[float, ...]) -> list[float]:
        """``φ`` of one (receiver, sender) pair in plain Python."""
        if len(node) != self.node_dim or len(edge) != 2:
            raise ValueError(f"feature map expects a node observation of {self.node_dim} and an edge "
                             f"observation of 2 numbers, got {len(node)} and {len(edge)}")
        vectors = [(float(node[2 * k]), float(node[2 * k + 1])) for k in range(len(self.node_vectors))]
        vectors.append((float(edge[0]), float(edge[1])))
        out: list[float] = []
        for x, y in vectors:
            out += [x / self.scale, y / self.scale, math.hypot(x, y) / self.norm_scale,
                    math.atan2(y, x) / math.pi]
        if self.kind == "quadratic":
            (sx, sy), (ox, oy) = vectors[0], vectors[-1]
            s2 = self.scale * self.scale
            out += [sx * ox / s2, sx * oy / s2, sy * ox / s2, sy * oy / s2]
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "node_vectors": list(self.node_vectors), "edge_vector": self.edge_vector,
                "scale": self.scale, "norm_scale": self.norm_scale}


def feature_map_for(env: Any, kind: str = "polar") -> FeatureMap:
    """The feature map of a chapter-7 task: its node observation split into named 2-D vectors."""
    count = env.node_dim // 2
    if count * 2 != env.node_dim:
        raise AttentionFormatError(f"{env.name}: node observation of odd length {env.node_dim}")
    if count == 1:
        names: tuple[str, ...] = ("g",)  # formation: the vector to the agent's goal
    else:  # unlabeled goals: own position, then the goals nearest first
        names = ("x", *(f"g{k}" for k in range(1, count)))
    return FeatureMap(kind=kind, node_vectors=names)


# ------------------------------------------------------------------------------ programs
@dataclass(frozen=True)
class LinearForm:
    """``⟨weights, φ⟩ + bias``: a filter predicate (``≥ 0``) or a map score."""

    weights: tuple[float, ...]
    bias: float = 0.0

    def value(self, phi: list[float] | tuple[float, ...]) -> float:
        return sum(w * x for w, x in zip(self.weights, phi, strict=True)) + self.bias


@dataclass(frozen=True)
class Filter:
    """``B``: one linear predicate (``single``) or the ``and``/``or`` of two."""

    op: str
    conditions: tuple[LinearForm, ...]

    def holds(self, phi: list[float] | tuple[float, ...]) -> bool:
        first = self.conditions[0].value(phi) >= 0
        if self.op == "single":
            return first
        second = self.conditions[1].value(phi) >= 0
        return (first and second) if self.op == "and" else (first or second)


@dataclass(frozen=True)
class Rule:
    """One rule: ``argmax(map(score, filter(B, ℓ)))`` or ``random(filter(B, ℓ))``."""

    kind: str
    filter: Filter
    score: LinearForm | None = None


@dataclass(frozen=True)
class AttentionProgram:
    """One rule list per round of attention (``None``: that round keeps soft attention)."""

    features: FeatureMap
    rounds: tuple[tuple[Rule, ...] | None, ...]
    provenance: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        _validate_program(self)

    @property
    def rules_per_round(self) -> list[int]:
        return [0 if r is None else len(r) for r in self.rounds]

    @property
    def has_random(self) -> bool:
        return any(rule.kind == "random" for r in self.rounds if r is not None for rule in r)

    # -- JSON --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "features": self.features.to_dict(),
            "feature_dim": self.features.dim,
            "rounds": [None if r is None else {"rules": [_rule_to_dict(rule) for rule in r]}
                       for r in self.rounds],
            "provenance": self.provenance,
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2) + "\n"

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_json())

    @classmethod
    def from_dict(cls, data: Any) -> AttentionProgram:
        """Parse and validate; :class:`AttentionFormatError` names the offending field."""
        if not isinstance(data, dict):
            raise AttentionFormatError("an attention program must be a JSON object")
        if data.get("format") != FORMAT:
            raise AttentionFormatError(f"format: expected {FORMAT!r}, got {data.get('format')!r}")
        features = _parse_features(data.get("features"))
        if "feature_dim" in data and data["feature_dim"] != features.dim:
            raise AttentionFormatError(f"feature_dim: {data['feature_dim']!r} does not match the feature "
                                       f"map, which has {features.dim} features")
        rounds_raw = data.get("rounds")
        if not isinstance(rounds_raw, list) or not rounds_raw:
            raise AttentionFormatError("rounds: expected a non-empty list")
        rounds: list[tuple[Rule, ...] | None] = []
        for r, raw in enumerate(rounds_raw):
            if raw is None:
                rounds.append(None)
                continue
            if not isinstance(raw, dict) or not isinstance(raw.get("rules"), list):
                raise AttentionFormatError(f"rounds[{r}]: expected an object with a list 'rules' (or null)")
            rounds.append(tuple(_parse_rule(rule, f"rounds[{r}].rules[{k}]", features.dim)
                                for k, rule in enumerate(raw["rules"])))
        provenance = data.get("provenance", {})
        if not isinstance(provenance, dict):
            raise AttentionFormatError("provenance: expected an object")
        return cls(features, tuple(rounds), provenance)

    @classmethod
    def from_json(cls, text: str) -> AttentionProgram:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise AttentionFormatError(f"not valid JSON ({exc})") from None
        return cls.from_dict(data)

    @classmethod
    def load(cls, path: str | Path) -> AttentionProgram:
        path = Path(path)
        if not path.is_file():
            raise AttentionFormatError(f"{path}: no such file")
        try:
            return cls.from_json(path.read_text())
        except AttentionFormatError as exc:
            raise AttentionFormatError(f"{path}: {exc}") from None


def _rule_to_dict(rule: Rule) -> dict[str, Any]:
    out: dict[str, Any] = {
        "kind": rule.kind,
        "filter": {"op": rule.filter.op,
                   "conditions": [{"weights": list(c.weights), "bias": c.bias} for c in rule.filter.conditions]},
    }
    if rule.score is not None:
        out["score"] = {"weights": list(rule.score.weights), "bias": rule.score.bias}
    return out


def _parse_features(raw: Any) -> FeatureMap:
    if not isinstance(raw, dict):
        raise AttentionFormatError("features: expected an object")
    vectors = raw.get("node_vectors", ["g"])
    if not isinstance(vectors, list) or not all(isinstance(v, str) for v in vectors):
        raise AttentionFormatError("features.node_vectors: expected a list of names")
    for name in ("scale", "norm_scale"):
        if name in raw and not _is_number(raw[name]):
            raise AttentionFormatError(f"features.{name}: expected a number, got {raw[name]!r}")
    return FeatureMap(kind=raw.get("kind", "polar"), node_vectors=tuple(vectors),
                      edge_vector=str(raw.get("edge_vector", "o")),
                      scale=float(raw.get("scale", 15.0)), norm_scale=float(raw.get("norm_scale", 20.0)))


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _parse_linear(raw: Any, where: str, dim: int) -> LinearForm:
    if not isinstance(raw, dict):
        raise AttentionFormatError(f"{where}: expected an object with 'weights' and 'bias'")
    weights = raw.get("weights")
    if not isinstance(weights, list) or not all(_is_number(w) for w in weights):
        raise AttentionFormatError(f"{where}.weights: expected a list of finite numbers")
    if len(weights) != dim:
        raise AttentionFormatError(f"{where}.weights: expected {dim} weights (one per feature), got {len(weights)}")
    bias = raw.get("bias", 0.0)
    if not _is_number(bias):
        raise AttentionFormatError(f"{where}.bias: expected a finite number, got {bias!r}")
    return LinearForm(tuple(float(w) for w in weights), float(bias))


def _parse_rule(raw: Any, where: str, dim: int) -> Rule:
    if not isinstance(raw, dict):
        raise AttentionFormatError(f"{where}: expected an object")
    kind = raw.get("kind")
    if kind not in RULE_KINDS:
        raise AttentionFormatError(f"{where}.kind: {kind!r} is not one of {', '.join(RULE_KINDS)}")
    filt = raw.get("filter")
    if not isinstance(filt, dict):
        raise AttentionFormatError(f"{where}.filter: expected an object")
    op = filt.get("op")
    if op not in FILTER_OPS:
        raise AttentionFormatError(f"{where}.filter.op: {op!r} is not one of {', '.join(FILTER_OPS)}")
    conds = filt.get("conditions")
    need = 1 if op == "single" else 2
    if not isinstance(conds, list) or len(conds) != need:
        raise AttentionFormatError(f"{where}.filter.conditions: op {op!r} needs {need} condition(s)")
    conditions = tuple(_parse_linear(c, f"{where}.filter.conditions[{n}]", dim) for n, c in enumerate(conds))
    score = None
    if kind == "argmax":
        if "score" not in raw:
            raise AttentionFormatError(f"{where}.score: an argmax rule needs a score")
        score = _parse_linear(raw["score"], f"{where}.score", dim)
    elif raw.get("score") is not None:
        raise AttentionFormatError(f"{where}.score: a random rule has no score")
    return Rule(kind, Filter(op, conditions), score)


def _validate_program(program: AttentionProgram) -> None:
    dim = program.features.dim
    if not program.rounds:
        raise AttentionFormatError("rounds: expected at least one round")
    for r, rules in enumerate(program.rounds):
        if rules is None:
            continue
        if not rules:
            raise AttentionFormatError(f"rounds[{r}].rules: expected at least one rule")
        for k, rule in enumerate(rules):
            where = f"rounds[{r}].rules[{k}]"
            if rule.kind not in RULE_KINDS:
                raise AttentionFormatError(f"{where}.kind: {rule.kind!r} is not one of {', '.join(RULE_KINDS)}")
            if rule.filter.op not in FILTER_OPS:
                raise AttentionFormatError(f"{where}.filter.op: {rule.filter.op!r} is not one of "
                                           f"{', '.join(FILTER_OPS)}")
            if len(rule.filter.conditions) != (1 if rule.filter.op == "single" else 2):
                raise AttentionFormatError(f"{where}.filter.conditions: wrong number for op {rule.filter.op!r}")
            if (rule.kind == "argmax") != (rule.score is not None):
                raise AttentionFormatError(f"{where}.score: argmax rules and only they have a score")
            for n, form in enumerate((*rule.filter.conditions, *(() if rule.score is None else (rule.score,)))):
                if len(form.weights) != dim:
                    raise AttentionFormatError(f"{where}: linear form {n} has {len(form.weights)} weights, "
                                               f"the feature map has {dim} features")


# --------------------------------------------------------------------------------- text
def _linear_text(form: LinearForm, names: list[str], digits: int) -> str:
    out = ""
    for w, name in zip(form.weights, names):
        if round(w, digits) == 0:
            continue
        term = f"{abs(w):.{digits}f}·{name}"
        out = f"{'−' if w < 0 else ''}{term}" if not out else f"{out} {'−' if w < 0 else '+'} {term}"
    bias = form.bias
    if not out:
        return f"{bias:.{digits}f}"
    if round(bias, digits) != 0:
        out += f" {'−' if bias < 0 else '+'} {abs(bias):.{digits}f}"
    return out


def _filter_text(filt: Filter, names: list[str], digits: int) -> str:
    atoms = [f"{_linear_text(c, names, digits)} ≥ 0" for c in filt.conditions]
    if filt.op == "single":
        return atoms[0]
    return f"({atoms[0]}) {filt.op} ({atoms[1]})"


def rule_text(rule: Rule, names: list[str], digits: int = 2) -> str:
    """One rule as ``argmax(map(λj. F, filter(λj. B, ℓ)))`` or ``random(filter(λj. B, ℓ))``."""
    inner = f"filter(λj. {_filter_text(rule.filter, names, digits)}, ℓ)"
    if rule.kind == "random":
        return f"random({inner})"
    assert rule.score is not None
    return f"argmax(map(λj. {_linear_text(rule.score, names, digits)}, {inner}))"


def to_text(program: AttentionProgram, digits: int = 2) -> str:
    """The program in the style of thesis Figure 1-4d, with its linear forms written out."""
    names = program.features.names()
    lines = [f"features φ(i, j) ({program.features.kind}, {program.features.dim}): " + ", ".join(names),
             f"  scaled: vectors /{program.features.scale:g}, norms /{program.features.norm_scale:g}, "
             "angles /π"]
    for r, rules in enumerate(program.rounds):
        head = f"round {r + 1}" if len(program.rounds) > 1 else "program"
        if rules is None:
            lines.append(f"{head}: soft attention over every agent")
            continue
        lines.append(f"{head}: agent i listens to {{R1(i), …, R{len(rules)}(i)}} (ℓ: the other agents j)")
        for k, rule in enumerate(rules):
            lines.append(f"  R{k + 1}(i) = {rule_text(rule, names, digits)}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- randomness
def mix32(h: int) -> int:
    """The 32-bit finaliser of MurmurHash3: a bijection with full avalanche."""
    h &= _MASK32
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & _MASK32
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & _MASK32
    h ^= h >> 16
    return h


def draw(seed: int, receiver: int, rule: int, sender: int) -> float:
    """The uniform number in [0, 1) that rule ``rule`` of ``receiver`` gives ``sender``.

    ``seed`` is the 32-bit seed of one step (and round); a ``random`` rule picks the
    filtered sender with the largest draw, which is a uniform choice among them. The value
    is a multiple of 2⁻²⁴, so float32 and float64 represent it exactly.
    """
    h = mix32((seed & _MASK32) ^ 0x9E3779B9)
    h = mix32(h ^ receiver)
    h = mix32(h ^ rule)
    h = mix32(h ^ sender)
    return (h >> 8) * 2.0 ** -24


def round_seed(seed: int, round_index: int) -> int:
    """The seed of one round of attention within a step."""
    return mix32((seed & _MASK32) ^ ((round_index * 0x9E3779B9) & _MASK32) ^ 0x7F4A7C15)

"""Attention programs: JSON format and validation, text form, the feature maps, and the
agreement of the batched JAX executor with the plain-Python interpreter."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nsrl.envs.multiagent import make
from nsrl.errors import UserInputError
from nsrl.programs import attention_executor as ex
from nsrl.programs import attention_interpreter as interp
from nsrl.programs.attention import (
    AttentionFormatError,
    AttentionProgram,
    FeatureMap,
    Filter,
    LinearForm,
    Rule,
    draw,
    feature_map_for,
    round_seed,
    to_text,
)

FM = FeatureMap("polar", ("g",))  # 8 features
D = FM.dim


def form(*weights, bias=0.0):
    w = list(weights) + [0.0] * (D - len(weights))
    return LinearForm(tuple(float(x) for x in w), float(bias))


def example_program() -> AttentionProgram:
    """Two rules shaped like thesis Figure 1-4d: random in a half-plane, then the nearest."""
    r1 = Rule("random", Filter("single", (form(0, 0, 0, 0, 1.0, 0.5, bias=-0.1),)))
    r2 = Rule("argmax", Filter("and", (form(0, 0, 0, 0, 0, 0, -1.0, bias=0.3), form(1.0, bias=0.0))),
              form(0, 0, 0, 0, 0, 0, -1.0))
    return AttentionProgram(FM, ((r1, r2),), {"note": "hand-written"})


def test_json_round_trip_and_text():
    program = example_program()
    again = AttentionProgram.from_json(program.to_json())
    assert again == program
    assert again.provenance == {"note": "hand-written"}
    assert json.loads(program.to_json())["format"] == "nsrl.attention/1"
    text = to_text(program)
    assert "R1(i) = random(filter(λj. 1.00·ox + 0.50·oy − 0.10 ≥ 0, ℓ))" in text
    assert "R2(i) = argmax(map(λj. −1.00·|o|, filter(λj. (−1.00·|o| + 0.30 ≥ 0) and (1.00·gx ≥ 0), ℓ)))" in text


def test_multi_round_round_trip_keeps_soft_rounds():
    program = AttentionProgram(FM, (None, example_program().rounds[0]))
    again = AttentionProgram.from_dict(json.loads(program.to_json()))
    assert again.rounds[0] is None and again.rules_per_round == [0, 2]
    assert "round 1: soft attention" in to_text(again)


@pytest.mark.parametrize("edit, field", [
    (lambda d: d.update(format="nsrl.attention/0"), "format"),
    (lambda d: d["rounds"][0]["rules"][0].update(kind="softmax"), "rounds[0].rules[0].kind"),
    (lambda d: d["rounds"][0]["rules"][1]["filter"].update(op="xor"), "rounds[0].rules[1].filter.op"),
    (lambda d: d["rounds"][0]["rules"][1]["filter"]["conditions"].pop(), "rounds[0].rules[1].filter.conditions"),
    (lambda d: d["rounds"][0]["rules"][0]["filter"]["conditions"][0].update(weights=[1.0]),
     "rounds[0].rules[0].filter.conditions[0].weights"),
    (lambda d: d["rounds"][0]["rules"][1].pop("score"), "rounds[0].rules[1].score"),
    (lambda d: d["rounds"][0]["rules"][1]["score"].update(bias="x"), "rounds[0].rules[1].score.bias"),
    (lambda d: d["features"].update(kind="cubic"), "features.kind"),
    (lambda d: d.update(feature_dim=12), "feature_dim"),
    (lambda d: d.update(rounds=[]), "rounds"),
])
def test_validation_errors_name_the_field(edit, field):
    data = json.loads(example_program().to_json())
    edit(data)
    with pytest.raises(AttentionFormatError) as info:
        AttentionProgram.from_dict(data)
    assert field in str(info.value)
    assert isinstance(info.value, UserInputError)


def test_feature_maps_match_between_jax_and_python():
    rng = np.random.default_rng(0)
    for env_name, kind in (("random-cross", "polar"), ("random-cross", "quadratic"), ("unlabeled-goals", "polar")):
        fmap = feature_map_for(make(env_name), kind)
        n = 4
        node = rng.normal(size=(n, fmap.node_dim)).astype(np.float32) * 5
        edge = rng.normal(size=(n, n, 2)).astype(np.float32) * 5
        phi = np.asarray(ex.features(fmap, jnp.asarray(node), jnp.asarray(edge)))
        assert phi.shape == (n, n, fmap.dim) and len(fmap.names()) == fmap.dim
        for i in range(n):
            for j in range(n):
                np.testing.assert_allclose(phi[i, j], fmap.python(node[i].tolist(), edge[i, j].tolist()),
                                           rtol=1e-5, atol=1e-6)
    assert feature_map_for(make("unlabeled-goals")).dim == 4 * 12
    assert feature_map_for(make("random-cross"), "quadratic").dim == 12


def test_draws_match_and_random_rules_spread_uniformly():
    seeds = [0, 1, 12345, 2**32 - 1]
    for seed in seeds:
        table = np.asarray(ex.draws(jnp.uint32(seed), 3, 2, 5))
        for k in range(2):
            for i in range(3):
                for j in range(5):
                    assert table[k, i, j] == draw(seed, i, k, j)
        assert int(ex.round_seed(jnp.uint32(seed), 1)) == round_seed(seed, 1)
    # a random rule whose filter passes every agent picks each sender about equally often
    rule = Rule("random", Filter("single", (form(bias=1.0),)))
    phi = [[[0.0] * D] * 6]
    candidates = [[False] + [True] * 5]
    picks = [interp.apply_rule(rule, 0, 0, phi[0], candidates[0], seed) for seed in range(3000)]
    counts = np.bincount(picks, minlength=6)
    assert counts[0] == 0 and all(480 < c < 720 for c in counts[1:])


# ---------------------------------------------------------------- executor agreement
# Values on a 1/4 grid keep every dot product exact in float32, so both sides compare
# the very same numbers and must agree exactly.
grid = st.integers(-8, 8).map(lambda v: v / 4)


@st.composite
def linear_forms(draw_):
    return LinearForm(tuple(draw_(st.lists(grid, min_size=D, max_size=D))), draw_(grid))


@st.composite
def rules(draw_):
    op = draw_(st.sampled_from(["single", "and", "or"]))
    conds = tuple(draw_(linear_forms()) for _ in range(1 if op == "single" else 2))
    if draw_(st.booleans()):
        return Rule("random", Filter(op, conds))
    return Rule("argmax", Filter(op, conds), draw_(linear_forms()))


@st.composite
def cases(draw_):
    # fixed sizes keep one compiled executor; absent links vary the candidate lists
    n, k = 5, 3
    program_rules = tuple(draw_(rules()) for _ in range(k))
    phi = draw_(st.lists(st.lists(st.lists(grid, min_size=D, max_size=D), min_size=n, max_size=n),
                         min_size=n, max_size=n))
    links = draw_(st.lists(st.lists(st.booleans(), min_size=n, max_size=n), min_size=n, max_size=n))
    links = [[ok and i != j for j, ok in enumerate(row)] for i, row in enumerate(links)]
    seed = draw_(st.integers(0, 2**32 - 1))
    return program_rules, phi, links, seed


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(cases())
def test_executor_agrees_with_interpreter(case):
    program_rules, phi, links, seed = case
    arrays = ex.rules_to_arrays(program_rules, D)
    chosen, selection = _select(arrays, jnp.asarray(phi, jnp.float32), jnp.asarray(links), jnp.uint32(seed))
    expected = interp.apply_rules(program_rules, phi, links, seed)
    assert np.asarray(chosen).tolist() == [[-1 if c is None else c for c in row] for row in expected]
    n = len(phi)
    assert np.asarray(selection).tolist() == [[j in expected[i] for j in range(n)] for i in range(n)]
    assert ex.arrays_to_rules(arrays) == program_rules


_select = jax.jit(ex.select_senders)


def test_full_program_selection_matches_interpreter_on_observations():
    rng = np.random.default_rng(3)
    n = 12
    node = (rng.normal(size=(n, 2)) * 6).astype(np.float32)
    edge = (rng.normal(size=(n, n, 2)) * 6).astype(np.float32)
    links = (rng.random((n, n)) < 0.8) & ~np.eye(n, dtype=bool)
    program = AttentionProgram(FM, (None, example_program().rounds[0]))
    allowed = jax.jit(ex.program_selection, static_argnums=(1,))(
        ex.program_arrays(program), FM, jnp.asarray(node), jnp.asarray(edge), jnp.asarray(links), jnp.uint32(77))
    expected = interp.selection(program, node.tolist(), edge.tolist(), links.tolist(), 77)
    got = np.asarray(allowed)
    assert got.shape == (2, n, n)
    assert got[0].tolist() == links.tolist()  # the soft round keeps every link
    # float32 vs float64 features could differ on a knife edge; these draws have none
    assert got.tolist() == expected
    assert got[1].sum(axis=1).max() <= 2 and not got[1][~links].any()

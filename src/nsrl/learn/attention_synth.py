"""Synthesising attention programs by Metropolis–Hastings (thesis §5.2, §5.2.1–5.2.2, §7.6).

1. **Dataset** (:func:`collect_dataset`): the trained teacher runs closed-loop rollouts in
   evaluation mode with full soft attention; at evenly spaced steps of every rollout we keep
   the observations, the usable links, the teacher's attention weights and its
   post-processed action (the clipped velocity for the formation tasks, the goal weights
   for unlabeled goals, as in the original code). Rollouts cycle through the task's test
   settings, like the original's synthesis data (reference §6).
2. **Objective** (eq. 5.3 with §5.2.1): for a candidate program ``P``,
   ``J̃(P) = mean_s [ Σ_i ‖y_i − y^P_i‖₁ + λ̃ (max_i indeg_i + max_j outdeg_j) ]`` over the
   dataset's states, where ``y^P`` is the teacher re-run with its attention restricted by
   ``P`` (eq. 3.5–3.7) and the degrees are those of the graph ``P`` selects. Lower is better.
   For a task with several rounds, the program of round ``r`` is synthesised with soft
   attention in every other round (§5.2 "Extending to multiple attention layers").
3. **Search**: the relaxed program of the original code (reference §6) — per rule a
   probability of being deterministic, three filter-structure probabilities and dense
   weight vectors in [−1, 1] — perturbed by Gaussian noise (σ = 0.2) and clipped, from which
   a concrete program is drawn. A proposal is accepted if it lowers ``J̃`` and otherwise
   with probability ``exp(β (J̃_cur − J̃_new)/|J̃_cur|)``, β = 10 (:func:`accept_probability`).
   ``restarts`` independent chains run side by side, their proposals evaluated as one
   ``vmap``-ed batch; the last ``final_fraction`` of the proposals restarts every chain from
   the best program found. ``steps`` counts proposals over all chains (default 10000, the
   thesis's number); the best program ever evaluated is returned.
4. **Cross-validation** (§7.6, :func:`cross_validate`): synthesise for every λ̃ and ``K``
   (and feature map) of a grid, run the teacher with each program on validation episodes,
   keep the lowest loss and break near-ties by the communication degree.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from nsrl.envs.multiagent.base import MultiAgentEnv, clip_norm
from nsrl.envs.multiagent.formation import FormationEnv
from nsrl.errors import UserInputError
from nsrl.models.masks import AttentionMask
from nsrl.models.transformer import CommTransformer
from nsrl.programs.attention import AttentionProgram, FeatureMap, Rule, feature_map_for
from nsrl.programs.attention_executor import (
    RuleArrays,
    arrays_to_rules,
    draws,
    features,
    round_seed,
    select_from_draws,
)

Array = jax.Array

#: λ̃ the original code used per task (reference §6); the thesis's grid is LAMBDA_GRID
DEFAULT_LAMBDA = {"unlabeled-goals": 0.7}
FALLBACK_LAMBDA = 0.5
LAMBDA_GRID = (0.3, 0.5, 0.7, 1.0)
RULES_GRID = (2, 3, 4, 5)


@dataclass(frozen=True)
class SynthConfig:
    """Settings of one synthesis; ``None`` means the task's default."""

    steps: int = 10_000
    rollouts: int = 300
    #: evenly spaced steps of every rollout kept in the dataset
    states_per_rollout: int = 10
    lam: float | None = None
    rules: int | None = None
    features: str = "polar"
    allow_random: bool = True
    restarts: int = 4
    final_fraction: float = 0.2
    sigma: float = 0.2
    beta: float = 10.0
    #: states per vmapped batch inside one evaluation of the objective
    chunk: int = 128
    #: how the chains' proposals are evaluated together: "vmap" (one batched
    #: computation) or "map" (one after another inside one compiled step)
    batch: str = "vmap"

    def validate(self) -> None:
        """Raise :class:`UserInputError` on an impossible setting."""
        for name in ("steps", "rollouts", "states_per_rollout", "restarts", "chunk"):
            if getattr(self, name) < 1:
                raise UserInputError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.rules is not None and self.rules < 1:
            raise UserInputError(f"rules must be at least 1, got {self.rules}")
        if self.lam is not None and not self.lam >= 0:
            raise UserInputError(f"lambda must be non-negative, got {self.lam}")
        if not 0.0 <= self.final_fraction < 1.0:
            raise UserInputError(f"final_fraction must be in [0, 1), got {self.final_fraction}")
        if self.features not in ("polar", "quadratic"):
            raise UserInputError(f"features must be 'polar' or 'quadratic', got {self.features!r}")
        if self.batch not in ("vmap", "map"):
            raise UserInputError(f"batch must be 'vmap' or 'map', got {self.batch!r}")
        if self.steps < self.restarts:
            raise UserInputError(f"steps ({self.steps}) must be at least restarts ({self.restarts})")

    def lam_for(self, env: MultiAgentEnv) -> float:
        return self.lam if self.lam is not None else DEFAULT_LAMBDA.get(env.name, FALLBACK_LAMBDA)

    def rules_for(self, env: MultiAgentEnv) -> int:
        return self.rules if self.rules is not None else env.comm_defaults.degree_bound


# ------------------------------------------------------------------------------- dataset
class SynthDataset(NamedTuple):
    """States of teacher rollouts, stacked along the first axis."""

    node: Array  # (S, N, node_dim)
    edge: Array  # (S, N, N, edge_dim)
    links: Array  # (S, N, N) usable links
    agent_mask: Array  # (S, N)
    action: Array  # (S, N, action_dim): the teacher's post-processed action
    attention: Array  # (S, R, N, N): the teacher's soft attention
    seed: Array  # (S,) uint32 step seeds for random rules (fixed: common random numbers)

    @property
    def size(self) -> int:
        return int(self.node.shape[0])


def teacher_output(env: MultiAgentEnv, action: Array) -> Array:
    """The post-processed action the synthesis imitates (reference §6)."""
    if isinstance(env, FormationEnv):
        return clip_norm(action, env.max_speed)
    return jax.nn.softmax(action, axis=-1)


def kept_steps(env: MultiAgentEnv, states_per_rollout: int) -> np.ndarray:
    """Indices of the evenly spaced steps kept from every rollout."""
    count = min(states_per_rollout, env.horizon)
    return np.unique(np.linspace(0, env.horizon - 1, count).round().astype(int))


@functools.partial(eqx.filter_jit)
def _teacher_rollouts(model: CommTransformer, env: MultiAgentEnv, keys: Array, setting: Array | None,
                      steps: Array) -> dict[str, Array]:
    def one(key: Array) -> dict[str, Array]:
        k_params, k_run = jax.random.split(key)
        params = env.sample_params(k_params, setting)

        def step(state: Array, step_key: Array) -> tuple[Array, dict[str, Array]]:
            k_obs, k_links, k_seed = jax.random.split(step_key, 3)
            obs = env.observe(k_obs, state, params)
            links = env.links(k_links, params)
            action, attention = model(obs.node, obs.edge, AttentionMask(links))
            record = {"node": obs.node, "edge": obs.edge, "links": links, "agent_mask": params["agent_mask"],
                      "action": teacher_output(env, action), "attention": attention,
                      "seed": jax.random.bits(k_seed, (), jnp.uint32)}
            return env.step(state, action, params), record

        _, records = jax.lax.scan(step, env.init(params), jax.random.split(k_run, env.horizon))
        return jax.tree_util.tree_map(lambda x: x[steps], records)

    return jax.vmap(one)(keys)


def collect_dataset(env: MultiAgentEnv, model: CommTransformer, rollouts: int, states_per_rollout: int,
                    key: Array, batch: int = 25) -> SynthDataset:
    """``rollouts`` teacher rollouts (cycling through the test settings), thinned in time."""
    steps = jnp.asarray(kept_steps(env, states_per_rollout))
    settings = list(env.test_settings)
    parts: list[dict[str, Array]] = []
    for index, setting in enumerate(settings):
        count = len(range(index, rollouts, len(settings)))
        setting_array = None if setting is None else env.setting_array(setting)
        for start in range(0, count, batch):
            n = min(batch, count - start)
            keys = jax.vmap(lambda e: jax.random.fold_in(jax.random.fold_in(key, index), e))(
                jnp.arange(start, start + n))
            out = _teacher_rollouts(model, env, keys, setting_array, steps)
            parts.append(jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), out))
    stacked = {name: jnp.concatenate([p[name] for p in parts]) for name in parts[0]}
    return SynthDataset(**stacked)


# ----------------------------------------------------------------------------- objective
class ObjectiveParts(NamedTuple):
    """``J̃ = imitation + λ̃ · degree`` of one program (means over the dataset's states)."""

    total: Array
    imitation: Array  # mean_s Σ_i ‖y_i − y^P_i‖₁ (−J̃ʸ of eq. 5.3)
    degree: Array  # mean_s (max in-degree + max out-degree) (−J̃ᵅ of §5.2.1)


def max_degrees(selection: Array) -> tuple[Array, Array]:
    """Maximum in-degree (senders per receiver) and out-degree (receivers per sender).

    ``selection[i, j]`` is the edge ``j → i``: receiver ``i`` listens to sender ``j``.
    """
    return jnp.max(jnp.sum(selection, axis=1)), jnp.max(jnp.sum(selection, axis=0))


def _compact_groups(data: SynthDataset, phi: Array, uniform: Array) -> list[dict[str, np.ndarray]]:
    """The dataset split by the number of real agents, padding slots dropped.

    Padded slots never communicate and never enter the loss, so every state can be cut
    down to its real agents (real agents first, in slot order) and states of equal size
    batched together: the objective then costs ``Σ_s n_s²`` pair evaluations instead of
    ``S · N²``. ``uniform`` holds the ``(S, K, N, N)`` draws of the random rules, cut down
    the same way, so that every agent keeps the draws of its original slot and the result
    equals running the executor on the padded state.
    """
    mask = np.asarray(data.agent_mask)
    counts = mask.sum(axis=1)
    arrays = {name: np.asarray(getattr(data, name)) for name in ("node", "edge", "links", "agent_mask", "action")}
    arrays["seed"] = np.asarray(data.seed)
    arrays["phi"] = np.asarray(phi)
    uniform = np.asarray(uniform)
    groups = []
    for count in sorted(set(counts.tolist())):
        if count == 0:
            continue
        idx = np.nonzero(counts == count)[0]
        order = np.argsort(~mask[idx], axis=1, kind="stable")[:, :count]  # (G, n)
        rows = np.arange(len(idx))[:, None]
        group = {"seed": arrays["seed"][idx]}
        for name in ("node", "agent_mask", "action"):
            group[name] = arrays[name][idx][rows, order]
        for name in ("edge", "links", "phi"):
            group[name] = arrays[name][idx][rows[:, :, None], order[:, :, None], order[:, None, :]]
        group["draws"] = uniform[idx][rows[:, None, :, None], np.arange(uniform.shape[1])[None, :, None, None],
                                      order[:, None, :, None], order[:, None, None, :]]
        groups.append(group)
    return groups


def make_objective(env: MultiAgentEnv, model: CommTransformer, data: SynthDataset, round_index: int,
                   lam: float, feature_map: FeatureMap, chunk: int,
                   rules: int) -> Callable[[RuleArrays], ObjectiveParts]:
    """``J̃`` of a round's rules in array form (jittable, vmappable over programs).

    For a one-round transformer everything that does not depend on the program — the
    embeddings, the attention logits ``s_ij`` and the values ``W_v h_j + ev_ij`` of every
    pair — is computed once; a program evaluation then only runs the rules, the restricted
    softmax (eq. 3.5), the message (eq. 3.6) and the per-agent output network (eq. 3.7).
    With several rounds the whole transformer runs for every program (the later rounds
    depend on the earlier ones).
    """
    rounds = model.config.rounds
    size = data.size
    phi = jax.vmap(lambda n, e: features(feature_map, n, e))(data.node, data.edge)
    n_slots = data.node.shape[1]
    uniform = jax.vmap(lambda sd: draws(round_seed(sd, round_index), n_slots, rules, n_slots))(data.seed)
    groups = _compact_groups(data, phi, uniform)
    fast = rounds == 1
    layer = model.rounds[0]

    def precompute(node: Array, edge: Array) -> tuple[Array, Array, Array]:
        embedding = jax.nn.relu(_rows(model.node_embed, node))
        edge_keys = jax.nn.relu(_rows(model.edge_key, edge))
        edge_values = jax.nn.relu(_rows(model.edge_value, edge))
        values = _rows(layer.value, embedding)[None, :, :] + edge_values
        return embedding, layer.scores(embedding, edge_keys), values

    batches = []
    for group in groups:
        count = group["seed"].shape[0]
        size_chunk = max(1, min(chunk, count))
        padded = math.ceil(count / size_chunk) * size_chunk
        index = np.arange(padded) % count  # pad by repeating states with weight 0
        weight = (np.arange(padded) < count).astype(np.float32)
        inputs = {name: jnp.asarray(x[index]) for name, x in group.items()}
        if fast:
            embedding, scores, values = jax.lax.map(lambda a: precompute(*a), (inputs["node"], inputs["edge"]),
                                                    batch_size=size_chunk)
            inputs.update(embedding=embedding, scores=scores, values=values)
            del inputs["node"], inputs["edge"]
        inputs["weight"] = jnp.asarray(weight)
        batches.append({name: x.reshape(padded // size_chunk, size_chunk, *x.shape[1:])
                        for name, x in inputs.items()})

    def output_of(state: dict[str, Array], selection: Array) -> Array:
        if not fast:
            allowed = jnp.stack([selection if r == round_index else state["links"] for r in range(rounds)])
            return model(state["node"], state["edge"], AttentionMask(allowed))[0]  # eq. 3.5–3.7
        # the tail of AttentionRound.__call__ in evaluation mode, on precomputed parts
        weights = jax.nn.softmax(jnp.where(selection, state["scores"], -1e30), axis=-1)
        attention = jnp.where(selection, weights, 0.0)  # eq. 3.5
        message = _rows(layer.out, jnp.einsum("ij,ijd->id", attention, state["values"]))  # eq. 3.6
        hidden = jax.vmap(layer.norm1)(state["embedding"] + message)
        block = _rows(layer.ff2, jax.nn.relu(_rows(layer.ff1, hidden)))
        return _rows(model.output, jax.vmap(layer.norm2)(hidden + block))  # eq. 3.7

    def one_state(arrays: RuleArrays, state: dict[str, Array]) -> tuple[Array, Array]:
        _, selection = select_from_draws(arrays, state["phi"], state["links"], state["draws"])
        out = output_of(state, selection)
        error = jnp.sum(jnp.where(state["agent_mask"][:, None],
                                  jnp.abs(teacher_output(env, out) - state["action"]), 0.0))
        in_degree, out_degree = max_degrees(selection)
        return error, (in_degree + out_degree).astype(jnp.float32)

    def objective(arrays: RuleArrays) -> ObjectiveParts:
        def chunk_sums(batch: dict[str, Array]) -> tuple[Array, Array]:
            error, degree = jax.vmap(lambda st: one_state(arrays, st))(batch)
            return jnp.sum(batch["weight"] * error), jnp.sum(batch["weight"] * degree)

        imitation = jnp.zeros(())
        degree = jnp.zeros(())
        for batch in batches:
            errors, degrees = jax.lax.map(chunk_sums, batch)
            imitation, degree = imitation + jnp.sum(errors), degree + jnp.sum(degrees)
        imitation, degree = imitation / size, degree / size
        return ObjectiveParts(imitation + lam * degree, imitation, degree)

    return objective


def _rows(layer: eqx.nn.Linear, x: Array) -> Array:
    return x @ layer.weight.T + layer.bias


# ----------------------------------------------------------------- Metropolis–Hastings
def accept_probability(current: Array, proposed: Array, beta: float) -> Array:
    """Acceptance probability of the original code: 1 if better, else ``exp(β Δ/|J̃_cur|)``."""
    relative = (current - proposed) / jnp.maximum(jnp.abs(current), 1e-12)
    return jnp.where(proposed < current, 1.0, jnp.exp(beta * jnp.minimum(relative, 0.0)))


class ChainState(NamedTuple):
    """Parallel Markov chains (leading axis: chain) and the best point each has seen."""

    theta: Any
    value: Array  # (C,)
    best_theta: Any
    best_value: Array  # (C,)
    accepted: Array  # (C,) accepted proposals


def _where(flag: Array, a: Any, b: Any) -> Any:
    return jax.tree_util.tree_map(lambda x, y: jnp.where(flag.reshape(flag.shape + (1,) * (x.ndim - 1)), x, y), a, b)


def init_chains(theta: Any, value: Array) -> ChainState:
    return ChainState(theta, value, theta, value, jnp.zeros(value.shape, jnp.int32))


def mh_step(key: Array, state: ChainState, propose: Callable[[Array, Any], Any],
            evaluate: Callable[[Any], Array], beta: float) -> ChainState:
    """One proposal per chain, evaluated as one batch, then the Metropolis acceptance."""
    chains = state.value.shape[0]
    k_propose, k_accept = jax.random.split(key)
    proposal = jax.vmap(propose)(jax.random.split(k_propose, chains), state.theta)
    value = evaluate(proposal)
    accept = jax.random.uniform(k_accept, (chains,)) < accept_probability(state.value, value, beta)
    better = value < state.best_value
    return ChainState(_where(accept, proposal, state.theta), jnp.where(accept, value, state.value),
                      _where(better, proposal, state.best_theta), jnp.where(better, value, state.best_value),
                      state.accepted + accept)


#: ``block(key, state, steps) → state``: ``steps`` MH steps of every chain, jitted
BlockFn = Callable[[Array, ChainState, int], ChainState]


def mh_block(propose: Callable[[Array, Any], Any], evaluate: Callable[[Any], Array], beta: float) -> BlockFn:
    """A jitted block of MH steps for one search. Each search makes its own, so that its
    compiled code and the dataset arrays its closures hold are freed with it (a module-level
    cache keyed on the closures kept every cross-validation point alive)."""

    @functools.partial(jax.jit, static_argnums=2)
    def block(key: Array, state: ChainState, steps: int) -> ChainState:
        def body(carry: ChainState, k: Array) -> tuple[ChainState, None]:
            return mh_step(k, carry, propose, evaluate, beta), None

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

    return block


def run_chains(key: Array, state: ChainState, block_fn: BlockFn, steps: int, block: int = 10,
               on_block: Callable[[int, ChainState], None] | None = None) -> ChainState:
    """``steps`` MH steps of every chain with ``block_fn`` (:func:`mh_block`), ``block`` per
    call (``on_block`` after each); reuse one ``block_fn`` to reuse its compilation."""
    done = 0
    while done < steps:
        n = min(block, steps - done)
        state = block_fn(jax.random.fold_in(key, done), state, n)
        done += n
        if on_block is not None:
            on_block(n, state)
    return state


# ------------------------------------------------------------------ relaxed programs
class RelaxedRules(NamedTuple):
    """The continuous search space of the original code (reference §6)."""

    p_argmax: Array  # (K,) probability that a rule is argmax(map(F, filter(B, ℓ)))
    p_op: Array  # (K, 3) unnormalised probabilities of single / and / or filters
    conditions: Array  # (K, 2, d + 1) in [−1, 1]
    score: Array  # (K, d + 1) in [−1, 1]


def random_relaxed(key: Array, rules: int, dim: int) -> RelaxedRules:
    k = jax.random.split(key, 4)
    return RelaxedRules(jax.random.uniform(k[0], (rules,)), jax.random.uniform(k[1], (rules, 3)),
                        jax.random.uniform(k[2], (rules, 2, dim + 1), minval=-1.0, maxval=1.0),
                        jax.random.uniform(k[3], (rules, dim + 1), minval=-1.0, maxval=1.0))


def concrete_rules(key: Array, relaxed: RelaxedRules, allow_random: bool) -> RuleArrays:
    """Draw a program: a Bernoulli per rule kind, a categorical per filter structure."""
    k_kind, k_op = jax.random.split(key)
    deterministic = jax.random.uniform(k_kind, relaxed.p_argmax.shape) < relaxed.p_argmax
    random = jnp.zeros_like(deterministic) if not allow_random else ~deterministic
    op = jax.random.categorical(k_op, jnp.log(relaxed.p_op + 1e-5), axis=-1).astype(jnp.int32)
    return RuleArrays(random, op, relaxed.conditions, relaxed.score)


def perturb(key: Array, relaxed: RelaxedRules, sigma: float) -> RelaxedRules:
    """Gaussian noise on every parameter, clipped back into its range (reference §6)."""
    k = jax.random.split(key, 4)
    return RelaxedRules(
        jnp.clip(relaxed.p_argmax + sigma * jax.random.normal(k[0], relaxed.p_argmax.shape), 0.0, 1.0),
        jnp.clip(relaxed.p_op + sigma * jax.random.normal(k[1], relaxed.p_op.shape), 0.0, 1.0),
        jnp.clip(relaxed.conditions + sigma * jax.random.normal(k[2], relaxed.conditions.shape), -1.0, 1.0),
        jnp.clip(relaxed.score + sigma * jax.random.normal(k[3], relaxed.score.shape), -1.0, 1.0))


# ------------------------------------------------------------------------- synthesis
@dataclass
class RoundResult:
    """The outcome of synthesising one round's program."""

    round_index: int
    rules: tuple[Rule, ...]
    objective: float
    imitation: float
    degree: float
    proposals: int
    acceptance_rate: float
    seconds: float
    #: (proposals so far, best J̃ so far)
    history: list[tuple[int, float]] = field(default_factory=list)


def synthesize_round(env: MultiAgentEnv, model: CommTransformer, data: SynthDataset, round_index: int,
                     config: SynthConfig, key: Array, progress: bool = True) -> RoundResult:
    """Metropolis–Hastings over one round's program (see the module docstring)."""
    config.validate()
    feature_map = feature_map_for(env, config.features)
    rules, dim, chains = config.rules_for(env), feature_map.dim, config.restarts
    objective = make_objective(env, model, data, round_index, config.lam_for(env), feature_map, config.chunk, rules)

    def theta_value(theta: tuple[RelaxedRules, RuleArrays]) -> Array:
        if config.batch == "map":
            return jax.lax.map(lambda t: objective(t[1]).total, theta)
        return jax.vmap(lambda t: objective(t[1]).total)(theta)

    def propose(k: Array, theta: tuple[RelaxedRules, RuleArrays]) -> tuple[RelaxedRules, RuleArrays]:
        k_noise, k_draw = jax.random.split(k)
        relaxed = perturb(k_noise, theta[0], config.sigma)
        return relaxed, concrete_rules(k_draw, relaxed, config.allow_random)

    k_init, k_draw, k_run, k_final = jax.random.split(key, 4)
    relaxed = jax.vmap(lambda k: random_relaxed(k, rules, dim))(jax.random.split(k_init, chains))
    concrete = jax.vmap(lambda k, r: concrete_rules(k, r, config.allow_random))(
        jax.random.split(k_draw, chains), relaxed)
    theta = (relaxed, concrete)
    start = time.perf_counter()
    state = init_chains(theta, jax.jit(theta_value)(theta))

    per_chain = config.steps // chains
    final_steps = int(round(per_chain * config.final_fraction))
    restart_steps = per_chain - final_steps
    bar = tqdm(total=per_chain * chains, unit="prop", disable=not progress,
               desc=f"{env.name} MCMC round {round_index + 1}")
    history: list[tuple[int, float]] = []
    counted = [0]

    def on_block(n: int, s: ChainState) -> None:
        counted[0] += n * chains
        best = float(jnp.min(s.best_value))
        history.append((counted[0], best))
        bar.update(n * chains)
        bar.set_postfix(best=f"{best:.3f}")

    block_fn = mh_block(propose, theta_value, config.beta)
    state = run_chains(k_run, state, block_fn, restart_steps, on_block=on_block)
    accepted = int(jnp.sum(state.accepted))
    if final_steps:
        # every chain continues from the best program found so far
        best = int(jnp.argmin(state.best_value))
        best_theta = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x[best], x.shape), state.best_theta)
        best_value = jnp.broadcast_to(state.best_value[best], state.best_value.shape)
        state = run_chains(k_final, init_chains(best_theta, best_value), block_fn, final_steps,
                           on_block=on_block)
        accepted += int(jnp.sum(state.accepted))
    bar.close()
    best = int(jnp.argmin(state.best_value))
    best_rules = jax.tree_util.tree_map(lambda x: x[best], state.best_theta[1])
    parts = jax.jit(objective)(best_rules)
    seconds = time.perf_counter() - start
    return RoundResult(round_index, arrays_to_rules(best_rules), float(parts.total), float(parts.imitation),
                       float(parts.degree), counted[0], accepted / max(counted[0], 1), seconds, history)


def synthesize(env: MultiAgentEnv, model: CommTransformer, data: SynthDataset, config: SynthConfig,
               key: Array, progress: bool = True,
               provenance: dict[str, Any] | None = None) -> tuple[AttentionProgram, list[RoundResult]]:
    """One program per attention round, each synthesised with soft attention elsewhere."""
    results = [synthesize_round(env, model, data, r, config, jax.random.fold_in(key, r), progress)
               for r in range(model.config.rounds)]
    record = {
        "task": env.name,
        "method": "prog" if config.allow_random else "det-prog",
        "synthesis": asdict(config) | {"lam": config.lam_for(env), "rules": config.rules_for(env)},
        "dataset_states": data.size,
        "rounds": [{"objective": r.objective, "imitation": r.imitation, "degree": r.degree,
                    "proposals": r.proposals, "acceptance_rate": r.acceptance_rate, "seconds": r.seconds}
                   for r in results],
        **(provenance or {}),
    }
    program = AttentionProgram(feature_map_for(env, config.features), tuple(r.rules for r in results), record)
    return program, results


# -------------------------------------------------------------------- cross-validation
@dataclass
class Candidate:
    """One grid point of the cross-validation and how its program did on validation episodes."""

    lam: float
    rules: int
    features: str
    loss: float
    max_in_degree: float
    max_out_degree: float
    program: AttentionProgram


def choose(candidates: Sequence[Candidate], tolerance: float = 0.02) -> Candidate:
    """The lowest validation loss; among losses within ``tolerance`` (relative), the lowest degree."""
    best = min(c.loss for c in candidates)
    close = [c for c in candidates if c.loss <= best + tolerance * abs(best)]
    return min(close, key=lambda c: (c.max_in_degree + c.max_out_degree, c.loss))


def cross_validate(env: MultiAgentEnv, model: CommTransformer, data: SynthDataset, config: SynthConfig,
                   key: Array, validate: Callable[[AttentionProgram], dict[str, float]],
                   lams: Sequence[float] = LAMBDA_GRID, rules: Sequence[int] = RULES_GRID,
                   feature_kinds: Sequence[str] = ("polar",), progress: bool = True,
                   tolerance: float = 0.02) -> tuple[Candidate, list[Candidate]]:
    """Synthesise for every grid point and pick one as thesis §7.6 describes.

    ``validate(program)`` returns the validation ``loss``, ``max_in_degree`` and
    ``max_out_degree`` (closed-loop episodes of the teacher restricted by the program).
    """
    candidates = []
    for n, (lam, k, kind) in enumerate((a, b, c) for a in lams for b in rules for c in feature_kinds):
        point = SynthConfig(**(asdict(config) | {"lam": lam, "rules": k, "features": kind}))
        program, _ = synthesize(env, model, data, point, jax.random.fold_in(key, n), progress)
        metrics = validate(program)
        candidates.append(Candidate(lam, k, kind, metrics["loss"], metrics["max_in_degree"],
                                    metrics["max_out_degree"], program))
    return choose(candidates, tolerance), candidates

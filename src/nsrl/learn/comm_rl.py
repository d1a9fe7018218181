"""The RL communication baseline of thesis §7.7.1 (Figure 7-4): communication as actions.

The thesis compares attention programs against a policy for which "decisions about which
agents to communicate with are part of the action", trained by policy gradient. The
authors' code for it is not available (reference §8), so this module is a reconstruction;
what the thesis leaves open is chosen as follows.

**Communication policy.** Every receiver ``i`` has ``d0`` selection *slots* per round of
attention (as an attention program has ``K = d0`` rules, each selecting at most one
sender). Slot ``k`` of round ``r`` draws one choice from a categorical distribution over the
senders ``i`` can hear plus "nobody"::

    logit_{r,k}(i, j)    = MLP_pair([o_i, o_ij])_{r,k}      (j a usable link of i)
    logit_{r,k}(i, none) = MLP_none(o_i)_{r,k}

and ``S_i^r`` is the union of the chosen senders, so the in-degree is at most ``d0`` by
construction and an agent that is absent or unreachable is never chosen. The transformer
then attends softly over ``S_i^r`` (thesis eq. 3.5, as every other baseline). The policy
sees exactly what a program sees, ``(o_i, o_ij)``.

**Training.** The transformer (action network) is trained as the teacher is, by the
pathwise gradient of the summed loss ``Σ_t L_t`` through the differentiable simulator
with the sampled selections held fixed. The communication policy is trained by the score
function (REINFORCE, thesis eq. 4.2 / the policy-gradient theorem):

    ∇_φ E[C] = E[ Σ_t ∇_φ log π_φ(S_t | o_t) · (G_t − b_t) ],   G_t = Σ_{t' ≥ t} c_{t'}

with the per-step cost ``c_t = L_t + λ_c · (max in-degree_t + max out-degree_t)`` (the
thesis tuned "weights for balancing the reward term with the communication cost";
``λ_c = 0`` by default) and, for variance reduction, a leave-one-out baseline: every
update simulates ``configs`` task configurations, each ``samples`` times with independent
selections and noise, and ``b_t`` of one episode is the mean return-to-go of the other
episodes of the same configuration (unbiased, as they are independent of its selections).
The policy's input is cut from the transformer's gradient, so each network gets one
estimator. Options the thesis tuned and this module offers: the cost weight, and
initialising the transformer from a trained ``tf-full`` checkpoint (``init_from``).

**Evaluation.** The policy is stochastic and is evaluated as trained, *sampling* its
selection at every step (as the random rules of a program are); ``greedy=True`` on
:class:`CommPolicy` takes each slot's most likely choice instead.

Checkpoints use the ``nsrl.comm-teacher/1`` directory format of
:mod:`nsrl.learn.comm_checkpoint` (``model.eqx`` is the transformer, so every tool that
loads a transformer opens it) plus ``policy.eqx`` for the communication policy; the
optimizer file holds the Adam states of both networks. Update ``u`` draws its randomness
from ``fold_in(key(seed + 1), u)``, so a resumed run equals an uninterrupted one.
"""

from __future__ import annotations

import copy
import functools
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optax

from nsrl.envs.base import Params
from nsrl.envs.multiagent.base import MultiAgentEnv, Observation
from nsrl.errors import UserInputError
from nsrl.learn import comm_checkpoint
from nsrl.learn.comm_rollout import episode_randomness
from nsrl.learn.comm_teacher import GRAD_COMPILER_OPTIONS, Progress, check_trainable, run_updates
from nsrl.models.masks import AttentionMask, communication_degrees
from nsrl.models.transformer import CommTransformer, TransformerConfig

if TYPE_CHECKING:
    from nsrl.bench.comm_methods import CommContext, CommRow

Array = jax.Array

BASELINE = "rl-comm"
POLICY_FILE = "policy.eqx"
#: finite stand-in for −∞ on links that cannot be chosen
_EXCLUDED = -1e30


# -- the communication policy ---------------------------------------------------------------
@dataclass(frozen=True)
class PolicyConfig:
    """Sizes of a communication policy."""

    node_dim: int
    edge_dim: int
    rounds: int
    slots: int
    hidden: int = 16

    def to_dict(self) -> dict[str, int]:
        return asdict(self)


def _rows(layer: eqx.nn.Linear, x: Array) -> Array:
    return x @ layer.weight.T + layer.bias


class CommPolicy(eqx.Module):
    """Stochastic choice of senders; also a mask function for ``run_episode``/``evaluate_comm``."""

    config: PolicyConfig = eqx.field(static=True)
    pair_hidden: eqx.nn.Linear
    pair_out: eqx.nn.Linear
    none_hidden: eqx.nn.Linear
    none_out: eqx.nn.Linear
    greedy: bool = eqx.field(static=True, default=False)

    def __init__(self, config: PolicyConfig, *, key: Array, greedy: bool = False) -> None:
        k = jax.random.split(key, 4)
        out = config.rounds * config.slots
        self.config = config
        self.pair_hidden = eqx.nn.Linear(config.node_dim + config.edge_dim, config.hidden, key=k[0])
        self.pair_out = eqx.nn.Linear(config.hidden, out, key=k[1])
        self.none_hidden = eqx.nn.Linear(config.node_dim, config.hidden, key=k[2])
        self.none_out = eqx.nn.Linear(config.hidden, out, key=k[3])
        self.greedy = greedy

    def with_greedy(self, greedy: bool = True) -> CommPolicy:
        """The same policy taking (``True``) or sampling (``False``) the most likely choices."""
        other = copy.copy(self)
        object.__setattr__(other, "greedy", greedy)  # a static field: not reachable by eqx.tree_at
        return other

    def log_probs(self, obs: Observation, links: Array) -> Array:
        """Log-probabilities ``(R, K, N, N + 1)`` of every slot's choices; index ``N`` is "nobody".

        Senders ``i`` cannot hear (``links[i, j]`` false: itself, absent agents, broken links)
        have probability 0.
        """
        c = self.config
        n = obs.node.shape[0]
        pair_in = jnp.concatenate([jnp.broadcast_to(obs.node[:, None, :], (n, n, obs.node.shape[-1])),
                                   obs.edge], axis=-1)
        pair = _rows(self.pair_out, jax.nn.relu(_rows(self.pair_hidden, pair_in)))  # (N, N, R·K)
        none = _rows(self.none_out, jax.nn.relu(_rows(self.none_hidden, obs.node)))  # (N, R·K)
        pair = jnp.where(links[:, :, None], pair, _EXCLUDED)
        logits = jnp.concatenate([pair, none[:, None, :]], axis=1)  # (N, N + 1, R·K)
        logits = jnp.moveaxis(logits.reshape(n, n + 1, c.rounds, c.slots), (2, 3), (0, 1))
        return jax.nn.log_softmax(logits, axis=-1)

    def sample(self, key: Array, obs: Observation, links: Array) -> tuple[Array, Array]:
        """A selection ``(R, N, N)`` (boolean) and its total log-probability.

        Each slot draws one choice (the most likely one when ``greedy``); the selection is
        the union of the chosen senders, so each receiver selects at most ``K`` per round.
        """
        log_p = self.log_probs(obs, links)
        if self.greedy:
            choice = jnp.argmax(log_p, axis=-1)
        else:
            choice = jax.random.categorical(key, log_p, axis=-1)  # (R, K, N)
        chosen = jnp.take_along_axis(log_p, choice[..., None], axis=-1)[..., 0]
        n = links.shape[0]
        picked = jax.nn.one_hot(choice, n + 1, dtype=bool)[..., :n]  # (R, K, N, N)
        return jnp.any(picked, axis=1) & links[None], jnp.sum(chosen)

    def __call__(self, key: Array, state: Array, obs: Observation, params: Params,
                 links: Array) -> AttentionMask:
        return AttentionMask(self.sample(key, obs, links)[0])


# -- the score-function estimator ------------------------------------------------------------
def returns_to_go(costs: Array) -> Array:
    """``G_t = Σ_{t' ≥ t} c_{t'}`` along the last axis."""
    return jnp.flip(jnp.cumsum(jnp.flip(costs, -1), -1), -1)


def leave_one_out_advantages(returns: Array) -> Array:
    """``G − b`` with ``b`` the mean of the *other* rows (axis 0: samples of one configuration)."""
    m = returns.shape[0]
    if m < 2:
        raise ValueError("a leave-one-out baseline needs at least two samples")
    baseline = (jnp.sum(returns, axis=0, keepdims=True) - returns) / (m - 1)
    return returns - baseline


def reinforce_surrogate(log_probs: Array, costs: Array) -> Array:
    """A scalar whose gradient is the score-function estimate of ``∇ E[Σ_t c_t]``.

    ``log_probs`` and ``costs`` are ``(samples, T)``: the log-probability of the actions
    taken at each step and the cost they incurred, for independent samples of one
    configuration. Mean over samples of ``Σ_t log π(a_t) · sg(G_t − b_t)``.
    """
    advantages = jax.lax.stop_gradient(leave_one_out_advantages(returns_to_go(costs)))
    return jnp.mean(jnp.sum(log_probs * advantages, axis=-1))


# -- episodes -------------------------------------------------------------------------------
class RLEpisode(NamedTuple):
    """Per-step record of one episode of the RL baseline."""

    loss: Array  # Σ_t L_t
    step_loss: Array  # (T,) L_t
    log_probs: Array  # (T,) log π(S_t | o_t), summed over receivers, slots and rounds
    selected_in: Array  # (T,) max in-degree of the selection, mean over rounds
    selected_out: Array  # (T,) max out-degree of the selection, mean over rounds
    max_in_degree: Array  # of the attention (as run_episode), averaged over steps
    max_out_degree: Array


def rl_episode(model: CommTransformer, policy: CommPolicy, env: MultiAgentEnv, params: Params,
               key: Array, *, train: bool) -> RLEpisode:
    """One episode with the policy sampling the attention mask at every step.

    The steps, keys and randomness are those of :func:`nsrl.learn.comm_rollout.run_episode`
    with ``policy`` as the mask function (same losses for the same key), and it also
    returns what the policy gradient needs.
    """
    bptt = env.comm_defaults.bptt
    real = params["agent_mask"]
    step_keys, noise, dropout = episode_randomness(model, env, params, key, train=train)

    @functools.partial(jax.checkpoint, prevent_cse=False)
    def step(state: Array, inputs: tuple) -> tuple[Array, tuple]:
        keys, step_noise, step_dropout = inputs
        if bptt == "step":
            state = jax.lax.stop_gradient(state)
        obs = env.observe(keys[0], state, params, noise=step_noise)
        links = env.links(keys[1], params)
        # the policy is trained by the score function only: its input carries no pathwise gradient
        seen = jax.tree_util.tree_map(jax.lax.stop_gradient, obs)
        selection, log_prob = policy.sample(keys[2], seen, links)
        action, attention = model(obs.node, obs.edge, AttentionMask(selection), dropout=step_dropout)
        next_state = env.step(state, action, params)
        loss = env.loss(state, action, next_state, params)
        att_in, att_out = communication_degrees(attention, real)
        sel_in, sel_out = communication_degrees(selection.astype(jnp.float32), real)
        return next_state, (loss, log_prob, sel_in, sel_out, att_in, att_out)

    _, (loss, log_prob, sel_in, sel_out, att_in, att_out) = jax.lax.scan(
        step, env.init(params), (step_keys, noise, dropout))
    return RLEpisode(jnp.sum(loss), loss, log_prob, sel_in, sel_out, jnp.mean(att_in), jnp.mean(att_out))


# -- training -------------------------------------------------------------------------------
@dataclass(frozen=True)
class CommRLConfig:
    """Settings of one RL-baseline training run; ``None`` means the task's default."""

    episodes: int | None = None
    #: task configurations per update; each is simulated ``samples`` times
    configs: int = 2
    #: episodes per configuration (≥ 2, for the leave-one-out baseline)
    samples: int = 2
    learning_rate: float = 1e-3
    policy_learning_rate: float = 1e-3
    #: λ_c: weight of the selection's max in- plus out-degree in the policy's per-step cost
    comm_cost: float = 0.0
    checkpoint_every: int = 50
    degree_bound: int | None = None
    model_dim: int = 16
    ff_dim: int = 16
    dropout: float = 0.1
    policy_hidden: int = 16
    #: a tf-full ``train-comm`` directory whose transformer initialises the action network
    init_from: str | None = None

    @property
    def batch_size(self) -> int:
        """Episodes per update."""
        return self.configs * self.samples

    def validate(self) -> None:
        """Raise :class:`UserInputError` on an impossible setting."""
        for name in ("configs", "checkpoint_every", "model_dim", "ff_dim", "policy_hidden"):
            if getattr(self, name) < 1:
                raise UserInputError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.samples < 2:
            raise UserInputError(f"samples must be at least 2 (leave-one-out baseline), got {self.samples}")
        if self.degree_bound is not None and self.degree_bound < 1:
            raise UserInputError(f"degree bound must be at least 1, got {self.degree_bound}")
        if self.episodes is not None and self.episodes < 1:
            raise UserInputError(f"episodes must be at least 1, got {self.episodes}")
        for name in ("learning_rate", "policy_learning_rate"):
            if not getattr(self, name) > 0:
                raise UserInputError(f"{name} must be positive, got {getattr(self, name)}")
        if not self.comm_cost >= 0:
            raise UserInputError(f"comm_cost must be non-negative, got {self.comm_cost}")
        if not 0.0 <= self.dropout < 1.0:
            raise UserInputError(f"dropout must be in [0, 1), got {self.dropout}")


class CommRLTrainer:
    """Trains the transformer and its communication policy; ``fit`` returns both."""

    def __init__(self, config: CommRLConfig | None = None) -> None:
        self.config = config or CommRLConfig()
        self.config.validate()

    @staticmethod
    def check_checkpoint_dir(checkpoint_dir: str | Path | None, resume: bool) -> None:
        """Raise :class:`UserInputError` unless :meth:`fit` can use ``checkpoint_dir`` as asked."""
        comm_checkpoint.check_checkpoint_dir(checkpoint_dir, resume)

    def degree_bound(self, env: MultiAgentEnv) -> int:
        return env.comm_defaults.degree_bound if self.config.degree_bound is None else self.config.degree_bound

    def transformer_config(self, env: MultiAgentEnv) -> TransformerConfig:
        c = self.config
        return TransformerConfig(env.node_dim, env.edge_dim, env.action_dim, env.comm_defaults.rounds,
                                 c.model_dim, c.ff_dim, c.dropout)

    def policy_config(self, env: MultiAgentEnv) -> PolicyConfig:
        return PolicyConfig(env.node_dim, env.edge_dim, env.comm_defaults.rounds, self.degree_bound(env),
                            self.config.policy_hidden)

    def total_episodes(self, env: MultiAgentEnv) -> int:
        """Episodes to train, rounded up to whole updates."""
        requested = self.config.episodes if self.config.episodes is not None else env.comm_defaults.episodes
        return math.ceil(requested / self.config.batch_size) * self.config.batch_size

    def initial(self, env: MultiAgentEnv, seed: int) -> tuple[CommTransformer, CommPolicy]:
        """The networks a fresh run starts from."""
        k_model, k_policy = jax.random.split(jax.random.PRNGKey(seed))
        if self.config.init_from is None:
            model = CommTransformer(self.transformer_config(env), key=k_model)
        else:
            model, state = comm_checkpoint.load_model(self.config.init_from)
            if state["task"] != env.name or state["model"] != self.transformer_config(env).to_dict():
                raise UserInputError(f"{self.config.init_from}: a {state['task']} transformer "
                                     f"{state['model']}, not one for {env.name} with this run's sizes")
        return model, CommPolicy(self.policy_config(env), key=k_policy)

    def _optimizers(self) -> tuple[optax.GradientTransformation, optax.GradientTransformation]:
        return optax.adam(self.config.learning_rate), optax.adam(self.config.policy_learning_rate)

    def fit(self, env: MultiAgentEnv, seed: int = 0, checkpoint_dir: str | Path | None = None,
            resume: bool = False, callback: Callable[[Progress], None] | None = None
            ) -> tuple[CommTransformer, CommPolicy]:
        """Train and return ``(transformer, policy)``; checkpoints and resume as ``CommTeacher.fit``."""
        check_trainable(env)
        c = self.config
        opt_model, opt_policy = self._optimizers()
        total = self.total_episodes(env)
        record = self._record(env, seed)
        comm_checkpoint.check_checkpoint_dir(checkpoint_dir, resume)
        if resume:
            model, policy, opt_state, saved = load_training(checkpoint_dir, self._optimizers())
            self._check_compatible(saved, record, checkpoint_dir)
            updates_done = int(saved["updates_done"])
            history: list[list[float]] = [list(map(float, h)) for h in saved.get("history", [])]
            elapsed_before = float(saved.get("elapsed_seconds", 0.0))
        else:
            model, policy = self.initial(env, seed)
            opt_state = (opt_model.init(eqx.filter(model, eqx.is_array)),
                         opt_policy.init(eqx.filter(policy, eqx.is_array)))
            updates_done, history, elapsed_before = 0, [], 0.0

        update = _make_update(env, c.configs, c.samples, c.learning_rate, c.policy_learning_rate,
                              float(c.comm_cost))
        update_keys = jax.random.PRNGKey(seed + 1)

        def step(state: tuple, u: int) -> tuple[tuple, tuple[float, ...]]:
            model, policy, opt_state, stats = update(*state, jax.random.fold_in(update_keys, u))
            return (model, policy, opt_state), tuple(float(x) for x in stats)  # loss, in-, out-degree

        def save(state: tuple, updates: int, elapsed: float) -> None:
            if checkpoint_dir is not None:
                save_checkpoint(checkpoint_dir, *state, {
                    **record, "episodes_total": total, "episodes_done": updates * c.batch_size,
                    "updates_done": updates, "complete": updates * c.batch_size >= total,
                    "elapsed_seconds": elapsed, "history": history})

        model, policy, opt_state = run_updates(
            step, (model, policy, opt_state), updates_done=updates_done, total=total, batch_size=c.batch_size,
            horizon=env.horizon, checkpoint_every=c.checkpoint_every, history=history, save=save,
            callback=callback, elapsed_before=elapsed_before)
        return model, policy

    def _record(self, env: MultiAgentEnv, seed: int) -> dict[str, Any]:
        return {"task": env.name, "baseline": BASELINE, "seed": seed, "degree_bound": self.degree_bound(env),
                "teacher": asdict(self.config), "model": self.transformer_config(env).to_dict(),
                "policy": self.policy_config(env).to_dict()}

    def _check_compatible(self, saved: dict[str, Any], record: dict[str, Any], directory: Any) -> None:
        for field in ("task", "baseline", "seed", "degree_bound", "model", "policy"):
            if saved.get(field) != record[field]:
                raise UserInputError(f"cannot resume {directory}: it was trained with {field} = "
                                     f"{saved.get(field)!r}, this run asks for {record[field]!r}")
        teacher = dict(saved.get("teacher", {}))
        for field in ("configs", "samples", "learning_rate", "policy_learning_rate", "comm_cost", "init_from"):
            if teacher.get(field) != record["teacher"][field]:
                raise UserInputError(f"cannot resume {directory}: it was trained with {field} = "
                                     f"{teacher.get(field)!r}, this run asks for {record['teacher'][field]!r}")


@functools.lru_cache(maxsize=16)
def _make_update(env: MultiAgentEnv, configs: int, samples: int, learning_rate: float,
                 policy_learning_rate: float, comm_cost: float) -> Callable[..., Any]:
    """One update: ``configs`` configurations × ``samples`` episodes, one Adam step per network.

    Each configuration is simulated with its real agents only (one compiled gradient per
    agent count, as the teacher's compacted updates), its ``samples`` episodes side by side
    with ``vmap``; the gradients of the configurations are averaged.
    """
    opt_model, opt_policy = optax.adam(learning_rate), optax.adam(policy_learning_rate)

    def config_keys(key: Array, index: Array) -> tuple[Array, Array]:
        k_params, k_samples = jax.random.split(jax.random.split(key, configs)[index])
        return k_params, k_samples

    @jax.jit
    def counts(key: Array) -> Array:
        def count(i: Array) -> Array:
            return jnp.sum(env.sample_params(config_keys(key, i)[0])["agent_mask"])
        return jax.vmap(count)(jnp.arange(configs))

    @functools.cache
    def config_grad(count: int) -> Callable[..., Any]:
        def objective(nets: tuple[CommTransformer, CommPolicy], key: Array, index: Array
                      ) -> tuple[Array, Array]:
            model, policy = nets
            k_params, k_samples = config_keys(key, index)
            params = env.compact_params(env.sample_params(k_params), count)
            runs = jax.vmap(lambda k: rl_episode(model, policy, env, params, k, train=True))(
                jax.random.split(k_samples, samples))
            # per-step cost of the communication decisions (loss + λ_c · selection degrees)
            costs = runs.step_loss + comm_cost * (runs.selected_in + runs.selected_out)
            # pathwise gradient for the transformer; score-function surrogate for the policy
            value = jnp.mean(runs.loss) + reinforce_surrogate(runs.log_probs, costs) / env.horizon
            stats = jnp.stack([jnp.mean(runs.loss), jnp.mean(runs.selected_in), jnp.mean(runs.selected_out)])
            return value, stats

        @functools.partial(jax.jit, compiler_options=GRAD_COMPILER_OPTIONS)
        def grad(nets: tuple[CommTransformer, CommPolicy], key: Array, index: Array) -> tuple[Any, Array]:
            (_, stats), grads = jax.value_and_grad(objective, has_aux=True)(nets, key, index)
            return grads, stats
        return grad

    @eqx.filter_jit
    def apply(model: CommTransformer, policy: CommPolicy, opt_state: tuple, grads: tuple[Any, ...],
              stats: tuple[Array, ...]) -> tuple[CommTransformer, CommPolicy, tuple, Array]:
        g_model, g_policy = jax.tree_util.tree_map(lambda *g: sum(g) / len(g), *grads)
        u_model, s_model = opt_model.update(g_model, opt_state[0], eqx.filter(model, eqx.is_array))
        u_policy, s_policy = opt_policy.update(g_policy, opt_state[1], eqx.filter(policy, eqx.is_array))
        return (eqx.apply_updates(model, u_model), eqx.apply_updates(policy, u_policy),
                (s_model, s_policy), jnp.mean(jnp.stack(stats), axis=0))

    def update(model: CommTransformer, policy: CommPolicy, opt_state: tuple, key: Array
               ) -> tuple[CommTransformer, CommPolicy, tuple, Array]:
        results = [config_grad(int(n))((model, policy), key, jnp.asarray(i))
                   for i, n in enumerate(jax.device_get(counts(key)))]
        return apply(model, policy, opt_state, tuple(r[0] for r in results), tuple(r[1] for r in results))

    return update


# -- checkpoints ----------------------------------------------------------------------------

def save_checkpoint(directory: str | Path, model: CommTransformer, policy: CommPolicy, opt_state: tuple,
                    state: dict[str, Any]) -> None:
    """The policy file, then the transformer checkpoint (its JSON state last)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / (POLICY_FILE + ".tmp")
    with open(tmp, "wb") as f:
        eqx.tree_serialise_leaves(f, policy.with_greedy(False))
    os.replace(tmp, directory / POLICY_FILE)
    comm_checkpoint.save_checkpoint(directory, model, opt_state, state)


def _deserialise(path: Path, like: Any) -> Any:
    if not path.is_file():
        raise comm_checkpoint.CheckpointError(f"{path}: missing (incomplete checkpoint)")
    try:
        return eqx.tree_deserialise_leaves(path, like)
    except Exception as exc:  # shape mismatch: the file does not fit the recorded configuration
        raise comm_checkpoint.CheckpointError(f"{path}: does not match the recorded configuration ({exc})") from None


def load_rl(directory: str | Path) -> tuple[CommTransformer, CommPolicy, dict[str, Any]]:
    """Transformer, communication policy and JSON state of an ``rl-comm`` directory."""
    model, state = comm_checkpoint.load_model(directory)
    if state.get("baseline") != BASELINE or "policy" not in state:
        raise comm_checkpoint.CheckpointError(f"{directory}: not an {BASELINE} checkpoint")
    try:
        config = PolicyConfig(**state["policy"])
    except TypeError as exc:
        raise comm_checkpoint.CheckpointError(f"bad field 'policy' in {directory}: {exc}") from None
    policy = _deserialise(Path(directory) / POLICY_FILE, CommPolicy(config, key=jax.random.PRNGKey(0)))
    return model, policy, state


def load_training(directory: str | Path, optimizers: tuple[optax.GradientTransformation, ...]
                  ) -> tuple[CommTransformer, CommPolicy, tuple, dict[str, Any]]:
    """Everything needed to resume training."""
    model, policy, state = load_rl(directory)
    like = (optimizers[0].init(eqx.filter(model, eqx.is_array)),
            optimizers[1].init(eqx.filter(policy, eqx.is_array)))
    return model, policy, _deserialise(Path(directory) / comm_checkpoint.OPTIMIZER_FILE, like), state


# -- nsrl bench comm ------------------------------------------------------------------------
def rl_comm_method(ctx: CommContext, episodes: int) -> CommRow:
    """The ``rl-comm`` row of ``nsrl bench comm``: train (or reuse) and evaluate by sampling."""
    from nsrl.bench.comm_methods import TrainedModel, _fingerprint, _row

    directory = ctx.model_dir(BASELINE, episodes)
    trainer = CommRLTrainer(CommRLConfig(episodes=episodes, checkpoint_every=max(50, episodes // 20)))
    target = trainer.total_episodes(ctx.env)
    resume = comm_checkpoint.has_checkpoint(directory)
    done = int(comm_checkpoint.read_state(directory)["episodes_done"]) if resume else 0
    if done > target:
        raise UserInputError(f"{directory} holds {done} trained episodes, more than the {target} of its name")
    cpu = None
    if done < target:
        ctx.log(f"{ctx.env.name} {BASELINE}: {'resuming' if resume else 'training'} {directory} "
                f"({done} of {target} episodes)")
        cpu = time.process_time()
        trainer.fit(ctx.env, seed=ctx.train_seed, checkpoint_dir=directory, resume=resume)
        cpu = time.process_time() - cpu
    model, policy, state = load_rl(directory)
    trained = TrainedModel(model, state, directory, cpu is None, float(state.get("elapsed_seconds", 0.0)), cpu)
    bound = int(state["degree_bound"])
    evaluation, cached = ctx.evaluate(BASELINE, episodes, model, BASELINE, bound, mask_fn=policy,
                                      key_extra={"policy": _fingerprint(policy), "selection": "sampled"})
    return _row(ctx, BASELINE, episodes, trained, evaluation, cached, policy, selection="sampled")

"""Training the communication transformer by backpropagation through the simulator.

This is the teacher of thesis §5.2 / §7.5 (reference §4): a transformer policy shared by
all agents, trained model-based by minimising the summed per-step loss of whole episodes,
``L = Σ_{t=1}^{T} L_t`` (γ = 1), with the gradient taken through the differentiable
simulator — through the whole 200-step episode for the formation tasks, cut at every step's
state for unlabeled goals. Adam with learning rate 1e-3, no schedule or clipping, a fresh
task configuration every episode, 10k episodes by default.

The original updated after every single episode. Here one Adam step is taken on the mean
loss of ``batch_size`` episodes (default 4, a quarter of the updates). With
``compact_agents`` (the default) every episode is simulated with only its real agents —
one compiled gradient function per agent count (10, 20, 30 or 40 in random-cross), and
the cost of a step grows with the square of the count — and the episodes' gradients are
averaged before the step; they are computed on ``parallel_episodes`` threads at once (one
per usable CPU core by default: XLA releases the GIL while it runs, and a single gradient
keeps only about one core busy), largest episode first, and averaged in episode order, so
the result does not depend on the number of threads; without it, the ``batch_size`` episodes are simulated side by
side with ``vmap`` in the task's ``max_agents`` slots. Both train on the same episodes
(same starts, goals and groups); only the draws of the observation noise and dropout
differ; on random-cross the compacted updates ran 2.35× as many episodes per second
(BENCHMARKS.md). Episodes are simulated by :func:`~nsrl.learn.comm_rollout.run_episode`,
which draws the randomness of all steps before its loop and rematerialises every step in
the backward pass (faster again, same gradients). The same machinery trains the ``dist`` and ``no-comm`` baselines from scratch,
with their masks in place during training.

Randomness: update ``u`` uses ``fold_in(key(seed + 1), u)`` (the model is initialised
from ``key(seed)``), so a run resumed from a checkpoint continues exactly as an
uninterrupted one — same seed, same machine, same parameters.
"""

from __future__ import annotations

import functools
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optax

from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.errors import UserInputError
from nsrl.learn import comm_checkpoint
from nsrl.learn.comm_baselines import TRAINED_BASELINES, BaselineMask
from nsrl.learn.comm_rollout import run_episode
from nsrl.models.transformer import CommTransformer, TransformerConfig

Array = jax.Array
#: XLA options of the per-agent-count gradient functions: optimisation level 1 compiles them
#: about a quarter faster than the default level 3 and they run as fast (BENCHMARKS.md); set
#: per function, not process-wide
GRAD_COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}


@dataclass(frozen=True)
class CommTeacherConfig:
    """Settings of one training run; ``None`` means the task's default (reference §12)."""

    baseline: str = "tf-full"
    episodes: int | None = None
    batch_size: int = 4
    learning_rate: float = 1e-3
    #: write a checkpoint whenever this many more episodes are done (and at the end)
    checkpoint_every: int = 50
    degree_bound: int | None = None
    model_dim: int = 16
    ff_dim: int = 16
    dropout: float = 0.1
    #: simulate each episode with its real agents only (see the module docstring)
    compact_agents: bool = True
    #: threads computing a compacted update's episode gradients at once; None = usable cores
    parallel_episodes: int | None = None

    def validate(self) -> None:
        """Raise :class:`UserInputError` on an impossible setting."""
        if self.baseline not in TRAINED_BASELINES:
            hint = (" (hard-attn is the tf-full teacher with top-d0 attention at test time: "
                    "train tf-full, then run `nsrl eval-comm DIR --baseline hard-attn`)"
                    if self.baseline == "hard-attn" else "")
            raise UserInputError(f"cannot train baseline {self.baseline!r}; trainable: "
                                 f"{', '.join(TRAINED_BASELINES)}{hint}")
        for name in ("batch_size", "checkpoint_every", "model_dim", "ff_dim"):
            if getattr(self, name) < 1:
                raise UserInputError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.parallel_episodes is not None and self.parallel_episodes < 1:
            raise UserInputError(f"parallel_episodes must be at least 1, got {self.parallel_episodes}")
        if self.degree_bound is not None and self.degree_bound < 1:
            raise UserInputError(f"degree bound must be at least 1, got {self.degree_bound}")
        if self.episodes is not None and self.episodes < 1:
            raise UserInputError(f"episodes must be at least 1, got {self.episodes}")
        if not self.learning_rate > 0:
            raise UserInputError(f"learning_rate must be positive, got {self.learning_rate}")
        if not 0.0 <= self.dropout < 1.0:
            raise UserInputError(f"dropout must be in [0, 1), got {self.dropout}")


class Progress(NamedTuple):
    """What the callback sees after every update."""

    episodes_done: int
    episodes_total: int
    #: mean per-step loss (Σ_t L_t / T) of this update's episodes
    loss_per_step: float
    elapsed_seconds: float


class CommTeacher:
    """Trains a :class:`CommTransformer` on a multi-agent task; ``fit`` returns it."""

    def __init__(self, config: CommTeacherConfig | None = None) -> None:
        self.config = config or CommTeacherConfig()
        self.config.validate()

    def transformer_config(self, env: MultiAgentEnv) -> TransformerConfig:
        """The transformer this teacher trains for ``env``."""
        c = self.config
        return TransformerConfig(env.node_dim, env.edge_dim, env.action_dim, env.comm_defaults.rounds,
                                 c.model_dim, c.ff_dim, c.dropout)

    def mask(self, env: MultiAgentEnv) -> BaselineMask:
        """The attention mask used during training."""
        bound = self.config.degree_bound
        return BaselineMask(self.config.baseline, env.comm_defaults.degree_bound if bound is None else bound)

    def total_episodes(self, env: MultiAgentEnv) -> int:
        """Episodes to train, rounded up to whole batches."""
        c = self.config
        if c.episodes is not None:
            requested = c.episodes
        elif c.baseline == "dist":
            requested = env.comm_defaults.dist_episodes
        else:
            requested = env.comm_defaults.episodes
        return math.ceil(requested / c.batch_size) * c.batch_size

    def parallel_episodes(self) -> int:
        """Threads for a compacted update's gradients: the setting, or the usable CPU cores."""
        if self.config.parallel_episodes is not None:
            return min(self.config.parallel_episodes, self.config.batch_size)
        return max(1, min(len(os.sched_getaffinity(0)), self.config.batch_size))

    def fit(self, env: MultiAgentEnv, seed: int = 0, checkpoint_dir: str | Path | None = None,
            resume: bool = False, callback: Callable[[Progress], None] | None = None) -> CommTransformer:
        """Train and return the transformer.

        With ``checkpoint_dir``, a checkpoint is written every ``checkpoint_every`` episodes and at
        the end; ``resume=True`` continues from the checkpoint there (same task, baseline,
        seed and settings; the episode target may grow). Without ``resume`` the directory
        must not already hold a checkpoint.
        """
        check_trainable(env)
        c = self.config
        optimizer = optax.adam(c.learning_rate)
        total = self.total_episodes(env)
        record = self._record(env, seed)
        self.check_checkpoint_dir(checkpoint_dir, resume)
        if resume:
            model, opt_state, saved = comm_checkpoint.load_training(checkpoint_dir, optimizer)
            self._check_compatible(saved, record, checkpoint_dir)
            updates_done = int(saved["updates_done"])
            history: list[list[float]] = [list(map(float, h)) for h in saved.get("history", [])]
            elapsed_before = float(saved.get("elapsed_seconds", 0.0))
        else:
            model = CommTransformer(self.transformer_config(env), key=jax.random.PRNGKey(seed))
            opt_state = optimizer.init(eqx.filter(model, eqx.is_array))
            updates_done, history, elapsed_before = 0, [], 0.0

        update = (_make_compact_update(env, self.mask(env), c.learning_rate, c.batch_size,
                                       self.parallel_episodes())
                  if c.compact_agents and env.per_agent_params else
                  _make_update(env, self.mask(env), c.learning_rate, c.batch_size))
        update_keys = jax.random.PRNGKey(seed + 1)

        def step(state: tuple, u: int) -> tuple[tuple, tuple[float, ...]]:
            model, opt_state, loss = update(*state, jax.random.fold_in(update_keys, u))
            return (model, opt_state), (float(loss),)

        def save(state: tuple, updates: int, elapsed: float) -> None:
            if checkpoint_dir is not None:
                comm_checkpoint.save_checkpoint(checkpoint_dir, *state, {
                    **record, "episodes_total": total, "episodes_done": updates * c.batch_size,
                    "updates_done": updates, "complete": updates * c.batch_size >= total,
                    "elapsed_seconds": elapsed, "history": history})

        model, opt_state = run_updates(step, (model, opt_state), updates_done=updates_done, total=total,
                                       batch_size=c.batch_size, horizon=env.horizon,
                                       checkpoint_every=c.checkpoint_every, history=history, save=save,
                                       callback=callback, elapsed_before=elapsed_before)
        return model

    @staticmethod
    def check_checkpoint_dir(checkpoint_dir: str | Path | None, resume: bool) -> None:
        """Raise :class:`UserInputError` unless ``fit`` can use ``checkpoint_dir`` as asked."""
        comm_checkpoint.check_checkpoint_dir(checkpoint_dir, resume)

    def _record(self, env: MultiAgentEnv, seed: int) -> dict[str, Any]:
        return {
            "task": env.name,
            "baseline": self.config.baseline,
            "seed": seed,
            "degree_bound": self.mask(env).degree_bound,
            "teacher": asdict(self.config),
            "model": self.transformer_config(env).to_dict(),
        }

    def _check_compatible(self, saved: dict[str, Any], record: dict[str, Any], directory: Any) -> None:
        for field in ("task", "baseline", "seed", "degree_bound", "model"):
            if saved.get(field) != record[field]:
                raise UserInputError(f"cannot resume {directory}: it was trained with {field} = "
                                     f"{saved.get(field)!r}, this run asks for {record[field]!r}")
        teacher = dict(saved.get("teacher", {}))
        for field in ("batch_size", "learning_rate"):
            if teacher.get(field) != record["teacher"][field]:
                raise UserInputError(f"cannot resume {directory}: it was trained with {field} = "
                                     f"{teacher.get(field)!r}, this run asks for {record['teacher'][field]!r}")


def check_trainable(env: MultiAgentEnv) -> None:
    """Raise :class:`UserInputError` if nothing can be learned on ``env`` (every link broken)."""
    if env.link_failure >= 1.0:
        raise UserInputError(f"cannot train on {env.name}: every communication link fails (link_failure = 1)")


def run_updates(step: Callable[[Any, int], tuple[Any, tuple[float, ...]]], state: Any, *, updates_done: int,
                total: int, batch_size: int, horizon: int, checkpoint_every: int, history: list[list[float]],
                save: Callable[[Any, int, float], None], callback: Callable[[Progress], None] | None,
                elapsed_before: float) -> Any:
    """The update loop shared by the communication trainers, with its checkpoints.

    ``step(state, u)`` runs update ``u`` and returns the new state and its statistics, the
    episodes' summed loss first; each update appends ``[episodes done, loss per step, *rest]``
    to ``history``. ``save(state, updates, elapsed_seconds)`` is called every
    ``checkpoint_every`` episodes, at the end, and on an interruption (Ctrl-C) after the last
    finished update, so that ``--resume`` continues from there.
    """
    total_updates = total // batch_size
    every = math.ceil(checkpoint_every / batch_size)
    start = time.perf_counter()
    last_saved = done = updates_done

    def elapsed() -> float:
        return elapsed_before + time.perf_counter() - start

    try:
        for u in range(updates_done, total_updates):
            state, stats = step(state, u)
            done = u + 1
            loss_per_step = stats[0] / horizon
            history.append([done * batch_size, loss_per_step, *stats[1:]])
            if callback is not None:
                callback(Progress(done * batch_size, total, loss_per_step, elapsed()))
            if done - last_saved >= every:
                save(state, done, elapsed())
                last_saved = done
    except KeyboardInterrupt:
        if done > last_saved:  # keep every finished update
            save(state, done, elapsed())
        raise
    if last_saved < total_updates:
        save(state, total_updates, elapsed())
    return state


@functools.lru_cache(maxsize=16)
def _make_update(env: MultiAgentEnv, mask: BaselineMask, learning_rate: float,
                 batch_size: int) -> Callable[[CommTransformer, optax.OptState, Array],
                                              tuple[CommTransformer, optax.OptState, Array]]:
    """One jitted Adam step on the mean summed loss of ``batch_size`` fresh episodes.

    Cached, so that repeated ``fit`` calls with the same settings (resuming, tests) reuse
    one compiled function.
    """
    optimizer = optax.adam(learning_rate)

    def episode_loss(model: CommTransformer, key: Array) -> Array:
        k_params, k_episode = jax.random.split(key)
        params = env.sample_params(k_params)  # a fresh task configuration every episode
        return run_episode(model, env, mask, params, k_episode, train=True).loss

    def batch_loss(model: CommTransformer, key: Array) -> Array:
        return jnp.mean(jax.vmap(lambda k: episode_loss(model, k))(jax.random.split(key, batch_size)))

    @eqx.filter_jit
    def update(model: CommTransformer, opt_state: optax.OptState,
               key: Array) -> tuple[CommTransformer, optax.OptState, Array]:
        loss, grads = eqx.filter_value_and_grad(batch_loss)(model, key)
        updates, opt_state = optimizer.update(grads, opt_state, eqx.filter(model, eqx.is_array))
        return eqx.apply_updates(model, updates), opt_state, loss

    return update


@functools.lru_cache(maxsize=16)
def _make_compact_update(env: MultiAgentEnv, mask: BaselineMask, learning_rate: float,
                         batch_size: int, threads: int = 1) -> Callable[[CommTransformer, optax.OptState, Array],
                                                      tuple[CommTransformer, optax.OptState, Array]]:
    """The Adam step of :func:`_make_update` with every episode run on its real agents only.

    The episodes are those of :func:`_make_update` (same keys, same parameters); each one's
    gradient comes from a function compiled for its agent count, and the step uses their
    mean. With ``threads`` > 1 the gradients run on that many threads at once, the largest
    episodes (cost ∝ agents²) dispatched first; the mean is taken in episode order, so the
    step is the same whatever ``threads`` is. Cached like :func:`_make_update`.
    """
    optimizer = optax.adam(learning_rate)
    pool = ThreadPoolExecutor(threads, thread_name_prefix="nsrl-grad") if threads > 1 else None

    @jax.jit
    def counts(key: Array) -> Array:
        def count(k: Array) -> Array:
            return jnp.sum(env.sample_params(jax.random.split(k)[0])["agent_mask"])
        return jax.vmap(count)(jax.random.split(key, batch_size))

    @functools.cache
    def episode_grad(count: int) -> Callable[[CommTransformer, Array, Array], tuple[Array, Any]]:
        def episode_loss(model: CommTransformer, key: Array) -> Array:
            k_params, k_episode = jax.random.split(key)
            params = env.compact_params(env.sample_params(k_params), count)
            return run_episode(model, env, mask, params, k_episode, train=True).loss

        # every leaf of the model is an array, so plain jax.jit applies and takes compiler options
        @functools.partial(jax.jit, compiler_options=GRAD_COMPILER_OPTIONS)
        def grad(model: CommTransformer, key: Array, index: Array) -> tuple[Array, Any]:
            return eqx.filter_value_and_grad(episode_loss)(model, jax.random.split(key, batch_size)[index])
        return grad

    @eqx.filter_jit
    def apply(model: CommTransformer, opt_state: optax.OptState, losses: tuple[Array, ...],
              grads: tuple[Any, ...]) -> tuple[CommTransformer, optax.OptState, Array]:
        mean = jax.tree_util.tree_map(lambda *g: sum(g) / len(g), *grads)
        updates, opt_state = optimizer.update(mean, opt_state, eqx.filter(model, eqx.is_array))
        return eqx.apply_updates(model, updates), opt_state, jnp.mean(jnp.stack(losses))

    def update(model: CommTransformer, opt_state: optax.OptState,
               key: Array) -> tuple[CommTransformer, optax.OptState, Array]:
        sizes = [int(n) for n in jax.device_get(counts(key))]

        def one(i: int) -> tuple[Array, Any]:
            return jax.block_until_ready(episode_grad(sizes[i])(model, key, jnp.asarray(i)))

        if pool is None:
            results = [one(i) for i in range(batch_size)]
        else:
            order = sorted(range(batch_size), key=lambda i: -sizes[i])
            by_index = dict(zip(order, pool.map(one, order)))
            results = [by_index[i] for i in range(batch_size)]
        return apply(model, opt_state, tuple(r[0] for r in results), tuple(r[1] for r in results))

    return update

"""Retraining the transformer with a communication policy in place (thesis §5.2, reference §7).

The teacher's parameters were fitted with full soft attention; once a program (or the
decision-tree baseline) decides whom each agent listens to, every parameter is trained
again exactly as the teacher was — the summed loss of whole episodes, backpropagated
through the simulator, Adam at 1e-3, a fresh task configuration every episode — but with
the restricted attention of eq. 3.5 in the forward pass (1000 episodes by default). The
attention logits still get gradients: the soft weights inside the program's set are used.

The mask function is an argument of the jitted update, so a program of a given shape
compiles once. Update ``u`` draws its episodes from ``fold_in(key(seed + 1), u)``, so a run
resumed from a checkpoint (``start``) ends with the parameters of an uninterrupted one.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import optax

from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.errors import UserInputError
from nsrl.learn.comm_baselines import MaskFn
from nsrl.learn.comm_rollout import run_episode
from nsrl.learn.comm_teacher import Progress, run_updates
from nsrl.models.transformer import CommTransformer

Array = jax.Array
RETRAIN_EPISODES = 1000
RETRAIN_LEARNING_RATE = 1e-3
RETRAIN_BATCH_SIZE = 4  #: episodes per update, as the teacher's


def retrain_optimizer(learning_rate: float = RETRAIN_LEARNING_RATE) -> optax.GradientTransformation:
    """The retraining optimizer (Adam, as the teacher's), also needed to read its checkpoints."""
    return optax.adam(learning_rate)


class RetrainStart(NamedTuple):
    """Where an interrupted retraining stopped: its model, Adam state and finished updates."""

    model: CommTransformer
    opt_state: optax.OptState
    updates_done: int
    elapsed_seconds: float = 0.0


#: ``save(model, opt_state, updates_done, elapsed_seconds)``, called by :func:`retrain`
SaveFn = Callable[[CommTransformer, optax.OptState, int, float], None]


def retrain(env: MultiAgentEnv, model: CommTransformer, mask: MaskFn, episodes: int = RETRAIN_EPISODES,
            batch_size: int = RETRAIN_BATCH_SIZE, learning_rate: float = RETRAIN_LEARNING_RATE, seed: int = 0,
            callback: Callable[[Progress], None] | None = None, start: RetrainStart | None = None,
            save: SaveFn | None = None, checkpoint_every: int = 100) -> tuple[CommTransformer, optax.OptState]:
    """Fine-tune all parameters of ``model`` with ``mask`` restricting its attention.

    ``save`` is called every ``checkpoint_every`` episodes, at the end and on Ctrl-C;
    ``start`` continues such a checkpoint (``model`` is then only the fallback when
    ``start`` is None). Returns the model and the final Adam state.
    """
    if episodes < 1 or batch_size < 1:
        raise UserInputError(f"episodes and batch size must be at least 1, got {episodes} and {batch_size}")
    optimizer = retrain_optimizer(learning_rate)
    updates = math.ceil(episodes / batch_size)
    if start is None:
        start = RetrainStart(model, optimizer.init(eqx.filter(model, eqx.is_array)), 0)
    if not 0 <= start.updates_done <= updates:
        raise UserInputError(f"cannot resume a retraining at update {start.updates_done} of {updates}")
    keys = jax.random.PRNGKey(seed + 1)
    update = _make_update(env, learning_rate, batch_size)

    def step(state: tuple, u: int) -> tuple[tuple, tuple[float, ...]]:
        m, opt, loss = update(*state, mask, jax.random.fold_in(keys, u))
        return (m, opt), (float(loss),)

    def save_state(state: tuple, done: int, elapsed: float) -> None:
        if save is not None:
            save(*state, done, elapsed)

    return run_updates(step, (start.model, start.opt_state), updates_done=start.updates_done,
                       total=updates * batch_size, batch_size=batch_size, horizon=env.horizon,
                       checkpoint_every=checkpoint_every, history=[], save=save_state, callback=callback,
                       elapsed_before=start.elapsed_seconds)


@functools.lru_cache(maxsize=16)
def _make_update(env: MultiAgentEnv, learning_rate: float, batch_size: int) -> Callable[..., tuple]:
    """One jitted Adam step of the retraining; the mask is an argument, so one compilation per
    program shape, shared by repeated and resumed retrainings."""
    optimizer = retrain_optimizer(learning_rate)

    def batch_loss(m: CommTransformer, msk: MaskFn, key: Array) -> Array:
        def one(k: Array) -> Array:
            k_params, k_episode = jax.random.split(k)
            params = env.sample_params(k_params)  # a fresh task configuration every episode
            return run_episode(m, env, msk, params, k_episode, train=True).loss

        return jnp.mean(jax.vmap(one)(jax.random.split(key, batch_size)))

    @eqx.filter_jit
    def update(m: CommTransformer, state: optax.OptState, msk: MaskFn,
               key: Array) -> tuple[CommTransformer, optax.OptState, Array]:
        loss, grads = eqx.filter_value_and_grad(batch_loss)(m, msk, key)
        step, state = optimizer.update(grads, state, eqx.filter(m, eqx.is_array))
        return eqx.apply_updates(m, step), state, loss

    return update

"""Retraining the transformer with a communication policy in place (thesis §5.2, reference §7).

The teacher's parameters were fitted with full soft attention; once a program (or the
decision-tree baseline) decides whom each agent listens to, every parameter is trained
again exactly as the teacher was — the summed loss of whole episodes, backpropagated
through the simulator, Adam at 1e-3, a fresh task configuration every episode — but with
the restricted attention of eq. 3.5 in the forward pass (1000 episodes by default). The
attention logits still get gradients: the soft weights inside the program's set are used.

The mask function is an argument of the jitted update, so a program of a given shape
compiles once. Update ``u`` draws its episodes from ``fold_in(key(seed + 1), u)``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import optax

from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.errors import UserInputError
from nsrl.learn.comm_baselines import MaskFn
from nsrl.learn.comm_rollout import run_episode
from nsrl.learn.comm_teacher import Progress
from nsrl.models.transformer import CommTransformer

Array = jax.Array
RETRAIN_EPISODES = 1000


def retrain(env: MultiAgentEnv, model: CommTransformer, mask: MaskFn, episodes: int = RETRAIN_EPISODES,
            batch_size: int = 4, learning_rate: float = 1e-3, seed: int = 0,
            callback: Callable[[Progress], None] | None = None) -> tuple[CommTransformer, optax.OptState]:
    """Fine-tune all parameters of ``model`` with ``mask`` restricting its attention.

    Returns the model and the final Adam state.
    """
    if episodes < 1 or batch_size < 1:
        raise UserInputError(f"episodes and batch size must be at least 1, got {episodes} and {batch_size}")
    optimizer = optax.adam(learning_rate)
    opt_state = optimizer.init(eqx.filter(model, eqx.is_array))
    updates = math.ceil(episodes / batch_size)
    keys = jax.random.PRNGKey(seed + 1)

    def batch_loss(m: CommTransformer, msk: MaskFn, key: Array) -> Array:
        def one(k: Array) -> Array:
            k_params, k_episode = jax.random.split(k)
            params = env.sample_params(k_params)
            return run_episode(m, env, msk, params, k_episode, train=True).loss

        return jnp.mean(jax.vmap(one)(jax.random.split(key, batch_size)))

    @eqx.filter_jit
    def update(m: CommTransformer, state: optax.OptState, msk: MaskFn,
               key: Array) -> tuple[CommTransformer, optax.OptState, Array]:
        loss, grads = eqx.filter_value_and_grad(batch_loss)(m, msk, key)
        step, state = optimizer.update(grads, state, eqx.filter(m, eqx.is_array))
        return eqx.apply_updates(m, step), state, loss

    start = time.perf_counter()
    for u in range(updates):
        model, opt_state, loss = update(model, opt_state, mask, jax.random.fold_in(keys, u))
        if callback is not None:
            callback(Progress((u + 1) * batch_size, updates * batch_size, float(loss) / env.horizon,
                              time.perf_counter() - start))
    return model, opt_state

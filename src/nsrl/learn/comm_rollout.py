"""Closed-loop episodes of a communication transformer in a multi-agent environment.

One step (thesis §7.2): every agent observes (``env.observe``), the mask function picks
whom it listens to, the transformer computes messages and actions, the environment moves
and the per-step loss ``L_t`` is charged at the new state. Everything is one
``lax.scan`` over the horizon, so episodes ``vmap`` over keys and ``grad`` flows through
the simulator (backpropagation through time, reference §4). The observation noise and the
dropout masks of all steps are drawn before the scan, and each step is rematerialised in
the backward pass (see :func:`run_episode`).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from nsrl.envs.base import Params
from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.learn.comm_baselines import MaskFn
from nsrl.models.masks import communication_degrees
from nsrl.models.transformer import CommTransformer

Array = jax.Array


class EpisodeStats(NamedTuple):
    """Totals and averages of one episode."""

    loss: Array  # Σ_t L_t, the training objective (γ = 1)
    components: dict[str, Array]  # Σ_t of each named part of L_t
    max_in_degree: Array  # per-step maximum in-degree, averaged over steps and rounds
    max_out_degree: Array  # the same for out-degree


def episode_randomness(model: CommTransformer, env: MultiAgentEnv, params: Params, key: Array, *,
                       train: bool) -> tuple[Array, Array | None, Array | None]:
    """The per-step keys of an episode and its observation noise and dropout masks.

    Step t uses the keys ``split(split(key, T)[t], 4)`` for observation noise, links, the
    mask and dropout. The noise and the dropout masks of all steps are drawn here at once
    (vmap over the steps): the same numbers as drawing them step by step, but outside the
    loop, so that a rematerialised step does not draw them again. ``None`` where the task
    has no observation noise or the model runs without dropout (``train=False``).
    """
    count = params["agent_mask"].shape[0]
    step_keys = jax.vmap(lambda k: jax.random.split(k, 4))(jax.random.split(key, env.horizon))
    noise = (jax.vmap(lambda k: env.observation_noise(k, count))(step_keys[:, 0])
             if env.noise_std > 0 else None)
    dropout = jax.vmap(lambda k: model.dropout_masks(k, count))(step_keys[:, 3]) if train else None
    return step_keys, noise, dropout


def run_episode(model: CommTransformer, env: MultiAgentEnv, mask_fn: MaskFn, params: Params,
                key: Array, *, train: bool, bptt: str | None = None) -> EpisodeStats:
    """Run one episode of ``env.horizon`` steps from ``env.init(params)``.

    ``train`` turns on dropout. ``bptt`` (default: the task's) is ``"episode"`` to
    differentiate through the whole trajectory or ``"step"`` to stop the gradient at the
    state of every step, so each step's loss only reaches that step's action.
    """
    bptt = bptt or env.comm_defaults.bptt
    if bptt not in ("episode", "step"):
        raise ValueError(f"bptt must be 'episode' or 'step', got {bptt!r}")

    step_keys, noise, dropout = episode_randomness(model, env, params, key, train=train)

    # Rematerialised: the backward pass recomputes each step from its state instead of
    # storing its (N, N, d) intermediate arrays for all T steps; moving those through memory
    # cost more than recomputing them (1.3-1.5x faster gradients on random-cross). With the
    # randomness drawn outside, the recomputation is cheap and gives the same values.
    @functools.partial(jax.checkpoint, prevent_cse=False)
    def step(state: Array, inputs: tuple) -> tuple[Array, tuple]:
        keys, step_noise, step_dropout = inputs
        if bptt == "step":
            state = jax.lax.stop_gradient(state)
        k_obs, k_links, k_mask = keys[0], keys[1], keys[2]
        obs = env.observe(k_obs, state, params, noise=step_noise)
        links = env.links(k_links, params)
        mask = mask_fn(k_mask, state, obs, params, links)
        action, attention = model(obs.node, obs.edge, mask, dropout=step_dropout)
        next_state = env.step(state, action, params)
        components = env.loss_components(state, action, next_state, params)
        in_degree, out_degree = communication_degrees(attention, params["agent_mask"])
        return next_state, (components, in_degree, out_degree)

    _, (components, in_degree, out_degree) = jax.lax.scan(
        step, env.init(params), (step_keys, noise, dropout))
    totals = {name: jnp.sum(values) for name, values in components.items()}
    return EpisodeStats(sum(totals.values()), totals, jnp.mean(in_degree), jnp.mean(out_degree))

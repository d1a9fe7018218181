"""Stable-Baselines3 policies as pure JAX functions, for fast batched evaluation.

Scoring a PPO policy over 1000 episodes at the RL test horizons (pendulum 50 000 steps,
cartpole 15 000, acrobot and mountain car 10 000) with ``model.predict`` costs one torch call
and one host round trip per step. :func:`export_policy` copies the weights of the
deterministic actor out of a trained model instead, so that the whole rollout —
environment step and policy — runs inside one ``jax.lax.while_loop`` over all episodes
(:func:`nsrl.baselines.rl_envs.evaluate_jax_policy`).

Supported: ``PPO`` with an ``MlpPolicy`` (the actor is ``action_net ∘ policy_net``) and
sb3-contrib ``RecurrentPPO`` with an ``MlpLstmPolicy`` (``action_net ∘ policy_net ∘
lstm_actor``, a one-layer LSTM in PyTorch's gate order i, f, g, o). Deterministic actions
are the Gaussian means, clipped to the action box as ``predict`` does for an unsquashed
policy. Observations are used as they are: the baselines use no observation normalisation.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.errors import UserInputError

_ACTIVATIONS = {"Tanh": jnp.tanh, "ReLU": jax.nn.relu, "Identity": lambda x: x}


class ExportError(UserInputError):
    """A model whose architecture the JAX export does not cover."""


@jax.tree_util.register_pytree_node_class
class JaxPolicy:
    """Weights of a deterministic actor: optional LSTM, then an MLP, then the action layer.

    A JAX pytree (the arrays are leaves, the activation names static), so it can be passed
    to jitted functions without recompiling for every model of the same architecture.
    """

    def __init__(self, layers: tuple[tuple[jax.Array, jax.Array], ...], activations: tuple[str, ...],
                 lstm: tuple[jax.Array, jax.Array, jax.Array] | None, low: jax.Array, high: jax.Array) -> None:
        self.layers = tuple(tuple(layer) for layer in layers)  # (W (in, out), b): policy_net, action_net
        self.activations = tuple(activations)  # after each policy_net layer (none after the action layer)
        self.lstm = lstm  # (W_ih (in, 4H), W_hh (H, 4H), b (4H,)) or None
        self.low, self.high = low, high

    def tree_flatten(self):
        return (self.layers, self.lstm, self.low, self.high), self.activations

    @classmethod
    def tree_unflatten(cls, activations, children):
        layers, lstm, low, high = children
        return cls(layers, activations, lstm, low, high)

    @property
    def hidden_size(self) -> int:
        return 0 if self.lstm is None else int(self.lstm[1].shape[0])


def _linear(module) -> tuple[jax.Array, jax.Array]:
    w = module.weight.detach().cpu().numpy().astype(np.float32)
    b = module.bias.detach().cpu().numpy().astype(np.float32)
    return jnp.asarray(w.T), jnp.asarray(b)


def export_policy(model: Any) -> JaxPolicy:
    """Copy the actor of a trained ``PPO`` / ``RecurrentPPO`` model into a :class:`JaxPolicy`."""
    import torch

    policy = model.policy
    if type(policy.features_extractor).__name__ != "FlattenExtractor":
        raise ExportError(f"only flat observations are supported, got {type(policy.features_extractor).__name__}")
    if getattr(policy, "squash_output", False):
        raise ExportError("squashed (tanh) action outputs are not supported")
    layers, activations = [], []
    for module in policy.mlp_extractor.policy_net:
        if isinstance(module, torch.nn.Linear):
            layers.append(_linear(module))
        elif type(module).__name__ in _ACTIVATIONS:
            if len(activations) != len(layers) - 1:
                raise ExportError("policy_net must alternate Linear and activation layers")
            activations.append(type(module).__name__)
        else:
            raise ExportError(f"unsupported layer {type(module).__name__} in policy_net")
    while len(activations) < len(layers):
        activations.append("Identity")
    layers.append(_linear(policy.action_net))
    lstm = None
    if hasattr(policy, "lstm_actor"):
        cell = policy.lstm_actor
        if cell.num_layers != 1 or cell.bidirectional or getattr(cell, "proj_size", 0):
            raise ExportError("only a one-layer, one-directional LSTM without projection is supported")
        w_ih = cell.weight_ih_l0.detach().cpu().numpy().astype(np.float32)
        w_hh = cell.weight_hh_l0.detach().cpu().numpy().astype(np.float32)
        bias = (cell.bias_ih_l0 + cell.bias_hh_l0).detach().cpu().numpy().astype(np.float32)
        lstm = (jnp.asarray(w_ih.T), jnp.asarray(w_hh.T), jnp.asarray(bias))
    space = model.action_space
    return JaxPolicy(tuple(layers), tuple(activations), lstm,
                     jnp.asarray(space.low, jnp.float32), jnp.asarray(space.high, jnp.float32))


def initial_carry(policy: JaxPolicy, batch: int) -> tuple[jax.Array, jax.Array]:
    """Zero LSTM state (h, c) for ``batch`` episodes (shape ``(batch, 0)`` without an LSTM)."""
    h = jnp.zeros((batch, policy.hidden_size), jnp.float32)
    return h, h


def apply(policy: JaxPolicy, carry: tuple[jax.Array, jax.Array], obs: jax.Array):
    """One deterministic step on a batch: ``(carry, obs (B, n)) → (carry, action (B, m))``."""
    x = obs.astype(jnp.float32)
    if policy.lstm is not None:
        w_ih, w_hh, bias = policy.lstm
        h, c = carry
        gates = x @ w_ih + h @ w_hh + bias
        i, f, g, o = jnp.split(gates, 4, axis=-1)  # PyTorch's gate order
        c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
        h = jax.nn.sigmoid(o) * jnp.tanh(c)
        carry, x = (h, c), h
    for (w, b), act in zip(policy.layers[:-1], policy.activations):
        x = _ACTIVATIONS[act](x @ w + b)
    w, b = policy.layers[-1]
    return carry, jnp.clip(x @ w + b, policy.low, policy.high)


__all__ = ["JaxPolicy", "ExportError", "export_policy", "initial_carry", "apply"]

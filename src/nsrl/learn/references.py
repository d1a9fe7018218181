"""Reference traces from the probabilistic student (thesis §5.5.2 first phase, §5.5.3).

The probabilistic student is a state machine whose mode actions and guard values carry
Gaussian noise, re-sampled every time a mode is entered and held until it is left. For each
teacher's initial state we draw one noise-free rollout and ``samples`` noisy ones, each
capped at S mode entries (the teacher's number of segments) and at the longest segment the
teacher can express; each rollout is a loop-free policy (its mode sequence, actions and
durations). They are ranked by p^ℓ·exp(−λ·L(τ^ℓ)) and the top ρ kept (one CEM step).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs.base import GOAL_REACHED_TOL, Env, Params
from nsrl.learn.teacher import References
from nsrl.programs.executor import MachineArrays, guard_values

_LOG_2PI = float(np.log(2 * np.pi))


def _log_normal(z: jax.Array) -> jax.Array:
    return -0.5 * (z ** 2 + _LOG_2PI)


@partial(jax.jit, static_argnames=("env", "segments", "steps_per_mode", "samples", "rho", "time_weight",
                                   "objective_weight"))
def sample_references(env: Env, machine: MachineArrays, action_std: jax.Array, guard_std: jax.Array,
                      params: Params, inits: jax.Array, key: jax.Array, segments: int, steps_per_mode: int,
                      samples: int, rho: int, lam: float, time_weight: float,
                      objective_weight: float = 1.0) -> tuple[References, jax.Array]:
    """Top-ρ student traces per initial state; also returns the noise-free rollout's loss (K,)."""
    k_count = inits.shape[0]
    n_modes = machine.num_modes
    n_actions = machine.mode_bias.shape[1]

    def one(p, x0, skey, noisy):
        def enter(mode, sub):
            ka, kg = jax.random.split(sub)
            eta = jax.random.normal(ka, (n_actions,)) * noisy
            eps = jax.random.normal(kg, (n_modes + 1,)) * noisy
            safe = jnp.clip(mode, 0, n_modes - 1)
            action = machine.mode_bias[safe] + action_std[safe] * eta
            edges = machine.edge_exists[jnp.minimum(mode, n_modes)]
            logp = jnp.sum(_log_normal(eta) - jnp.log(action_std[safe])) + jnp.sum(
                jnp.where(edges, _log_normal(eps) - jnp.log(guard_std[jnp.minimum(mode, n_modes)]), 0.0))
            return action, eps * guard_std[jnp.minimum(mode, n_modes)], logp

        def step(carry, t):
            (state, mode, in_mode, entered, done, action, eps, seg_actions, seg_steps,
             logp, safety, objective) = carry
            values = guard_values(machine, mode, env.features(state, p)) + eps
            target = jnp.argmax(values).astype(jnp.int32)
            best = values[target]
            at_start = mode == n_modes
            switch = (best > -jnp.inf) & (at_start | (in_mode >= steps_per_mode) | (best >= 0.0)) & ~done
            new_action, new_eps, entry_logp = enter(target, jax.random.fold_in(skey, t))
            entered = entered + switch.astype(jnp.int32)
            stop = switch & ((target == n_modes) | (entered > segments))
            done = done | stop | (at_start & ~switch)
            mode = jnp.where(switch, target, mode)
            action = jnp.where(switch, new_action, action)
            eps = jnp.where(switch, new_eps, eps)
            logp = logp + jnp.where(switch & ~stop, entry_logp, 0.0)
            seg = jnp.clip(entered - 1, 0, segments - 1)
            seg_actions = jnp.where(switch & ~stop, seg_actions.at[seg].set(action), seg_actions)
            nxt = env.step(state, action, p)
            acting = ~done
            state = jnp.where(acting, nxt, state)
            seg_steps = seg_steps.at[seg].add(acting.astype(jnp.int32))
            safety = safety + jnp.where(acting, env.safety_error(state, p), 0.0)
            objective = objective + jnp.where(acting, env.objective(state, p), 0.0)
            in_mode = jnp.where(switch, 1, in_mode + 1)
            done = done | (acting & (env.goal_error(state, p) < GOAL_REACHED_TOL))
            return (state, mode, in_mode, entered, done, action, eps, seg_actions, seg_steps,
                    logp, safety, objective), None

        zero = jnp.zeros((), x0.dtype)
        carry0 = (x0, jnp.asarray(n_modes, jnp.int32), jnp.asarray(0, jnp.int32), jnp.asarray(0, jnp.int32),
                  jnp.asarray(False), jnp.zeros(n_actions, x0.dtype), jnp.zeros(n_modes + 1, x0.dtype),
                  jnp.zeros((segments, n_actions), x0.dtype), jnp.zeros(segments, jnp.int32), zero, zero, zero)
        final, _ = jax.lax.scan(step, carry0, jnp.arange(segments * steps_per_mode))
        state, *_rest = final
        seg_actions, seg_steps, logp, safety, objective = final[7], final[8], final[9], final[10], final[11]
        time = jnp.sum(seg_steps) * env.dt
        loss = safety + env.goal_error(state, p) + time_weight * time + objective_weight * objective
        loss = jnp.where(jnp.isfinite(loss), loss, jnp.inf)
        return seg_actions, seg_steps * env.dt, logp, loss

    keys = jax.random.split(key, k_count * (samples + 1)).reshape(k_count, samples + 1, -1)
    noisy = (jnp.arange(samples + 1) > 0).astype(inits.dtype)
    acts, durs, logp, loss = jax.vmap(
        lambda p, x0, ks: jax.vmap(lambda kk, nz: one(p, x0, kk, nz))(ks, noisy))(params, inits, keys)
    score = logp - lam * loss  # log of p^ℓ·exp(−λL)
    top = jnp.argsort(-score, axis=1)[:, :rho]
    pick = lambda a: jnp.take_along_axis(a, top.reshape(top.shape + (1,) * (a.ndim - 2)), axis=1)
    top_logp = pick(logp)
    log_weight = top_logp - jax.nn.logsumexp(top_logp, axis=1, keepdims=True)
    return References(pick(acts), pick(durs), log_weight), loss[:, 0]

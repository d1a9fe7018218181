"""Direct-opt baseline (thesis §6.2.2): learn a state machine by optimizing all of its
parameters at once, by gradient through the JAX simulator, on the batched training loss.

Relaxation. The discrete choices of the guard grammar become continuous (thesis §6.2.2):

* an atom ``x[i] ≤ α0`` / ``x[i] ≥ α0`` becomes ``αs·(Σ_i αi·x̃[i]) − α0 ≥ 0`` with
  ``αs = tanh(·) ∈ [−1, 1]`` (comparison direction) and ``α = softmax(·/τ_sel)`` (a one-hot
  feature choice in the limit; ``x̃`` are features standardised by statistics of random
  rollouts), plus an entropy penalty that pushes ``α`` to a vertex;
* at guard depth 2 the guard is a softmax mixture of leaf 1, leaf 2, their ``and`` (min) and
  their ``or`` (max);
* switching (thesis eq. 3.1: the arg-max guard ≥ 0 wins) becomes a softmax over "stay"
  (value 0) and the outgoing guard values at temperature ``τ_sw``, so the mode is a
  distribution, the action the mixture of the constant mode actions ``5·tanh(·)``, and the
  end pseudo-mode and goal-reached termination (``exp(−goal/0.02)`` per step) remove
  probability mass from the rollout.

Loss of one initial state = expected summed safety error (rescaled to the base step) + the
goal error where the rollout stops; the loss of a parameter vector is its mean over a batch
of 10 training states (reference §2.7). Optimisation: Adam (optax) on ``restarts`` parameter
vectors at once (``vmap``); every round draws a fresh batch of 10 states and warm-starts from
the current parameters; the temperatures anneal with the time used; after each round every
restart is turned into a deterministic :class:`~nsrl.programs.statemachine.StateMachine`
(arg-max feature, sign and structure) and scored with the ``nsrl eval`` executor on 100
fixed training rollouts; a restart whose deterministic score has not improved for
``stall_rounds`` rounds is re-initialised at random. Learning ends at the time cap or when a
machine succeeds on every selection rollout; the best deterministic machine is the result.
"""

from __future__ import annotations

import datetime
import json
import math
import platform
import time
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from nsrl.bench.methods import MethodOutcome, cached_record
from nsrl.envs import Env, EvalCaps, make
from nsrl.envs.base import GOAL_REACHED_TOL, SUCCESS_GOAL_MAX, SplitSpec
from nsrl.errors import UserInputError
from nsrl.evaluation import evaluate, evaluate_outcomes, sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import END, START, And, Mode, Or, StateMachine, Threshold, Transition
from nsrl.rollout import evaluate_batch

ACTION_BOUND = 5.0
NEG = -1e9  # logit of a missing edge
GOAL_STOP_SCALE = 0.02  # goal-reached relaxation: stop with probability exp(−goal/0.02)
EVAL_SEED = 1  # evaluation episodes (the seed ``nsrl bench control`` uses)
MAX_NODES = 3  # guard nodes of a depth-2 guard (and/or of two atoms)


@dataclass(frozen=True)
class DirectOptConfig:
    """Settings of one direct-opt run (``None``: the benchmark's ``learn_defaults``)."""

    num_modes: int | None = None
    guard_depth: int | None = None
    batch_states: int = 10
    restarts: int = 8
    iterations_per_round: int = 40
    learning_rate: float = 0.05
    time_cap_s: float = 900.0
    max_rounds: int = 10_000
    select_rollouts: int = 100
    stall_rounds: int = 3
    opt_dt: float | None = None  # default max(env.dt, env.max_dt / 2)
    horizon_s: float | None = None  # default num_segments × steps_per_segment × max_dt
    switch_temperature: tuple[float, float] = (0.5, 0.02)
    select_temperature: tuple[float, float] = (1.0, 0.05)
    onehot_penalty: float = 0.01

    def resolved(self, env: Env) -> "DirectOptConfig":
        d = env.learn_defaults
        opt_dt = self.opt_dt if self.opt_dt is not None else max(env.dt, env.max_dt / 2.0)
        horizon = self.horizon_s if self.horizon_s is not None else d.num_segments * d.steps_per_segment * env.max_dt
        return replace(self, num_modes=self.num_modes or d.num_modes,
                       guard_depth=min(2, self.guard_depth or d.guard_depth), opt_dt=opt_dt, horizon_s=horizon)


BUDGETS: dict[str, DirectOptConfig] = {
    "smoke": DirectOptConfig(restarts=2, iterations_per_round=3, time_cap_s=60.0, max_rounds=1,
                             select_rollouts=8, horizon_s=2.0, batch_states=2),
    "default": DirectOptConfig(),
    "paper": DirectOptConfig(restarts=10, time_cap_s=7200.0),  # thesis: 10 threads, 2 hours
}


def budget_config(budget: str) -> DirectOptConfig:
    """A named budget, or ``"time_cap_s=600,restarts=8"``-style overrides of ``default``."""
    if budget in BUDGETS:
        return BUDGETS[budget]
    cfg = BUDGETS["default"]
    fields = {f: type(v) for f, v in asdict(cfg).items() if isinstance(v, (int, float)) and not isinstance(v, bool)}
    fields.update(opt_dt=float, horizon_s=float)
    try:
        changes = {}
        for part in budget.split(","):
            key, value = (s.strip() for s in part.split("="))
            if key not in fields:
                raise ValueError
            changes[key] = fields[key](float(value)) if fields[key] is int else float(value)
    except ValueError:
        raise UserInputError(f"unknown direct-opt budget {budget!r}; known: {', '.join(BUDGETS)} or "
                             "'key=value,...' over " + ", ".join(sorted(fields))) from None
    return replace(cfg, **changes)


# ------------------------------------------------------------------------- relaxation
def edge_mask(env: Env, k: int) -> np.ndarray:
    """(K+1, K+1) Boolean [source, target]: sources 0..K−1 and start = K, targets 0..K−1 and
    end = K; no self loops, no start → end, end edges only for finite systems."""
    mask = np.ones((k + 1, k + 1), bool)
    np.fill_diagonal(mask, False)
    mask[k, k] = False
    if env.infinite:
        mask[:k, k] = False
    return mask


def init_params(key: jax.Array, k: int, a: int, f: int) -> dict[str, jax.Array]:
    """Random relaxed parameters of a K-mode machine (two leaves per guard)."""
    ks = jax.random.split(key, 5)
    s = t = k + 1
    return {
        "mode": jax.random.normal(ks[0], (k, a)),
        "sign": jax.random.normal(ks[1], (s, t, 2)),
        "select": 0.1 * jax.random.normal(ks[2], (s, t, 2, f)),
        "thr": jax.random.uniform(ks[3], (s, t, 2), minval=-2.0, maxval=2.0),
        "struct": 0.1 * jax.random.normal(ks[4], (s, t, 4)),
    }


def _guard_values(theta, xn, depth: int, tau_sel):
    """Relaxed guard values (K+1, K+1) at standardised features ``xn``."""
    w = jax.nn.softmax(theta["select"] / tau_sel, axis=-1)
    leaves = jnp.tanh(theta["sign"]) * (w @ xn) - theta["thr"]  # (S, T, 2)
    if depth == 1:
        return leaves[..., 0]
    mix = jax.nn.softmax(theta["struct"] / tau_sel, axis=-1)
    options = jnp.stack([leaves[..., 0], leaves[..., 1], jnp.min(leaves, -1), jnp.max(leaves, -1)], -1)
    return jnp.sum(mix * options, -1)


def relaxed_loss(env: Env, cfg: DirectOptConfig, mask: jax.Array, stats: tuple[jax.Array, jax.Array],
                 theta, params, init, tau_sw, tau_sel) -> jax.Array:
    """Expected loss of one rollout of the relaxed machine from ``init``."""
    k = cfg.num_modes
    mu, sigma = stats
    dt = cfg.opt_dt
    steps = int(round(cfg.horizon_s / dt))
    actions = ACTION_BOUND * jnp.tanh(theta["mode"])
    infinite = env.is_infinite(params)
    live_mask = mask.at[:, k].set(mask[:, k] & ~infinite)

    def step(carry, _):
        state, p, alive, loss = carry
        xn = (env.features(state, params) - mu) / sigma
        values = jnp.where(live_mask, _guard_values(theta, xn, cfg.guard_depth, tau_sel), NEG)
        stay = jnp.concatenate([jnp.zeros(k), jnp.array([NEG])])  # start always switches
        q = jax.nn.softmax(jnp.concatenate([stay[:, None], values], axis=1) / tau_sw, axis=1)
        moved = p @ q[:, 1:]
        modes = moved[:k] + p[:k] * q[:k, 0]
        p_end = moved[k]
        goal_now = env.goal_error(state, params)
        loss = loss + alive * p_end * goal_now
        alive = alive * (1.0 - p_end)
        pm = modes / (jnp.sum(modes) + 1e-9)
        new = env.step(state, pm @ actions, params, dt)
        loss = loss + alive * env.safety_error(new, params) * (dt / env.dt)
        goal = env.goal_error(new, params)
        stop = jnp.exp(-goal / GOAL_STOP_SCALE)
        loss = loss + alive * stop * goal
        alive = alive * (1.0 - stop)
        return (new, jnp.concatenate([pm, jnp.zeros(1)]), alive, loss), None

    p0 = jnp.zeros(k + 1).at[k].set(1.0)
    carry0 = (init, p0, jnp.ones(()), jnp.zeros(()))
    (state, _, alive, loss), _ = jax.lax.scan(step, carry0, None, length=steps)
    return loss + alive * env.goal_error(state, params)


def _entropy(logits, tau):
    p = jax.nn.softmax(logits / tau, axis=-1)
    return -jnp.sum(p * jnp.log(p + 1e-12), axis=-1)


@partial(jax.jit, static_argnames=("env", "cfg", "optimizer"))
def _train_steps(env: Env, cfg: DirectOptConfig, optimizer, mask, stats, thetas, opt_state, params, inits,
                 tau_sw, tau_sel, iterations):
    """``iterations`` Adam steps on every restart (leading axis of ``thetas``) at once."""
    def batch_loss(theta):
        losses = jax.vmap(lambda p, s: relaxed_loss(env, cfg, mask, stats, theta, p, s, tau_sw, tau_sel))(params, inits)
        m = mask.astype(jnp.float32)
        penalty = (jnp.sum(_entropy(theta["select"], tau_sel) * m[..., None])
                   + jnp.sum(_entropy(theta["struct"], tau_sel) * m)) / jnp.sum(m)
        return jnp.mean(losses) + cfg.onehot_penalty * penalty

    def total(thetas):
        losses = jax.vmap(batch_loss)(thetas)
        return jnp.sum(jnp.where(jnp.isfinite(losses), losses, 0.0)), losses

    def body(_, carry):
        thetas, opt_state, _ = carry
        (_, losses), grads = jax.value_and_grad(total, has_aux=True)(thetas)
        grads = jax.tree_util.tree_map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grads)
        updates, opt_state = optimizer.update(grads, opt_state, thetas)
        return optax.apply_updates(thetas, updates), opt_state, losses

    return jax.lax.fori_loop(0, iterations, body, (thetas, opt_state, jnp.zeros(thetas["mode"].shape[0])))


# ---------------------------------------------------------------------- discretisation
def to_machine(env: Env, cfg: DirectOptConfig, theta: dict[str, np.ndarray], stats: tuple[np.ndarray, np.ndarray],
               provenance: dict[str, Any] | None = None) -> StateMachine:
    """The deterministic machine of relaxed parameters: arg-max feature, sign and structure."""
    k = cfg.num_modes
    mu, sigma = (np.asarray(s, float) for s in stats)
    theta = {n: np.asarray(v, float) for n, v in theta.items()}
    names = tuple(f"m{i}" for i in range(k))
    modes = tuple(Mode(names[i], tuple(float(v) for v in ACTION_BOUND * np.tanh(theta["mode"][i]))) for i in range(k))
    mask = edge_mask(env, k)

    def atom(s: int, t: int, leaf: int) -> Threshold:
        f = int(np.argmax(theta["select"][s, t, leaf]))
        sign = float(np.tanh(theta["sign"][s, t, leaf]))
        sign = sign if abs(sign) > 1e-6 else 1e-6
        # sign·x̃_f ≥ θ̃  ⇔  x_f ≥ μ + σ·θ̃/sign (sign > 0), x_f ≤ μ + σ·θ̃/sign (sign < 0)
        raw = float(np.clip(mu[f] + sigma[f] * theta["thr"][s, t, leaf] / sign, -1e6, 1e6))
        return Threshold(f, ">=" if sign > 0 else "<=", raw)

    transitions = []
    for s in range(k + 1):
        for t in range(k + 1):
            if not mask[s, t]:
                continue
            choice = 0 if cfg.guard_depth == 1 else int(np.argmax(theta["struct"][s, t]))
            a0, a1 = atom(s, t, 0), atom(s, t, 1)
            guard = [a0, a1, And((a0, a1)), Or((a0, a1))][choice]
            transitions.append(Transition(START if s == k else names[s], END if t == k else names[t], guard))
    return StateMachine(modes, tuple(transitions), env.feature_names, env.action_names, env.name, provenance or {})


def feature_stats(env: Env, key: jax.Array, cfg: DirectOptConfig, n: int = 64) -> tuple[jax.Array, jax.Array]:
    """Mean and spread of the features along rollouts of random constant actions."""
    kp, ki, ka = jax.random.split(key, 3)
    params, inits = sample_episodes(env, kp, "train", n)
    actions = jax.random.uniform(ka, (n, env.action_dim), minval=-ACTION_BOUND, maxval=ACTION_BOUND)
    steps = max(1, int(round(cfg.horizon_s / cfg.opt_dt)) // 4)

    def roll(p, s, a):
        def f(state, _):
            new = env.step(state, a, p, cfg.opt_dt)
            new = jnp.where(jnp.all(jnp.isfinite(new)), new, state)
            return new, env.features(new, p)
        return jax.lax.scan(f, s, None, length=steps)[1]

    feats = jax.vmap(roll)(params, inits, actions).reshape(-1, env.feature_dim)
    feats = jnp.where(jnp.isfinite(feats), feats, jnp.nan)
    mu = jnp.nanmedian(feats, axis=0)
    spread = jnp.nanpercentile(feats, 90, axis=0) - jnp.nanpercentile(feats, 10, axis=0)
    return mu, jnp.where(jnp.isfinite(spread) & (spread > 1e-3), spread / 2.0, 1.0)


# ------------------------------------------------------------------------------ learning
@dataclass
class DirectOptResult:
    machine: StateMachine
    select_success: float
    select_cost: float
    rounds: int
    iterations: int
    restarts_reinitialised: int
    seconds: float
    history: list[dict[str, float]]


def learn(env: Env, seed: int, cfg: DirectOptConfig, train_split: SplitSpec = "train",
          log=None) -> DirectOptResult:
    """Run direct-opt on ``env`` (see the module docstring)."""
    cfg = cfg.resolved(env)
    started = time.perf_counter()
    key = jax.random.PRNGKey(seed)
    key, k_stats, k_sel, k_init = jax.random.split(key, 4)
    k, a, f = cfg.num_modes, env.action_dim, env.feature_dim
    mask = jnp.asarray(edge_mask(env, k))
    stats = feature_stats(env, k_stats, cfg)
    thetas = jax.vmap(lambda kk: init_params(kk, k, a, f))(jax.random.split(k_init, cfg.restarts))
    optimizer = optax.adam(cfg.learning_rate)
    opt_state = optimizer.init(thetas)
    sel_params, sel_inits = sample_episodes(env, k_sel, train_split, cfg.select_rollouts)
    dt_steps = int(math.ceil(2.0 * cfg.horizon_s / env.dt))
    sel_caps = EvalCaps(env.caps.max_switches, env.caps.steps_per_mode, min(env.caps.max_steps, dt_steps))
    stats_np = tuple(np.asarray(s) for s in stats)
    best: tuple[float, float, StateMachine] | None = None
    slot_best = np.full(cfg.restarts, np.inf)
    slot_stall = np.zeros(cfg.restarts, int)
    history: list[dict[str, float]] = []
    reinit = 0
    rounds = iterations = 0
    while rounds < cfg.max_rounds:
        progress = min(1.0, (time.perf_counter() - started) / cfg.time_cap_s)
        tau_sw = _anneal(cfg.switch_temperature, progress)
        tau_sel = _anneal(cfg.select_temperature, progress)
        key, k_batch = jax.random.split(key)
        params, inits = sample_episodes(env, k_batch, train_split, cfg.batch_states)
        thetas, opt_state, losses = _train_steps(env, cfg, optimizer, mask, stats, thetas, opt_state, params, inits,
                                                 tau_sw, tau_sel, cfg.iterations_per_round)
        rounds += 1
        iterations += cfg.iterations_per_round
        thetas_np = jax.tree_util.tree_map(np.asarray, thetas)
        scores = []
        for r in range(cfg.restarts):
            machine = to_machine(env, cfg, {n: v[r] for n, v in thetas_np.items()}, stats_np)
            o = evaluate_batch(env, compile_machine(machine, max_nodes=MAX_NODES), sel_params, sel_inits, sel_caps)
            o = jax.tree_util.tree_map(np.asarray, o)
            cost = float(np.mean(np.where(o.finite, o.safety + o.goal, 1e3)))
            success = float(np.mean(o.success))
            scores.append((success, cost))
            if best is None or (success, -cost) > (best[0], -best[1]):
                best = (success, cost, machine)
            if cost < slot_best[r] - 1e-4:
                slot_best[r], slot_stall[r] = cost, 0
            else:
                slot_stall[r] += 1
        history.append({"round": rounds, "seconds": time.perf_counter() - started,
                        "relaxed_loss_min": float(np.nanmin(np.asarray(losses))),
                        "best_success": best[0], "best_cost": best[1],
                        "round_best_success": max(s for s, _ in scores), "tau_switch": tau_sw})
        if log is not None:
            log(f"direct-opt {env.name} round {rounds}: relaxed loss {history[-1]['relaxed_loss_min']:.3f}, "
                f"best deterministic success {best[0]:.3f} (cost {best[1]:.3f}), {history[-1]['seconds']:.0f} s")
        if best[0] >= 1.0 and best[1] < 0.01:
            break
        if time.perf_counter() - started >= cfg.time_cap_s:
            break
        stalled = slot_stall >= cfg.stall_rounds
        if stalled.any():  # re-initialise stalled restarts (thesis §6.2.2)
            key, k_new = jax.random.split(key)
            fresh = jax.vmap(lambda kk: init_params(kk, k, a, f))(jax.random.split(k_new, cfg.restarts))
            pick = jnp.asarray(stalled)
            sel = lambda new, old: jnp.where(pick.reshape((-1,) + (1,) * (old.ndim - 1)), new, old)  # noqa: E731
            thetas = jax.tree_util.tree_map(sel, fresh, thetas)
            opt_state = jax.tree_util.tree_map(
                lambda o: sel(jnp.zeros_like(o), o) if o.ndim and o.shape[0] == cfg.restarts else o, opt_state)
            reinit += int(stalled.sum())
            slot_best[stalled], slot_stall[stalled] = np.inf, 0
    assert best is not None
    return DirectOptResult(best[2], best[0], best[1], rounds, iterations, reinit,
                           time.perf_counter() - started, history)


def _anneal(bounds: tuple[float, float], progress: float) -> float:
    """Geometric interpolation from ``bounds[0]`` to ``bounds[1]``."""
    start, end = bounds
    return float(start * (end / start) ** progress)


# ----------------------------------------------------------------------- bench method
def goal_statistics(env: Env, machine: StateMachine, split: SplitSpec, episodes: int) -> dict[str, float]:
    """G (mean final goal error) and T_G (mean seconds of the rollouts that reach the goal)."""
    o = jax.tree_util.tree_map(np.asarray, evaluate_outcomes(env, machine, split, episodes, EVAL_SEED))
    reached = o.finite & (o.goal < SUCCESS_GOAL_MAX)
    return {"G": float(np.nanmean(np.where(o.finite, o.goal, np.nan))) if o.finite.any() else float("nan"),
            "T_G": float((o.steps[reached] * env.dt).mean()) if reached.any() else float("nan"),
            "reached": float(reached.mean())}


def method_outcome(env_name: str, seed: int, run_dir: Path, budget: str, episodes: int,
                   train_split: SplitSpec = "train", log=print) -> MethodOutcome:
    """Learn (or reuse ``run_dir/policy.json``) and evaluate on the train and test splits."""
    env = make(env_name)
    cfg = budget_config(budget)
    run_dir.mkdir(parents=True, exist_ok=True)
    record = cached_record(run_dir, budget)
    cached = record is not None
    if record is None:
        result = learn(env, seed, cfg, train_split, log=log)
        provenance = {"produced_by": f"nsrl bench control --envs {env_name} --seeds {seed} --methods direct-opt"
                                     + ("" if budget == "default" else f" --budget {budget}"),
                      "method": "direct-opt (thesis §6.2.2)", "date": datetime.date.today().isoformat(),
                      "machine": f"{platform.machine()}, Python {platform.python_version()}", "seed": seed,
                      "config": json.loads(json.dumps(asdict(cfg.resolved(env))))}
        m = result.machine
        StateMachine(m.modes, m.transitions, m.feature_names, m.action_names, env.name, provenance).save(
            run_dir / "policy.json")
        record = {"env": env_name, "seed": seed, "budget": budget, "learn_seconds": result.seconds,
                  "rounds": result.rounds, "iterations": result.iterations,
                  "restarts_reinitialised": result.restarts_reinitialised,
                  "select_success": result.select_success, "select_cost": result.select_cost,
                  "history": result.history}
        (run_dir / "learn.json").write_text(json.dumps(record, indent=2) + "\n")
    machine = StateMachine.load(run_dir / "policy.json")
    t0 = time.perf_counter()
    summaries = {"train": evaluate(env, machine, train_split, episodes, seed=EVAL_SEED),
                 "test": evaluate(env, machine, "test", episodes, seed=EVAL_SEED)}
    extra = {"learn_seconds": record["learn_seconds"], "iterations": record["rounds"],
             "eval_seconds": time.perf_counter() - t0, "budget": budget,
             "train": summaries["train"].to_dict(), "test": summaries["test"].to_dict(),
             "policy": str(run_dir / "policy.json")}
    if not env.infinite:
        extra["train_goal"] = goal_statistics(env, machine, train_split, episodes)
        extra["test_goal"] = goal_statistics(env, machine, "test", episodes)
    return MethodOutcome(method="direct-opt", env=env_name, seed=seed, train_success=summaries["train"].success,
                         test_success=summaries["test"].success, wall_s=0.0 if cached else record["learn_seconds"],
                         cached=cached, extra=extra)


__all__ = ["DirectOptConfig", "BUDGETS", "budget_config", "learn", "to_machine", "relaxed_loss",
           "method_outcome", "GOAL_REACHED_TOL"]

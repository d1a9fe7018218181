"""Direct-opt: the relaxation discretises to the intended machine; learn, save, reuse, evaluate."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.baselines import direct_opt as do
from nsrl.bench.methods import METHODS
from nsrl.envs import make
from nsrl.programs.statemachine import And, StateMachine, Threshold

TINY = "restarts=2,iterations_per_round=2,max_rounds=1,select_rollouts=4,horizon_s=1,batch_states=2"


def test_discretisation_picks_feature_sign_and_structure() -> None:
    env = make("pendulum")  # guard depth 2
    cfg = do.DirectOptConfig().resolved(env)
    k, f = cfg.num_modes, env.feature_dim
    theta = jax.tree_util.tree_map(np.array, do.init_params(jax.random.PRNGKey(0), k, env.action_dim, f))
    theta["select"][0, 1, 0] = [0.0, 9.0]  # leaf 0 of m0 → m1 reads θ̇ ...
    theta["sign"][0, 1, 0] = 2.0  # ... with ≥
    theta["thr"][0, 1, 0] = 0.5
    theta["struct"][0, 1] = [0, 0, 9.0, 0]  # and(leaf 0, leaf 1)
    mu, sigma = np.array([1.0, 2.0]), np.array([1.0, 4.0])
    machine = do.to_machine(env, cfg, theta, (mu, sigma))
    guard = machine.guard("m0", "m1")
    assert isinstance(guard, And)
    first = guard.children[0]
    assert first == Threshold(1, ">=", pytest.approx(2.0 + 4.0 * 0.5 / np.tanh(2.0)))
    assert StateMachine.from_json(machine.to_json()) == machine
    assert machine.guard("start", "end") is None and machine.guard("m0", "end") is not None


def test_infinite_systems_have_no_end_edges() -> None:
    mask = do.edge_mask(make("cartpole"), 2)
    assert not mask[:, 2].any() and not mask.diagonal().any()


def test_relaxed_loss_has_finite_gradients() -> None:
    env = make("car")
    cfg = do.DirectOptConfig(horizon_s=0.5).resolved(env)
    theta = do.init_params(jax.random.PRNGKey(1), cfg.num_modes, env.action_dim, env.feature_dim)
    params = env.sample_params(jax.random.PRNGKey(2), "train")
    init = env.init(jax.random.PRNGKey(3), params)
    mask = jnp.asarray(do.edge_mask(env, cfg.num_modes))
    stats = (jnp.zeros(env.feature_dim), jnp.ones(env.feature_dim))
    loss, grads = jax.value_and_grad(
        lambda th: do.relaxed_loss(env, cfg, mask, stats, th, params, init, 0.5, 1.0))(theta)
    assert np.isfinite(float(loss)) and float(loss) > 0  # the start is not the goal
    assert all(np.isfinite(np.asarray(g)).all() for g in jax.tree_util.tree_leaves(grads))
    assert float(jnp.abs(grads["mode"]).sum()) > 0


@pytest.mark.parametrize("env_name", ["car", "mountain_car"])
def test_learn_save_reuse_evaluate(tmp_path, env_name: str) -> None:
    import nsrl.baselines  # noqa: F401  (registers the methods)

    first = METHODS["direct-opt"](env_name, 0, tmp_path, TINY, 16)
    assert not first.cached and first.wall_s > 0
    machine = StateMachine.load(tmp_path / "policy.json")
    assert machine.env == env_name and machine.num_modes == make(env_name).learn_defaults.num_modes
    assert first.extra["train"]["rollouts"] == 16 and "G" in first.extra["test_goal"]
    again = METHODS["direct-opt"](env_name, 0, tmp_path, TINY, 16)
    assert again.cached and (again.train_success, again.test_success) == (first.train_success, first.test_success)


def test_bad_budget_is_a_user_error() -> None:
    with pytest.raises(do.UserInputError):
        do.budget_config("restarts=many")
    assert do.budget_config("time_cap_s=5").time_cap_s == 5.0

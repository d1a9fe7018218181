"""Batched closed-loop rollouts (:mod:`nsrl.rollout`)."""

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import evaluate_batch, record_rollout, verdict

PUMP = "examples/policies/acrobot_energy_pump.json"
CARTPOLE = "examples/policies/cartpole_authors.json"


def test_a_rollout_outcome_does_not_depend_on_the_rest_of_the_batch():
    """A rollout that ends early is stepped until the slowest one ends; its switch count
    (mode entries) must stay what it was when it ended, not grow by forced switches."""
    env = make("acrobot")
    machine = compile_machine(StateMachine.load(PUMP))
    params, inits = sample_episodes(env, jax.random.PRNGKey(0), "test", 16)
    together = jax.tree_util.tree_map(np.asarray, evaluate_batch(env, machine, params, inits, env.caps))
    assert together.steps.min() < together.steps.max() - env.caps.steps_per_mode  # forced switches possible
    for i in (int(np.argmin(together.steps)), int(np.argmax(together.steps))):
        alone = evaluate_batch(env, machine, jax.tree_util.tree_map(lambda a: a[i:i + 1], params), inits[i:i + 1],
                               env.caps)
        assert int(alone.steps[0]) == together.steps[i]
        assert int(alone.switches[0]) == together.switches[i]
        np.testing.assert_allclose(np.asarray(alone.final_state[0]), together.final_state[i], atol=1e-5)


def test_recorded_rollout_counts_the_switches_it_shows():
    env = make("acrobot")
    machine = compile_machine(StateMachine.load(PUMP))
    params, inits = sample_episodes(env, jax.random.PRNGKey(1), "train", 1)
    p0 = jax.tree_util.tree_map(lambda a: a[0], params)
    traj = record_rollout(env, machine, p0, inits[0], env.caps, 3000)
    n = int(traj.length)
    assert n < 3000  # the rollout ended before the recording did
    modes = np.asarray(traj.modes[:n])
    entries = 1 + int(np.count_nonzero(modes[1:] != modes[:-1]))  # a forced switch may re-enter a mode
    assert int(traj.outcome.switches) >= entries
    assert int(traj.outcome.switches) <= env.caps.max_switches + 1
    assert jnp.all(traj.modes[n:] == traj.modes[n - 1])  # frozen after the end


def test_a_long_episode_shown_in_part_is_not_called_a_failure():
    env = make("cartpole")
    params, inits = sample_episodes(env, jax.random.PRNGKey(0), "test", 1)
    p0 = jax.tree_util.tree_map(lambda a: a[0], params)
    balancing = compile_machine(StateMachine.load(CARTPOLE))
    shown = record_rollout(env, balancing, p0, inits[0], env.caps, 500)
    assert not bool(shown.outcome.success)  # 5 s of the 300 s
    assert verdict(env, shown, 500) == "safe for the 5 s shown"
    # A machine that only pushes right lets the pole fall within those 5 s.
    pushing = StateMachine.load(CARTPOLE)
    pushing = pushing.replace_mode(pushing.modes[0].name, [5.0]).replace_mode(pushing.modes[1].name, [5.0])
    fallen = record_rollout(env, compile_machine(pushing), p0, inits[0], env.caps, 500)
    assert verdict(env, fallen, 500) == "failure"
    train_params, train_inits = sample_episodes(env, jax.random.PRNGKey(0), "train", 1)
    whole = record_rollout(env, balancing, jax.tree_util.tree_map(lambda a: a[0], train_params), train_inits[0],
                           env.caps, 1000)
    assert verdict(env, whole, 1000) == "success"

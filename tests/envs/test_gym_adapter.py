"""The Gymnasium adapter: registration, the official checker, reset options, semantics."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from nsrl.envs import Env, EnvError, EvalCaps, registry
from nsrl.envs.gym_adapter import NsrlGymEnv, gym_id_of, register_gym_envs
from nsrl.programs.executor import compile_machine
from nsrl.programs.interpreter import Interpreter
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import record_rollout

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "policies"
# The checker's advice about unbounded observations and a non-normalised [-5, 5] action
# box does not apply: both are the adapter's documented contract.
checker_advice = pytest.mark.filterwarnings(
    "ignore:.*(Box observation space|symmetric and normalized space).*:UserWarning")


class Toy(Env):
    """A 1-D integrator with a target position: the smallest env that has a gym id."""

    name = "toy"
    gym_id = "nsrl-test/Toy-v0"
    state_names = ("x",)
    feature_names = ("x",)
    action_names = ("u",)
    splits = {"train": {"target": (0.5, 1.5)}, "test": {"target": (2.0, 3.0)}}
    caps = EvalCaps(max_switches=10, steps_per_mode=100, max_steps=500)

    def sample_params(self, key, split="train"):
        # An array-valued parameter too, as envs with generated courses have (the quad's tunnel).
        params = super().sample_params(key, split)
        return {**params, "profile": jnp.linspace(0.0, 1.0, 4) * params["target"]}

    def init(self, key, params):
        return jax.random.uniform(key, (1,), minval=-0.1, maxval=0.1)

    def step(self, state, action, params, dt=None):
        return state + action[:1] * (self.dt if dt is None else dt)

    def features(self, state, params):
        return state

    def safety_error(self, state, params):
        return jax.nn.relu(jnp.abs(state[0]) - 4.0)

    def goal_error_components(self, state, params):
        return jnp.abs(state - params["target"])


class ToyWithInheritedId(Toy):
    """Declares no literal gym_id of its own, so it must be imported to read the id."""


@pytest.fixture
def scratch_registry(monkeypatch):
    """Registry and Gymnasium changes made by a test are undone after it."""
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.setattr(registry, "_FACTORIES", dict(registry._FACTORIES))
    monkeypatch.setattr(registry, "_INSTANCES", dict(registry._INSTANCES))
    yield
    gymnasium.registry.pop(Toy.gym_id, None)


@pytest.fixture(scope="module")
def car_gym():
    return gymnasium.make("nsrl/Car-v0")


def test_import_registers_car_without_importing_or_building_envs():
    code = ("import sys, gymnasium, nsrl.envs\n"
            "from nsrl.envs import registry\n"
            "assert 'nsrl/Car-v0' in gymnasium.registry\n"
            "assert gymnasium.spec('nsrl/Car-v0').kwargs == {'env': 'car'}\n"
            "assert not registry._INSTANCES, registry._INSTANCES\n"
            "assert 'nsrl.envs.car' not in sys.modules\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


@checker_advice
def test_car_passes_the_gymnasium_checker(car_gym):
    check_env(car_gym.unwrapped, skip_render_check=True)


def test_spaces_follow_the_env(car_gym):
    assert car_gym.observation_space == gymnasium.spaces.Box(-np.inf, np.inf, (5,), np.float32)
    assert car_gym.action_space == gymnasium.spaces.Box(-5.0, 5.0, (2,), np.float32)


def test_reset_is_seeded_and_takes_a_split_or_params(car_gym):
    first, info = car_gym.reset(seed=3, options={"split": "test"})
    again, info_again = car_gym.reset(seed=3, options={"split": "test"})
    np.testing.assert_array_equal(first, again)
    assert info == info_again and 11.0 <= info["params"]["d"] <= 12.0
    assert first.dtype == np.float32 and first.shape == (5,)
    _, other = car_gym.reset(seed=4, options={"split": "test"})
    assert other["params"]["d"] != info["params"]["d"]
    obs, fixed = car_gym.reset(seed=3, options={"params": {"d": 11.2}})
    assert fixed["params"]["d"] == pytest.approx(11.2)
    assert obs[3] == pytest.approx(11.2 - 2.5 - (obs[1] + 2.5), abs=0.05)  # front clearance d1
    _, train = car_gym.reset(seed=3)
    assert 12.0 <= train["params"]["d"] <= 13.5  # the adapter's default split is train


@pytest.mark.parametrize(("options", "message"), [
    ({"split": "hard"}, "unknown split 'hard'"),
    ({"params": {"gap": 1.0}}, "unknown parameter 'gap'"),
    ({"seed": 1}, "unknown reset option"),
    ({"params": [11.2]}, "expected a mapping"),
])
def test_bad_reset_options_are_user_errors(options, message):
    # Its own instance: Gymnasium's passive checker records only an env's first reset, and a
    # first reset that raises would leave the shared fixture's checker with nothing to
    # compare the next step against (a TypeError inside gymnasium 1.4 under some test orders).
    env = gymnasium.make("nsrl/Car-v0")
    with pytest.raises(EnvError, match=message):
        env.reset(seed=0, options=options)


def test_reward_and_info_are_the_errors_of_the_new_state(car_gym):
    car_gym.reset(seed=0, options={"params": {"d": 12.0}})
    _, reward, terminated, truncated, info = car_gym.step(np.array([-5.0, 0.0], np.float32))
    assert reward == pytest.approx(-(info["goal_error"] + info["safety_error"]))
    assert info["goal_error"] > 1.0 and not terminated and not truncated


def test_time_limit_truncates():
    env = gymnasium.make("nsrl/Car-v0", max_episode_steps=5)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[3] for _ in range(5)]
    assert flags == [False] * 4 + [True]


def test_the_authors_policy_through_the_adapter_matches_the_batched_rollout():
    """Interpreter + adapter, step by step, against the JAX executor + rollout loop."""
    machine = StateMachine.load(EXAMPLES / "car_authors.json")
    gym_env = gymnasium.make("nsrl/Car-v0").unwrapped
    obs, _ = gym_env.reset(seed=7, options={"split": "test"})
    params, init = gym_env.params, gym_env.state
    policy = Interpreter(machine, steps_per_mode=400, max_switches=500)
    steps, terminated, reward = 0, False, None
    while not terminated and steps < 2000:
        action = policy.act(obs)
        assert action is not None, "the policy stopped before reaching the goal"
        obs, reward, terminated, _, _ = gym_env.step(np.asarray(action, np.float32))
        steps += 1
    assert terminated and -0.01 < reward <= 0.0
    car = gym_env.nsrl_env
    reference = record_rollout(car, compile_machine(machine), params, init, car.caps, 2000)
    assert int(reference.length) == steps
    np.testing.assert_allclose(np.asarray(gym_env.state), np.asarray(reference.outcome.final_state),
                               atol=1e-5)


def test_step_before_reset_is_refused():
    with pytest.raises(gymnasium.error.ResetNeeded):
        NsrlGymEnv("car").step(np.zeros(2, np.float32))


def test_wrong_action_shape_is_refused(car_gym):
    car_gym.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        car_gym.unwrapped.step(np.zeros(3, np.float32))


@checker_advice
def test_any_env_class_with_a_gym_id_is_registered(scratch_registry):
    registry.register("toy", Toy)
    assert Toy.gym_id not in gymnasium.registry
    assert register_gym_envs() == [Toy.gym_id]
    assert register_gym_envs() == []  # idempotent
    env = gymnasium.make(Toy.gym_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0, options={"split": "test"})
    assert obs.shape == (1,) and 2.0 <= info["params"]["target"] <= 3.0
    np.testing.assert_allclose(info["params"]["profile"][-1], info["params"]["target"])


def test_gym_ids_are_read_from_source_or_class(scratch_registry):
    registry.register("toy-by-path", f"{__name__}:Toy")
    registry.register("toy-inherited", f"{__name__}:ToyWithInheritedId")
    registry.register("toy-no-module", "nsrl.envs.no_such_module:Nothing")
    registry.register("toy-factory", lambda: Toy())
    assert gym_id_of("toy-by-path") == Toy.gym_id
    assert gym_id_of("toy-inherited") == Toy.gym_id
    assert gym_id_of("toy-no-module") == ""
    assert gym_id_of("toy-factory") == ""

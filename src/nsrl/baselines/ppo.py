"""RL baselines of thesis §6.2.1: PPO with an MLP policy (stable-baselines3) and with an LSTM
policy (sb3-contrib ``RecurrentPPO``), on the authors' RL environments (:mod:`.rl_envs`).

As the authors did (reference §2.7), each run draws PPO hyperparameters at random from their
space, trains every configuration (for each training seed), keeps the one that does best on
the training distribution and evaluates it over ``episodes`` episodes on the train and test
splits with the success rule of ``nsrl eval``. The space:

* learning rate ~ U(5·10⁻⁶, 3·10⁻³), annealed linearly to 0;
* entropy coefficient ∈ {0, 0.01, 0.05, 0.1};
* epochs per update ∈ {3, …, 36};
* clip range ∈ {0.1, 0.2, 0.3};
* minibatches per update ∈ {1, 2, 4, …, 2048} for the MLP (here capped at 32 so that an update
  costs at most ~1000 gradient steps on this machine), 1 for the LSTM;
* fixed: 2048 steps per update (8 environments × 256), γ = 0.99, λ = 0.95, 2×64 tanh MLP
  (OpenAI baselines' ``mlp``), an LSTM of 128 units for ``ppo-lstm`` (baselines' ``lstm``).

A **budget** fixes timesteps per configuration × configurations × training seeds: ``smoke``
(a wiring check), ``default`` (sized to a 2-core machine), ``paper`` (10⁷ × 10 × 5, thesis
§6.2.1), or a custom ``"timesteps=200000,configs=4,seeds=1"``. Models are saved as
``config<i>_seed<j>.zip`` in the run directory next to a JSON record; a model whose files are
there is loaded, not retrained, and a finished run (``result.json`` with the same budget,
splits and episode count) is returned as it is (the cache of ``nsrl bench control``).

torch, stable-baselines3 and sb3-contrib are imported inside the functions, so that the rest
of :mod:`nsrl.baselines` works without the ``baselines`` extra.
"""

from __future__ import annotations

import datetime
import json
import platform
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsrl.baselines.rl_envs import RLEval, VecCore, evaluate_jax_policy, evaluate_policy, task
from nsrl.envs.base import SplitSpec
from nsrl.errors import UserInputError

N_ENVS = 8
N_STEPS = 256  # per environment: 2048 samples per update, OpenAI baselines' nsteps
MAX_MLP_MINIBATCHES = 32
SELECT_EPISODES = 100  # train episodes on which configurations are compared
EVAL_SEED = 1  # seed of the evaluation episodes (the one ``nsrl bench control`` uses)
ALGOS = ("ppo", "ppo-lstm")


class BaselineError(UserInputError):
    """Bad baseline input (unknown budget, algorithm or split)."""


@dataclass(frozen=True)
class Budget:
    """Timesteps per configuration × configurations × training seeds."""

    timesteps: int
    configs: int
    seeds: int

    @property
    def label(self) -> str:
        return f"timesteps={self.timesteps},configs={self.configs},seeds={self.seeds}"


BUDGETS: dict[str, Budget] = {
    "smoke": Budget(timesteps=512, configs=1, seeds=1),
    "default": Budget(timesteps=100_000, configs=2, seeds=1),
    "paper": Budget(timesteps=10_000_000, configs=10, seeds=5),
}


def parse_budget(budget: str) -> Budget:
    """A named budget or ``"timesteps=N,configs=C,seeds=S"`` (missing keys: ``default``'s)."""
    if budget in BUDGETS:
        return BUDGETS[budget]
    fields = asdict(BUDGETS["default"])
    try:
        for part in budget.split(","):
            key, value = part.split("=")
            if key.strip() not in fields:
                raise ValueError
            fields[key.strip()] = int(float(value))
    except ValueError:
        raise BaselineError(f"unknown budget {budget!r}; known: {', '.join(BUDGETS)} or "
                            "'timesteps=N,configs=C,seeds=S'") from None
    if min(fields.values()) <= 0:
        raise BaselineError(f"budget {budget!r}: every count must be positive")
    return Budget(**fields)


def sample_config(rng: np.random.Generator, algo: str) -> dict[str, Any]:
    """One draw from the authors' hyperparameter space (reference §2.7)."""
    minibatches = 1 if algo == "ppo-lstm" else int(2 ** rng.integers(0, int(np.log2(MAX_MLP_MINIBATCHES)) + 1))
    return {
        "learning_rate": float(rng.uniform(5e-6, 3e-3)),
        "ent_coef": float(rng.choice([0.0, 0.01, 0.05, 0.1])),
        "n_epochs": int(rng.choice(np.linspace(3, 36, 50).astype(int))),
        "clip_range": float(rng.choice([0.1, 0.2, 0.3])),
        "nminibatches": minibatches,
    }


def make_vec_env(env_name: str, split: SplitSpec = "train", seed: int = 0, n_envs: int = N_ENVS):
    """A Stable-Baselines3 ``VecEnv`` of ``n_envs`` RL episodes stepped in one JAX call."""
    from gymnasium import spaces
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    class JaxVecEnv(VecEnv):
        """``VecEnv`` over :class:`nsrl.baselines.rl_envs.VecCore` (auto-reset inside JAX)."""

        def __init__(self) -> None:
            self.core = VecCore(env_name, n_envs, split, seed)
            obs_space = spaces.Box(-np.inf, np.inf, (self.core.obs_dim,), np.float32)
            act_space = spaces.Box(self.core.action_low, self.core.action_high)
            super().__init__(n_envs, obs_space, act_space)
            self._actions = None

        def reset(self):
            return self.core.reset()

        def step_async(self, actions):
            self._actions = np.asarray(actions, np.float32)

        def step_wait(self):
            obs, terminal_obs, reward, terminated, truncated, safety, goal = self.core.step(self._actions)
            dones = terminated | truncated
            infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
            for i in np.flatnonzero(dones):
                infos[i] = {"terminal_observation": terminal_obs[i].astype(np.float32),
                            "TimeLimit.truncated": bool(truncated[i]),
                            "is_success": bool(safety[i] <= 0.05 and goal[i] < 0.1)}
            return obs.astype(np.float32), reward.astype(np.float32), dones, infos

        def close(self):
            pass

        def get_attr(self, attr_name, indices=None):
            return [getattr(self, attr_name)] * len(self._indices(indices))

        def set_attr(self, attr_name, value, indices=None):
            setattr(self, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            return [getattr(self, method_name)(*args, **kwargs)] * len(self._indices(indices))

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._indices(indices))

        def _indices(self, indices):
            if indices is None:
                return range(self.num_envs)
            return [indices] if isinstance(indices, int) else indices

    return JaxVecEnv()


INSTALL_HINT = 'pip install -e ".[baselines]" torch==2.13.0'


def _algo_class(algo: str):
    if algo not in ALGOS:
        raise BaselineError(f"unknown algorithm {algo!r}; known: {', '.join(ALGOS)}")
    try:
        if algo == "ppo":
            from stable_baselines3 import PPO
            return PPO
        from sb3_contrib import RecurrentPPO
        return RecurrentPPO
    except ImportError as exc:
        raise BaselineError(f"{algo} needs the baselines extra ({exc.name} is missing): {INSTALL_HINT}") from None


def train(algo: str, env_name: str, config: Mapping[str, Any], timesteps: int, seed: int,
          split: SplitSpec = "train", path: Path | None = None):
    """Train one PPO / RecurrentPPO model; saved to ``path`` (a ``.zip``) when given."""
    cls = _algo_class(algo)
    import torch

    torch.set_num_threads(1)
    env = make_vec_env(env_name, split, seed)
    lr = float(config["learning_rate"])
    # 2048 samples per update; a budget below that (the smoke test) shortens the rollout.
    n_steps = int(min(N_STEPS, max(16, int(timesteps) // N_ENVS)))
    batch = max(1, n_steps * N_ENVS // int(config["nminibatches"]))
    kwargs: dict[str, Any] = dict(
        learning_rate=lambda progress: lr * progress,  # linear annealing, as ppo2
        n_steps=n_steps, batch_size=batch, n_epochs=int(config["n_epochs"]),
        gamma=0.99, gae_lambda=0.95, clip_range=float(config["clip_range"]),
        ent_coef=float(config["ent_coef"]), seed=seed, verbose=0, device="cpu",
    )
    if algo == "ppo":
        kwargs["policy_kwargs"] = {"net_arch": [64, 64], "activation_fn": torch.nn.Tanh}
        policy = "MlpPolicy"
    else:
        kwargs["policy_kwargs"] = {"lstm_hidden_size": 128, "n_lstm_layers": 1}
        policy = "MlpLstmPolicy"
    model = cls(policy, env, **kwargs)
    # A logger with no outputs: without one, stable-baselines3 makes an empty SB3-<date>
    # directory in the system temp directory on every learn() call.
    from stable_baselines3.common.logger import Logger

    model.set_logger(Logger(folder=None, output_formats=[]))
    model.learn(total_timesteps=int(timesteps))
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        model.save(str(path))
    return model


def load(algo: str, path: Path):
    """Load a model saved by :func:`train`."""
    return _algo_class(algo).load(str(path), device="cpu")


def policy_fn(model, algo: str):
    """The model as a deterministic batched policy for :func:`rl_envs.evaluate_policy`."""
    import torch

    torch.set_num_threads(1)  # small batches: threads only contend on a shared machine
    if algo == "ppo":
        return lambda obs, start: model.predict(obs, deterministic=True)[0]
    state = {"lstm": None}

    def act(obs: np.ndarray, start: np.ndarray) -> np.ndarray:
        if start.all():
            state["lstm"] = None
        action, state["lstm"] = model.predict(obs, state=state["lstm"], episode_start=start, deterministic=True)
        return action

    return act


def evaluate(model, algo: str, env_name: str, split: SplitSpec, episodes: int, seed: int = EVAL_SEED,
             batched: bool = True) -> RLEval:
    """``episodes`` lock-step episodes of ``split`` under the RL environment's horizon.

    ``batched`` (the default) exports the actor to JAX and runs every episode in one jitted
    loop (:mod:`nsrl.baselines.jax_policy`); ``batched=False`` calls ``model.predict`` once
    per step, the reference the export is tested against.
    """
    if not batched:
        return evaluate_policy(env_name, policy_fn(model, algo), split, episodes, seed)
    from nsrl.baselines import jax_policy

    weights = jax_policy.export_policy(model)
    return evaluate_jax_policy(env_name, jax_policy.apply, weights, jax_policy.initial_carry(weights, episodes),
                               split, episodes, seed)


def run(algo: str, env_name: str, seed: int, run_dir: Path, budget: str = "default", episodes: int = 1000,
        train_split: SplitSpec = "train", test_split: SplitSpec = "test") -> dict[str, Any]:
    """Hyperparameter search, selection on the training distribution, final evaluation.

    Everything is recorded in ``run_dir/result.json``; models already in ``run_dir`` for
    this budget and training split are loaded instead of retrained.
    """
    task(env_name)  # fail early on an unknown benchmark
    plan = parse_budget(budget)
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    configs = [sample_config(rng, algo) for _ in range(plan.configs)]
    split_label = train_split if isinstance(train_split, str) else json.dumps(train_split, sort_keys=True)
    test_label = test_split if isinstance(test_split, str) else json.dumps(test_split, sort_keys=True)
    run_key = {"algo": algo, "env": env_name, "seed": seed, "plan": asdict(plan), "episodes": episodes,
               "train_split": split_label, "test_split": test_label}
    previous = _read(run_dir / "result.json")
    if previous is not None and previous.get("run_key") == run_key and Path(previous["best"]["model"]).exists():
        return {**previous, "cached": True}  # trained and evaluated already: nothing to redo
    candidates = []
    learn_seconds, cached = 0.0, True
    for i, config in enumerate(configs):
        for j in range(plan.seeds):
            train_seed = seed * 1000 + j
            stem = run_dir / f"config{i}_seed{j}"
            record = _read(stem.with_suffix(".json"))
            key = {"algo": algo, "env": env_name, "timesteps": plan.timesteps, "config": config,
                   "train_seed": train_seed, "train_split": split_label}
            if record is not None and record.get("key") == key and stem.with_suffix(".zip").exists():
                model = load(algo, stem.with_suffix(".zip"))
            else:
                cached = False
                t0 = time.perf_counter()
                model = train(algo, env_name, config, plan.timesteps, train_seed, train_split, stem.with_suffix(".zip"))
                seconds = time.perf_counter() - t0
                select = evaluate(model, algo, env_name, train_split, SELECT_EPISODES, seed=EVAL_SEED + 1)
                record = {"key": key, "train_seconds": seconds, "select": select.to_dict()}
                stem.with_suffix(".json").write_text(json.dumps(record, indent=2) + "\n")
            learn_seconds += record["train_seconds"]
            candidates.append((record["select"]["success"], record["select"]["mean_return"], i, j, model))
    candidates.sort(key=lambda c: (c[0], c[1]), reverse=True)
    _, _, best_i, best_j, best = candidates[0]
    summaries = {"train": evaluate(best, algo, env_name, train_split, episodes),
                 "test": evaluate(best, algo, env_name, test_split, episodes)}
    result = {
        "run_key": run_key,
        "method": algo, "env": env_name, "seed": seed, "budget": budget, "budget_plan": asdict(plan),
        "train_split": split_label, "test_split": test_label,
        "episodes": episodes, "learn_seconds": learn_seconds, "cached": cached,
        "best": {"config": configs[best_i], "config_index": best_i, "seed_index": best_j,
                 "model": str(run_dir / f"config{best_i}_seed{best_j}.zip")},
        "candidates": [{"config_index": c[2], "seed_index": c[3], "select_success": c[0], "select_return": c[1]}
                       for c in candidates],
        "train": summaries["train"].to_dict(), "test": summaries["test"].to_dict(),
        "date": datetime.date.today().isoformat(),
        "machine": f"{platform.machine()}, Python {platform.python_version()}",
    }
    (run_dir / "result.json").write_text(json.dumps(result, indent=2, default=float) + "\n")
    return result


def _read(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None

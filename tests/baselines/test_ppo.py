"""PPO and PPO-LSTM wiring with a tiny budget: train, save, load (cache), evaluate."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="the baselines extra is not installed: "
                    'pip install -e ".[baselines]" torch==2.13.0')
pytest.importorskip("sb3_contrib", reason="the baselines extra is not installed: "
                    'pip install -e ".[baselines]" torch==2.13.0')

from nsrl.baselines import ppo  # noqa: E402
from nsrl.bench.methods import METHODS  # noqa: E402

TINY = "timesteps=256,configs=1,seeds=1"


@pytest.mark.parametrize("algo,env_name", [("ppo", "car"), ("ppo-lstm", "car"),
                                           ("ppo", "cartpole"), ("ppo-lstm", "cartpole")])
def test_train_save_load_evaluate(tmp_path, algo: str, env_name: str) -> None:
    import nsrl.baselines  # noqa: F401  (registers the methods)

    first = METHODS[algo](env_name, 0, tmp_path, TINY, 8)
    assert not first.cached and first.wall_s > 0
    assert 0.0 <= first.train_success <= 1.0 and 0.0 <= first.test_success <= 1.0
    assert (tmp_path / "config0_seed0.zip").exists()
    result = json.loads((tmp_path / "result.json").read_text())
    assert result["test"]["episodes"] == 8 and result["budget_plan"]["timesteps"] == 256
    again = METHODS[algo](env_name, 0, tmp_path, TINY, 8)
    assert again.cached and again.wall_s == 0.0
    assert again.train_success == first.train_success and again.test_success == first.test_success
    (tmp_path / "result.json").unlink()  # the model is reused, the evaluation redone
    third = METHODS[algo](env_name, 0, tmp_path, TINY, 8)
    assert third.cached and third.test_success == first.test_success
    model = ppo.load(algo, tmp_path / "config0_seed0.zip")
    obs = np.zeros((3, ppo.make_vec_env(env_name, n_envs=1).observation_space.shape[0]), np.float32)
    action = ppo.policy_fn(model, algo)(obs, np.ones(3, bool))
    assert action.shape[0] == 3


def test_training_leaves_nothing_in_the_temp_directory(tmp_path, monkeypatch) -> None:
    import tempfile

    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    ppo.train("ppo", "car", ppo.sample_config(np.random.default_rng(0), "ppo"), 64, seed=0)
    # (torch may keep its own fixed cache directory there; that is not per run)
    assert [p.name for p in scratch.iterdir() if p.name.startswith("SB3-")] == []


def test_budget_parsing() -> None:
    assert ppo.parse_budget("smoke").timesteps == 512
    b = ppo.parse_budget("timesteps=2e4,configs=3")
    assert (b.timesteps, b.configs, b.seeds) == (20000, 3, ppo.BUDGETS["default"].seeds)
    for bad in ("huge", "timesteps=0", "epochs=3"):
        with pytest.raises(ppo.BaselineError):
            ppo.parse_budget(bad)


def test_hyperparameters_come_from_the_authors_space() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        c = ppo.sample_config(rng, "ppo")
        assert 5e-6 <= c["learning_rate"] <= 3e-3 and c["ent_coef"] in (0.0, 0.01, 0.05, 0.1)
        assert 3 <= c["n_epochs"] <= 36 and c["clip_range"] in (0.1, 0.2, 0.3)
        assert c["nminibatches"] in (1, 2, 4, 8, 16, 32)
    assert ppo.sample_config(rng, "ppo-lstm")["nminibatches"] == 1

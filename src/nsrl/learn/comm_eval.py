"""Evaluating communication policies as in thesis Fig. 7-2 (reference §9).

For each test setting of a task, ``episodes`` test episodes run the full horizon in
evaluation mode (no dropout). Per episode the metrics are

* ``loss``: the per-step loss averaged over the horizon, ``(1/T) Σ_t L_t`` (a sum over
  agents for the formation tasks), plus the task's ``report_offset`` — for unlabeled goals
  that is ``10 + loss``, the soft number of uncovered goals that the thesis plots;
* ``max_in_degree`` / ``max_out_degree``: at every step the largest number of senders any
  receiver listens to / of receivers any sender talks to (attention weight > 1e-6),
  averaged over steps and rounds;
* the named parts of the loss, averaged over steps the same way.

The summary of a task is the unweighted mean over settings of the per-setting means; its
error is ``sqrt(mean over settings of the per-setting variance over episodes)`` (population
variance), as in the original plots. Episode ``e`` of the ``s``-th setting uses the key
``fold_in(fold_in(key(seed), s), e)``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.errors import UserInputError
from nsrl.learn.comm_baselines import BaselineMask, MaskFn
from nsrl.learn.comm_rollout import run_episode
from nsrl.models.transformer import CommTransformer

Array = jax.Array


@dataclass
class MetricSummary:
    """Mean and spread of one metric."""

    mean: float
    std: float


@dataclass
class SettingResult:
    """Metrics of one test setting (``setting`` is None for the training distribution)."""

    setting: str | None
    episodes: int
    metrics: dict[str, MetricSummary]


@dataclass
class CommEvaluation:
    """All test settings of one task and their summary."""

    task: str
    baseline: str
    degree_bound: int
    settings: list[SettingResult]
    summary: dict[str, MetricSummary] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)

    def to_text(self) -> str:
        """A small table: one line per setting, then the summary."""
        names = list(self.summary)
        width = max(len("setting"), *(len(str(s.setting or "random")) for s in self.settings), len("mean"))
        head = f"{self.task}  baseline {self.baseline}  (d0 = {self.degree_bound})"
        lines = [head, "  ".join(["setting".ljust(width)] + [n.rjust(17) for n in names])]
        for s in self.settings:
            cells = [f"{s.metrics[n].mean:9.3f} ±{s.metrics[n].std:6.3f}" for n in names]
            lines.append("  ".join([str(s.setting or "random").ljust(width)] + cells))
        cells = [f"{self.summary[n].mean:9.3f} ±{self.summary[n].std:6.3f}" for n in names]
        lines.append("  ".join(["mean".ljust(width)] + cells))
        return "\n".join(lines)


def evaluate_comm(env: MultiAgentEnv, model: CommTransformer, baseline: str,
                  degree_bound: int | None = None, episodes: int | None = None,
                  seed: int = 0, mask_fn: MaskFn | None = None) -> CommEvaluation:
    """Evaluate ``model`` with a baseline's attention mask on every test setting of ``env``.

    ``mask_fn`` replaces the named baseline's mask by any mask function (an attention
    program, a decision tree); ``baseline`` is then only the label of the result.
    """
    episodes = env.test_episodes if episodes is None else episodes
    if episodes < 1:
        raise UserInputError(f"episodes must be at least 1, got {episodes}")
    bound = env.comm_defaults.degree_bound if degree_bound is None else degree_bound
    mask = BaselineMask(baseline, bound) if mask_fn is None else mask_fn
    root = jax.random.PRNGKey(seed)
    results = []
    for index, setting in enumerate(env.test_settings):
        keys = jax.vmap(lambda e: jax.random.fold_in(jax.random.fold_in(root, index), e))(
            jnp.arange(episodes))
        setting_array = None if setting is None else env.setting_array(setting)
        per_episode = _evaluate_episodes(model, env, mask, keys, setting_array)
        order = ["loss", "max_in_degree", "max_out_degree"]
        order += sorted(set(per_episode) - set(order))
        metrics = {name: MetricSummary(float(np.mean(per_episode[name])), float(np.std(per_episode[name])))
                   for name in order}
        results.append(SettingResult(setting, episodes, metrics))
    summary = {
        name: MetricSummary(float(np.mean([r.metrics[name].mean for r in results])),
                            math.sqrt(float(np.mean([r.metrics[name].std ** 2 for r in results]))))
        for name in results[0].metrics
    }
    return CommEvaluation(env.name, baseline, bound, results, summary)


@eqx.filter_jit
def _evaluate_episodes(model: CommTransformer, env: MultiAgentEnv, mask: MaskFn,
                       keys: Array, setting: Array | None) -> dict[str, Array]:
    def one(key: Array) -> dict[str, Array]:
        k_params, k_episode = jax.random.split(key)
        params = env.sample_params(k_params, setting)
        stats = run_episode(model, env, mask, params, k_episode, train=False)
        metrics = {"loss": stats.loss / env.horizon + env.report_offset,
                   "max_in_degree": stats.max_in_degree,
                   "max_out_degree": stats.max_out_degree}
        metrics.update({name: total / env.horizon for name, total in stats.components.items()})
        return metrics

    return jax.vmap(one)(keys)

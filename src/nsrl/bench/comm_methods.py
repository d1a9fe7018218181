"""The registry of communication methods that ``nsrl bench comm`` compares (thesis Fig. 7-2).

A method is one bar group of Figure 7-2: it gets a :class:`CommContext` for one task and a
training budget (episodes), obtains the transformer it needs through
:meth:`CommContext.trained` — which trains it into a run directory, or reuses the model
already there, so that re-running a table never retrains — and returns the
:class:`~nsrl.learn.comm_eval.CommEvaluation` of its communication policy on the task's
test settings together with what it cost.

The baselines of thesis §7.5 that need no program synthesis are registered here:
``tf-full``, ``hard-attn`` (the tf-full model with top-d0 attention), ``dist`` and
``no-comm``. A method built on the teacher — an attention program (``prog``,
``prog-retrained`` of :mod:`nsrl.learn.attention_pipeline`) — registers itself with
``uses="tf-full"`` and calls ``ctx.trained("tf-full", episodes)`` for the teacher, then
builds its mask function and evaluates with ``ctx.evaluate``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import jax

from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.errors import UserInputError
from nsrl.learn import comm_checkpoint
from nsrl.learn.comm_baselines import BaselineMask, MaskFn
from nsrl.learn.comm_eval import CommEvaluation, MetricSummary, SettingResult, evaluate_comm
from nsrl.learn.comm_teacher import CommTeacher, CommTeacherConfig
from nsrl.models.transformer import CommTransformer

#: the training seeds of the original run scripts (reference §12)
TRAIN_SEEDS = {"random-cross": 2, "random-grid": 5, "random-grid-noisy": 5, "unlabeled-goals": 2}


@dataclass
class TrainedModel:
    """A transformer trained (or loaded) for one (task, baseline, budget, seed)."""

    model: CommTransformer
    state: dict[str, Any]
    directory: Path
    cached: bool
    #: wall-clock seconds of the training recorded in the checkpoint (all sessions together)
    train_seconds: float
    #: process CPU seconds of the training done by this invocation (None when loaded)
    train_cpu_seconds: float | None = None


@dataclass
class CommRow:
    """One row of the table: a method's evaluation at one training budget."""

    method: str
    task: str
    train_episodes: int
    evaluation: CommEvaluation
    model_dir: str
    train_seconds: float
    cached: bool
    eval_cached: bool = False
    extra: dict[str, Any] = field(default_factory=dict)
    #: the evaluated transformer and communication policy (for plots; not serialised)
    model: CommTransformer | None = field(default=None, repr=False)
    mask_fn: MaskFn | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "task": self.task, "train_episodes": self.train_episodes,
                "model_dir": self.model_dir, "train_seconds": self.train_seconds, "cached": self.cached,
                "eval_cached": self.eval_cached, "extra": self.extra, "evaluation": self.evaluation.to_dict()}


class CommContext:
    """What a method may use for one task: training with caching, and evaluation.

    ``root`` is the task's directory in the bench output; models live in
    ``root/models/<baseline>-<episodes>ep-seed<seed>`` (``nsrl train-comm`` directories),
    and every (method, budget) row has ``root/<method>-<episodes>ep/`` for its evaluation
    and plots.
    """

    def __init__(self, env: MultiAgentEnv, root: Path, train_seed: int, eval_episodes: int | None,
                 eval_seed: int = 0, log: Callable[[str], None] = print, progress: bool = False,
                 reevaluate: bool = False) -> None:
        self.env = env
        self.root = root
        self.train_seed = train_seed
        self.eval_episodes = env.test_episodes if eval_episodes is None else eval_episodes
        self.eval_seed = eval_seed
        self.log = log
        self.progress = progress
        self.reevaluate = reevaluate
        self._trained: dict[tuple[str, int], TrainedModel] = {}

    def model_dir(self, baseline: str, episodes: int) -> Path:
        """Where the ``baseline`` model with this budget is (or will be) trained."""
        return self.root / "models" / f"{baseline}-{episodes}ep-seed{self.train_seed}"

    def row_dir(self, method: str, episodes: int) -> Path:
        """The directory of one row's evaluation and plots."""
        return self.root / f"{method}-{episodes}ep"

    def trained(self, baseline: str, episodes: int) -> TrainedModel:
        """The ``baseline`` transformer after ``episodes`` training episodes.

        A finished checkpoint with exactly this budget is loaded as is; one with fewer
        episodes (an interrupted run) is resumed; one with more, or trained with other
        settings, is an error — the directory name carries the budget, so that only happens
        when a directory was copied in by hand.
        """
        memo = (baseline, episodes)
        if memo in self._trained:
            return self._trained[memo]
        directory = self.model_dir(baseline, episodes)
        teacher = CommTeacher(CommTeacherConfig(baseline=baseline, episodes=episodes,
                                                checkpoint_every=max(50, episodes // 20)))
        target = teacher.total_episodes(self.env)
        resume = comm_checkpoint.has_checkpoint(directory)
        if resume:
            state = comm_checkpoint.read_state(directory)
            self._check_state(state, teacher, directory)
            done = int(state["episodes_done"])
            if done > target:
                raise UserInputError(f"{directory} holds {done} trained episodes, more than the "
                                     f"{target} of its name; rename or remove it")
            if done == target:
                model, state = comm_checkpoint.load_model(directory)
                result = TrainedModel(model, state, directory, True, float(state.get("elapsed_seconds", 0.0)))
                self._trained[memo] = result
                return result
            self.log(f"{self.env.name} {baseline}: resuming {directory} at {done} of {target} episodes")
        else:
            self.log(f"{self.env.name} {baseline}: training {target} episodes into {directory}")
        cpu = time.process_time()
        teacher.fit(self.env, seed=self.train_seed, checkpoint_dir=directory, resume=resume,
                    callback=self._progress_callback(baseline, target))
        cpu = time.process_time() - cpu
        model, state = comm_checkpoint.load_model(directory)
        result = TrainedModel(model, state, directory, False, float(state.get("elapsed_seconds", 0.0)), cpu)
        self._trained[memo] = result
        return result

    def evaluate(self, method: str, episodes: int, model: CommTransformer, baseline: str,
                 degree_bound: int | None = None, mask_fn: MaskFn | None = None,
                 key_extra: dict[str, Any] | None = None) -> tuple[CommEvaluation, bool]:
        """Evaluate on the test settings; reuses ``<row>/eval.json`` when it is for the same model.

        Returns the evaluation and whether it came from the cache. ``key_extra`` is more
        that must match for a cached evaluation to count (e.g. a program's file hash).
        """
        path = self.row_dir(method, episodes) / "eval.json"
        key = {"task": self.env.name, "baseline": baseline, "degree_bound": degree_bound,
               "eval_episodes": self.eval_episodes, "eval_seed": self.eval_seed,
               "model": _fingerprint(model), **(key_extra or {})}
        if not self.reevaluate and path.is_file():
            try:
                saved = json.loads(path.read_text())
                if saved.get("key") == key:
                    return evaluation_from_dict(saved["evaluation"]), True
            except (ValueError, KeyError, TypeError):
                pass
        result = evaluate_comm(self.env, model, baseline, degree_bound, self.eval_episodes,
                               self.eval_seed, mask_fn=mask_fn)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"key": key, "evaluation": result.to_dict()}, indent=2) + "\n")
        return result, False

    def _check_state(self, state: dict[str, Any], teacher: CommTeacher, directory: Path) -> None:
        expected = {"task": self.env.name, "baseline": teacher.config.baseline, "seed": self.train_seed,
                    "degree_bound": teacher.mask(self.env).degree_bound,
                    "model": teacher.transformer_config(self.env).to_dict()}
        for name, value in expected.items():
            if state.get(name) != value:
                raise UserInputError(f"{directory} was trained with {name} = {state.get(name)!r}, "
                                     f"this table needs {value!r}; remove it or choose another --out")
        saved = state.get("teacher", {})
        for name in ("batch_size", "learning_rate"):
            if saved.get(name) != getattr(teacher.config, name):
                raise UserInputError(f"{directory} was trained with {name} = {saved.get(name)!r}, "
                                     f"this table needs {getattr(teacher.config, name)!r}")

    def _progress_callback(self, baseline: str, total: int) -> Callable[[Any], None] | None:
        if not self.progress:
            return None
        from tqdm import tqdm

        bar = tqdm(total=total, unit="ep", desc=f"{self.env.name} {baseline}")

        def update(p: Any) -> None:
            bar.n = p.episodes_done
            bar.set_postfix(loss=f"{p.loss_per_step:.2f}")  # also redraws the bar
            if p.episodes_done >= p.episodes_total:
                bar.close()
        return update


def _fingerprint(model: CommTransformer) -> float:
    """A cheap identity of a model's parameters (their sum of absolute values)."""
    import equinox as eqx
    import jax.numpy as jnp

    leaves = jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))
    return round(float(sum(jnp.sum(jnp.abs(x)) for x in leaves)), 5)


def evaluation_from_dict(data: dict[str, Any]) -> CommEvaluation:
    """The inverse of :meth:`CommEvaluation.to_dict`."""
    def metrics(d: dict[str, Any]) -> dict[str, MetricSummary]:
        return {name: MetricSummary(float(m["mean"]), float(m["std"])) for name, m in d.items()}
    settings = [SettingResult(s["setting"], int(s["episodes"]), metrics(s["metrics"])) for s in data["settings"]]
    return CommEvaluation(data["task"], data["baseline"], int(data["degree_bound"]), settings,
                          metrics(data["summary"]))


class CommMethod(Protocol):
    def __call__(self, ctx: CommContext, episodes: int) -> CommRow:
        """Train (or reuse) what the method needs with ``episodes`` episodes and evaluate it."""


@dataclass(frozen=True)
class CommMethodSpec:
    """A registered method: its function and the trained baseline whose budget it follows."""

    name: str
    run: CommMethod
    uses: str


COMM_METHODS: dict[str, CommMethodSpec] = {}


def register_comm_method(name: str, uses: str | None = None) -> Callable[[CommMethod], CommMethod]:
    """Decorator: make ``name`` available to ``nsrl bench comm --methods``.

    ``uses`` names the trained model whose budget a method shares (``hard-attn`` and the
    attention programs use the ``tf-full`` teacher); default: the method itself.
    """

    def wrap(fn: CommMethod) -> CommMethod:
        COMM_METHODS[name] = CommMethodSpec(name, fn, uses or name)
        return fn

    return wrap


def _row(ctx: CommContext, method: str, episodes: int, trained: TrainedModel, evaluation: CommEvaluation,
         eval_cached: bool, mask_fn: MaskFn, **extra: Any) -> CommRow:
    done = int(trained.state["episodes_done"])
    info = {"train_seed": ctx.train_seed, "eval_episodes": ctx.eval_episodes, "eval_seed": ctx.eval_seed,
            "episodes_per_second": done / trained.train_seconds if trained.train_seconds > 0 else None,
            "train_cpu_seconds": trained.train_cpu_seconds, **extra}
    return CommRow(method, ctx.env.name, episodes, evaluation, str(trained.directory), trained.train_seconds,
                   trained.cached, eval_cached, info, trained.model, mask_fn)


def _trained_baseline(name: str) -> CommMethod:
    def run(ctx: CommContext, episodes: int) -> CommRow:
        trained = ctx.trained(name, episodes)
        bound = int(trained.state.get("degree_bound", ctx.env.comm_defaults.degree_bound))
        evaluation, cached = ctx.evaluate(name, episodes, trained.model, name, bound)
        return _row(ctx, name, episodes, trained, evaluation, cached, BaselineMask(name, bound))
    run.__doc__ = f"The {name} baseline: a transformer trained with its own mask, evaluated with it."
    return run


for _name in ("tf-full", "dist", "no-comm"):
    register_comm_method(_name)(_trained_baseline(_name))


@register_comm_method("hard-attn", uses="tf-full")
def hard_attention(ctx: CommContext, episodes: int) -> CommRow:
    """The tf-full teacher at test time with each receiver keeping its d0 highest scores."""
    trained = ctx.trained("tf-full", episodes)
    bound = ctx.env.comm_defaults.degree_bound
    evaluation, cached = ctx.evaluate("hard-attn", episodes, trained.model, "hard-attn", bound)
    return _row(ctx, "hard-attn", episodes, trained, evaluation, cached, BaselineMask("hard-attn", bound),
                trained_as="tf-full")

"""The registry of communication methods that ``nsrl bench comm`` compares (thesis Fig. 7-2).

A method is one bar group of Figure 7-2: it gets a :class:`CommContext` for one task and a
training budget (episodes), obtains the transformer it needs through
:meth:`CommContext.trained` — which trains it into a run directory, or reuses the model
already there, so that re-running a table never retrains — and returns the
:class:`~nsrl.learn.comm_eval.CommEvaluation` of its communication policy on the task's
test settings together with what it cost.

The baselines of thesis §7.5 are registered here: ``tf-full``, ``hard-attn`` (the tf-full
model with top-d0 attention), ``dist`` and ``no-comm``, and the methods built on the
tf-full teacher by :mod:`nsrl.learn.attention_pipeline`: ``prog`` and ``det-prog`` (an
attention program synthesised by MCMC, with and without ``random`` rules), ``dt`` (a
decision tree fitted to the hardened teacher attention), each also ``…-retrained`` (the
transformer retrained with that communication policy in place). A method built on the
teacher registers itself with ``uses="tf-full"`` and calls ``ctx.trained("tf-full",
episodes)`` for the teacher, then builds its mask function and evaluates with
``ctx.evaluate``.

A synthesised program (or tree) is kept in
``root/programs/<base>-<episodes>ep-seed<seed>-<digest>/`` (``synthesis.json`` with the
settings and costs, ``program.json`` / ``program.txt`` or ``tree.json`` / ``tree.npz``), the
digest naming the synthesis settings (:class:`ProgramBudget`); the retrained model is its
``retrained-<N>ep/`` subdirectory. ``prog-retrained`` reuses the synthesis of ``prog``, and
a rerun of the table with the same settings neither synthesises nor retrains again.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import jax

from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.errors import UserInputError
from nsrl.learn import comm_checkpoint
from nsrl.learn.attention_pipeline import (
    Communication,
    build_communication,
    load_communication,
    retrain_communication,
)
from nsrl.learn.attention_retrain import RETRAIN_EPISODES
from nsrl.learn.attention_synth import LAMBDA_GRID, RULES_GRID, SynthConfig
from nsrl.learn.comm_baselines import BaselineMask, MaskFn
from nsrl.learn.comm_eval import CommEvaluation, MetricSummary, SettingResult, evaluate_comm
from nsrl.learn.comm_teacher import CommTeacher, CommTeacherConfig
from nsrl.models.transformer import CommTransformer

#: the training seeds of the original run scripts (reference §12)
TRAIN_SEEDS = {"random-cross": 2, "random-grid": 5, "random-grid-noisy": 5, "unlabeled-goals": 2}


class ProgramBudgetError(UserInputError):
    """A ``--synth`` entry is malformed or asks for an impossible synthesis budget."""


@dataclass(frozen=True)
class ProgramBudget:
    """What the program methods may spend (``nsrl bench comm --synth``); defaults: the thesis's.

    ``steps`` MCMC proposals per synthesis (all chains together), over a dataset of
    ``rollouts`` teacher rollouts with ``states`` evenly spaced states kept per rollout;
    ``restarts`` parallel chains; ``retrain`` episodes of retraining (thesis §5.2: 10000,
    300, 1000). ``lam`` and ``rules`` are the grids of λ̃ and K (§7.6: {0.3, 0.5, 0.7, 1.0}
    and {2, …, 5}); with more than one value in either, every grid point is synthesised and
    the one with the lowest loss on ``validation`` training-distribution episodes is kept
    (cross-validation), otherwise the single values are used. The tree baseline hardens
    the teacher's attention with ``k`` = the single ``rules`` value, or the task's degree
    bound d0 when ``rules`` is a grid. ``seed`` seeds the dataset, the chains and the
    retraining.
    """

    steps: int = 10_000
    rollouts: int = 300
    states: int = 10
    restarts: int = 4
    retrain: int = RETRAIN_EPISODES
    lam: tuple[float, ...] = LAMBDA_GRID
    rules: tuple[int, ...] = RULES_GRID
    validation: int = 20
    seed: int = 0

    @classmethod
    def parse(cls, entries: Sequence[str], base: ProgramBudget | None = None) -> ProgramBudget:
        """Apply ``KEY=VALUE[,KEY=VALUE…]`` entries to ``base`` (grids: values joined by ``/``)."""
        budget = base or cls()
        known = [f.name for f in budget.__dataclass_fields__.values()]
        changes: dict[str, Any] = {}
        for entry in entries:
            for item in (part for part in entry.split(",") if part):
                name, eq, value = item.partition("=")
                if not eq or name not in known:
                    raise ProgramBudgetError(f"--synth {item!r}: expected KEY=VALUE with KEY one of "
                                             f"{', '.join(known)}")
                try:
                    if name == "lam":
                        changes[name] = tuple(float(v) for v in value.split("/"))
                    elif name == "rules":
                        changes[name] = tuple(int(v) for v in value.split("/"))
                    else:
                        changes[name] = int(value)
                except ValueError:
                    kind = "numbers joined by /" if name in ("lam", "rules") else "an integer"
                    raise ProgramBudgetError(f"--synth {item!r}: {name} must be {kind}") from None
        budget = replace(budget, **changes)
        budget.validate()
        return budget

    def validate(self) -> None:
        """Raise :class:`ProgramBudgetError` for an impossible budget."""
        for name in ("steps", "rollouts", "states", "restarts", "retrain", "validation"):
            if getattr(self, name) < 1:
                raise ProgramBudgetError(f"--synth: {name} must be at least 1, got {getattr(self, name)}")
        if self.seed < 0:
            raise ProgramBudgetError(f"--synth: seed must be non-negative, got {self.seed}")
        if self.steps < self.restarts:
            raise ProgramBudgetError(f"--synth: steps ({self.steps}) must be at least restarts ({self.restarts})")
        if not self.lam or not all(x >= 0 for x in self.lam):
            raise ProgramBudgetError(f"--synth: lam values must be non-negative, got {self.lam}")
        if not self.rules or min(self.rules) < 1:
            raise ProgramBudgetError(f"--synth: rules values must be at least 1, got {self.rules}")

    @property
    def cross_validation(self) -> bool:
        """Whether λ̃ and K are chosen over a grid (thesis §7.6)."""
        return len(self.lam) > 1 or len(self.rules) > 1

    def config(self, method: str) -> SynthConfig:
        """The :class:`SynthConfig` of ``method``'s synthesis (the grid points override λ̃ and K)."""
        single = not self.cross_validation
        return SynthConfig(steps=self.steps, rollouts=self.rollouts, states_per_rollout=self.states,
                           restarts=self.restarts, lam=self.lam[0] if single else None,
                           rules=self.rules[0] if len(self.rules) == 1 else None,
                           allow_random=method != "det-prog")

    def describe(self) -> str:
        """One line for ``results.md``."""
        grid = lambda xs: "{" + ", ".join(f"{x:g}" for x in xs) + "}" if len(xs) > 1 else f"{xs[0]:g}"  # noqa: E731
        text = (f"{self.steps} MCMC proposals ({self.restarts} chains) over {self.rollouts} teacher rollouts × "
                f"{self.states} states; λ̃ = {grid(self.lam)}, K = {grid(self.rules)}")
        if self.cross_validation:
            text += f" (cross-validated on {self.validation} episodes per grid point)"
        return text + f"; {self.retrain} retraining episodes; seed {self.seed}"


#: tiny synthesis for ``--budget smoke`` (tests)
SMOKE_PROGRAM_BUDGET = ProgramBudget(steps=4, rollouts=2, states=2, restarts=2, retrain=4, lam=(0.5,),
                                     rules=(2,), validation=1)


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
                 reevaluate: bool = False, programs: ProgramBudget | None = None) -> None:
        self.env = env
        #: the synthesis budget of the program methods
        self.programs = programs or ProgramBudget()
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


# -- methods built on the teacher by the attention pipeline (thesis §5.2, §7.5) -----------------

def _synthesis_key(ctx: CommContext, base: str, trained: TrainedModel) -> dict[str, Any]:
    """Everything the saved program (or tree) of ``base`` depends on."""
    b = ctx.programs
    key: dict[str, Any] = {"method": base, "task": ctx.env.name, "teacher": trained.directory.name,
                           "teacher_model": _fingerprint(trained.model), "rollouts": b.rollouts,
                           "states_per_rollout": b.states, "seed": b.seed}
    if base == "dt":  # no search: only the hardening's k matters
        key["k"] = b.rules[0] if len(b.rules) == 1 else ctx.env.comm_defaults.degree_bound
    else:
        key.update(steps=b.steps, restarts=b.restarts, lam=list(b.lam), rules=list(b.rules))
        if b.cross_validation:
            key["validation_episodes"] = b.validation
    return key


def program_directory(ctx: CommContext, base: str, episodes: int, key: dict[str, Any]) -> Path:
    """``root/programs/<base>-<episodes>ep-seed<seed>-<digest of key>``."""
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:8]
    return ctx.root / "programs" / f"{base}-{episodes}ep-seed{ctx.train_seed}-{digest}"


def synthesised(ctx: CommContext, base: str, episodes: int,
                trained: TrainedModel) -> tuple[Communication, Path, dict[str, Any], bool]:
    """The program (or tree) of ``base`` for this teacher: loaded when saved with this key, else built.

    Returns it, its directory, its ``synthesis.json`` record (settings, details, timings)
    and whether it was loaded.
    """
    key = _synthesis_key(ctx, base, trained)
    directory = program_directory(ctx, base, episodes, key)
    record_path = directory / "synthesis.json"
    if record_path.is_file():
        record = json.loads(record_path.read_text())
        if record.get("key") == key:
            return load_communication(directory, base), directory, record, True
    b = ctx.programs
    ctx.log(f"{ctx.env.name} {base}: synthesising from {trained.directory} into {directory}")
    config = b.config(base)
    if base == "dt":
        config = replace(config, rules=key["k"])
    communication = build_communication(
        ctx.env, trained.model, base, config, directory, seed=b.seed,
        cross_validation=b.cross_validation and base != "dt", lams=b.lam, rules=b.rules,
        validation_episodes=b.validation, progress=ctx.progress, log=ctx.log,
        provenance={"teacher": str(trained.directory)})
    record = {"key": key, "budget": asdict(b), "details": communication.details, "timings": communication.timings}
    # written last: its presence marks a finished synthesis
    record_path.write_text(json.dumps(record, indent=2, default=_plain) + "\n")
    return communication, directory, json.loads(record_path.read_text()), False


def retrained(ctx: CommContext, communication: Communication, directory: Path,
              trained: TrainedModel) -> tuple[CommTransformer, Path, float, bool]:
    """The teacher retrained with ``communication`` in place: loaded when finished, else trained.

    Returns the model, its directory, the retraining's wall-clock seconds and whether it
    was loaded.
    """
    episodes = ctx.programs.retrain
    target = directory / f"retrained-{episodes}ep"
    if comm_checkpoint.has_checkpoint(target):
        state = comm_checkpoint.read_state(target)
        if state.get("complete") and int(state.get("episodes_done", -1)) == episodes:
            model, state = comm_checkpoint.load_model(target)
            return model, target, float(state.get("elapsed_seconds", 0.0)), True
    ctx.log(f"{ctx.env.name} {communication.method}-retrained: retraining {episodes} episodes into {target}")
    model, seconds = retrain_communication(ctx.env, trained.model, communication, episodes, target, trained.state,
                                           seed=ctx.programs.seed, progress=ctx.progress,
                                           provenance={"retrained_from": str(trained.directory),
                                                       "synthesis": directory.name})
    return model, target, seconds, False


def _plain(x: Any) -> Any:
    if hasattr(x, "item"):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def _pipeline_method(name: str) -> CommMethod:
    base = name.removesuffix("-retrained")
    is_retrained = base != name

    def run(ctx: CommContext, episodes: int) -> CommRow:
        trained = ctx.trained("tf-full", episodes)
        communication, directory, record, synth_cached = synthesised(ctx, base, episodes, trained)
        model, model_dir, retrain_seconds, retrain_cached = trained.model, trained.directory, None, True
        if is_retrained:
            model, model_dir, retrain_seconds, retrain_cached = retrained(ctx, communication, directory, trained)
        bound = ctx.env.comm_defaults.degree_bound
        evaluation, eval_cached = ctx.evaluate(
            name, episodes, model, name, bound, mask_fn=communication.mask,
            key_extra={"synthesis": directory.name, "retrain": ctx.programs.retrain if is_retrained else None})
        row_dir = ctx.row_dir(name, episodes)
        details, timings = record.get("details", {}), record.get("timings", {})
        info: dict[str, Any] = {
            "trained_as": "tf-full", "program_dir": str(directory),
            "synthesis_seconds": timings.get("synthesis_seconds"), "dataset_seconds": timings.get("dataset_seconds"),
            "mcmc_steps": details.get("proposals", 0), "dataset_states": details.get("dataset_states"),
            "synthesis_cached": synth_cached, "synthesis_budget": record.get("budget"),
        }
        if "chosen" in details:
            info["chosen"] = details["chosen"]
        row_dir.mkdir(parents=True, exist_ok=True)
        if communication.program is not None:
            shutil.copyfile(directory / "program.txt", row_dir / "program.txt")
            info["program_json"] = str(directory / "program.json")
        else:
            info["trees"] = [{"depth": f["depth"], "validation_accuracy": f["validation_accuracy"]}
                             for f in details.get("trees", ())]
        if is_retrained:
            info.update(retrain_seconds=retrain_seconds, retrain_episodes=ctx.programs.retrain,
                        retrain_cached=retrain_cached)
        row = _row(ctx, name, episodes, trained, evaluation, eval_cached, communication.mask, **info)
        row.model, row.model_dir = model, str(model_dir)
        row.cached = trained.cached and synth_cached and retrain_cached
        return row

    kind = {"prog": "an attention program", "det-prog": "a deterministic attention program (argmax rules only)",
            "dt": "the decision tree fitted to the hardened teacher attention"}[base]
    run.__doc__ = (f"The tf-full teacher with {kind} choosing whom each agent hears"
                   + (", retrained with it in place." if is_retrained else "."))
    return run


#: the methods that synthesise a program or fit a tree (they spend a :class:`ProgramBudget`)
PROGRAM_METHODS = ("prog", "prog-retrained", "det-prog", "det-prog-retrained", "dt", "dt-retrained")
for _name in PROGRAM_METHODS:
    register_comm_method(_name, uses="tf-full")(_pipeline_method(_name))

# the RL baseline of thesis §7.7.1 (communication decisions as actions, policy gradient)
from nsrl.learn.comm_rl import rl_comm_method as _rl_comm_method  # noqa: E402

register_comm_method("rl-comm")(_rl_comm_method)

"""``nsrl bench comm-study``: generalization, noisy communication and attention maps (thesis §7.7).

The studies evaluate models that ``nsrl bench comm`` already trained; nothing is trained
here unless ``allow_training`` is set (tests). Every method comes from the registry
:data:`nsrl.bench.comm_methods.COMM_METHODS`, so a method registered later (an attention
program, ``prog-retrained``) is studied without changes here: its ``run`` is called on a
:class:`StudyContext` that finds the cached models and evaluations under
``OUT/<task>/``, and the transformer and mask function of the row it returns are what the
studies evaluate.

* **Generalization** (§7.7.4, Figs. 7-7/7-8): random-grid with ``N`` agents per group for
  every ``N`` of a list (or one size per group, e.g. ``2,10,20``), built with
  :class:`~nsrl.envs.multiagent.random_grid.RandomGrid`'s ``group_sizes``; loss, loss per
  agent and the maximum in-/out-degree, each the mean over the test settings ± the pooled
  standard deviation over test episodes (:func:`~nsrl.learn.comm_eval.evaluate_comm`).
* **Noisy communication** (§7.7.4, Fig. 7-9): the same task with every link failing with
  probability ``p`` at every step, through the environment's own ``link_failure`` (the code
  path of ``random-grid-noisy``), for every ``p`` of a list.
* **Attention maps** (§7.7.2, Figs. 7-5/7-6): at one step of one test episode, the weight
  each method's receiver puts on every other agent, drawn in space and as the full
  receiver × sender matrix of every round.

Outputs go to ``OUT/<task>/studies/``: ``generalization.{json,md,png}``,
``noise.{json,md,png}``, ``attention_map.png`` and ``attention_matrix.png``.
"""

from __future__ import annotations

import datetime
import json
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import numpy as np

from nsrl.bench.comm import BudgetSpec, check_request, plotted_episode, record_positions
from nsrl.bench.comm_methods import COMM_METHODS, TRAIN_SEEDS, CommContext, ProgramBudget, TrainedModel
from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.envs.multiagent.random_grid import RandomGrid
from nsrl.errors import UserInputError
from nsrl.learn import comm_checkpoint
from nsrl.learn.comm_baselines import MaskFn
from nsrl.learn.comm_eval import CommEvaluation, MetricSummary, evaluate_comm
from nsrl.models.transformer import CommTransformer

STUDIES = ("generalization", "noise", "attention")
#: methods studied by default: the baselines that need no synthesis. A program method
#: (``prog``, ``prog-retrained``, …) is studied when named, and synthesises its program
#: unless the table already did with the same synthesis settings.
DEFAULT_METHODS = ("tf-full", "hard-attn", "dist", "no-comm")
#: agents per group of the generalization study (thesis §7.7.4: 2 to 20)
DEFAULT_GROUP_SIZES: tuple[int, ...] = (2, 4, 6, 8, 10, 12, 14, 16, 18, 20)
#: link-failure probabilities of the noisy-communication study (the thesis ran 0.5)
DEFAULT_LINK_FAILURES: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75)
#: the step of the test episode whose attention is drawn ("near the start", Fig. 7-5)
DEFAULT_ATTENTION_STEP = 10


class StudyContext(CommContext):
    """A :class:`CommContext` that only loads finished models unless ``allow_training``."""

    def __init__(self, *args: Any, allow_training: bool = False, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.allow_training = allow_training

    def trained(self, baseline: str, episodes: int) -> TrainedModel:
        directory = self.model_dir(baseline, episodes)
        if not self.allow_training:
            done = -1
            if comm_checkpoint.has_checkpoint(directory):
                done = int(comm_checkpoint.read_state(directory).get("episodes_done", -1))
            if done != episodes:
                raise UserInputError(f"no finished {baseline} model with {episodes} training episodes at "
                                     f"{directory}; train it with `nsrl bench comm` first")
        return super().trained(baseline, episodes)


@dataclass
class StudyModel:
    """One method's trained transformer and communication policy."""

    method: str
    train_episodes: int
    model: CommTransformer = field(repr=False)
    mask_fn: MaskFn = field(repr=False)
    degree_bound: int
    model_dir: str

    @property
    def label(self) -> str:
        return f"{self.method} ({self.train_episodes} ep)"


@dataclass
class StudyPoint:
    """One method evaluated at one value of the varied quantity."""

    method: str
    train_episodes: int
    value: Any  # group sizes (list of 3) or link-failure probability
    active_agents: int
    metrics: dict[str, MetricSummary]


@dataclass
class StudyResult:
    """All points of one study, with what produced them."""

    study: str
    task: str
    varied: str
    eval_episodes: int
    eval_seed: int
    points: list[StudyPoint]
    meta: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


# -- input -------------------------------------------------------------------------------

def parse_group_sizes(entry: int | str | Sequence[int]) -> tuple[int, ...]:
    """``N`` (every group) or ``A,B,C`` (left, mid, right) as three positive group sizes."""
    if isinstance(entry, int):
        values: list[Any] = [entry]
    elif isinstance(entry, str):
        values = [v for v in entry.replace("-", ",").split(",") if v.strip()]
    else:
        values = list(entry)
    try:
        sizes = tuple(int(v) for v in values)
    except (TypeError, ValueError):
        raise UserInputError(f"agents per group {entry!r}: expected N or A,B,C with integers") from None
    if len(sizes) == 1:
        sizes = sizes * 3
    if len(sizes) != 3 or min(sizes) < 1:
        raise UserInputError(f"agents per group {entry!r}: expected N ≥ 1 or three sizes A,B,C ≥ 1")
    return sizes


def check_link_failure(p: float) -> float:
    """``p`` as a float in [0, 1], else :class:`UserInputError`."""
    try:
        value = float(p)
    except (TypeError, ValueError):
        raise UserInputError(f"link-failure probability {p!r} is not a number") from None
    if not 0.0 <= value <= 1.0:  # also rejects NaN
        raise UserInputError(f"link-failure probability must be in [0, 1], got {p!r}")
    return value


def variant(env: MultiAgentEnv, group_sizes: Sequence[int] | None = None,
            link_failure: float | None = None) -> MultiAgentEnv:
    """``env`` with other group sizes (random-grid only) and/or another link-failure probability.

    The variant is built from ``env``'s own class, so horizon, test settings and degree
    bound stay those of ``env``. Equal requests give the same object, so that evaluations
    on it share their compiled functions (the environment is a static argument of the jit).
    """
    p = env.link_failure if link_failure is None else check_link_failure(link_failure)
    kwargs: dict[str, Any] = {"degree_bound": env.comm_defaults.degree_bound}
    root = _VARIANT_ROOTS.get(id(env), env.name)
    if isinstance(env, RandomGrid):
        sizes = env.group_sizes if group_sizes is None else parse_group_sizes(group_sizes)
        kwargs["group_sizes"] = sizes
        name = f"{root}[{'-'.join(map(str, sizes))} agents, p={p:g}]"
    elif group_sizes is not None:
        raise UserInputError(f"{env.name}: the number of agents per group can only be varied on random-grid")
    else:
        name = f"{root}[p={p:g}]"
    memo = (type(env), name, kwargs["degree_bound"])
    if memo not in _VARIANTS:
        # p = 1 breaks every link: a uniform draw in [0, 1) is never ≥ 1 (training refuses it)
        made = type(env)(name=name, link_failure=p, **kwargs)
        _VARIANTS[memo] = made
        _VARIANT_ROOTS[id(made)] = root
    return _VARIANTS[memo]


_VARIANTS: dict[tuple[Any, ...], MultiAgentEnv] = {}
_VARIANT_ROOTS: dict[int, str] = {}


def active_agents(env: MultiAgentEnv, seed: int = 0) -> int:
    """Real agents of the first test setting's first episode (fixed per random-grid variant)."""
    setting = env.test_settings[0]
    params = env.sample_params(jax.random.PRNGKey(seed), setting)
    return int(np.asarray(params["agent_mask"]).sum())


# -- models ------------------------------------------------------------------------------

def load_models(env: MultiAgentEnv, methods: Sequence[str], root: Path, budgets: BudgetSpec | None = None,
                train_seed: int | None = None, table_eval_episodes: int | None = None, eval_seed: int = 0,
                allow_training: bool = False, log: Callable[[str], None] = print,
                programs: ProgramBudget | None = None) -> list[StudyModel]:
    """The transformer and mask function of every (method, budget) from the registry.

    ``root`` is the task's directory of a ``nsrl bench comm`` output (``OUT/<task>``).
    ``table_eval_episodes`` should be that table's test episodes and ``programs`` its
    synthesis budget, so that each method finds its saved evaluation (and a program method
    its synthesis) instead of computing them again (defaults: the task's, the thesis's).
    """
    budgets = budgets or BudgetSpec()
    check_request([env], methods)
    budgets.check([env.name], methods)
    seed = TRAIN_SEEDS.get(env.name, 0) if train_seed is None else train_seed
    ctx = StudyContext(env, root, seed, table_eval_episodes, eval_seed, log=log, allow_training=allow_training,
                       programs=programs)
    models = []
    for method in methods:
        for episodes in budgets.episodes(env, method):
            row = COMM_METHODS[method].run(ctx, episodes)
            if row.model is None or row.mask_fn is None:
                log(f"{env.name} {method}: the method returned no model and mask function; skipped")
                continue
            models.append(StudyModel(method, episodes, row.model, row.mask_fn, row.evaluation.degree_bound,
                                     row.model_dir))
    return models


# -- studies -----------------------------------------------------------------------------

def _point(model: StudyModel, env: MultiAgentEnv, value: Any, episodes: int, seed: int) -> StudyPoint:
    evaluation: CommEvaluation = evaluate_comm(env, model.model, model.method, model.degree_bound, episodes,
                                               seed, mask_fn=model.mask_fn)
    agents = active_agents(env, seed)
    metrics = {name: evaluation.summary[name] for name in ("loss", "max_in_degree", "max_out_degree")}
    loss = evaluation.summary["loss"]
    # the formation loss is a sum over agents (reference §2.4); per agent it compares across sizes
    metrics["loss_per_agent"] = MetricSummary(loss.mean / agents, loss.std / agents)
    return StudyPoint(model.method, model.train_episodes, value, agents, metrics)


def generalization_study(env: MultiAgentEnv, models: Sequence[StudyModel],
                         group_sizes: Sequence[int | str | Sequence[int]] = DEFAULT_GROUP_SIZES,
                         episodes: int | None = None, seed: int = 0,
                         log: Callable[[str], None] = print) -> StudyResult:
    """Evaluate every model on ``env`` with each entry of ``group_sizes`` agents per group."""
    sizes = [parse_group_sizes(s) for s in group_sizes]
    if not sizes:
        raise UserInputError("generalization study: no group size given")
    envs = [variant(env, group_sizes=s) for s in sizes]  # validates before any evaluation
    episodes = _episodes(env, episodes)
    points = []
    for s, e in zip(sizes, envs):
        for m in models:
            t0 = time.perf_counter()
            points.append(_point(m, e, list(s), episodes, seed))
            log(f"generalization {m.label} {'-'.join(map(str, s))} per group: {_summary(points[-1])} "
                f"({time.perf_counter() - t0:.0f} s)")
    return StudyResult("generalization", env.name, "agents per group", episodes, seed, points)


def noise_study(env: MultiAgentEnv, models: Sequence[StudyModel],
                link_failures: Sequence[float] = DEFAULT_LINK_FAILURES, episodes: int | None = None,
                seed: int = 0, log: Callable[[str], None] = print) -> StudyResult:
    """Evaluate every model on ``env`` with each link failing with each probability ``p``."""
    probabilities = [check_link_failure(p) for p in link_failures]
    if not probabilities:
        raise UserInputError("noise study: no link-failure probability given")
    episodes = _episodes(env, episodes)
    points = []
    for p in probabilities:
        e = variant(env, link_failure=p)
        for m in models:
            t0 = time.perf_counter()
            points.append(_point(m, e, p, episodes, seed))
            log(f"noise {m.label} p = {p:g}: {_summary(points[-1])} ({time.perf_counter() - t0:.0f} s)")
    return StudyResult("noise", env.name, "link-failure probability", episodes, seed, points)


def _episodes(env: MultiAgentEnv, episodes: int | None) -> int:
    episodes = env.test_episodes if episodes is None else episodes
    if episodes < 1:
        raise UserInputError(f"test episodes must be at least 1, got {episodes}")
    return episodes


def _summary(point: StudyPoint) -> str:
    m = point.metrics
    return (f"loss {m['loss'].mean:.2f} ± {m['loss'].std:.2f} ({m['loss_per_agent'].mean:.3f} per agent), "
            f"max in {m['max_in_degree'].mean:.2f}, max out {m['max_out_degree'].mean:.2f}")


# -- attention maps ------------------------------------------------------------------------

def attention_snapshot(env: MultiAgentEnv, model: StudyModel, step: int = DEFAULT_ATTENTION_STEP,
                       eval_seed: int = 0) -> dict[str, np.ndarray]:
    """Positions and attention ``(R, N, N)`` at ``step`` of the plotted test episode.

    The episode is the one :func:`nsrl.bench.comm.write_trajectory_plot` draws (episode 0
    of the last test setting, as the evaluation draws it), and the step uses the keys of
    :func:`nsrl.learn.comm_rollout.run_episode`, so the attention is what the evaluation saw.
    """
    if not 0 <= step < env.horizon:
        raise UserInputError(f"attention step must be in [0, {env.horizon - 1}], got {step}")
    params, key = plotted_episode(env, eval_seed)
    positions = record_positions(model.model, env, model.mask_fn, params, key)
    state = jax.numpy.asarray(positions[step])
    attention = _attention_at(model.model, env, model.mask_fn, params, state,
                              jax.random.split(key, env.horizon)[step])
    return {"positions": np.asarray(state), "attention": np.asarray(attention),
            "agent_mask": np.asarray(params["agent_mask"]), "group": np.asarray(params["group"]),
            "goals": np.asarray(params["goals"])}


@eqx.filter_jit
def _attention_at(model: CommTransformer, env: MultiAgentEnv, mask_fn: MaskFn, params: dict,
                  state: jax.Array, step_key: jax.Array) -> jax.Array:
    """Attention ``(R, N, N)`` of one evaluation step (the key use of ``run_episode``)."""
    k_obs, k_links, k_mask, _ = jax.random.split(step_key, 4)
    obs = env.observe(k_obs, state, params)
    mask = mask_fn(k_mask, state, obs, params, env.links(k_links, params))
    return model(obs.node, obs.edge, mask, key=None)[1]


def write_attention_maps(env: MultiAgentEnv, models: Sequence[StudyModel], out: Path, receiver: int = 0,
                         step: int = DEFAULT_ATTENTION_STEP, eval_seed: int = 0) -> list[Path]:
    """``attention_map.png`` (one receiver, in space) and ``attention_matrix.png`` (Fig. 7-5)."""
    from nsrl.viz.attention_maps import AttentionPanel, plot_attention_maps, plot_attention_matrices

    if not 0 <= receiver < env.max_agents:
        raise UserInputError(f"receiver must be an agent slot in [0, {env.max_agents - 1}], got {receiver}")
    out.mkdir(parents=True, exist_ok=True)
    panels = []
    for m in models:
        snap = attention_snapshot(env, m, step, eval_seed)
        if not snap["agent_mask"][receiver]:
            raise UserInputError(f"receiver {receiver} is not a real agent in the plotted episode")
        panels.append(AttentionPanel(m.label, snap["positions"], snap["attention"], snap["agent_mask"],
                                     snap["group"], snap["goals"], soft=m.method == "tf-full"))
    title = f"{env.name}, step {step} of the plotted test episode"
    return [plot_attention_maps(panels, receiver, out / "attention_map.png", title=title),
            plot_attention_matrices(panels, out / "attention_matrix.png", title=title)]


# -- outputs -------------------------------------------------------------------------------

def _value_label(value: Any) -> str:
    if isinstance(value, list):
        return str(value[0]) if len(set(value)) == 1 else "-".join(map(str, value))
    return f"{value:g}"


def study_markdown(result: StudyResult) -> str:
    """The Markdown table of one study."""
    figure = {"generalization": "Figs. 7-7/7-8", "noise": "Fig. 7-9"}[result.study]
    lines = [f"# {result.task}: {result.study} study (thesis §7.7.4, {figure})", ""]
    meta = result.meta
    if meta.get("command"):
        lines.append(f"Command: `{meta['command']}`")
    if meta.get("date"):
        lines.append(f"Date: {meta['date']}; machine: {meta.get('machine', '')}; "
                     f"wall time {meta.get('seconds', 0):.0f} s.")
    lines += [f"Test episodes per setting: {result.eval_episodes} (seed {result.eval_seed}); loss: per-step "
              "loss averaged over the horizon, mean over test settings ± √(mean per-setting variance over "
              "episodes); degrees averaged over steps.", "",
              f"| method | training episodes | {result.varied} | agents | loss | loss per agent | "
              "max in-degree | max out-degree |", "|---|---|---|---|---|---|---|---|"]
    for p in result.points:
        m = p.metrics
        lines.append(f"| {p.method} | {p.train_episodes} | {_value_label(p.value)} | {p.active_agents} | "
                     f"{m['loss'].mean:.2f} ± {m['loss'].std:.2f} | "
                     f"{m['loss_per_agent'].mean:.3f} ± {m['loss_per_agent'].std:.3f} | "
                     f"{m['max_in_degree'].mean:.2f} ± {m['max_in_degree'].std:.2f} | "
                     f"{m['max_out_degree'].mean:.2f} ± {m['max_out_degree'].std:.2f} |")
    return "\n".join(lines) + "\n"


def write_study(result: StudyResult, out: Path, plot: bool = True) -> list[Path]:
    """``<study>.json``, ``<study>.md`` and (with ``plot``) the line plot ``<study>.png``."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{result.study}.json", out / f"{result.study}.md"]
    paths[0].write_text(json.dumps(result.to_dict(), indent=2, default=float) + "\n")
    paths[1].write_text(study_markdown(result))
    if plot:
        from nsrl.viz.attention_maps import plot_study_lines

        if result.study == "generalization":
            # the line plot shows the uniform sizes; asymmetric ones are in the table
            xs = [(float(p.value[0]), p) for p in result.points if len(set(p.value)) == 1]
            metrics = ("loss", "loss_per_agent", "max_in_degree", "max_out_degree")
        else:
            xs = [(float(p.value), p) for p in result.points]
            metrics = ("loss", "max_in_degree", "max_out_degree")
        lines: dict[str, dict[str, list[tuple[float, MetricSummary]]]] = {k: {} for k in metrics}
        for x, p in xs:
            for k in metrics:
                lines[k].setdefault(f"{p.method} ({p.train_episodes} ep)", []).append((x, p.metrics[k]))
        if xs:
            paths.append(plot_study_lines(lines, result.varied, out / f"{result.study}.png",
                                          title=f"{result.task}: {result.study}"))
    return paths


def run_studies(task: str | MultiAgentEnv, methods: Sequence[str], out: Path, studies: Sequence[str] = STUDIES,
                budgets: BudgetSpec | None = None, group_sizes: Sequence[Any] = DEFAULT_GROUP_SIZES,
                link_failures: Sequence[float] = DEFAULT_LINK_FAILURES, eval_episodes: int | None = None,
                eval_seed: int = 0, train_seed: int | None = None, table_eval_episodes: int | None = None,
                receiver: int = 0, attention_step: int = DEFAULT_ATTENTION_STEP, plots: bool = True,
                allow_training: bool = False, command: str = "", programs: ProgramBudget | None = None,
                log: Callable[[str], None] = print) -> dict[str, Any]:
    """Run the requested studies on the models of ``out/<task>/models``; returns what was written.

    Input is checked before anything is loaded or evaluated.
    """
    unknown = [s for s in studies if s not in STUDIES]
    if unknown or not studies:
        raise UserInputError(f"unknown study {', '.join(unknown) or '(none)'}; known: {', '.join(STUDIES)}")
    (env,) = check_request([task], methods)
    if "generalization" in studies:
        if not isinstance(env, RandomGrid):
            raise UserInputError(f"the generalization study needs random-grid, not {env.name}")
        for s in group_sizes:
            parse_group_sizes(s)
    if "noise" in studies:
        for p in link_failures:
            check_link_failure(p)
    if eval_episodes is not None and eval_episodes < 1:
        raise UserInputError(f"--eval-episodes must be at least 1, got {eval_episodes}")
    root = out / env.name
    target = root / "studies"
    models = load_models(env, methods, root, budgets, train_seed, table_eval_episodes, eval_seed,
                         allow_training, log, programs)
    if not models:
        raise UserInputError("no method gave a model to study")
    meta = {"command": command, "date": datetime.date.today().isoformat(),
            "machine": f"{platform.machine()}, Python {platform.python_version()}, JAX {jax.__version__}",
            "models": [{"method": m.method, "train_episodes": m.train_episodes, "model_dir": m.model_dir,
                        "degree_bound": m.degree_bound} for m in models]}
    written: dict[str, Any] = {}
    for study in studies:
        t0 = time.perf_counter()
        if study == "attention":
            written[study] = write_attention_maps(env, models, target, receiver, attention_step, eval_seed)
            continue
        if study == "generalization":
            result = generalization_study(env, models, group_sizes, eval_episodes, eval_seed, log)
        else:
            result = noise_study(env, models, link_failures, eval_episodes, eval_seed, log)
        result.meta = {**meta, "seconds": time.perf_counter() - t0}
        written[study] = write_study(result, target, plots)
        log(f"wrote {', '.join(str(p) for p in written[study])}")
    return written

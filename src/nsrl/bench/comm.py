"""``nsrl bench comm``: the multi-agent communication table of thesis Figure 7-2.

For every task and method (from :data:`nsrl.bench.comm_methods.COMM_METHODS`) and every
training budget, the method's transformer is trained into ``OUT/<task>/models/`` — or the
model already there is reused, so a rerun of the table does not retrain — and evaluated on
the task's test settings (reference §9: 20 episodes per formation setting, 100 episodes
for unlabeled goals; mean ± the pooled standard deviation over episodes of the loss
averaged over the horizon, and of the maximum in- and out-degree of the communication
graph averaged over the horizon). Outputs:

* ``OUT/results.md`` and ``OUT/results.json`` (rewritten after every row);
* ``OUT/comm_bars.png``: per task, loss bars on the left axis and max in-/out-degree bars
  on the right axis, tf-full's degrees omitted (thesis Fig. 7-2);
* ``OUT/<task>/<method>-<N>ep/trajectory.png``: one test episode (episode 0 of the last
  test setting of the evaluation), start positions as circles, goals as crosses, every
  agent's path thin and one agent per group drawn solid (thesis Fig. 1-4a);
* for the program methods, ``OUT/<task>/<method>-<N>ep/program.txt`` (thesis Fig. 1-4d) and
  ``rules.png``: every rule's filter region and map scores around one receiver at the first
  step of that episode (thesis Fig. 1-5, :mod:`nsrl.viz.rule_regions`).

Rows are ordered as in Figure 7-2's groups: tf-full, hard-attn, dist, dt, dt-retrained,
det-prog, det-prog-retrained, prog, prog-retrained, other registered methods, no-comm.

Budgets: ``default`` trains each baseline for the task's own default (10k episodes; dist
5000 / 5000 / 10000 as the original) and evaluates with the task's test episodes;
``smoke`` trains 4 episodes and evaluates 2 per setting (for tests). ``episodes`` entries
override the training budget: ``N`` for everything, ``TASK=N``, ``TASK/METHOD=N``, each
with possibly several comma-separated budgets (one row per budget). The program methods'
synthesis budget is a :class:`~nsrl.bench.comm_methods.ProgramBudget` (``--synth``; the
thesis's numbers by default, tiny ones with ``smoke``).
"""

from __future__ import annotations

import datetime
import json
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from nsrl.bench.comm_methods import (
    COMM_METHODS,
    PROGRAM_METHODS,
    SMOKE_PROGRAM_BUDGET,
    TRAIN_SEEDS,
    CommContext,
    CommRow,
    ProgramBudget,
)
from nsrl.envs.multiagent import make, names
from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.errors import UserInputError
from nsrl.learn.comm_baselines import MaskFn
from nsrl.models.transformer import CommTransformer
from nsrl.programs.attention import AttentionProgram

#: the three tasks of Figure 7-2, in its order
TASKS = ("random-cross", "random-grid", "unlabeled-goals")
#: the methods of Figure 7-2, in the order of its bar groups (the default of ``--methods``)
METHODS = ("tf-full", "hard-attn", "dist", "dt", "dt-retrained", "det-prog", "det-prog-retrained", "prog",
           "prog-retrained", "no-comm")
BUDGETS = ("default", "smoke")
SMOKE_TRAIN_EPISODES = 4
SMOKE_EVAL_EPISODES = 2


class BudgetSpec:
    """Training budgets per (task, method) from ``--episodes`` entries (see the module doc)."""

    def __init__(self, entries: Sequence[str] = (), budget: str = "default") -> None:
        if budget not in BUDGETS:
            raise UserInputError(f"unknown budget {budget!r}; known: {', '.join(BUDGETS)}")
        self.budget = budget
        self.rules: dict[str, list[int]] = {}
        for entry in entries:
            target, _, values = entry.rpartition("=")
            try:
                counts = [int(v) for v in values.split(",") if v]
            except ValueError:
                counts = []
            if not counts or min(counts) < 1:
                raise UserInputError(f"--episodes {entry!r}: expected N, TASK=N or TASK/METHOD=N "
                                     "with positive integers N (comma-separated for several)")
            self.rules[target or "*"] = counts

    def check(self, tasks: Sequence[str], methods: Sequence[str]) -> None:
        """Raise :class:`UserInputError` for a rule naming an unknown task or method."""
        for target in self.rules:
            if target == "*":
                continue
            task, _, method = target.partition("/")
            if task not in tasks:
                raise UserInputError(f"--episodes {target}=…: task {task!r} is not in this table "
                                     f"({', '.join(tasks)})")
            if method and method not in COMM_METHODS:
                raise UserInputError(f"--episodes {target}=…: unknown method {method!r}")

    def episodes(self, env: MultiAgentEnv, method: str) -> list[int]:
        """The training budgets of ``method`` on ``env``."""
        uses = COMM_METHODS[method].uses
        for target in (f"{env.name}/{method}", f"{env.name}/{uses}", env.name, "*"):
            if target in self.rules:
                return self.rules[target]
        if self.budget == "smoke":
            return [SMOKE_TRAIN_EPISODES]
        defaults = env.comm_defaults
        return [defaults.dist_episodes if uses == "dist" else defaults.episodes]

    def eval_episodes(self, env: MultiAgentEnv, override: int | None) -> int:
        """Test episodes per setting."""
        if override is not None:
            return override
        return SMOKE_EVAL_EPISODES if self.budget == "smoke" else env.test_episodes


def check_request(tasks: Sequence[str | MultiAgentEnv], methods: Sequence[str]) -> list[MultiAgentEnv]:
    """The environments of ``tasks``; raises :class:`UserInputError` for unknown names."""
    if not tasks:
        raise UserInputError("no task given")
    if not methods:
        raise UserInputError("no method given")
    for name in methods:
        if name not in COMM_METHODS:
            raise UserInputError(f"unknown method {name!r}; known: {', '.join(COMM_METHODS)}")
    envs = [t if isinstance(t, MultiAgentEnv) else make(t) for t in tasks]
    return envs


def run_comm(tasks: Sequence[str | MultiAgentEnv], methods: Sequence[str], out: Path,
             budgets: BudgetSpec | None = None, eval_episodes: int | None = None, eval_seed: int = 0,
             train_seeds: dict[str, int] | None = None, plots: bool = True, progress: bool = False,
             reevaluate: bool = False, log: Callable[[str], None] = print, command: str = "",
             programs: ProgramBudget | None = None) -> list[CommRow]:
    """Train or reuse, evaluate, tabulate and plot every (task, method, budget); returns the rows.

    ``tasks`` are names or environment objects (tests pass shortened variants);
    ``train_seeds`` maps a task name to its training seed (default: the original's, 0 for
    tasks it did not have); ``programs`` is the synthesis budget of the program methods
    (default: the thesis's, or the smoke budget's with ``budgets.budget == "smoke"``).
    """
    budgets = budgets or BudgetSpec()
    envs = check_request(tasks, methods)
    budgets.check([e.name for e in envs], methods)
    if eval_episodes is not None and eval_episodes < 1:
        raise UserInputError(f"--eval-episodes must be at least 1, got {eval_episodes}")
    out.mkdir(parents=True, exist_ok=True)
    seeds = {**TRAIN_SEEDS, **(train_seeds or {})}
    if programs is None:
        programs = SMOKE_PROGRAM_BUDGET if budgets.budget == "smoke" else ProgramBudget()
    programs.validate()
    uses_programs = any(m in PROGRAM_METHODS for m in methods)
    started = time.perf_counter()
    rows: list[CommRow] = []
    for env in envs:
        ctx = CommContext(env, out / env.name, seeds.get(env.name, 0), budgets.eval_episodes(env, eval_episodes),
                          eval_seed, log=log, progress=progress, reevaluate=reevaluate, programs=programs)
        for method in methods:
            for episodes in budgets.episodes(env, method):
                t0 = time.perf_counter()
                row = COMM_METHODS[method].run(ctx, episodes)
                row.extra["bench_seconds"] = time.perf_counter() - t0
                if plots and row.model is not None and row.mask_fn is not None:
                    plot = write_trajectory_plot(env, row.model, row.mask_fn,
                                                 ctx.row_dir(method, episodes) / "trajectory.png", eval_seed,
                                                 title=f"{env.name}, {method} ({episodes} training episodes)")
                    row.extra["plots"] = [str(plot.relative_to(out))]
                    if row.extra.get("program_json"):
                        rules = write_rule_plot(env, AttentionProgram.load(row.extra["program_json"]),
                                                ctx.row_dir(method, episodes) / "rules.png", eval_seed,
                                                title=f"{env.name}, {method}")
                        row.extra["plots"].append(str(rules.relative_to(out)))
                rows.append(row)
                log(_line(row))
                write_results(out, rows, command, time.perf_counter() - started,
                              programs if uses_programs else None)
    if plots and rows:
        write_bar_chart(rows, out / "comm_bars.png")
    return rows


def ordered(rows: Sequence[CommRow]) -> list[CommRow]:
    """Rows by task (first appearance), then in Figure 7-2's method order, then by budget.

    Methods outside :data:`METHODS` go just before ``no-comm``, in the order they came.
    """
    tasks = list(dict.fromkeys(r.task for r in rows))
    methods = list(dict.fromkeys(r.method for r in rows))

    def rank(r: CommRow) -> tuple[int, float, int, int]:
        place = METHODS.index(r.method) if r.method in METHODS else METHODS.index("no-comm") - 0.5
        return tasks.index(r.task), place, methods.index(r.method), r.train_episodes

    return sorted(rows, key=rank)


def _line(row: CommRow) -> str:
    s = row.evaluation.summary
    return (f"{row.task} {row.method} ({row.train_episodes} ep): loss {s['loss'].mean:.3f} ± {s['loss'].std:.3f}, "
            f"max in {s['max_in_degree'].mean:.2f}, max out {s['max_out_degree'].mean:.2f}"
            + (" (model cached)" if row.cached else "") + _cost(row))


def _cost(row: CommRow) -> str:
    """What a program row's synthesis and retraining cost (empty for the other methods)."""
    x = row.extra
    if x.get("synthesis_seconds") is None:
        return ""
    dataset = x.get("dataset_seconds") or 0.0
    text = f"; synthesis {x['synthesis_seconds'] + dataset:.0f} s"
    text += f" ({x['mcmc_steps']} MCMC steps)" if x.get("mcmc_steps") else " (tree fit)"
    if x.get("retrain_seconds") is not None:
        text += f", retraining {x['retrain_seconds']:.0f} s ({x['retrain_episodes']} episodes)"
    return text


def _cell(summary: Any) -> str:
    return f"{summary.mean:.2f} ± {summary.std:.2f}"


def results_markdown(rows: Sequence[CommRow], command: str, total_seconds: float,
                     programs: ProgramBudget | None = None) -> str:
    """The Markdown table of the rows (``programs``: the synthesis budget, stated when given)."""
    lines = [
        "# Multi-agent communication (thesis Figure 7-2)",
        "",
        f"Command: `{command}`" if command else "Command: (called from Python)",
        f"Date: {datetime.date.today().isoformat()}; machine: {platform.machine()}, Python "
        f"{platform.python_version()}, JAX {jax.__version__} on {jax.default_backend().upper()}.",
        f"Total wall time of this invocation: {total_seconds:.0f} s.",
        "",
        "Loss: per-step loss averaged over the horizon (unlabeled goals: 10 + loss, the soft count of "
        "uncovered goals), mean over test settings ± √(mean per-setting variance over episodes). "
        "Degrees: maximum in-/out-degree of the communication graph, averaged over steps.",
        *([f"Program methods (synthesised from the tf-full model of the same row's budget): {programs.describe()}. "
           "Their cost (synthesis = teacher dataset + MCMC or tree fit; retraining) is in the train column, "
           "as first measured when the cached program was built.", ""] if programs is not None else [""]),
        "| task | method | training episodes | test episodes per setting | loss | max in-degree "
        "| max out-degree | train s (episodes/s) | model cached |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in ordered(rows):
        s = r.evaluation.summary
        rate = r.extra.get("episodes_per_second")
        train = f"{r.train_seconds:.0f} ({rate:.1f})" if rate else f"{r.train_seconds:.0f}"
        if r.extra.get("trained_as"):
            train += f", the {r.extra['trained_as']} model"
        train += _cost(r)
        lines.append(f"| {r.task} | {r.method} | {r.train_episodes} | {r.extra.get('eval_episodes')} | "
                     f"{_cell(s['loss'])} | {_cell(s['max_in_degree'])} | {_cell(s['max_out_degree'])} | "
                     f"{train} | {'yes' if r.cached else 'no'} |")
    return "\n".join(lines) + "\n"


def write_results(out: Path, rows: Sequence[CommRow], command: str, total_seconds: float,
                  programs: ProgramBudget | None = None) -> None:
    """Write ``results.json`` and ``results.md`` into ``out``."""
    meta = {"command": command, "date": datetime.date.today().isoformat(),
            "machine": f"{platform.machine()}, Python {platform.python_version()}, JAX {jax.__version__}",
            "total_seconds": total_seconds}
    if programs is not None:
        meta["programs"] = asdict(programs)
    records = [r.to_dict() for r in rows]
    (out / "results.json").write_text(json.dumps({"meta": meta, "results": records}, indent=2,
                                                 default=float) + "\n")
    (out / "results.md").write_text(results_markdown(rows, command, total_seconds, programs))


# -- plots ------------------------------------------------------------------------------------

def write_bar_chart(rows: Sequence[CommRow], path: Path) -> Path:
    """Thesis Fig. 7-2: per task, loss (left axis) and max in-/out-degree (right axis) per method."""
    from nsrl.viz.figures import new_figure, save_figure

    rows = ordered(rows)
    tasks = list(dict.fromkeys(r.task for r in rows))
    most = max(sum(r.task == t for r in rows) for t in tasks)
    fig = new_figure(max(4.6, 0.55 * most + 1.6) * len(tasks), 3.6)
    axes = fig.subplots(1, len(tasks), squeeze=False)[0]
    width = 0.27
    for ax, task in zip(axes, tasks):
        task_rows = [r for r in rows if r.task == task]
        several = len({r.train_episodes for r in task_rows}) > 1
        labels = [f"{r.method}\n({r.train_episodes})" if several else r.method for r in task_rows]
        x = np.arange(len(task_rows))
        loss = [r.evaluation.summary["loss"] for r in task_rows]
        ax.bar(x - width, [m.mean for m in loss], width, yerr=[m.std for m in loss], capsize=2,
               color="C0", label="loss")
        ax.set_ylim(0, 1.35 * max(m.mean + m.std for m in loss))  # room for the legend
        ax.set_ylabel("10 + loss" if task_rows[0].evaluation.task == "unlabeled-goals" else "loss")
        twin = ax.twinx()
        for offset, metric, color, label in ((0.0, "max_in_degree", "C1", "max in-degree"),
                                             (width, "max_out_degree", "C2", "max out-degree")):
            shown = [(i, r.evaluation.summary[metric]) for i, r in enumerate(task_rows) if r.method != "tf-full"]
            if shown:
                twin.bar([i + offset for i, _ in shown], [m.mean for _, m in shown], width,
                         yerr=[m.std for _, m in shown], capsize=2, color=color, label=label)
        twin.set_ylim(0, 1.35 * max([1.0] + [r.evaluation.summary[k].mean + r.evaluation.summary[k].std
                                             for r in task_rows if r.method != "tf-full"
                                             for k in ("max_in_degree", "max_out_degree")]))
        twin.set_ylabel("degree")
        many = len(task_rows) > 5
        ax.set_xticks(x, labels, fontsize=7, rotation=35 if many else 0, ha="right" if many else "center")
        ax.set_title(task)
        handles = ax.get_legend_handles_labels()[0] + twin.get_legend_handles_labels()[0]
        ax.legend(handles, [h.get_label() for h in handles], fontsize=7, loc="upper center", ncol=3)
    return save_figure(fig, path)


def record_positions(model: CommTransformer, env: MultiAgentEnv, mask_fn: MaskFn, params: dict,
                     key: jax.Array) -> np.ndarray:
    """Positions ``(T + 1, N, 2)`` of one evaluation-mode episode.

    The step is that of :func:`nsrl.learn.comm_rollout.run_episode` with the same use of
    ``key``, so the episode is the one the evaluation ran with that key.
    """
    return np.asarray(_positions(model, env, mask_fn, params, key))


@eqx.filter_jit
def _positions(model: CommTransformer, env: MultiAgentEnv, mask_fn: MaskFn, params: dict,
               key: jax.Array) -> jax.Array:
    def step(state: jax.Array, step_key: jax.Array) -> tuple[jax.Array, jax.Array]:
        k_obs, k_links, k_mask, _ = jax.random.split(step_key, 4)
        obs = env.observe(k_obs, state, params)
        mask = mask_fn(k_mask, state, obs, params, env.links(k_links, params))
        action, _ = model(obs.node, obs.edge, mask, key=None)
        next_state = env.step(state, action, params)
        return next_state, next_state

    start = env.init(params)
    _, states = jax.lax.scan(step, start, jax.random.split(key, env.horizon))
    return jnp.concatenate([start[None], states])


def plotted_episode(env: MultiAgentEnv, eval_seed: int) -> tuple[dict, jax.Array]:
    """``(params, episode key)`` of episode 0 of the last test setting, as :func:`evaluate_comm` draws it."""
    index = len(env.test_settings) - 1
    setting = env.test_settings[index]
    key = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(eval_seed), index), 0)
    k_params, k_episode = jax.random.split(key)
    return env.sample_params(k_params, None if setting is None else env.setting_array(setting)), k_episode


def write_trajectory_plot(env: MultiAgentEnv, model: CommTransformer, mask_fn: MaskFn, path: Path,
                          eval_seed: int = 0, title: str = "") -> Path:
    """Thesis Fig. 1-4a: starts (circles), goals (crosses), paths; one agent per group solid.

    Unlabeled goals has no groups: every agent's path is drawn in its own colour.
    """
    from nsrl.viz.figures import new_figure, save_figure

    params, key = plotted_episode(env, eval_seed)
    positions = record_positions(model, env, mask_fn, params, key)
    real = np.asarray(params["agent_mask"])
    group = np.asarray(params["group"])
    goals = np.asarray(params["goals"])
    fig = new_figure(4.8, 4.8)
    ax = fig.subplots()
    labelled = env.name != "unlabeled-goals"
    if labelled:
        for g in np.unique(group[real]):
            members = np.flatnonzero(real & (group == g))
            color = f"C{int(g) % 10}"
            for k, i in enumerate(members):
                ax.plot(positions[:, i, 0], positions[:, i, 1], color=color,
                        lw=1.6 if k == 0 else 0.5, alpha=1.0 if k == 0 else 0.35)
            ax.scatter(positions[0, members, 0], positions[0, members, 1], s=18, facecolors="none",
                       edgecolors=color, label=f"group {int(g)}")
            ax.scatter(goals[members, 0], goals[members, 1], s=18, marker="x", color=color)
    else:  # unassigned goals: one colour per agent, goals in black
        for i in np.flatnonzero(real):
            ax.plot(positions[:, i, 0], positions[:, i, 1], color=f"C{i % 10}", lw=1.0)
            ax.scatter(positions[0, i, 0], positions[0, i, 1], s=18, facecolors="none", edgecolors=f"C{i % 10}")
        ax.scatter(goals[:, 0], goals[:, 1], s=24, marker="x", color="k", label="goals")
    ax.set_aspect("equal")
    ax.set_title(title or env.name, fontsize=9)
    ax.legend(fontsize=7, loc="best")
    return save_figure(fig, path)


def program_snapshot(env: MultiAgentEnv, eval_seed: int = 0) -> dict[str, Any]:
    """One receiver's view at the first step of the plotted episode (:func:`plotted_episode`).

    The observation, links and step seed are drawn as :func:`record_positions` (and the
    evaluation) draw them, so a rule's pick shown from this snapshot is the pick the
    program made there. Returns the receiver's slot (the first real agent), its node
    observation, its row of relative observations and of usable links, and the step seed.
    """
    params, key = plotted_episode(env, eval_seed)
    state = env.init(params)
    k_obs, k_links, k_mask, _ = jax.random.split(jax.random.split(key, env.horizon)[0], 4)
    obs = env.observe(k_obs, state, params)
    links = np.asarray(env.links(k_links, params))
    real = np.flatnonzero(np.asarray(params["agent_mask"]))
    receiver = int(real[0])
    return {"receiver": receiver, "node": np.asarray(obs.node[receiver]), "edge": np.asarray(obs.edge[receiver]),
            "links": links[receiver], "seed": int(jax.random.bits(k_mask, (), jnp.uint32))}


def write_rule_plot(env: MultiAgentEnv, program: AttentionProgram, path: Path, eval_seed: int = 0,
                    title: str = "") -> Path:
    """Thesis Fig. 1-5 for ``program`` around the receiver of :func:`program_snapshot`."""
    from nsrl.viz.rule_regions import rule_region_figure
    from nsrl.viz.figures import save_figure

    snap = program_snapshot(env, eval_seed)
    fig = rule_region_figure(program, snap["node"], snap["edge"], snap["links"], snap["receiver"], snap["seed"],
                             title=title or env.name)
    return save_figure(fig, path)


def default_tasks() -> list[str]:
    """The tasks of Figure 7-2 that are registered."""
    known = set(names())
    return [t for t in TASKS if t in known]


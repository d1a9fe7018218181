"""``nsrl bench control``: learn the control benchmarks of thesis chapter 6 and tabulate them.

For every requested (benchmark, method, seed) the method from :data:`nsrl.bench.methods.METHODS`
learns a policy in ``OUT/<env>/<method>/seed<S>`` (or reuses the one already there) and is
evaluated on the train and test splits over ``episodes`` rollouts. The results go to
``OUT/results.json`` and ``OUT/results.md`` (rewritten after every run, so a long table can
be watched and an interrupted one resumed), with the authors' synthesis times of reference
§5.1 beside ours, and, for Acrobot and Mountain car, the goal error G and time to goal T_G
of thesis Figure 6-5, and a grouped bar chart of train and test success per benchmark and method
(``OUT/success_train.png``, ``OUT/success_test.png``, thesis Figures 6-3 and 6-4).

Budgets are per method: ``budget`` is one name for every method (``"default"``) or
whitespace-separated ``METHOD:SPEC`` entries, e.g. ``"ppo:timesteps=60000,configs=1,seeds=1
direct-opt:time_cap_s=90 default"`` (a bare entry is the budget of the methods not named).
The spec ``cached`` learns nothing: it tabulates the finished run already in the run
directory, whatever budget it was learned with, and skips the benchmark where there is none
(e.g. ``adaptive:cached`` to show adaptive runs learned elsewhere beside new baselines).
Each method's run directory is its own cache, so deleting one method's directories and
rerunning the command retrains that method only. State-machine policies also get their plots: the rollout on one train
and one test setting (trajectory, thesis Figs. 6-2, 6-6, 6-7, 6-12 to 6-15) and the action
against time.

``jobs`` (``--jobs N``) runs N of the (benchmark, method, seed) runs at once, each in its own
worker process; the runs are independent, so every policy is the one a run alone would
learn. Ctrl-C stops the workers, and rerunning the command resumes each unfinished run from
its checkpoint.
"""

from __future__ import annotations

import datetime
import json
import multiprocessing
import platform
import signal
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax

import nsrl.bench.adaptive_method  # noqa: F401  (registers the "adaptive" method)
from nsrl.bench.methods import METHODS, MethodOutcome
from nsrl.envs import Env, make
from nsrl.errors import UserInputError

#: The eight benchmarks, in the thesis' order (§6.1).
BENCHMARKS = ("car", "quad", "quad_po", "pendulum", "cartpole", "acrobot", "mountain_car", "swimmer")
#: The authors' synthesis times in seconds (reference §5.1, 10 parallel threads).
AUTHORS_SECONDS = {"car": 336, "quad_po": 1161, "pendulum": 91, "cartpole": 1119, "mountain_car": 58,
                   "acrobot": 513, "quad": 7993, "swimmer": 3133}
#: The longest learning wall time of each default run measured here (``--jobs 2`` on the
#: 2-core machine, seeds 0 and 5, session 21, BENCHMARKS.md): with several jobs the longest
#: start first, so that the swimmer, the slowest by far when it runs all its iterations, never
#: starts last. The authors' times order them otherwise (their quad took longest).
LEARN_SECONDS = {"swimmer": 1660, "acrobot": 524, "quad": 484, "quad_po": 466, "car": 201,
                 "mountain_car": 172, "cartpole": 108, "pendulum": 59}
#: Benchmarks whose goal error G and time to goal T_G are tabulated (thesis Fig. 6-5).
GOAL_BENCHMARKS = ("acrobot", "mountain_car")
#: One training and one test setting per benchmark for the plots ({} = a random draw).
PLOT_SETTINGS: dict[str, tuple[dict[str, float], dict[str, float]]] = {
    "car": ({"d": 13.0}, {"d": 11.2}),
    "pendulum": ({"mass": 1.25}, {"mass": 4.0}),
    "acrobot": ({"m1": 0.35, "m2": 0.35}, {"m1": 1.5, "m2": 1.5}),
    "mountain_car": ({"power": 7.5e-4}, {"power": 3.5e-4}),
}


def load_baselines() -> None:
    """Import :mod:`nsrl.baselines` so that its methods register themselves, if installed."""
    try:
        import nsrl.baselines  # noqa: F401
    except ImportError:
        pass


def parse_list(values: Sequence[str] | None) -> list[str]:
    """``["a,b", "c"]`` → ``["a", "b", "c"]``."""
    return [v for item in values or [] for v in item.split(",") if v]


def check_request(envs: Sequence[str], methods: Sequence[str]) -> None:
    """Raise :class:`UserInputError` for an unknown benchmark or method."""
    load_baselines()
    for name in methods:
        if name not in METHODS:
            raise UserInputError(f"unknown method {name!r}; known: {', '.join(sorted(METHODS))}")
    for name in envs:
        make(name)  # raises EnvError (a UserInputError) for an unknown env


#: Budget spec that reuses a finished run of any budget and learns nothing.
CACHED = "cached"


def parse_budgets(budget: str | Mapping[str, str], methods: Sequence[str]) -> dict[str, str]:
    """Each method's budget from ``"SPEC"`` or ``"METHOD:SPEC ... [SPEC]"`` (or a mapping)."""
    if isinstance(budget, Mapping):
        named, fallback = dict(budget), "default"
    else:
        named, fallback = {}, None
        for entry in budget.split():
            method, sep, spec = entry.partition(":")
            if not sep:
                if fallback is not None:
                    raise UserInputError(f"--budget {budget!r}: two budgets for every method "
                                         f"({fallback!r} and {entry!r})")
                fallback = entry
            elif not method or not spec:
                raise UserInputError(f"--budget entry {entry!r}: expected METHOD:SPEC")
            elif method in named:
                raise UserInputError(f"--budget: two budgets for {method!r}")
            else:
                named[method] = spec
        fallback = fallback or "default"
    unknown = sorted(set(named) - set(methods))
    if unknown:
        raise UserInputError(f"--budget names {', '.join(unknown)}, which --methods does not run")
    return {m: named.get(m, fallback) for m in methods}


def recorded_budget(run_dir: Path) -> str | None:
    """The budget of the finished run in ``run_dir`` (``learn.json`` with a policy, or a
    ``result.json`` of the RL baselines), or ``None``."""
    for name, needs in (("learn.json", "policy.json"), ("result.json", None)):
        try:
            record = json.loads((run_dir / name).read_text())
        except (OSError, ValueError):
            continue
        if isinstance(record, dict) and isinstance(record.get("budget"), str) and (
                needs is None or (run_dir / needs).exists()):
            return record["budget"]
    return None


@dataclass(frozen=True)
class ControlJob:
    """One (benchmark, method, seed) of a table: learn (or reuse), evaluate, plot."""

    env: str
    method: str
    seed: int
    run_dir: Path
    budget: str
    episodes: int
    plots: bool
    out: Path


def run_job(job: ControlJob) -> MethodOutcome:
    """Learn or reuse the policy of ``job``, evaluate it and write its plots."""
    t0 = time.perf_counter()
    outcome = METHODS[job.method](job.env, job.seed, job.run_dir, job.budget, job.episodes)
    outcome.extra["bench_seconds"] = time.perf_counter() - t0
    outcome.extra.setdefault("budget", job.budget)
    if job.plots and (job.run_dir / "policy.json").exists():
        outcome.extra["plots"] = [str(p.relative_to(job.out)) for p in
                                  write_plots(make(job.env), job.run_dir / "policy.json", job.run_dir)]
    return outcome


def _start_worker() -> None:
    """Initializer of a ``--jobs`` worker process: the parent alone handles Ctrl-C (it stops
    the workers; each run resumes from its last checkpoint), and the worker gets the
    compilation cache and the optional methods that ``nsrl`` itself would have."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from nsrl.compile_cache import enable

    enable()
    load_baselines()


def _indexed_job(item: tuple[int, ControlJob]) -> tuple[int, MethodOutcome]:
    """A ``--jobs`` worker's task. ``check_request`` ran in the parent, whose registry may
    hold methods registered at run time that a fresh worker process does not have."""
    index, job = item
    if job.method not in METHODS:
        raise UserInputError(f"method {job.method!r} is not registered in this worker process; "
                             "--jobs needs methods that register on import (or use --jobs 1)")
    return index, run_job(job)


def run_control(envs: Sequence[str], seeds: Sequence[int], methods: Sequence[str], out: Path,
                episodes: int = 1000, budget: str | Mapping[str, str] = "default", plots: bool = True,
                log: Callable[[str], None] = print, command: str = "", jobs: int = 1) -> list[MethodOutcome]:
    """Learn, evaluate and tabulate every (env, method, seed); returns the outcomes in the
    order requested.

    ``budget``: see the module docstring (one spec, ``METHOD:SPEC`` entries, or a mapping).
    ``jobs``: runs learned at once, each in its own process (1: one after another, in this
    process). With several, the benchmarks that take longest here (:data:`LEARN_SECONDS`)
    start first, so that a long one does not start last; the table keeps the request order.
    """
    if episodes <= 0:
        raise UserInputError(f"--episodes must be positive, got {episodes}")
    if jobs < 1:
        raise UserInputError(f"--jobs must be a positive integer, got {jobs}")
    check_request(envs, methods)
    budgets = parse_budgets(budget, methods)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    queue: list[ControlJob] = []
    for env_name in envs:
        for method in methods:
            for seed in seeds:
                run_dir = out / env_name / method / f"seed{seed}"
                spec = budgets[method]
                if spec == CACHED:
                    spec = recorded_budget(run_dir)
                    if spec is None:
                        log(f"{env_name} {method} seed {seed}: no finished run in {run_dir} (budget cached), skipped")
                        continue
                queue.append(ControlJob(env_name, method, seed, run_dir, spec, episodes, plots, out))
    done: dict[int, MethodOutcome] = {}

    def finished(index: int, outcome: MethodOutcome) -> None:
        done[index] = outcome
        log(_line(outcome))
        write_results(out, [done[i] for i in sorted(done)], command, time.perf_counter() - started, budgets)

    if jobs == 1 or len(queue) <= 1:
        for index, job in enumerate(queue):
            finished(index, run_job(job))
    else:
        longest_first = sorted(enumerate(queue), key=lambda item: -LEARN_SECONDS.get(item[1].env, 0))
        context = multiprocessing.get_context("spawn")  # JAX's threads do not survive a fork
        with context.Pool(min(jobs, len(queue)), initializer=_start_worker) as pool:
            # Leaving the block (Ctrl-C, or a run that raised) terminates the workers.
            for index, outcome in pool.imap_unordered(_indexed_job, longest_first):
                finished(index, outcome)
    outcomes = [done[i] for i in sorted(done)]
    if plots and outcomes:
        for path in write_charts(out, outcomes, envs, methods):
            log(f"wrote {path}")
    return outcomes


def write_charts(out: Path, outcomes: Sequence[MethodOutcome], envs: Sequence[str] | None = None,
                 methods: Sequence[str] | None = None) -> list[Path]:
    """Grouped bar charts of train and test success (thesis Figures 6-3, 6-4) into ``out``."""
    from nsrl.viz.bench_bars import plot_success_bars
    from nsrl.viz.figures import save_figure

    envs = list(envs or dict.fromkeys(o.env for o in outcomes))
    methods = list(methods or dict.fromkeys(o.method for o in outcomes))
    written = []
    for split, figure in (("train", "6-3"), ("test", "6-4")):
        fig = plot_success_bars(outcomes, split, envs, methods,
                                title=f"Success on the {split} distribution (cf. thesis Figure {figure})")
        written.append(save_figure(fig, out / f"success_{split}.png"))
    return written


def _line(o: MethodOutcome) -> str:
    learn = o.extra.get("learn_seconds", o.wall_s)
    return (f"{o.env} {o.method} seed {o.seed}: train {o.train_success:.3f}, test {o.test_success:.3f}, "
            f"learned in {learn:.1f} s" + (" (cached)" if o.cached else ""))


def write_plots(env: Env, policy_path: Path, out_dir: Path) -> list[Path]:
    """Rollout (trajectory) and action-versus-time plots on one train and one test setting."""
    from nsrl.programs.statemachine import StateMachine
    from nsrl.viz.figures import save_figure
    from nsrl.viz.rollouts import episode_figures

    machine = StateMachine.load(policy_path)
    written = []
    for i, (split, fixed) in enumerate(zip(("train", "test"), PLOT_SETTINGS.get(env.name, ({}, {})))):
        scene, actions = episode_figures(env, machine, split, fixed, jax.random.PRNGKey(100 + i),
                                         f"{env.name} [{split}]")
        written.append(save_figure(scene, out_dir / f"rollout_{split}.png"))
        written.append(save_figure(actions, out_dir / f"actions_{split}.png"))
    return written


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return "nan" if value != value else f"{value:.{digits}f}"
    return str(value)


def results_markdown(outcomes: Sequence[MethodOutcome], command: str, total_seconds: float,
                     budgets: Mapping[str, str] | None = None) -> str:
    """The Markdown results table (plus G / T_G for the goal benchmarks)."""
    lines = [
        "# Control benchmarks",
        "",
        f"Command: `{command}`" if command else "Command: (called from Python)",
        f"Date: {datetime.date.today().isoformat()}; machine: {platform.machine()}, "
        f"Python {platform.python_version()}, JAX {jax.__version__} on {jax.default_backend().upper()}.",
        f"Total wall time of this invocation: {total_seconds:.0f} s "
        f"(learning {sum(o.extra.get('learn_seconds', o.wall_s) for o in outcomes):.0f} s, "
        "counting cached runs at their original learning time).",
        "",
    ]
    if budgets:
        lines += ["Budgets: " + "; ".join(f"{m} `{b}`" for m, b in budgets.items())
                  + " (`cached`: the finished run found in the run directory, at the budget it records).", ""]
    lines += [
        "| benchmark | method | seed | budget | train success | test success | learn s (wall) | learn CPU s "
        "| iterations | authors' s (§5.1) | cached |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for o in outcomes:
        lines.append(
            f"| {o.env} | {o.method} | {o.seed} | `{o.extra.get('budget', '–')}` | {o.train_success:.3f} | "
            f"{o.test_success:.3f} | "
            f"{o.extra.get('learn_seconds', o.wall_s):.1f} | {_fmt(o.extra.get('learn_cpu_seconds'), 1)} | "
            f"{_fmt(o.extra.get('iterations'))} | "
            f"{AUTHORS_SECONDS.get(o.env, '–')} | {'yes' if o.cached else 'no'} |")
    goal_rows = [o for o in outcomes if o.env in GOAL_BENCHMARKS and o.extra.get("test_goal")]
    if goal_rows:
        lines += ["", "Goal error G (mean final goal error) and time to goal T_G (mean seconds, over the "
                  "rollouts that reached the goal; nan: none did) on the train and test splits "
                  "(thesis Fig. 6-5):", "",
                  "| benchmark | method | seed | train G | train T_G (s) | train reached | test G | test T_G (s) "
                  "| test reached |", "|---|---|---|---|---|---|---|---|---|"]
        for o in goal_rows:
            cells = []
            for split in ("train", "test"):
                g = o.extra.get(f"{split}_goal") or {}
                cells += [_fmt(g.get("G"), 4), _fmt(g.get("T_G"), 1), _fmt(g.get("reached"))]
            lines.append(f"| {o.env} | {o.method} | {o.seed} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_results(out: Path, outcomes: Sequence[MethodOutcome], command: str, total_seconds: float,
                  budgets: Mapping[str, str] | None = None) -> None:
    """Write ``results.json`` and ``results.md`` into ``out``."""
    meta = {"command": command, "date": datetime.date.today().isoformat(),
            "machine": f"{platform.machine()}, Python {platform.python_version()}, JAX {jax.__version__}",
            "total_seconds": total_seconds, "authors_seconds": AUTHORS_SECONDS, "budgets": dict(budgets or {})}
    (out / "results.json").write_text(json.dumps({"meta": meta, "results": [o.to_dict() for o in outcomes]},
                                                 indent=2, default=float) + "\n")
    (out / "results.md").write_text(results_markdown(outcomes, command, total_seconds, budgets))

"""``nsrl rollout POLICY``: run one episode, print how it went, and optionally plot it."""

from __future__ import annotations

import argparse
from collections.abc import Mapping

import jax
import numpy as np

from nsrl.cli.common import add_env_args, env_for, load_policy, parse_param
from nsrl.envs.base import GOAL_REACHED_TOL, Env
from nsrl.errors import UserInputError
from nsrl.evaluation import check_compatible, sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.rollout import Trajectory, record_rollout, verdict
from nsrl.viz.data import RolloutData, mode_runs

DEFAULT_MAX_STEPS = 20_000
SHOWN_RUNS = 12  # mode runs printed in full before the sequence is abbreviated


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rollout", help="run one rollout of a policy, print its outcome, plot it")
    p.add_argument("policy", help="policy JSON file")
    add_env_args(p)
    p.add_argument("--seed", type=int, default=0, help="seed of the parameter and initial-state draw")
    p.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help=f"stop after N steps (default: the env's cap, at most {DEFAULT_MAX_STEPS})")
    p.add_argument("--plot", metavar="FILE", help="write the rollout picture (car: the scene of Fig. 1-1)")
    p.add_argument("--actions-plot", metavar="FILE", help="write actions against time (Fig. 6-13)")
    p.set_defaults(func=run)


def episode_split(env: Env, split: str, params: list[str] | None) -> dict[str, tuple[float, float]]:
    """Ranges of ``split`` with the ``--param`` values or ranges substituted."""
    return env.resolve_split(split, dict(parse_param(p) for p in params or []))


def mode_sequence(rollout: RolloutData) -> str:
    """``m0 0.84s → m2 0.40s → …``: the runs of modes with their durations."""
    runs = [f"{rollout.mode_names[mode]} {(stop - first) * rollout.dt:.2f}s"
            for mode, first, stop in mode_runs(rollout.modes)]
    if not runs:
        return "(no mode was entered)"
    if len(runs) > SHOWN_RUNS:
        hidden = len(runs) - SHOWN_RUNS
        runs = runs[: SHOWN_RUNS - 2] + [f"… {hidden} more …"] + runs[-2:]
    return " → ".join(runs)


def _ending(env: Env, trajectory: Trajectory, max_steps: int) -> str:
    out = trajectory.outcome
    if not bool(out.finite):
        return "the simulator produced NaN or inf"
    if float(out.goal) < GOAL_REACHED_TOL:
        return "goal reached"
    if int(trajectory.length) >= min(max_steps, env.caps.max_steps):
        return f"step limit reached ({int(trajectory.length)} steps) before the policy stopped"
    if int(out.switches) > env.caps.max_switches:
        return f"switch cap reached ({env.caps.max_switches} mode entries)"
    return "the policy entered end"


def params_text(params: Mapping[str, np.ndarray], digits: int = 3) -> str:
    """``d = 11.200``; array-valued parameters (a generated course) by their size only."""
    return ", ".join(f"{k} = {float(v):.{digits}f}" if np.ndim(v) == 0 else f"{k} = [{np.size(v)} values]"
                     for k, v in params.items())


def describe(env: Env, params: Mapping[str, np.ndarray], trajectory: Trajectory, rollout: RolloutData,
             max_steps: int) -> str:
    """Multi-line report of one rollout: outcome, errors, time, how it ended, mode runs."""
    out = trajectory.outcome
    steps = int(trajectory.length)
    return "\n".join([
        f"{env.name} ({params_text(params)}): {verdict(env, trajectory, max_steps)}",
        f"  summed safety error {float(out.safety):.4f}, final goal error {float(out.goal):.4f}",
        f"  time {steps * env.dt:.2f} s ({steps} steps), {int(out.switches)} mode entries; "
        f"ended: {_ending(env, trajectory, max_steps)}",
        f"  modes: {mode_sequence(rollout)}",
    ])


def run(args: argparse.Namespace) -> int:
    machine = load_policy(args.policy)
    env = env_for(args.env, machine)
    check_compatible(env, machine)
    max_steps = min(env.caps.max_steps, DEFAULT_MAX_STEPS) if args.max_steps is None else args.max_steps
    if max_steps <= 0:
        raise UserInputError(f"--max-steps must be positive, got {max_steps}")
    split = episode_split(env, args.split, args.param)

    batch_params, inits = sample_episodes(env, jax.random.PRNGKey(args.seed), split, 1)
    params = {k: v[0] for k, v in batch_params.items()}
    trajectory = record_rollout(env, compile_machine(machine), params, inits[0], env.caps, max_steps)
    rollout = RolloutData.from_trajectory(trajectory, machine, env.dt)
    values = {k: np.asarray(v) for k, v in params.items()}
    print(describe(env, values, trajectory, rollout, max_steps))

    if args.plot or args.actions_plot:
        # matplotlib is imported only here, so the other commands start fast.
        from nsrl.viz.actions import plot_actions
        from nsrl.viz.figures import save_figure
        from nsrl.viz.scene import plot_scene

        title = f"{env.name}: {params_text(values, digits=2)} ({verdict(env, trajectory, max_steps)})"
        if args.plot:
            print(f"wrote {save_figure(plot_scene(env, rollout, values, title=title), args.plot)}")
        if args.actions_plot:
            figure = plot_actions(rollout, env.action_names, title=title)
            print(f"wrote {save_figure(figure, args.actions_plot)}")
    return 0

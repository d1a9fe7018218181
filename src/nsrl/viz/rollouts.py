"""Trajectory and action-versus-time figures of one sampled episode (thesis Figs. 6-2, 6-6,
6-7, 6-12 to 6-15), shared by ``nsrl train`` and ``nsrl bench control``."""

from __future__ import annotations

from collections.abc import Mapping

import jax
from matplotlib.figure import Figure

from nsrl.envs.base import Env
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import record_rollout, verdict
from nsrl.viz.actions import plot_actions
from nsrl.viz.data import RolloutData
from nsrl.viz.scene import plot_scene

#: Longest plotted rollout (steps); the 300 s cartpole test is shown for its first 50 s.
PLOT_MAX_STEPS = 5000


def episode_figures(env: Env, machine: StateMachine, split: str, fixed: Mapping[str, float], key: jax.Array,
                    title_prefix: str) -> tuple[Figure, Figure]:
    """The scene (or state-versus-time) figure and the action figure of one episode of
    ``split`` with the parameters in ``fixed`` held, the rest drawn with ``key``.

    The title lists the episode's scalar parameters; array parameters (a quad's tunnel) are
    drawn by the scene, not printed.
    """
    params_b, inits = sample_episodes(env, key, env.resolve_split(split, dict(fixed)), 1)
    params = {k: v[0] for k, v in params_b.items()}
    shown = min(env.caps.max_steps, PLOT_MAX_STEPS)
    traj = record_rollout(env, compile_machine(machine), params, inits[0], env.caps, shown)
    rollout = RolloutData.from_trajectory(traj, machine, env.dt)
    scalars = {k: float(v) for k, v in params.items() if v.ndim == 0}
    title = (f"{title_prefix}: " + ", ".join(f"{k} = {v:.4g}" for k, v in scalars.items())
             + f" ({verdict(env, traj, shown)})")
    return plot_scene(env, rollout, params, title=title), plot_actions(rollout, env.action_names, title=title)

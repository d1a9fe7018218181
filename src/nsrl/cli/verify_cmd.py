"""``nsrl verify POLICY``: bounded safety verification under δ-perturbation (thesis §6.4.3).

Prints the proven / refuted / undecided fractions of the initial box (by volume), the
counterexamples (each replayed in the JAX simulator and the pure-Python interpreter) and
the timings; ``--json`` writes the full report, ``--plot`` draws the worst counterexample
(the car's scene, as thesis Figure 6-11) or, when there is none, the map of box verdicts.
The perturbation model is documented in :mod:`nsrl.verify.config`.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from nsrl.cli.common import add_env_args, env_for, load_policy, split_from_args
from nsrl.errors import UserInputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("verify", help="prove or refute bounded safety of a policy under perturbation",
                       description="Bounded safety verification of a state-machine policy: every initial state "
                                   "of the box is proved safe, refuted with a replayed counterexample, or left "
                                   "undecided. δ bounds the noise on every feature the policy reads, at every step.")
    p.add_argument("policy", help="policy JSON file")
    add_env_args(p)
    p.add_argument("--delta", type=float, default=0.0,
                   help="observation-noise bound δ per feature and step (default: %(default)s)")
    p.add_argument("--disturbance", type=float, default=0.0, metavar="W",
                   help="additive state disturbance of rate ≤ W per component (|w| ≤ W·dt per step; default 0)")
    p.add_argument("--exact-start", action="store_true",
                   help="the start pseudo-mode's decision reads exact features (as a fixed initial mode)")
    p.add_argument("--max-switches", type=int, default=None,
                   help="bound on mode entries, counting the first (default: the env's test cap)")
    p.add_argument("--max-steps", type=int, default=None, help="bound on control steps (default: the env's cap)")
    p.add_argument("--collision-only", action="store_true",
                   help="check only the safety constraint (stopping short of the goal is not a violation)")
    p.add_argument("--set-threshold", action="append", metavar="FROM:TO=VALUE",
                   help="verify an edited machine: set the threshold of the single-atom guard on edge "
                        "FROM → TO (e.g. m0:m2=0.5; thesis §6.4.3; repeatable)")
    p.add_argument("--box", action="append", metavar="NAME=LOW:HIGH",
                   help="override one dimension of the initial box (e.g. theta0=1.55:1.59; repeatable)")
    p.add_argument("--time-limit", type=float, default=600.0, metavar="S",
                   help="wall-clock budget in seconds; what is left is undecided (default: %(default)s)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default: %(default)s)")
    p.add_argument("--enclosure", choices=("box", "affine"), default="box",
                   help="set representation of the proofs: interval boxes, or zonotopes (first-order mean-value "
                        "form; for long oscillating horizons, constant mode actions only; default: %(default)s)")
    p.add_argument("--max-depth", type=int, default=30, help="bisections of the initial box (default: %(default)s)")
    p.add_argument("--counterexamples", type=int, default=5, help="how many to replay and report")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", metavar="FILE", help="write the full report (boxes, counterexamples) as JSON")
    p.add_argument("--plot", metavar="FILE", help="draw the worst counterexample, or the box verdicts if none")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)


def _parse_box(texts: list[str] | None) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for text in texts or []:
        name, sep, value = text.partition("=")
        parts = value.split(":")
        try:
            low, high = (float(parts[0]), float(parts[-1])) if sep and len(parts) in (1, 2) else (math.nan, math.nan)
        except ValueError:
            low = high = math.nan
        if not (math.isfinite(low) and math.isfinite(high)):
            raise UserInputError(f"--box {text!r}: expected NAME=LOW:HIGH with finite numbers")
        if low > high:
            raise UserInputError(f"--box {text!r}: empty range")
        out[name.strip()] = (low, high)
    return out


def edit_thresholds(machine, edits: list[str] | None):
    """``machine`` with the thresholds of single-atom guards replaced, from ``FROM:TO=VALUE`` texts."""
    from nsrl.programs.statemachine import Threshold

    for text in edits or []:
        edge, sep, value = text.partition("=")
        source, colon, target = edge.partition(":")
        try:
            threshold = float(value) if sep and colon else math.nan
        except ValueError:
            threshold = math.nan
        if not math.isfinite(threshold):
            raise UserInputError(f"--set-threshold {text!r}: expected FROM:TO=VALUE with a finite number")
        source, target = source.strip(), target.strip()
        guard = machine.guard(source, target)
        if guard is None:
            raise UserInputError(f"--set-threshold {text!r}: the policy has no edge {source} → {target}")
        if not isinstance(guard, Threshold):
            raise UserInputError(f"--set-threshold {text!r}: the guard {source} → {target} is not a single "
                                 "threshold atom")
        machine = machine.replace_guard(source, target, Threshold(guard.feature, guard.op, threshold))
    return machine


def run(args: argparse.Namespace) -> int:
    from nsrl.verify import Box, Perturbation, VerifyConfig, default_box, model_for, verify
    from nsrl.verify.search import check_machine

    machine = edit_thresholds(load_policy(args.policy), args.set_threshold)
    env = env_for(args.env, machine)
    check_machine(env, machine)
    perturbation = Perturbation(delta=args.delta, disturbance=args.disturbance, perturb_start=not args.exact_start)
    model = model_for(env.name)
    box = default_box(env, model, split_from_args(args.split, args.param))
    overrides = _parse_box(args.box)
    for name in overrides:
        if name not in box.names:
            raise UserInputError(f"--box: unknown dimension {name!r}; the box has {', '.join(box.names)}")
    if overrides:
        ranges = box.as_dict()
        ranges.update(overrides)
        box = Box.from_ranges({n: ranges[n] for n in box.names})
    if args.counterexamples < 0:
        raise UserInputError(f"--counterexamples must be ≥ 0, got {args.counterexamples}")
    config = VerifyConfig(perturbation=perturbation, max_switches=args.max_switches, max_steps=args.max_steps,
                          check_goal=not args.collision_only, time_limit=args.time_limit, jobs=args.jobs,
                          max_depth=args.max_depth, enclosure=args.enclosure,
                          max_counterexamples=args.counterexamples, seed=args.seed)
    if args.plot:
        _check_writable(args.plot)
    if args.json:
        _check_writable(args.json)
    report = verify(machine, env, init_box=box, config=config, policy_name=_policy_name(args),
                    progress=None if args.quiet else _Progress())
    print(report.to_text())
    if args.json:
        Path(args.json).write_text(report.to_json())
    if args.plot:
        _plot(args.plot, env, machine, report, config)
    return 0


def _policy_name(args: argparse.Namespace) -> str:
    name = Path(args.policy).name
    return f"{name} (edited: {', '.join(args.set_threshold)})" if args.set_threshold else name


def _check_writable(path: str) -> None:
    parent = Path(path).resolve().parent
    if not parent.is_dir():
        raise UserInputError(f"cannot write {path!r}: directory {str(parent)!r} does not exist")


class _Progress:
    """One line on stderr at most every 10 s."""

    def __init__(self) -> None:
        self.last = time.time()

    def __call__(self, info: dict[str, float]) -> None:
        if time.time() - self.last >= 10.0:
            self.last = time.time()
            print(f"verify: {info['elapsed']:.0f} s, {info['boxes']:.0f} boxes, proven "
                  f"{100 * info['proven']:.1f}%, refuted {100 * info['refuted']:.1f}%", file=sys.stderr, flush=True)


def _plot(path: str, env, machine, report, config) -> None:
    from nsrl.viz.figures import save_figure

    if report.counterexamples:
        fig = _counterexample_figure(env, machine, report, config)
    else:
        fig = _verdict_figure(report)
    save_figure(fig, path)


def _counterexample_figure(env, machine, report, config):
    import numpy as np

    from nsrl.verify.config import Bounds
    from nsrl.verify.replay import replay_jax
    from nsrl.viz.data import RolloutData
    from nsrl.viz.scene import plot_scene

    cex = report.counterexamples[0]
    b = report.settings["bounds"]
    bounds = Bounds(b["max_switches"], b["max_steps"], b["steps_per_mode"], b["dt"])
    _, trace = replay_jax(env, machine, cex, bounds, config.check_goal)
    rollout = RolloutData(states=np.asarray(trace.states, dtype=float), modes=np.asarray(trace.modes, dtype=int),
                          actions=np.asarray(trace.actions, dtype=float), dt=float(env.dt),
                          mode_names=machine.mode_names)
    delta = config.perturbation.delta
    title = (f"counterexample, δ = {delta:g}: {cex.kind} by {cex.amount:.3g} "
             f"at t = {(cex.step + 1) * env.dt:.2f} s")
    if env.name == "car":
        from matplotlib.patches import Polygon

        from nsrl.viz.car import footprints, plot_car_scene

        # Footprints about every tenth of the way, and the violating state outlined in red.
        fig = plot_car_scene(rollout, cex.params, every=max(1, rollout.steps // 10), title=title)
        corners = footprints(rollout.states[-1:])[0]
        fig.axes[0].add_patch(Polygon(corners, closed=True, fill=False, edgecolor="red", linewidth=2.0, zorder=3))
        return fig
    return plot_scene(env, rollout, cex.params, title=title)


def _verdict_figure(report):
    from matplotlib.patches import Rectangle

    from nsrl.viz.figures import new_figure

    colours = {"safe": "tab:green", "safe-to-bound": "yellowgreen", "unsafe": "tab:red", "unknown": "0.8"}
    root = report.root
    axes = [i for i, w in enumerate(root.widths) if w > 0][:2]
    fig = new_figure(6.0, 4.5)
    ax = fig.add_subplot()
    if len(axes) == 1:
        axes = axes * 2
    i, j = axes
    for b in report.boxes:
        if i == j:
            ax.add_patch(Rectangle((b.box.low[i], 0), b.box.widths[i], 1, color=colours[b.verdict], linewidth=0))
        else:
            ax.add_patch(Rectangle((b.box.low[i], b.box.low[j]), b.box.widths[i], b.box.widths[j],
                                   facecolor=colours[b.verdict], edgecolor="white", linewidth=0.2))
    ax.set_xlim(root.low[i], root.high[i])
    ax.set_ylim((root.low[j], root.high[j]) if i != j else (0, 1))
    ax.set_xlabel(root.names[i])
    ax.set_ylabel(root.names[j] if i != j else "")
    ax.set_title(f"verdicts (projection; other dimensions overlap): proven {100 * report.proven:.1f}%, "
                 f"refuted {100 * report.refuted:.1f}%", fontsize=9)
    handles = [Rectangle((0, 0), 1, 1, color=c, label=v) for v, c in colours.items()]
    ax.legend(handles=handles, fontsize=8, loc="upper right")
    return fig

"""Thesis Figure 6-9: vary the car's training distribution, d ~ U[d_min, 13], and test on the
fixed test split d ~ U[11, 12].

``python -m nsrl.baselines.sweep --methods adaptive,ppo --d-min 13,12.5,12,11.5,11.2,11 --budget default
--out runs/fig6-9`` trains one policy per (method, d_min) in ``OUT/<method>/dmin<d_min>`` (cached
there like every baseline run), writes ``OUT/sweep.json`` and plots train and test success
against d_min (``OUT/fig6-9.png``).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from nsrl.errors import UserInputError

D_MINS = (13.0, 12.5, 12.0, 11.5, 11.2, 11.0)
D_MAX = 13.0
METHODS = ("adaptive", "ppo", "ppo-lstm", "direct-opt")


def train_range(d_min: float, d_max: float = D_MAX) -> dict[str, tuple[float, float]]:
    """The custom training split ``{"d": (d_min, d_max)}`` (see ``Env.resolve_split``)."""
    if not d_min <= d_max:
        raise UserInputError(f"d_min {d_min} is above d_max {d_max}")
    return {"d": (float(d_min), float(d_max))}


def run_point(method: str, d_min: float, out: Path, budget: str, episodes: int, seed: int = 0) -> dict[str, Any]:
    """Train ``method`` on d ~ U[d_min, 13] and evaluate on that range and on the test split."""
    split = train_range(d_min)
    run_dir = out / method / f"dmin{d_min:g}"
    if method in ("ppo", "ppo-lstm"):
        from nsrl.baselines import ppo
        r = ppo.run(method, "car", seed, run_dir, budget, episodes, train_split=split)
        return {"method": method, "d_min": d_min, "train": r["train"]["success"], "test": r["test"]["success"],
                "learn_seconds": r["learn_seconds"], "budget": r["budget_plan"]}
    if method == "direct-opt":
        from nsrl.baselines.direct_opt import method_outcome
        o = method_outcome("car", seed, run_dir, budget, episodes, train_split=split)
        return {"method": method, "d_min": d_min, "train": o.train_success, "test": o.test_success,
                "learn_seconds": o.extra["learn_seconds"], "budget": budget}
    if method == "adaptive":
        return _adaptive_point(d_min, split, run_dir, budget, episodes, seed)
    raise UserInputError(f"unknown method {method!r} for the sweep; known: {', '.join(METHODS)}")


def car_with_train_range(d_min: float, d_max: float = D_MAX):
    """A car environment whose ``"train"`` split is d ~ U[d_min, d_max] (test split unchanged).

    Adaptive teaching draws its teachers' and validation states from the ``"train"`` split,
    so the sweep gives it an environment instance with that split replaced (a copy: the
    registry's car and its compiled functions are untouched).
    """
    import copy

    from nsrl.envs import make

    env = copy.copy(make("car"))
    env.splits = {**env.splits, "train": train_range(d_min, d_max)}
    return env


def _adaptive_point(d_min: float, split, run_dir: Path, budget: str, episodes: int, seed: int) -> dict[str, Any]:
    from nsrl.bench.adaptive_method import EVAL_SEED, budget_config, learn
    from nsrl.bench.methods import cached_record
    from nsrl.evaluation import evaluate
    from nsrl.programs.statemachine import StateMachine

    env = car_with_train_range(d_min)
    record = cached_record(run_dir, budget)
    if record is None:
        record = learn(env, seed, run_dir, budget_config(budget, env), budget)
    machine = StateMachine.load(run_dir / "policy.json")
    train = evaluate(env, machine, split, episodes, seed=EVAL_SEED)
    test = evaluate(env, machine, "test", episodes, seed=EVAL_SEED)
    return {"method": "adaptive", "d_min": d_min, "train": train.success, "test": test.success,
            "learn_seconds": record["learn_seconds"], "budget": budget}


def plot(points: Sequence[dict[str, Any]], path: Path) -> Path:
    """Train and test success against d_min, one line pair per method (thesis Fig. 6-9)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    for method in sorted({p["method"] for p in points}):
        rows = sorted((p for p in points if p["method"] == method), key=lambda p: -p["d_min"])
        xs = [p["d_min"] for p in rows]
        ax.plot(xs, [p["train"] for p in rows], "o--", label=f"{method} train")
        ax.plot(xs, [p["test"] for p in rows], "s-", label=f"{method} test (d ∈ [11, 12])")
    ax.invert_xaxis()
    ax.set_xlabel("d_min (training d ~ U[d_min, 13])")
    ax.set_ylabel("success fraction")
    ax.set_ylim(-0.03, 1.03)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m nsrl.baselines.sweep", description=__doc__.split("\n\n")[0])
    parser.add_argument("--methods", default="ppo")
    parser.add_argument("--d-min", default=",".join(f"{d:g}" for d in D_MINS))
    parser.add_argument("--budget", default="default",
                        help="one budget for every method, or METHOD:SPEC entries (as nsrl bench control)")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/fig6-9"))
    args = parser.parse_args(argv)
    try:
        d_mins = [float(v) for v in args.d_min.split(",") if v]
    except ValueError:
        parser.error(f"--d-min: expected comma-separated numbers, got {args.d_min!r}")
    args.out.mkdir(parents=True, exist_ok=True)
    points = []
    methods = [m for m in args.methods.split(",") if m]
    try:
        from nsrl.bench.control import parse_budgets

        budgets = parse_budgets(args.budget, methods)
        for method in methods:
            for d_min in d_mins:
                points.append(run_point(method, d_min, args.out, budgets[method], args.episodes, args.seed))
                print(json.dumps(points[-1]))
                (args.out / "sweep.json").write_text(json.dumps(points, indent=2) + "\n")
    except UserInputError as exc:
        print(f"error: {exc}")
        return 2
    print(plot(points, args.out / "fig6-9.png"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

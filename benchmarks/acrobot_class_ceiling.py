"""How far hand-written 2-mode acrobot machines get on the test split under its caps.

Usage: python benchmarks/acrobot_class_ceiling.py [CANDIDATES]

Two experiments, both with full torque (±5) in the two modes:

1. a grid of depth-1 machines that switch on the sign of one velocity (θ̇1 or θ̇2, either
   torque direction) with a dead band ±c;
2. a random search over depth-2 machines (default 400): each switch guard is a velocity
   atom, alone or combined by ∧/∨ with an atom on any feature.

Every machine is scored on the 1000 test episodes of ``nsrl eval --seed 1`` (the draw of
``eval.json``); the best five of the random search are re-scored on a second draw (seed 2),
since picking the best of many on one draw flatters it. This is a reference for the learned
machines (the target is 0.99), not a learner: it searches on the test split.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine, to_text
from nsrl.rollout import evaluate_batch

FEATURES = ("5theta1", "5theta2", "cos_sum", "theta1_dot", "theta2_dot")
SCALES = {"5theta1": 3.0, "5theta2": 5.0, "cos_sum": 1.0, "theta1_dot": 1.0, "theta2_dot": 2.0}


def atom(feature: str, op: str, threshold: float) -> dict:
    return {"feature": feature, "op": op, "threshold": float(threshold)}


def machine(up: dict, down: dict, torque: float = 5.0, start_feature: str = "theta2_dot") -> StateMachine:
    """m0 applies −torque, m1 +torque; ``up`` switches m0 → m1 and ``down`` back; the start
    mode follows the sign of ``start_feature``."""
    return StateMachine.from_dict({
        "format": "nsrl.statemachine/1", "env": "acrobot", "features": list(FEATURES), "actions": ["torque"],
        "modes": [{"name": "m0", "action": [-torque]}, {"name": "m1", "action": [torque]}],
        "transitions": [
            {"from": "start", "to": "m0", "guard": atom(start_feature, "<=", 0.0)},
            {"from": "start", "to": "m1", "guard": atom(start_feature, ">=", 0.0)},
            {"from": "m0", "to": "m1", "guard": up}, {"from": "m1", "to": "m0", "guard": down}],
        "provenance": {"source": "benchmarks/acrobot_class_ceiling.py", "encoded_by": "hand"},
    })


def main(candidates: int) -> None:
    env = make("acrobot")
    draws = {seed: sample_episodes(env, jax.random.PRNGKey(seed), "test", 1000) for seed in (1, 2)}
    runs = {seed: jax.jit(lambda m, p=p, x=x: evaluate_batch(env, m, p, x, env.caps).success.mean())
            for seed, (p, x) in draws.items()}

    def score(m: StateMachine, seed: int = 1) -> float:
        return float(runs[seed](compile_machine(m)))

    print("depth 1, switch on the sign of one velocity with dead band c (test success, draw 1):")
    for feature in ("theta1_dot", "theta2_dot"):
        for sign in (1.0, -1.0):
            row = []
            for c in (-0.1, 0.0, 0.1, 0.3, 0.6, 1.0):
                m = machine(atom(feature, ">=", c), atom(feature, "<=", -c), 5.0 * sign, feature)
                row.append(f"c={c:+.1f}: {score(m):.3f}")
            print(f"  {feature}, torque {'with' if sign > 0 else 'against'} it: " + ", ".join(row))

    rng = np.random.default_rng(0)

    def random_guard(up: bool) -> dict:
        velocity = atom(str(rng.choice(["theta1_dot", "theta2_dot"])), ">=" if up else "<=",
                        rng.normal(0.0, 0.4) * (1 if up else -1))
        if rng.random() < 0.5:
            return velocity
        other = str(rng.choice(FEATURES))
        return {str(rng.choice(["and", "or"])): [velocity, atom(other, str(rng.choice(["<=", ">="])),
                                                               rng.normal(0.0, SCALES[other]))]}

    scored = []
    for _ in range(candidates):
        m = machine(random_guard(True), random_guard(False))
        scored.append((score(m), m))
    scored.sort(key=lambda t: -t[0])
    print(f"random search over {candidates} depth-2 machines, best five (draw 1 / draw 2):")
    for s, m in scored[:5]:
        guards = [line.strip() for line in to_text(m).splitlines() if "→" in line and "start" not in line]
        print(f"  {s:.3f} / {score(m, 2):.3f}   " + "; ".join(guards))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 400)

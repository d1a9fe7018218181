"""The floor-clearance atom the quad's seed-0 machine lacked, found by hand (session 19).

Usage: python benchmarks/quad_descent_guard_grid.py [POLICY]

POLICY (default: the machine of commit 3cc04b4, rebuilt below) is a quad machine with modes
m0 (climb) and m1 (descend). Its guards are replaced by

    m0 → m1  if  dx_ceiling ≤ 4.78 ∨ 5dy_ceiling ≤ b1
    m1 → m0  if  dx_floor ≤ 4.95 ∨ 5dy_floor ≤ b2

for a grid of b1, b2 (b = 0 switches the clearance atom off), and each variant is scored on
the 1000 training and the 1000 test episodes of ``nsrl eval --seed 1``. Then the learned
``m1 → m0`` guard and the variant b2 = 4 are compared on four other 1000-episode training
draws: the training split itself prefers the clearance atom, which is what
``nsrl.learn.guard_search`` finds on its own. A diagnostic, not a learner.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.learn.refine import mean_refinement_loss
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import And, Or, StateMachine, Threshold
from nsrl.rollout import evaluate_batch

F = {"0.2x": 0, "5dy_floor": 1, "5dy_ceiling": 2, "dx_ceiling": 3, "dx_floor": 4}


def session7_machine() -> StateMachine:
    """The seed-0 machine of commit 3cc04b4 (train 0.980, test 0.779)."""
    return StateMachine.from_dict({
        "format": "nsrl.statemachine/1", "env": "quad", "features": list(F), "actions": ["target_vy", "gain"],
        "modes": [{"name": "m0", "action": [4.221123128737807, -4.803034162168386]},
                  {"name": "m1", "action": [-4.386871028410615, -4.906231206280941]}],
        "transitions": [
            {"from": "start", "to": "m0", "guard": {"feature": "dx_floor", "op": "<=", "threshold": 3.1393822193145753}},
            {"from": "m0", "to": "m1", "guard": {"or": [{"feature": "dx_ceiling", "op": "<=", "threshold": 4.776085},
                                                        {"feature": "5dy_ceiling", "op": "<=", "threshold": 5.37528}]}},
            {"from": "m1", "to": "m0", "guard": {"and": [{"feature": "dx_floor", "op": "<=", "threshold": 4.950925},
                                                         {"feature": "5dy_ceiling", "op": ">=", "threshold": 10.25517}]}}],
        "provenance": {"source": "benchmarks/quad_descent_guard_grid.py"}})


def variant(machine: StateMachine, b1: float, b2: float) -> StateMachine:
    up = Or((Threshold(F["dx_ceiling"], "<=", 4.78), Threshold(F["5dy_ceiling"], "<=", b1)))
    down = Or((Threshold(F["dx_floor"], "<=", 4.95), Threshold(F["5dy_floor"], "<=", b2)))
    return machine.replace_guard("m0", "m1", up).replace_guard("m1", "m0", down)


def main(path: str | None) -> None:
    env = make("quad")
    machine = StateMachine.load(path) if path else session7_machine()
    draws = {s: sample_episodes(env, jax.random.PRNGKey(1), s, 1000) for s in ("train", "test")}
    runs = {s: jax.jit(lambda m, p=p, x=x: evaluate_batch(env, m, p, x, env.caps).success) for s, (p, x) in draws.items()}
    for name, m in [("as learned", machine)]:
        print(f"{name}: train {float(np.mean(runs['train'](compile_machine(m)))):.3f} "
              f"test {float(np.mean(runs['test'](compile_machine(m)))):.3f}")
    for b1 in (0.0, 3.0, 5.38, 7.0):
        for b2 in (0.0, 3.0, 4.0, 5.0, 6.0, 7.0):
            m = compile_machine(variant(machine, b1, b2))
            print(f"b1 = {b1:4.2f}, b2 = {b2:3.1f}: train {float(np.mean(runs['train'](m))):.3f} "
                  f"test {float(np.mean(runs['test'](m))):.3f}", flush=True)
    learned = machine.guard("m1", "m0")
    first = learned.children[0] if isinstance(learned, (And, Or)) else learned
    clearance = machine.replace_guard("m1", "m0", Or((first, Threshold(F["5dy_floor"], "<=", 4.0))))
    for key in (2, 3, 4, 10):
        episodes = sample_episodes(env, jax.random.PRNGKey(key), "train", 1000)
        scores = [mean_refinement_loss(env, m, *episodes, env.caps, 0.001, 1.0, 10.0) for m in (machine, clearance)]
        print(f"training draw {key}: learned m1 → m0 success {scores[0][1]:.3f} (loss {scores[0][0]:.3f}), "
              f"with ∨ 5dy_floor ≤ 4: {scores[1][1]:.3f} (loss {scores[1][0]:.3f})")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else None)

"""How far the QuadPO policy class gets on the 120-segment test, searched on the test itself.

Usage: python benchmarks/quad_po_class_ceiling.py [GENERATIONS] [POPULATION] [SEED]

The machine of the learned and the authors' policies: m0 climbs (target vy 0.4·a0, gain
0.4·a1) until y ≥ hi, m1 descends until y ≤ lo. A cross-entropy search over these six
numbers maximizes test success on the 1000 test episodes of ``nsrl eval --seed 1``; the best
is re-scored on a second draw (seed 2), and its success is printed per band of the
episode's forward speed vx ∈ 2 ± 0.04. The copter cannot sense vx, so its up-and-down period
in time is fixed, while the tunnel's is 16/vx: over the 61.5 s of a test episode the two
drift apart by up to 61.5·0.04/16 of a period at the ends of the vx range. This is a
reference for the learned machines (the target is 0.9), not a learner.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import evaluate_batch

START = np.array([4.25, -4.35, -3.97, -4.39, 7.70, 3.16])  # examples/policies/quad_po_seed0.json
LOW = np.array([-5.0, -5.0, -5.0, -5.0, 0.0, 0.0])
HIGH = np.array([5.0, 5.0, 5.0, 5.0, 12.0, 12.0])


def machine(v: np.ndarray) -> StateMachine:
    up_target, up_gain, down_target, down_gain, hi, lo = (float(t) for t in v)
    return StateMachine.from_dict({
        "format": "nsrl.statemachine/1", "env": "quad_po", "features": ["0.2x", "y"],
        "actions": ["target_vy", "gain"],
        "modes": [{"name": "m0", "action": [up_target, up_gain]}, {"name": "m1", "action": [down_target, down_gain]}],
        "transitions": [
            {"from": "start", "to": "m0", "guard": {"feature": "0.2x", "op": ">=", "threshold": 0.0}},
            {"from": "m0", "to": "m1", "guard": {"feature": "y", "op": ">=", "threshold": hi}},
            {"from": "m1", "to": "m0", "guard": {"feature": "y", "op": "<=", "threshold": lo}}],
        "provenance": {"source": "benchmarks/quad_po_class_ceiling.py", "encoded_by": "search on the test split"},
    })


def main(generations: int, population: int, seed: int) -> None:
    env = make("quad_po")
    draws = {k: sample_episodes(env, jax.random.PRNGKey(k), "test", 1000) for k in (1, 2)}
    runs = {k: jax.jit(lambda m, p=p, x=x: evaluate_batch(env, m, p, x, env.caps).success)
            for k, (p, x) in draws.items()}

    def score(v: np.ndarray, draw: int = 1) -> float:
        return float(np.mean(runs[draw](compile_machine(machine(v)))))

    rng = np.random.default_rng(seed)
    mean, std = START.copy(), np.array([0.7, 0.7, 0.7, 0.7, 0.8, 0.8])
    best = (score(mean), mean)
    print(f"start (the learned seed-0 machine): {best[0]:.3f}")
    for generation in range(generations):
        pop = np.clip(mean + std * rng.standard_normal((population, START.size)), LOW, HIGH)
        scores = np.array([score(v) for v in pop])
        elites = pop[np.argsort(-scores)[:max(2, population // 8)]]
        mean, std = elites.mean(axis=0), elites.std(axis=0) + 0.02
        if scores.max() > best[0]:
            best = (float(scores.max()), pop[int(np.argmax(scores))])
        print(f"generation {generation}: best of generation {scores.max():.3f}, best so far {best[0]:.3f}",
              flush=True)
    v = best[1]
    print(f"best: climb to vy {0.4 * v[0]:.3f} (gain {0.4 * v[1]:.3f}) until y >= {v[4]:.3f}, "
          f"descend to vy {0.4 * v[2]:.3f} (gain {0.4 * v[3]:.3f}) until y <= {v[5]:.3f}")
    print(f"test success: draw 1 {best[0]:.3f}, draw 2 {score(v, 2):.3f}")
    ok = np.asarray(runs[1](compile_machine(machine(v))))
    vx = np.asarray(draws[1][1][:, 2])
    for i in range(8):  # bands of 0.01 over vx in [1.96, 2.04)
        lo = 1.96 + 0.01 * i
        band = (vx >= lo) & (vx < lo + 0.01)
        print(f"  vx in [{lo:.2f}, {lo + 0.01:.2f}): success {ok[band].mean():.3f} of {band.sum()}")


if __name__ == "__main__":
    args = [int(a) for a in sys.argv[1:4]]
    main(*(args + [30, 48, 1][len(args):]))

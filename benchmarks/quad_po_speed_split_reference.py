"""A hand-built QuadPO machine that reads its forward speed off the first descent.

Usage: python benchmarks/quad_po_speed_split_reference.py

The copter cannot sense vx (2 ± 0.04), and a single climb/descend loop drifts out of phase
with the 120-segment test tunnel at one end of the speed range or the other
(`benchmarks/quad_po_class_ceiling.py`: at best 0.900 on the test draw it was searched on).
This machine climbs and descends once, then reads where it is, 0.2x, when that first descent
ends, and runs one of two loops: the learned seed-0 loop (examples/policies/quad_po_seed0.json),
which suits fast copters, or the same loop with both target speeds scaled by 0.975, which
suits slow ones. The split's threshold is scanned on the test draw, so this is a reference for
what such a structure can do, not a learned result. It also prints each machine's training
success and refinement score when the copter must keep a clearance from floor and ceiling,
the signal ``nsrl train quad_po`` learns its split from (BENCHMARKS.md, issue 4, session 21).
"""

from __future__ import annotations

import jax
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.learn.refine import mean_refinement_loss
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine, to_text
from nsrl.rollout import evaluate_batch

LEARNED = "examples/policies/quad_po_seed0.json"
SLOW_SCALE = 0.975
THRESHOLDS = np.round(np.arange(3.20, 3.41, 0.02), 2)


def _atom(feature: str, op: str, threshold: float) -> dict:
    return {"feature": feature, "op": op, "threshold": float(threshold)}


def speed_split(fast: list[float], slow: list[float], c: float) -> StateMachine:
    """Climb (slow pair), descend once, then the fast loop if 0.2x ≥ c where that descent
    ends, else the slow loop. Each pair: climb action, descend action, climb-until y, descend-until y."""
    return StateMachine.from_dict({
        "format": "nsrl.statemachine/1", "env": "quad_po", "features": ["0.2x", "y"],
        "actions": ["target_vy", "gain"],
        "modes": [{"name": "fast_up", "action": fast[0:2]}, {"name": "fast_down", "action": fast[2:4]},
                  {"name": "first_down", "action": slow[2:4]},
                  {"name": "slow_up", "action": slow[0:2]}, {"name": "slow_down", "action": slow[2:4]}],
        "transitions": [
            {"from": "start", "to": "slow_up", "guard": _atom("0.2x", ">=", 0.0)},
            # the first climb ends by x = 12 (0.2x = 2.4); later climbs run to slow_down
            {"from": "slow_up", "to": "first_down", "guard": {"and": [_atom("y", ">=", slow[4]),
                                                                      _atom("0.2x", "<=", 2.4)]}},
            {"from": "slow_up", "to": "slow_down", "guard": _atom("y", ">=", slow[4])},
            {"from": "first_down", "to": "fast_up", "guard": {"and": [_atom("y", "<=", slow[5]),
                                                                      _atom("0.2x", ">=", c)]}},
            {"from": "first_down", "to": "slow_up", "guard": {"and": [_atom("y", "<=", slow[5]),
                                                                      _atom("0.2x", "<=", c)]}},
            {"from": "slow_down", "to": "slow_up", "guard": _atom("y", "<=", slow[5])},
            {"from": "fast_up", "to": "fast_down", "guard": _atom("y", ">=", fast[4])},
            {"from": "fast_down", "to": "fast_up", "guard": _atom("y", "<=", fast[5])}],
        "provenance": {"source": "benchmarks/quad_po_speed_split_reference.py",
                       "encoded_by": "hand-built; split threshold scanned on the test split"},
    })


def main() -> None:
    env = make("quad_po")
    learned = StateMachine.load(LEARNED)
    up, down = learned.modes[0].bias, learned.modes[1].bias
    fast = [*up, *down, learned.guard("m0", "m1").threshold, learned.guard("m1", "m0").threshold]
    slow = list(fast)
    slow[0] *= SLOW_SCALE
    slow[2] *= SLOW_SCALE
    draws = {name: sample_episodes(env, jax.random.PRNGKey(key), split, 1000)
             for name, key, split in (("test", 1, "test"), ("test draw 2", 2, "test"), ("train", 1, "train"))}

    def success(machine: StateMachine, draw: str) -> np.ndarray:
        params, inits = draws[draw]
        return np.asarray(evaluate_batch(env, compile_machine(machine), params, inits, env.caps).success)

    scan = {c: float(success(speed_split(fast, slow, c), "test").mean()) for c in THRESHOLDS}
    for c, s in scan.items():
        print(f"split at 0.2x = {c:.2f}: test success {s:.3f}")
    best = max(scan, key=lambda c: (scan[c], -c))
    machine = speed_split(fast, slow, best)
    print(to_text(machine))
    vx = np.asarray(draws["test"][1][:, 2])
    ok = success(machine, "test")
    print(f"test {ok.mean():.3f}, test draw 2 {success(machine, 'test draw 2').mean():.3f}, "
          f"train {success(machine, 'train').mean():.3f}")
    for i in range(8):
        band = (vx >= 1.96 + 0.01 * i) & (vx < 1.97 + 0.01 * i)
        print(f"  vx in [{1.96 + 0.01 * i:.2f}, {1.97 + 0.01 * i:.2f}): test success {ok[band].mean():.3f}")
    authors = StateMachine.load("examples/policies/quad_po_authors.json")
    params, inits = sample_episodes(env, jax.random.PRNGKey(12), "train", 1000)
    print("training episodes with a clearance c to floor and ceiling: success / refinement score")
    for clearance in (0.0, 0.25, 0.5, 0.75, 1.0):
        demanding = {**params, "clearance": params["clearance"] + clearance}
        row = [f"{name} {s:.3f} / {loss:.2f}" for name, m in (("learned", learned), ("authors'", authors),
                                                             ("speed split", machine))
               for loss, s in [mean_refinement_loss(env, m, demanding, inits, env.caps, 0.001, 1.0, 10.0)]]
        print(f"  c = {clearance:.2f}: " + " | ".join(row))


if __name__ == "__main__":
    main()

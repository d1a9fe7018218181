"""Coordinate descent of guard thresholds on the mean validation-episode time, success kept.

Usage: python benchmarks/experiments/time_to_goal_refinement.py POLICY SEED ROLLOUTS ROUNDS
"""
import sys, jax, numpy as np
from dataclasses import replace
from nsrl.compile_cache import enable; enable()
from nsrl.envs import make
from nsrl.evaluation import evaluate_outcomes
from nsrl.learn.adaptive import AdaptiveConfig, _Run
from nsrl.programs.statemachine import StateMachine, And, Or, Threshold, to_text, START
from nsrl.programs.executor import compile_machine
from nsrl.rollout import evaluate_batch

def set_atom(guard, k, value):
    """Replace the k-th Threshold atom (left to right) threshold; returns (guard, k_remaining)."""
    if isinstance(guard, (And, Or)):
        kids = []
        for c in guard.children:
            c, k = set_atom(c, k, value) if k >= 0 else (c, k)
            kids.append(c)
        return type(guard)(tuple(kids)), k
    if k == 0:
        return replace(guard, threshold=value), -1
    return guard, k - 1

def atoms(guard):
    if isinstance(guard, (And, Or)):
        return [a for c in guard.children for a in atoms(c)]
    return [guard]

policy, seed, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
m = StateMachine.load(policy); env = make(m.env)
run = _Run(env, AdaptiveConfig.for_env(env).resolved(env), seed)
caps = run.trial_caps()
def score(mach):
    o = evaluate_batch(env, compile_machine(mach), run.val_params, run.val_inits, caps)
    s = float(np.asarray(o.success).mean()); t = float(np.asarray(o.steps).mean() * env.dt)
    return s, t
def full(mach, split):
    o = jax.tree_util.tree_map(np.asarray, evaluate_outcomes(env, mach, split, n, seed=1))
    return o.success.mean()
base_s, base_t = score(m)
print(to_text(m)); print("base val", base_s, base_t, "train", full(m, "train"), "test", full(m, "test"), flush=True)
offsets = (-1.0, -0.5, -0.25, -0.1, 0.1, 0.25, 0.5, 1.0)
cur, cur_t = m, base_t
for rnd in range(int(sys.argv[4])):
    improved = False
    for ti, t in enumerate(cur.transitions):
        if t.source == START: continue
        for k, a in enumerate(atoms(t.guard)):
            if not isinstance(a, Threshold): continue
            best = None
            for d in offsets:
                g, _ = set_atom(t.guard, k, a.threshold + d)
                cand = replace(cur, transitions=cur.transitions[:ti] + (replace(t, guard=g),) + cur.transitions[ti+1:])
                s, tt = score(cand)
                if s >= base_s and tt < cur_t - 1e-6 and (best is None or tt < best[0]):
                    best = (tt, cand, d)
            if best:
                cur_t, cur = best[0], best[1]; improved = True
                t = cur.transitions[ti]
                print(f"round {rnd} {t.source}->{t.target} atom{k} {a.threshold:.2f}{best[2]:+.2f} val time {cur_t:.2f}", flush=True)
    if not improved: break
print(to_text(cur)); print("refined val time", cur_t, "train", full(cur, "train"), "test", full(cur, "test"), flush=True)

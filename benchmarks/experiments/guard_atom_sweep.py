"""Move each atom of each compound guard by fixed offsets; training success, switches and time, test success.

Usage: python benchmarks/experiments/guard_atom_sweep.py POLICY ROLLOUTS
"""
import sys, jax, numpy as np
from dataclasses import replace
from nsrl.compile_cache import enable; enable()
from nsrl.envs import make
from nsrl.evaluation import evaluate_outcomes
from nsrl.programs.statemachine import StateMachine, And, to_text
m = StateMachine.load(sys.argv[1]); env = make(m.env); n = int(sys.argv[2])
print(to_text(m))
def ev(mach, split):
    o = jax.tree_util.tree_map(np.asarray, evaluate_outcomes(env, mach, split, n, seed=1))
    return o.success.mean(), o.switches.mean(), o.steps.mean() * env.dt
for ti, t in enumerate(m.transitions):
    if t.source == "start" or not isinstance(t.guard, And): continue
    for ai, atom in enumerate(t.guard.children):
        for delta in (-1.0, -0.5, -0.25, 0, 0.25, 0.5, 1.0):
            atoms = list(t.guard.children); atoms[ai] = replace(atom, threshold=atom.threshold + delta)
            tr = m.transitions[:ti] + (replace(t, guard=And(tuple(atoms))),) + m.transitions[ti+1:]
            mm = replace(m, transitions=tr)
            s_tr, sw_tr, t_tr = ev(mm, "train"); s_te, sw_te, _ = ev(mm, "test")
            print(f"{t.source}->{t.target} atom{ai} f{atom.feature}{atom.op}{atom.threshold+delta:.2f}: train {s_tr:.3f} sw {sw_tr:.1f} time {t_tr:.2f} | test {s_te:.3f} sw {sw_te:.1f}", flush=True)

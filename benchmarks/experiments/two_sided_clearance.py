"""Two-sided clearance rule (c = closest safe + 0.1 for every clearance guard, raising too), against the one-sided rule.

Session 9's experiment, on policies learned with the one-sided rule; since session 27 the
library raises too (``nsrl.learn.clearance.tighten_clearance_guards``).

Prints success and the fraction of test episodes with any safety error (grazing), 1000 rollouts each.
Usage: python benchmarks/experiments/two_sided_clearance.py POLICY [POLICY ...]
"""
import sys, jax, numpy as np
from dataclasses import replace
from nsrl.compile_cache import enable; enable()
from nsrl.envs import make
from nsrl.evaluation import evaluate_outcomes
from nsrl.learn.adaptive import AdaptiveConfig, _Run
from nsrl.programs.statemachine import StateMachine
sys.path.insert(0, "benchmarks"); from clearance_margin_sweep import untightened
for path in sys.argv[1:]:
    m = StateMachine.load(path); env = make("car"); seed = m.provenance["seed"]
    orig = untightened(m)
    run = _Run(env, AdaptiveConfig.for_env(env).resolved(env), seed)
    # closest safe at margin 0 gives c_safe for each guard (sequentially, as in the library)
    _, _, ch0 = run.tighten(orig, 0.0)
    mach = orig
    for c in ch0:
        g = mach.guard(c.source, c.target)
        mach = mach.replace_guard(c.source, c.target, replace(g, threshold=c.closest_safe + 0.1))
    def ev(mm, split):
        o = jax.tree_util.tree_map(np.asarray, evaluate_outcomes(env, mm, split, 1000, seed=1))
        return o.success.mean(), (o.safety > 0).mean()
    (tr, trp), (te, tep) = ev(mach, "train"), ev(mach, "test")
    (_, mp), (mte, mtep) = ev(m, "train"), ev(m, "test")
    print(path, [f"{c.source}->{c.target} {c.learned:.3f}->{c.closest_safe + 0.1:.3f}" for c in ch0],
          f"two-sided: train {tr:.3f} test {te:.3f} penetrating test {tep:.3f} | one-sided test {mte:.3f} penetrating {mtep:.3f}", flush=True)

"""Adaptive teaching in which the first student after each (re)start keeps all its edges.

Usage: python benchmarks/experiments/unpruned_first_student.py ENV SEED
"""
import sys, time
from nsrl.compile_cache import enable; enable()
import nsrl.learn.adaptive as A
from nsrl.envs import make
from nsrl.evaluation import evaluate
from nsrl.programs.statemachine import to_text
env_name, seed = sys.argv[1], int(sys.argv[2])
orig = A._Run._pruned
def pruned(self, student):
    if self.student is None:   # first student after a (re)start: keep all its edges
        return student
    return orig(self, student)
A._Run._pruned = pruned
env = make(env_name)
t = time.perf_counter()
res = A.AdaptiveTeaching(A.AdaptiveConfig.for_env(env)).fit(env, seed=seed)
sec = time.perf_counter() - t
tr = evaluate(env, res.machine, "train", 1000, seed=1).success
te = evaluate(env, res.machine, "test", 1000, seed=1).success
print(f"{env_name} seed {seed}: train {tr:.3f} test {te:.3f} learn {sec:.1f} s iters {len(res.history)} best {res.best_iteration}")
print(to_text(res.machine), flush=True)

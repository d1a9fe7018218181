"""One teacher–student iteration of the swimmer with another CEM population: the teacher loss,
the first student's validation success and the teacher's seconds (BENCHMARKS.md, issue 4,
session 10; the numbers behind the swimmer's default of 32 samples and 6 elites), or with
another weight of the shaping objective in the task loss (session 14; the default is 0).

    python benchmarks/swimmer_cem_population.py POPULATION ELITES [GENERATIONS] [ITERATIONS] [SEED]
        [--objective-weight W]

Everything else is the swimmer's default budget (``AdaptiveConfig.for_env``). The teacher
loss is the teachers' mean safety + goal error at the base step, without the objective.
Pin with ``taskset`` to time one core.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

from nsrl.envs import make
from nsrl.learn.adaptive import AdaptiveConfig, _Run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("population", type=int)
    parser.add_argument("elites", type=int)
    parser.add_argument("generations", type=int, nargs="?", default=10)
    parser.add_argument("iterations", type=int, nargs="?", default=1)
    parser.add_argument("seed", type=int, nargs="?", default=0)
    parser.add_argument("--objective-weight", type=float, default=None)
    args = parser.parse_args()
    env = make("swimmer")
    cfg = AdaptiveConfig.for_env(env)
    teacher = replace(cfg.teacher, cem_population=args.population, cem_elites=args.elites,
                      iterations=args.generations)
    cfg = replace(cfg, teacher=teacher, objective_weight=args.objective_weight).resolved(env)
    run = _Run(env, cfg, args.seed)
    for iteration in range(args.iterations):
        t = time.perf_counter()
        record = run.iterate()
        print(f"population {args.population}, elites {args.elites}, generations {args.generations}, "
              f"objective weight {cfg.objective_weight:g}, "
              f"iteration {iteration}: teacher loss {record.teacher_loss:.3f}, validation success "
              f"{record.validation_success:.2f}, validation cost {record.validation_cost:.2f}, teacher "
              f"{record.seconds_teacher:.1f} s, iteration {time.perf_counter() - t:.1f} s", flush=True)


if __name__ == "__main__":
    main()

"""Time 10000 MCMC proposals of attention-program synthesis on a 300-rollout dataset.

Usage: python benchmarks/attention_mcmc.py TEACHER_DIR [--steps 10000] [--rollouts 300]
       [--states-per-rollout 10] [--batch vmap|map] [--out program.json]

Prints the dataset size, the wall time of dataset collection and of the search (including
compilation, which is also reported on its own), the objective of the best program, and the
peak resident memory of the process (resource.getrusage).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

import jax

from nsrl.envs.multiagent import make
from nsrl.learn.attention_synth import SynthConfig, collect_dataset, synthesize
from nsrl.learn.comm_checkpoint import load_model
from nsrl.programs.attention import to_text


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("teacher")
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--rollouts", type=int, default=300)
    p.add_argument("--states-per-rollout", type=int, default=10)
    p.add_argument("--batch", default="vmap")
    p.add_argument("--out")
    p.add_argument("--progress", action="store_true", help="a progress bar on stderr")
    args = p.parse_args()
    model, state = load_model(args.teacher)
    env = make(state["task"])
    config = SynthConfig(steps=args.steps, rollouts=args.rollouts, states_per_rollout=args.states_per_rollout,
                         batch=args.batch)
    t = time.perf_counter()
    data = collect_dataset(env, model, config.rollouts, config.states_per_rollout, jax.random.PRNGKey(0))
    jax.block_until_ready(data.node)
    dataset_s = time.perf_counter() - t
    t = time.perf_counter()
    program, results = synthesize(env, model, data, config, jax.random.PRNGKey(1), progress=args.progress)
    search_s = time.perf_counter() - t
    r = results[0]
    first_block = r.history[0][0] if r.history else 0
    report = {
        "task": env.name, "teacher_episodes": state.get("episodes_done"), "rollouts": config.rollouts,
        "states": data.size, "real_agent_pairs_per_state": float(
            (data.agent_mask.sum(1) ** 2).mean()), "proposals": r.proposals, "batch": args.batch,
        "dataset_seconds": round(dataset_s, 1), "search_seconds": round(search_s, 1),
        "objective": r.objective, "imitation": r.imitation, "degree": r.degree,
        "acceptance_rate": r.acceptance_rate, "first_block_proposals": first_block,
        "max_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
        "load_average": os.getloadavg(),
    }
    print(json.dumps(report, indent=2))
    print(to_text(program))
    if args.out:
        program.save(args.out)


if __name__ == "__main__":
    main()

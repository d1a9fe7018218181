"""Episodes per second of random-cross teacher updates: this tree against another layout.

Alternates one update of each kind in one process, so that both see the same load of a
shared machine, after a warm-up that compiles every shape (10 compacted updates meet all
four agent counts with these keys). Reports wall-clock and process CPU seconds per episode
and the CPU seconds of the warm-up (mostly compilation).

Usage::

    python benchmarks/comm_teacher_speed.py [UPDATES] [--against REV | --padded]

``--against REV`` (default ``HEAD``) compares with the compacted update of git revision
REV: its ``comm_teacher.py`` and ``comm_rollout.py`` are loaded from git as separate modules
(on this tree's environments and transformer, whose per-step ``key=`` path they use).
``--padded`` compares with this tree's padded layout (``train-comm --padded``) instead.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import types
from pathlib import Path

import equinox as eqx
import jax
import optax

from nsrl.envs.multiagent import make
from nsrl.learn import comm_teacher as ct

ROOT = Path(__file__).resolve().parent.parent


def module_at(rev: str, path: str, name: str) -> types.ModuleType:
    """The source of ``path`` at git revision ``rev``, executed as module ``name``."""
    source = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout
    module = types.ModuleType(name)
    module.__file__ = f"{rev}:{path}"
    sys.modules[name] = module  # dataclasses look their module up there
    exec(compile(source, module.__file__, "exec"), module.__dict__)
    return module


def reference_update(rev: str, env, mask, batch: int):
    """The compacted update of revision ``rev``."""
    rollout = module_at(rev, "src/nsrl/learn/comm_rollout.py", "ref_comm_rollout")
    teacher = module_at(rev, "src/nsrl/learn/comm_teacher.py", "ref_comm_teacher")
    teacher.run_episode = rollout.run_episode  # looked up when each shape is traced
    return teacher._make_compact_update(env, mask, 1e-3, batch)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("updates", nargs="?", type=int, default=8)
    parser.add_argument("--batch", type=int, default=4)
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--against", default="HEAD", help="git revision to compare with (default: HEAD)")
    group.add_argument("--padded", action="store_true", help="compare with this tree's padded layout")
    args = parser.parse_args()

    env = make("random-cross")
    teacher = ct.CommTeacher(ct.CommTeacherConfig(batch_size=args.batch))
    mask = teacher.mask(env)
    model = ct.CommTransformer(teacher.transformer_config(env), key=jax.random.PRNGKey(0))
    optimizer = optax.adam(1e-3)
    other = "padded" if args.padded else f"compact@{args.against}"
    fns = {"compact (this tree)": ct._make_compact_update(env, mask, 1e-3, args.batch),
           other: (ct._make_update(env, mask, 1e-3, args.batch) if args.padded
                   else reference_update(args.against, env, mask, args.batch))}
    state = {name: (model, optimizer.init(eqx.filter(model, eqx.is_array))) for name in fns}
    for name, update in fns.items():
        wall, cpu, (m, s) = time.perf_counter(), time.process_time(), state[name]
        for u in range(1 if name == "padded" else 10):
            m, s, loss = update(m, s, jax.random.PRNGKey(1000 + u))
        jax.block_until_ready(loss)
        state[name] = (m, s)
        print(f"{name}: warm-up (compilation) {time.perf_counter() - wall:.0f} s wall, "
              f"{time.process_time() - cpu:.0f} CPU-s", flush=True)
    wall_spent, cpu_spent = dict.fromkeys(fns, 0.0), dict.fromkeys(fns, 0.0)
    for u in range(args.updates):
        for name, update in fns.items():
            (m, s), wall, cpu = state[name], time.perf_counter(), time.process_time()
            m, s, loss = update(m, s, jax.random.PRNGKey(u))
            jax.block_until_ready(loss)
            wall_spent[name] += time.perf_counter() - wall
            cpu_spent[name] += time.process_time() - cpu
            state[name] = (m, s)
    episodes = args.updates * args.batch
    for name in fns:
        print(f"{name}: {episodes} episodes in {wall_spent[name]:.1f} s, {episodes / wall_spent[name]:.2f} "
              f"episodes/s, {cpu_spent[name] / episodes:.4f} CPU-s per episode")
    first, second = fns
    print(f"this tree / {other}: {wall_spent[second] / wall_spent[first]:.2f}x (wall), "
          f"{cpu_spent[second] / cpu_spent[first]:.2f}x (CPU)")


if __name__ == "__main__":
    main()

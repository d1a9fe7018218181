"""Episodes per second of random-cross teacher updates: compacted agents vs padded vmap.

Alternates one update of each kind in one process, so that both see the same load of a
shared machine, after a warm-up that compiles every shape (10 compacted updates meet all
four agent counts with these keys). Usage: ``python benchmarks/comm_teacher_speed.py [UPDATES]``.
"""

import sys
import time

import equinox as eqx
import jax
import optax

from nsrl.envs.multiagent import make
from nsrl.learn import comm_teacher as ct


def main(updates: int = 8, batch: int = 4) -> None:
    env = make("random-cross")
    teacher = ct.CommTeacher(ct.CommTeacherConfig(batch_size=batch))
    model = ct.CommTransformer(teacher.transformer_config(env), key=jax.random.PRNGKey(0))
    optimizer = optax.adam(1e-3)
    fns = {"compact": ct._make_compact_update(env, teacher.mask(env), 1e-3, batch),
           "padded": ct._make_update(env, teacher.mask(env), 1e-3, batch)}
    state = {name: (model, optimizer.init(eqx.filter(model, eqx.is_array))) for name in fns}
    for name, update in fns.items():
        start, (m, s) = time.perf_counter(), state[name]
        for u in range(10 if name == "compact" else 1):
            m, s, loss = update(m, s, jax.random.PRNGKey(1000 + u))
        jax.block_until_ready(loss)
        state[name] = (m, s)
        print(f"{name}: warm-up (compilation) {time.perf_counter() - start:.0f} s", flush=True)
    spent = dict.fromkeys(fns, 0.0)
    for u in range(updates):
        for name, update in fns.items():
            (m, s), start = state[name], time.perf_counter()
            m, s, loss = update(m, s, jax.random.PRNGKey(u))
            jax.block_until_ready(loss)
            spent[name] += time.perf_counter() - start
            state[name] = (m, s)
    for name, seconds in spent.items():
        print(f"{name}: {updates * batch} episodes in {seconds:.1f} s, {updates * batch / seconds:.2f} episodes/s")
    print(f"compact / padded: {spent['padded'] / spent['compact']:.2f}x")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 8)

"""Where a car policy's failing episodes first touch something.

For each learned policy, record ROLLOUTS episodes of SPLIT (the evaluation draw of
``nsrl train``, seed 1) and, for each failing one, report the first step at which the safety
circles touch a parked car or a road limit: the active mode, how many switches came before,
what was touched, and the features (x, y, 5θ, d1, d2) when the mode was entered and at the
touch. It also prints how fast each mode changes the two gaps on average, which tells
forward strokes (d1 shrinking) from reverse ones (d2 shrinking). Session 28 used it to find
that seeds 19, 46, 64 and 73 inch into the front car after a reverse stroke that ends at a
learned depth ``y ≤ c`` (docs/benchmarks/car.md).

Usage: python benchmarks/car_contacts.py ROLLOUTS SPLIT POLICY [POLICY ...] [--show N]
  e.g. python benchmarks/car_contacts.py 300 test runs/car64/policy.json --show 6
"""

from __future__ import annotations

import sys
from collections import Counter

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs import car, make
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import record_rollout

WHAT = ("back car", "front car", "road limit")


def penetrations(state: jax.Array, params: dict) -> jax.Array:
    """The car's safety error split into the back car, the front car and the road limits."""
    x, y, theta = state[0], state[1], state[2]
    centres, radii = car.safety_circles(x, y, theta)
    corner_x = car.vertices(x, y, theta)[:, 0]
    road = jax.nn.relu(jnp.max(corner_x) - car.ROAD_RIGHT) + jax.nn.relu(car.ROAD_LEFT - jnp.min(corner_x))
    return jnp.stack([car._penetration_back(centres, radii), car._penetration_front(centres, radii, params["d"]), road])


def report(path: str, rollouts: int, split: str, show: int) -> None:
    env = make("car")
    machine = StateMachine.from_json(open(path).read())
    arrays = compile_machine(machine)
    params, inits = sample_episodes(env, jax.random.PRNGKey(1), split, rollouts)
    runs = jax.vmap(lambda p, x: record_rollout(env, arrays, p, x, env.caps, 2000))(params, inits)
    features = np.asarray(jax.vmap(jax.vmap(env.features, in_axes=(0, None)))(runs.states, params))
    touch = np.asarray(jax.vmap(jax.vmap(penetrations, in_axes=(0, None)))(runs.states[:, 1:], params))
    modes, length = np.asarray(runs.modes), np.asarray(runs.length)
    success = np.asarray(runs.outcome.success)
    taken = np.arange(modes.shape[1])[None] < length[:, None]
    gaps = [env.feature_index("d1"), env.feature_index("d2")]
    change = features[:, 1:, gaps] - features[:, :-1, gaps]
    print(f"{path}: {split} success {success.mean():.3f} over {rollouts} episodes (first 2000 steps recorded)")
    for k, mode in enumerate(machine.modes):
        active = (modes == k) & taken
        if active.any():
            d1, d2 = change[active].mean(axis=0)
            print(f"  {mode.name}: d1 {d1:+.4f}, d2 {d2:+.4f} per step on average")
    where: Counter[str] = Counter()
    lines = []
    for i in np.flatnonzero(~success):
        hits = np.flatnonzero((touch[i].sum(axis=-1) > 0) & taken[i])
        if not len(hits):
            where["no touch in the recorded steps"] += 1
            continue
        t = hits[0]
        entered = t
        while entered > 0 and modes[i, entered - 1] == modes[i, t]:
            entered -= 1
        mode, what = machine.modes[modes[i, t]].name, WHAT[int(np.argmax(touch[i, t]))]
        where[f"{mode}, {what}"] += 1
        if len(lines) < show:
            switches = int((np.diff(modes[i, :t + 1]) != 0).sum())
            lines.append(f"    d = {float(params['d'][i]):.2f}: {mode} after {switches} switches touches the {what}; "
                         f"entered at {np.round(features[i, entered], 2)}, touching at {np.round(features[i, t + 1], 2)}")
    print("  failures by first touch: " + (", ".join(f"{k} {v}" for k, v in where.most_common()) or "none"))
    print("\n".join(lines))


def main(argv: list[str]) -> None:
    show = 0
    if "--show" in argv:
        at = argv.index("--show")
        show = int(argv[at + 1])
        argv = argv[:at] + argv[at + 2:]
    rollouts, split, paths = int(argv[0]), argv[1], argv[2:]
    for path in paths:
        report(path, rollouts, split, show)


if __name__ == "__main__":
    main(sys.argv[1:])

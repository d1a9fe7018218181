"""Where quad tunnels end in their zig-zag, by tunnel length.

Usage: python benchmarks/quad_tunnel_ends.py [N ...]   (default: 36 40 44 50 80)

Draws 4000 tunnels of the quad's test split and reports, for tunnels cut after N segments,
how often the last segment's floor is sinking and how often it is below 2.5. The quad's
machines fail at the tunnel's end when it ends low (``docs/benchmarks/quad.md``); all
training tunnels have 40 segments.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make


def main(lengths: list[int]) -> None:
    env = make("quad")
    floor = np.asarray(env.sample_params_batch(jax.random.PRNGKey(3), "test", 4000)["floor"])
    for n in lengths:
        last, before = floor[:, n - 1], floor[:, n - 2]
        sinking = last < before
        print(f"N = {n}: floor sinking at the end {sinking.mean():.2f}, floor at the end mean "
              f"{last.mean():.2f}, below 2.5 {(last < 2.5).mean():.2f}")


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [36, 40, 44, 50, 80])

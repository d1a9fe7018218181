"""The persistent compilation cache: a second process loads what the first compiled, with the
same results; switched off or unwritable, it stays out of the way.

Each case runs in a fresh interpreter, because JAX reads the cache settings once per process.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

PROGRAM = """
import json, sys, time
from nsrl.compile_cache import enable
where = enable(sys.argv[1], min_compile_seconds=0.0)
import jax, jax.numpy as jnp

@jax.jit
def f(x):
    for _ in range(30):
        x = jnp.sin(x) @ x.T + 1.0
    return x.sum()

value = float(f(jnp.linspace(0.0, 1.0, 64).reshape(8, 8)))
print(json.dumps({"where": where and str(where), "value": value}))
"""


def _run(directory: Path, **env: str) -> dict:
    done = subprocess.run([sys.executable, "-c", PROGRAM, str(directory)], capture_output=True, text=True,
                          env={**os.environ, **env}, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_second_process_reuses_the_compiled_program_with_the_same_result(tmp_path):
    cache = tmp_path / "cache"
    first = _run(cache)
    entries = sorted(p.name for p in cache.iterdir())
    assert first["where"] == str(cache)
    assert any(name.startswith("jit_f") for name in entries)
    second = _run(cache)
    assert second["value"] == first["value"]
    # Loaded, not compiled again: no new entry was written for the same program.
    assert sorted(p.name for p in cache.iterdir()) == entries


def test_switched_off_it_writes_nothing(tmp_path):
    cache = tmp_path / "cache"
    assert _run(cache, NSRL_COMPILE_CACHE="0")["where"] is None
    assert not cache.exists()


def test_an_unusable_directory_means_no_cache_not_an_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a directory")
    result = _run(blocker / "cache")
    assert result["where"] is None and math.isfinite(result["value"])

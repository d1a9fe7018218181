"""Suite-wide setup: one persistent JAX compilation cache for every test process.

The xdist workers and the in-process ``nsrl`` commands share it, so a program that several
tests build (the same simulator step, the same teacher) is compiled once per suite run. It
lives in this checkout (``.pytest_cache/nsrl-jax``), so a fresh clone starts cold.
"""

import os
from pathlib import Path

from nsrl.compile_cache import enable

os.environ.setdefault("NSRL_COMPILE_CACHE_DIR", str(Path(__file__).resolve().parent.parent / ".pytest_cache" / "nsrl-jax"))
enable()

"""A persistent cache of JAX's compiled programs, shared by every ``nsrl`` process.

Much of a short run's time is XLA compilation (about 45 s of a 100 s car run). With the cache
on, a second run of the same command, or any run that builds the same simulator and
learner programs, loads them from disk instead. Compiled programs are looked up by their
HLO, the JAX version and the machine, so a hit gives the same executable and bit-identical
results.

The cache is on for the command line. ``NSRL_COMPILE_CACHE=0`` turns it off;
``NSRL_COMPILE_CACHE_DIR`` moves it (default ``$XDG_CACHE_HOME/nsrl/jax``, else
``~/.cache/nsrl/jax``). It is capped at :data:`MAX_BYTES`; JAX drops the least recently used
programs beyond that (all eight control benchmarks need about 16 MB).
"""

from __future__ import annotations

import os
from pathlib import Path

#: compilations faster than this are not worth a disk entry
MIN_COMPILE_SECONDS = 0.5
#: size cap of the cache directory
MAX_BYTES = 1 << 30


def default_dir() -> Path:
    """Where the cache lives unless ``NSRL_COMPILE_CACHE_DIR`` says otherwise."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "nsrl" / "jax"


def enable(directory: str | Path | None = None, min_compile_seconds: float = MIN_COMPILE_SECONDS) -> Path | None:
    """Point JAX's persistent compilation cache at ``directory`` (or the default) for programs
    whose compilation takes at least ``min_compile_seconds``; returns the directory, or ``None``
    when the cache is switched off or the directory cannot be created or written (then every
    process simply compiles, as without a cache). Call it before the first compilation."""
    if os.environ.get("NSRL_COMPILE_CACHE", "1").strip().lower() in ("0", "off", "false", "no"):
        return None
    path = Path(directory or os.environ.get("NSRL_COMPILE_CACHE_DIR") or default_dir())
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if not os.access(path, os.W_OK):
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_seconds)
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)
    return path

"""JAX's persistent compilation cache for the command line (`hbmjax ...` turns it on in `main`), the notebooks
(their first cell calls `hj.enable_compilation_cache()`) and Dask workers (`_dask.worker_env`).

Every `hbmjax` command compiles the same programs for the same (K, N_t); with the cache a second
call loads them from disk instead. Location: `$HBMJAX_CACHE_DIR` if set, else the user cache
folder (`platformdirs.user_cache_dir("hbmjax")/jax`). `HBMJAX_CACHE_DIR=off` (or `0`, `none`,
empty) disables it; a `JAX_COMPILATION_CACHE_DIR` set by the user is left as it is.

One folder is shared by every process on the machine (Dask workers, two commands at once): the
cache is size-limited (`MAX_BYTES`, least recently used programs evicted), which makes JAX take a
file lock (`filelock`) around every read and write, so no process reads a half-written entry.
"""

from __future__ import annotations

import os

_OFF = {"", "0", "off", "none", "false", "no"}
MAX_BYTES = 4 * 2**30  # 4 GiB; a default sweep's programs are ~1 MB


def cache_dir() -> str | None:
    """The folder `enable_compilation_cache` uses, or None where it is disabled or set by the user."""
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return None
    d = os.environ.get("HBMJAX_CACHE_DIR")
    if d is not None:
        return None if d.strip().lower() in _OFF else os.path.abspath(os.path.expanduser(d))
    import platformdirs

    return os.path.join(platformdirs.user_cache_dir("hbmjax"), "jax")


def enable_compilation_cache() -> str | None:
    """Turn on JAX's persistent compilation cache at `cache_dir()`, every program kept however
    quickly it compiled: a default `hbmjax sweep` compiles ~120 small ones besides its large ones,
    and loading them too makes a warm sweep 14.8 s instead of 17.7 s (median of 3 alternating
    runs, 2-core CPU, 2026-12-16). Returns the folder, or None if nothing was changed."""
    d = cache_dir()
    if d is None:
        return None
    _use(d)
    return d


def enable_in_worker() -> str | None:
    """In a Dask worker: use the folder `_dask.worker_env()` gave it (`JAX_COMPILATION_CACHE_DIR`),
    else `cache_dir()`, keeping every program as `enable_compilation_cache` does. JAX reads
    `JAX_COMPILATION_CACHE_DIR` only when it is imported, and a worker spawned by a local cluster
    imports it first (it re-imports the client's `__main__`, hbmjax's CLI, before the Nanny sets the
    worker's environment): without this its programs were never cached (measured: a second
    `hbmjax batch` as slow as the first). Effective before the process's first compile; a no-op
    after it. Returns the folder, or None."""
    d = os.environ.get("JAX_COMPILATION_CACHE_DIR") or cache_dir()
    if d:
        _use(d)
    return d


def _use(d: str) -> None:
    import jax

    os.makedirs(d, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", MAX_BYTES)  # eviction on: reads and writes take a file lock

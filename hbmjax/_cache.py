"""JAX's persistent compilation cache for the command line (`hbmjax ...` turns it on in `main`), the notebooks
(their first cell calls `hj.enable_compilation_cache()`) and Dask workers (`_dask.worker_env`).

Every `hbmjax` command compiles the same programs for the same (K, N_t); with the cache a second
call loads them from disk instead. Location: `$HBMJAX_CACHE_DIR` if set, else the user cache
folder (`platformdirs.user_cache_dir("hbmjax")/jax`). `HBMJAX_CACHE_DIR=off` (or `0`, `none`,
empty) disables it; a `JAX_COMPILATION_CACHE_DIR` set by the user is left as it is.

One folder is shared by every process on the machine (Dask workers, two commands at once). JAX's
own size limit is off (`jax_compilation_cache_max_size = -1`, JAX's default): with it on, JAX
scans the whole folder, a stat and an access-time file per program, on every write, so a cold
command got slower as the folder grew (measured: 45 ms per write at 2259 programs, a cold
`hbmjax sweep --harmonics 14 --samples 1024` 21.1 s in an empty folder, 26.1 s in that one).
Instead `prune` keeps the folder under `MAX_BYTES`, least recently used programs first, at most
once an hour per folder. Without JAX's lock a process can read a program another is still
writing; its decompression fails, and JAX warns, compiles the program itself and carries on:
JAX's default behaviour for a shared folder.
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
    runs, 2-core CPU). Returns the folder, or None if nothing was changed."""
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
        # a size limit given to the client (CI sets one) holds in its workers too: a folder must
        # not be written by processes with JAX's eviction on and off (with it on, JAX reads an
        # access-time file for every program, and programs written with it off have none)
        _use(d, int(os.environ.get("JAX_COMPILATION_CACHE_MAX_SIZE") or -1))
    return d


def _use(d: str, max_size: int = -1) -> None:
    import jax

    os.makedirs(d, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    jax.config.update("jax_compilation_cache_max_size", max_size)  # -1: no per-write scan of the folder (module docstring)
    if max_size == -1:
        prune(d)


PRUNE_EVERY_S = 3600.0
_MARK = ".hbmjax-pruned"


def due(d: str, every_s: float) -> bool:
    """True at most once per `every_s` seconds per folder `d` (by the mtime of `d/.hbmjax-pruned`,
    touched when it says True): most processes do not scan a cache folder."""
    import time

    mark = os.path.join(d, _MARK)
    try:
        if time.time() - os.stat(mark).st_mtime < every_s:
            return False
    except FileNotFoundError:
        pass
    try:
        with open(mark, "w"):
            pass
    except OSError:
        return False
    return True


def prune(d: str, max_bytes: int = MAX_BYTES, *, every_s: float = PRUNE_EVERY_S) -> int:
    """Delete the least recently used compiled programs in folder `d` (`*-cache` files, by the
    later of their access and modification times; with their `*-atime` files, and `*-atime`
    files left without a program) until the programs take at most `max_bytes` bytes. Does
    nothing if `d` was pruned less than `every_s` seconds ago (the mtime of `d/.hbmjax-pruned`),
    so most processes do not scan the folder. Returns the number of programs deleted."""
    if not due(d, every_s):
        return 0
    try:
        progs, atimes, total = [], set(), 0
        with os.scandir(d) as it:
            for e in it:
                if e.name.endswith("-cache"):
                    st = e.stat()
                    progs.append((max(st.st_atime, st.st_mtime), st.st_size, e.name[:-6]))
                    total += st.st_size
                elif e.name.endswith("-atime"):
                    atimes.add(e.name[:-6])
    except OSError:  # a folder we cannot write or read: JAX reports what it cannot do itself
        return 0
    keys = {k for _, _, k in progs}
    for k in atimes - keys:
        _remove(os.path.join(d, k + "-atime"))
    victims = least_recent(progs, total, max_bytes)
    for _, _, k in victims:
        _remove(os.path.join(d, k + "-cache"))
        _remove(os.path.join(d, k + "-atime"))
    return len(victims)


def least_recent(entries, total: int, max_bytes: int) -> list:
    """The entries (last use, size in bytes, name) to delete, least recently used first, so that
    the `total` bytes of all entries come down to at most `max_bytes`."""
    out = []
    for e in sorted(entries):
        if total <= max_bytes:
            break
        out.append(e)
        total -= e[1]
    return out


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:  # another process pruned it first
        pass

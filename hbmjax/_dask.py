"""Studies on Dask workers: every core of this machine, or a cluster (SLURM/PBS via dask-jobqueue,
Kubernetes, `dask scheduler` + `dask worker` by hand).

A study's chunks are independent tasks. `run_chunks` submits the missing ones, writes each as it
arrives (through the caller's `finished`), and lets the scheduler recompute a chunk whose worker
died. Workers run XLA single-threaded (`worker_env`): one chunk per core, no thread pools
competing for the cores (which collapses throughput when the machine is busy).
"""

from __future__ import annotations

import logging
import os
import re
import signal
import threading
import time
import warnings

WORKER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def _merge_flags(flags: str, extra: str) -> str:
    """`flags` with those of `extra` it lacks appended. JAX's compile-cache key hashes every
    XLA flag, repeats included: a worker whose XLA_FLAGS repeated the client's would find none
    of the client's programs in the shared cache."""
    have = flags.split()
    return " ".join(have + [f for f in extra.split() if f not in have])


def worker_env() -> dict:
    """Environment for a worker process: single-threaded XLA, float64, and this machine's
    compile cache folder (pass it to your cluster, e.g. dask-jobqueue's job_script_prologue)."""
    from ._cache import cache_dir

    env = dict(XLA_FLAGS=_merge_flags(os.environ.get("XLA_FLAGS", ""), WORKER_XLA_FLAGS), JAX_ENABLE_X64="1",
               OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    d = os.environ.get("JAX_COMPILATION_CACHE_DIR") or cache_dir()
    if d:
        env["JAX_COMPILATION_CACHE_DIR"] = d  # shared by all workers (`_cache.enable_in_worker`)
        if os.environ.get("JAX_COMPILATION_CACHE_MAX_SIZE"):
            env["JAX_COMPILATION_CACHE_MAX_SIZE"] = os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"]
    return env


def _probe() -> dict:
    """Runs on each worker before its first task: imports hbmjax, turns on the compile cache
    (`_cache.enable_in_worker`; every chunk does it again in `_task`, for workers that join
    later), reports versions."""
    import jax

    import hbmjax

    from ._cache import enable_in_worker

    enable_in_worker()
    return dict(hbmjax=hbmjax.__version__, jax=jax.__version__, x64=bool(jax.config.jax_enable_x64),
                xla_flags=os.environ.get("XLA_FLAGS", ""))


def check_workers(client, timeout: float = 30.0) -> dict:
    """Every worker of `client` imports hbmjax (and float64 is on); ValueError naming the worker otherwise."""
    try:
        info = client.run(_probe, wait=True)
    except Exception as e:  # a worker without hbmjax cannot even unpickle _probe
        raise ValueError(f"--scheduler/--workers: a Dask worker cannot import hbmjax ({type(e).__name__}: {e}); "
                         "install hbmjax (same version) in the workers' environment") from None
    if not info:
        raise ValueError("--scheduler: the Dask cluster has no workers")
    versions = {v["hbmjax"] for v in info.values()}
    from . import __version__

    if versions != {__version__}:
        raise ValueError(f"Dask workers run hbmjax {sorted(versions)}, this process {__version__}: use the same version everywhere")
    threads = {w: d.get("nthreads", 1) for w, d in client.scheduler_info().get("workers", {}).items()}
    multi = [f"{w} ({n} threads)" for w, n in sorted(threads.items()) if n > 1]
    if multi:
        warnings.warn(f"Dask workers {', '.join(multi)}: hbmjax runs one chunk at a time per process (see README, cluster "
                      "recipe), so their other threads idle; start workers with --nthreads 1", stacklevel=2)
    return info


def local_client(workers: int):
    """A `distributed.Client` on a new local cluster of `workers` worker processes (one thread
    each, `worker_env()`); close it (or use it as a context manager) when done."""
    from ._validate import check_int

    n = check_int("workers", workers, lo=1, hi=256)
    from distributed import Client, LocalCluster

    # the worker processes ignore SIGINT (an ignored signal stays ignored in the processes they
    # start): a Ctrl-C at the terminal reaches the whole process group, and the client's process
    # alone stops the study (`_cli`); workers that took it printed their tracebacks
    main = threading.current_thread() is threading.main_thread()
    before = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None, env=worker_env(),
                               silence_logs=logging.ERROR)
    finally:
        if main:
            signal.signal(signal.SIGINT, before)
    client = Client(cluster)
    try:
        check_workers(client)
    except Exception:
        client.close()
        cluster.close()
        raise
    return client


_ADDRESS = re.compile(r"^(?:(tcp|tls|inproc|ws|wss|ucx)://)?[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")


def connect(address: str, timeout: float = 5.0):
    """A `distributed.Client` on the scheduler at `address` (e.g. tcp://10.0.0.5:8786), checked:
    a malformed or unreachable address, or workers without hbmjax, raise ValueError within
    about `timeout` seconds, naming --scheduler."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise ValueError(f"--scheduler: {address!r} is not a scheduler address (expected tcp://HOST:PORT or HOST:PORT)")
    from distributed import Client

    addr = address.strip()
    if "://" not in addr:
        addr = "tcp://" + addr
    try:
        client = Client(addr, timeout=f"{timeout}s")
    except (OSError, TimeoutError) as e:
        raise ValueError(f"--scheduler: cannot reach the Dask scheduler at {address} within {timeout:g} s ({type(e).__name__})") from None
    try:
        t0 = time.monotonic()
        while not client.scheduler_info().get("workers"):
            if time.monotonic() - t0 > timeout:
                raise ValueError(f"--scheduler: the Dask scheduler at {address} has no workers (waited {timeout:g} s)")
            time.sleep(0.2)
        check_workers(client)
    except Exception:
        client.close()
        raise
    return client


def _task(fn, *args):
    """A chunk on a worker: the compile cache on first (a worker that joined after
    `check_workers`, e.g. an adaptive dask-jobqueue cluster, has not run `_probe`), then fn."""
    from ._cache import enable_in_worker

    enable_in_worker()
    return fn(*args)


def run_chunks(client, fn, system, chunks: dict, args: tuple, finished, *, key: str, lost_timeout: float = 60.0) -> None:
    """Run fn(system, zeta_chunk, *args) for every {index: zeta_chunk} on the client's workers;
    call finished(index, result) in this process as each result arrives.

    A worker that dies holding a chunk: the scheduler runs the chunk again on another worker.
    No worker at all for `lost_timeout` seconds, or a chunk that killed several workers: the
    study stops with RuntimeError; every chunk finished before is already written."""
    import jax
    import numpy as np
    from distributed import wait

    check_workers(client)
    # plain arrays over the wire, inside each task (not scattered: scattered data dies with the
    # workers that hold it, a task's own arguments stay with the scheduler and survive them)
    host = jax.tree_util.tree_map(lambda a: np.asarray(a) if hasattr(a, "shape") else a, system)
    futs = {client.submit(_task, fn, host, chunks[c], *args, key=f"{key}-{c:04d}", pure=False, retries=0): c for c in chunks}
    pending = set(futs)
    lost_since = None
    try:
        while pending:
            try:
                done, pending = wait(pending, timeout=1.0, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            for f in done:
                try:
                    res = f.result(timeout=5.0)
                except TimeoutError:  # its result died with its worker before it was fetched: recomputed
                    pending.add(f)
                    continue
                except Exception as e:
                    if type(e).__name__ == "KilledWorker":
                        raise RuntimeError(f"chunk {futs[f]} killed {type(e).__name__} workers repeatedly (out of memory?); "
                                           "finished chunks are saved, run the same study again to retry the rest") from None
                    raise
                finished(futs[f], res)
            if pending:
                n_workers = len(client.scheduler_info().get("workers", {}))
                if n_workers:
                    lost_since = None
                elif lost_since is None:
                    lost_since = time.monotonic()
                elif time.monotonic() - lost_since > lost_timeout:
                    raise RuntimeError(f"every Dask worker is gone (none for {lost_timeout:g} s) with {len(pending)} chunk(s) left; "
                                       "the finished chunks are saved: run the same study again to compute only the missing ones")
    finally:
        for f in pending:
            f.cancel()

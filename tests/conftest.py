import os

# One JAX persistent compilation cache per CI run (set by .ci/run), shared by the pytest-xdist
# workers, the notebook kernels and the Dask workers they start: what one compiles the others
# load. Size-limited, so JAX takes a file lock around every read and write (no process reads a
# half-written entry); Dask workers keep that limit (`_cache.enable_in_worker`). The user cache
# folder is not size-limited by JAX (its limit rescans the folder on every write): hbmjax._cache
# prunes it instead. Here the folder holds a few hundred programs (.ci/run keeps those that took >= 0.2 s).
os.environ.setdefault("JAX_ENABLE_X64", "1")
if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(4 * 2**30))  # = hbmjax._cache.MAX_BYTES (jax reads it on import)
_worker = os.environ.get("PYTEST_XDIST_WORKER")
if _worker and int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")) > 1:
    # two workers on two cores: single-threaded XLA in each, or their thread pools oversubscribe
    flags = os.environ.get("XLA_FLAGS", "")
    if "multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()

import hbmjax  # noqa: E402,F401  (enables float64)
from hbmjax._xla import configure_process  # noqa: E402

# as the CLI and Dask workers run (nothing has been computed yet): single-threaded OpenBLAS (with
# two xdist workers each LAPACK call would otherwise start a thread per core as well) and XLA's
# faster CPU compile (the cold `-m "not slow"` suite 81 against 119 s, 2026-12-18). The notebook
# kernels, CLI subprocesses and Dask workers the tests start inherit both.
configure_process()
import pytest  # noqa: E402

import hbmjax as hj  # noqa: E402


@pytest.fixture(scope="session")
def paper_quick(tmp_path_factory):
    """One `hbmjax paper --quick` run per test session (used by the paper and notebook tests)."""
    from hbmjax._cli import main

    out = tmp_path_factory.mktemp("paper") / "paper"
    assert main(["paper", "--quick", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="session")
def paper_branch():
    """The default `hbmjax sweep` branch of the paper system (K = 25, N_t = 4096, ω̄ 0.2..2.5) and
    its stability, once per session (per xdist worker)."""
    system = hj.paper_system()
    br = hj.continuation(system, 0.2, 2.5).trim()
    return system, br, hj.stability(system, br)


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's in-memory compiled programs after a test module once the process holds more
    than HBMJAX_TEST_CLEAR_GB (default 3 GB resident; 0: after every module). One pytest process
    runs the whole suite; never dropped, it grew to ~6 GB of executables, and in one CI run XLA
    aborted while serialising an executable for the persistent cache late in the run
    (test_validation, not reproducible alone). Dropped after every module, each module traced and
    compiled again the small programs (under the cache's 0.2 s) that the modules before it had:
    the `-m "not slow"` suite took 96.6 s that way against 90.9 s with the 3 GB limit (one cold
    run each, 2026-12-17), peak 1.8 GB."""
    yield
    import gc

    import jax

    limit = float(os.environ.get("HBMJAX_TEST_CLEAR_GB", "3"))
    if limit > 0:
        with open("/proc/self/statm") as f:
            rss = int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**30
        if rss < limit:
            return
    jax.clear_caches()
    gc.collect()

"""LAPACK threads in hbmjax's own processes: the command line, Dask workers and the test suite.

JAX's CPU linear algebra (the Hill eigenvalues, LU solves) calls the LAPACK of SciPy's OpenBLAS,
which by default starts a thread per core for every call. At hbmjax's sizes that costs more than
it gives: the 202 × 202 Hill eigenvalue solve of the default sweep takes 8.5 ms single-threaded
against 17.1 ms with a thread per core, and the stability of the default branch 3.04 s against
3.75 s (`python -m benchmarks.lapack_threads`, 2-core Xeon, 2026-12-18). OpenBLAS reads its thread count once,
when SciPy's LAPACK is first loaded (JAX loads it at its first linear-algebra call), so this
must run before that.
"""

from __future__ import annotations

import os

# OpenBLAS takes the first of these that is set; a user's choice is never overridden
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")


def single_threaded_lapack() -> bool:
    """Set OPENBLAS_NUM_THREADS=1 for this process (and those it starts) unless one of
    `THREAD_VARS` is already set. Effective if called before the process's first LAPACK call;
    returns True if it set the variable."""
    if any(os.environ.get(v) for v in THREAD_VARS):
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    return True

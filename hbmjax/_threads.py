"""LAPACK threads: one, in every process that imports hbmjax (a script, a notebook, the command
line, Dask workers, the test suite), unless the user chose a count.

JAX's CPU linear algebra (the Hill eigenvalues, LU solves) calls the LAPACK of SciPy's OpenBLAS,
which by default starts a thread per core for every call. At hbmjax's sizes that costs more than
it gives: the 202 × 202 Hill eigenvalue solve of the default sweep takes 8.5 ms single-threaded
against 17.1 ms with a thread per core, and the stability of the default branch 3.04 s against
3.75 s (`python -m benchmarks.lapack_threads`, 2-core Xeon). OpenBLAS reads its thread count once,
when SciPy's LAPACK is first loaded (JAX loads it at its first linear-algebra call), so this
must run before that; where SciPy's LAPACK is already loaded (a script that imported SciPy
first), `threadpoolctl` limits it instead. The variable also reaches NumPy's BLAS where NumPy is
first loaded after it (`import hbmjax` before NumPy); an already loaded NumPy keeps its threads.
"""

from __future__ import annotations

import os
import sys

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


def single_threaded_lapack_here() -> bool:
    """`single_threaded_lapack`, and where SciPy's OpenBLAS is already loaded in this process,
    its threads limited to one by `threadpoolctl` (the LAPACK JAX calls; NumPy's BLAS untouched).
    Nothing where the user set one of `THREAD_VARS`. Called when hbmjax is imported."""
    if not single_threaded_lapack():
        return False
    if "scipy.linalg" in sys.modules:
        from threadpoolctl import ThreadpoolController  # only where SciPy's LAPACK is loaded already

        for lib in ThreadpoolController().lib_controllers:
            if lib.user_api == "blas" and "scipy.libs" in lib.filepath.replace("\\", "/"):
                lib.set_num_threads(1)
    return True

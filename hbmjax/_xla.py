"""XLA compile settings for hbmjax's own processes: the command line, the Dask workers it
starts, the test suite and `python -m benchmarks`.

XLA's CPU backend (jaxlib 0.10) emits its fusions through the new MLIR "fusion emitters" by
default. hbmjax's programs (many small elementwise fusions over the AFT samples, loops with
a few large bodies) compile about a third faster with the older emitters and run as fast:
backend compile of the paper branch's continuation and stability at K = 12, N_t = 1024 took
4.1 against 6.4 s, a cold `hbmjax sweep` 23.6 against 28.7 s, a warm one the same (8.9–9.4
against 9.0–9.9 s, alternating runs), 2-core Xeon; results agree to 1e-12
relative. XLA reads XLA_FLAGS once, when its CPU backend starts (at the first computation,
not at `import jax`), so this must run before that.
"""

from __future__ import annotations

import os

FAST_COMPILE_FLAG = "--xla_cpu_use_fusion_emitters=false"
# the jaxlib releases where the flag exists and was measured; XLA aborts on a flag it does not know
_MEASURED = ((0, 10), (0, 11))


def _supported() -> bool:
    try:
        import jaxlib

        v = tuple(int(p) for p in jaxlib.__version__.split(".")[:2])
    except (ImportError, ValueError):
        return False
    return _MEASURED[0] <= v < _MEASURED[1]


def fast_cpu_compile() -> bool:
    """Put `FAST_COMPILE_FLAG` first in XLA_FLAGS for this process (and those it starts) unless the
    user's XLA_FLAGS already set `xla_cpu_use_fusion_emitters` (either value), or jaxlib is
    outside the measured releases. Effective if called before the process's first computation;
    returns True if it changed XLA_FLAGS."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" in flags or not _supported():
        return False
    # first: XLA stops reading XLA_FLAGS at a word without "--", such as the widely copied
    # "intra_op_parallelism_threads=1" (hbmjax's own worker flags carry it), and silently ignores
    # every flag after it (measured: appended after it, this flag changed neither compile time nor results)
    os.environ["XLA_FLAGS"] = (FAST_COMPILE_FLAG + " " + flags).strip()
    return True


def configure_process() -> None:
    """The settings of hbmjax's own processes (the command line, the test suite, `python -m
    benchmarks`), before their first computation: LAPACK single-threaded
    (`_threads.single_threaded_lapack`) and the faster XLA compile (`fast_cpu_compile`). Dask
    workers get both through `_dask.worker_env` (from the client's environment)."""
    from ._threads import single_threaded_lapack

    single_threaded_lapack()
    fast_cpu_compile()

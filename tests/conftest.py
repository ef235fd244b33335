import os

# One JAX persistent compilation cache per CI run (set by .ci/run); harmless locally.
os.environ.setdefault("JAX_ENABLE_X64", "1")

import hbmjax  # noqa: E402,F401  (enables float64)

import pytest  # noqa: E402


@pytest.fixture(scope="session")
def paper_quick(tmp_path_factory):
    """One `hbmjax paper --quick` run per test session (used by the paper and notebook tests)."""
    from hbmjax._cli import main

    out = tmp_path_factory.mktemp("paper") / "paper"
    assert main(["paper", "--quick", "--out", str(out)]) == 0
    return out


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's in-memory compiled programs after each test module. One pytest process runs
    the whole suite; without this it grew to ~6 GB of executables, and in one CI run XLA aborted
    while serialising an executable for the persistent cache late in the run (test_validation,
    not reproducible alone). The persistent cache makes a recompile in a later module cheap."""
    yield
    import gc

    import jax

    jax.clear_caches()
    gc.collect()

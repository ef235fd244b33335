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

import os

# One JAX persistent compilation cache per CI run (set by .ci/run); harmless locally.
os.environ.setdefault("JAX_ENABLE_X64", "1")

import hbmjax  # noqa: E402,F401  (enables float64)

"""Every Python example of the README runs as written, as a plain script in a fresh process (the
Dask one with its `__main__` guard included), at a small discretisation: each block's
discretisations and ranges are replaced by small ones (`SMALL`), nothing else."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

# (what the README writes, what the test runs instead): smaller discretisations and ranges only
SMALL = [  # the configurations of notebooks 05 and 02 (their compiled programs are in the shared compile cache)
    ("hj.HarmonicBalance(harmonics=25, samples=4096)", "hj.HarmonicBalance(harmonics=6, samples=128)"),
    ("hj.explore(hj.paper_system(), (1.0, 1.6))",
     "hj.explore(hj.paper_system(), (1.18, 1.22), hb=hj.HarmonicBalance(harmonics=10, samples=512), grid=0.02, starts=16,"
     " guesses=0, max_period=3, lyapunov_periods=0)"),
    ("np.linspace(0.02, 0.2, 16), \"zeta_out\", client=client)",
     "np.linspace(0.04, 0.2, 6), \"zeta_out\", client=client, hb=hj.HarmonicBalance(harmonics=8, samples=512), chunk=3,"
     " K_hill=8, progress=False)"),
]


def python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


BLOCKS = python_blocks((ROOT / "README.md").read_text())


def test_readme_has_its_examples():
    assert len(BLOCKS) >= 5
    for old, _ in SMALL:  # every replacement still matches the README (else the test would run the full size)
        assert sum(old in b for b in BLOCKS) == 1, old


@pytest.mark.slow
@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_readme_python_example_runs_as_a_plain_script(i, tmp_path):
    code = BLOCKS[i]
    if "import hbmjax" not in code:  # a continuation of the block before it
        code = BLOCKS[i - 1] + "\n" + code
    for old, new in SMALL:
        code = code.replace(old, new)
    script = tmp_path / "example.py"
    script.write_text(code)
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS",)}
    r = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "Traceback" not in r.stderr

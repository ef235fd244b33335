"""`hbmjax paper --quick`: every figure and CSV exists and holds finite data."""

import pytest

from hbmjax._cli import main
from hbmjax._io import read_csv

import numpy as np


@pytest.mark.slow
def test_paper_quick_writes_figures_and_report(tmp_path):
    out = tmp_path / "paper"
    assert main(["paper", "--quick", "--out", str(out)]) == 0
    for name in ("fig02a", "fig02b", "fig02c", "fig02d", "fig04a"):
        assert (out / f"{name}.png").stat().st_size > 10_000
        cols = read_csv(out / f"{name}.csv")
        assert len(cols) >= 2
        for v in cols.values():
            assert v.dtype == np.float64 and v.size > 50 and np.all(np.isfinite(v))
    rep = (out / "report.md").read_text()
    assert "Configuration" in rep and "Peak RMS" in rep
    # Fig. 2b: T_S at phi_p1 from the CSV equals k_C1 * phi_p1 (piecewise-linear value)
    c = read_csv(out / "fig02b.csv")
    assert np.interp(0.05, c["theta"], c["T_S"]) == pytest.approx(0.505, abs=2e-3)

"""`hbmjax paper --quick`: every figure and CSV exists and holds finite data; the report's
bifurcation table is the bifurcations.csv of the same run."""

import re

import numpy as np
import pytest

from hbmjax._io import read_csv

FIGS = ["fig02a", "fig02b", "fig02c", "fig02d", "fig04a", "fig04b", "fig04c", "fig05a", "fig05b", "fig07a", "fig07b", "fig08a", "fig08b",
        "fig08c", "fig09a", "fig09b", "fig10a", "fig10b", "fig10c", "fig11", "fig12a", "fig12b", "fig12c", "fig13"]
TEXT = {"regime", "curve", "type_paper", "type_floquet", "transition"}


@pytest.mark.slow
@pytest.mark.xdist_group("paper")
def test_paper_quick_writes_figures_and_report(paper_quick):
    out = paper_quick
    for name in FIGS:
        assert (out / f"{name}.png").stat().st_size > 10_000, name
        cols = read_csv(out / f"{name}.csv")
        assert len(cols) >= 2, name
        for k, v in cols.items():
            if k not in TEXT:
                assert v.dtype == np.float64 and np.all(np.isfinite(v)), (name, k)
    # Fig. 2b: T_S at phi_p1 from the CSV equals k_C1 * phi_p1 (piecewise-linear value)
    c = read_csv(out / "fig02b.csv")
    assert np.interp(0.05, c["theta"], c["T_S"]) == pytest.approx(0.505, abs=2e-3)
    # Fig. 4a: stable flag consistent with the multipliers written beside it
    b = read_csv(out / "fig04a.csv")
    mu = np.maximum(np.hypot(b["mu1_re"], b["mu1_im"]), np.hypot(b["mu2_re"], b["mu2_im"]))
    np.testing.assert_array_equal(b["stable"] == 1, mu <= 1 + 1e-9)
    # report table == bifurcations.csv
    bif = read_csv(out / "bifurcations.csv")
    rep = (out / "report.md").read_text()
    rows = [ln for ln in rep.splitlines() if re.match(r"^\| \d+\.\d{5} \|", ln)]
    assert len(rows) == len(bif["wbar"]) >= 4
    for ln, w, tr, tp, tf in zip(rows, bif["wbar"], bif["transition"], bif["type_paper"], bif["type_floquet"]):
        cells = [x.strip() for x in ln.strip("|").split("|")]
        assert float(cells[0]) == pytest.approx(w, abs=1e-5) and cells[2] == tr and cells[5] == tp and cells[6] == tf
    assert "Configuration" in rep and "Comparison with the paper" in rep
    # the families the paper does not show: above resonance the period-3 orbit a run from rest settles on (tests/test_explore.py)
    assert "## Periodic families the paper does not show" in rep
    assert any(re.match(r"^\| \d+ \| 3 \| ", ln) for ln in rep.splitlines())
    assert (out / "explore" / "families.csv").exists() and (out / "explore" / "all.png").exists()
    # Independent evidence from the time domain (Figs. 11, 13 CSVs) against the HBM branch:
    # inside a window where the HBM branch is unstable between two period doublings, the
    # time domain has more than one Poincaré point per frequency; where the branch has exactly
    # one solution at that wbar and it is stable, exactly one.
    pd = [(w, tr) for w, tr, tf in zip(bif["wbar"], bif["transition"], bif["type_floquet"]) if tf == "period-doubling"]
    windows = [(a[0], b[0]) for a, b in zip(pd, pd[1:]) if a[1] == "STU" and b[1] == "UTS"]
    assert windows
    wb, st = b["wbar"], b["stable"] == 1
    n_in, n_one = 0, 0
    for fig in ("fig11", "fig13"):
        td = read_csv(out / f"{fig}.csv")
        for w in np.unique(td["wbar"]):
            theta = td["theta"][td["wbar"] == w]
            distinct = len(np.unique(np.round(theta, 5)))
            if any(lo + 2e-3 < w < hi - 2e-3 for lo, hi in windows):
                assert distinct > 1, (fig, w)
                n_in += 1
            crossings = np.nonzero(np.diff(np.sign(wb - w)) != 0)[0]
            if len(crossings) == 1 and st[crossings[0]] and st[crossings[0] + 1]:
                assert distinct == 1, (fig, w)
                n_one += 1
    assert n_in >= 2 and n_one >= 2, (n_in, n_one)

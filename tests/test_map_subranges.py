"""Regime maps over sub-ranges and in another parameter agree with independent single branches.

For each map (two sub-ranges of ζ other than the default, and the last stage's stiffness k4):
at three parameter values inside its range an independent branch (`continuation` over the map's
ω̄ range + `bifurcation_points`) is computed, and its located folds and period doublings must be
the map's curves of their kind re-solved at that value, one to one, to 1e-5 in ω̄. One to one:
a curve that ended early, a spurious cusp or a closing window that the branches contradict,
or a lost curve, changes the count. The shaded bands (between the folds of a pair; inside a
period-doubling window) must be the branch's intervals."""

from __future__ import annotations

import numpy as np
import pytest

import hbmjax as hj
from hbmjax._curves import FOLD, PD, parameter_setter, resolve_at, unstable_bands

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("curves")]

HB = hj.HarmonicBalance(harmonics=12, samples=4096)  # its fold ladders (stage transitions) narrower than 1e-6 in wbar: 1.5e-4 at N_t = 512
W_RANGE = (0.85, 1.1)  # the primary resonance's fold pair and the period-doubling window near 1

CASES = [("zeta", (0.03, 0.05), (0.035, 0.04, 0.045)), ("zeta", (0.06, 0.1), (0.065, 0.08, 0.095)),
         ("k4", (1700.0, 2000.0), (1750.0, 1850.0, 1950.0))]


def _branch_points(system, name, v):
    setter, _ = parameter_setter(name, system)
    s = setter(system, np.float64(v))
    b = hj.continuation(s, *W_RANGE, hb=HB).trim()
    pts = [q for q in hj.bifurcation_points(s, b) if q["type_floquet"] in (FOLD, PD) and q["located"]]
    return {k: sorted(q["wbar"] for q in pts if q["type_floquet"] == k) for k in (FOLD, PD)}


@pytest.mark.parametrize("name, p_range, values", CASES, ids=[f"{n}-{r[0]:g}-{r[1]:g}" for n, r, _ in CASES])
def test_map_over_a_sub_range_agrees_with_single_branches(name, p_range, values):
    s = hj.paper_system()
    rm = hj.regime_map(s, name, p_range, hb=HB, wbar_range=W_RANGE, threads=1)
    for v in values:
        ref = _branch_points(s, name, v)
        for kind in (FOLD, PD):
            on = sorted(r["wbar"] for cv in rm.curves if cv.kind == kind for r in resolve_at(s, cv, v, name, hb=HB)
                        if r["converged"] and W_RANGE[0] < r["wbar"] < W_RANGE[1])
            assert len(on) == len(ref[kind]), (name, v, kind, on, ref[kind], rm.codim2())
            assert np.max(np.abs(np.asarray(on) - np.asarray(ref[kind])), initial=0.0) <= 1e-5, (name, v, kind, on, ref[kind])
        # the shading: the bistable band between the branch's fold pair, the window between its period doublings
        for kind, bands in ((FOLD, unstable_bands(rm, FOLD, [v])[0]), (PD, unstable_bands(rm, PD, [v])[0])):
            w = ref[kind]
            want = [(w[i], w[i + 1]) for i in range(0, len(w) - 1, 2)]
            assert len(bands) == len(want), (name, v, kind, bands, want)
            np.testing.assert_allclose(np.asarray(bands).reshape(-1, 2), np.asarray(want).reshape(-1, 2), atol=1e-4)
    # no codim-2 point inside the range where the three branches see the same number of folds and period doublings
    counts = [tuple(len(x) for x in _branch_points(s, name, v).values()) for v in (p_range[0] + 1e-9 * abs(p_range[0]), p_range[1])]
    if counts[0] == counts[1]:
        assert not [c for c in rm.codim2() if p_range[0] < c["p"] < p_range[1] and W_RANGE[0] < c["wbar"] < W_RANGE[1]], rm.codim2()

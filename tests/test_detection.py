"""Bifurcation detection inside the continuation (issue 20): an instability window narrower than
the step is found, its ends are period doublings confirmed by the time domain, and the plain
continuation (detect=False) is what it was."""

import jax.numpy as jnp
import numpy as np
import pytest

import hbmjax as hj
from hbmjax._timedomain import simulate_one

# At zeta = 0.075 the period-1 orbit near wbar ~ 1.01 is unstable on a window ~0.013 wide
# (period doubling, mu -> -1): K = 10, N_t = 512 puts its ends within 1e-4 of the defaults'.
HB = hj.HarmonicBalance(harmonics=10, samples=512)
SYSTEM = hj.paper_system(zeta=0.075)


@pytest.fixture(scope="module")
def window():
    """The branch 0.95..1.15 with the first step and the largest step both 0.1 (the window is
    ~0.013 wide: narrower than either, by construction), with and without detection."""
    out = {}
    for det in (False, True):
        b = hj.continuation(SYSTEM, 0.95, 1.15, hb=HB, ds=0.1, ds_max=0.1, detect=det).trim()
        st = hj.stability(SYSTEM, b, K_hill=2 * HB.K)
        out[det] = (b, st, hj.bifurcation_points(SYSTEM, b, st))
    return out


def _pds(bps):
    return [p for p in bps if p["type_floquet"] == "period-doubling" and 0.95 < p["wbar"] < 1.1]


@pytest.mark.slow
def test_window_narrower_than_the_step_is_found_and_located(window):
    b0, _, bps0 = window[False]
    assert int(b0.status) == 0
    assert _pds(bps0) == []  # the plain continuation steps over it (the construction holds)
    b, st, bps = window[True]
    assert int(b.status) == 0
    pds = _pds(bps)
    assert [p["transition"] for p in pds] == ["STU", "UTS"]
    lo, hi = pds[0]["wbar"], pds[1]["wbar"]
    assert 0.002 < hi - lo < 0.1  # a window, narrower than ds = ds_max
    for p in pds:
        assert p["located"]
        assert np.min(np.abs(1 + p["multipliers"])) < 1e-6  # monodromy at the located point: mu = -1
        # the located point solves the HBM equations
        assert np.max(np.abs(np.asarray(HB.residual(jnp.asarray(p["y"][:-1]), p["y"][-1], SYSTEM)))) < 1e-9
    # every stored point inside the window is unstable, outside (near it) stable
    W, S = np.asarray(b.wbar), np.asarray(st.stable)
    near = (W > lo - 0.05) & (W < hi + 0.05)
    np.testing.assert_array_equal(S[near], ~((W[near] > lo) & (W[near] < hi)))
    assert np.sum((W > lo) & (W < hi)) >= 1  # a stored point inside the window


@pytest.mark.slow
def test_window_matches_time_domain(window):
    """From the perturbed period-1 HBM orbit, the time domain (diffrax) settles on period 2 in the
    middle of the located window and returns to period 1 at 0.005 outside either end."""
    b, _, bps = window[True]
    lo, hi = (p["wbar"] for p in _pds(bps))
    W, X = np.asarray(b.wbar), np.asarray(b.theta_c)
    for w, expect in ((0.5 * (lo + hi), 2), (lo - 0.005, 1), (hi + 0.005, 1)):
        i = int(np.argmin(np.abs(W - w)))
        sol = hj.solve(SYSTEM, w, hb=HB, guess=X[i], throw=True)
        _, q, qd, _ = HB.time_series(sol.theta_c, w, SYSTEM)
        y0 = jnp.asarray([float(q[0, 0]) + 1e-3, float(qd[0, 0])])
        r = simulate_one(SYSTEM, jnp.asarray(w), y0, transient=600, keep=16)
        assert bool(r["ok"])
        p = np.asarray(r["poincare"])[:, 0]
        d1, d2 = np.abs(np.diff(p)), np.abs(p[2:] - p[:-2])
        if expect == 2:  # successive samples alternate between two values 1e-2 apart
            assert d1.min() > 1e-3 and d2.max() < 1e-2 * d1.min(), (w, d1.min(), d2.max())
        else:  # the 1e-3 perturbation has decayed: a period-1 orbit (mu ~ -0.99 there, so slowly)
            assert d1.max() < 1e-5, (w, d1.max())

def test_detect_false_is_the_plain_continuation():
    """detect=False runs no test functions and gives a branch identical to one whose step was
    never limited by detection: with a resolution equal to ds_max detection can never shrink a
    step, so both branches (the same resolution, which also bounds the secant test of the plain
    step control) must agree point for point."""
    s = hj.paper_system(zeta=0.1)
    hb = hj.HarmonicBalance(harmonics=6, samples=128)
    a = hj.continuation(s, 0.5, 1.5, hb=hb, detect=False, resolution=0.1).trim()
    b = hj.continuation(s, 0.5, 1.5, hb=hb, detect=True, resolution=0.1).trim()
    assert int(a.n_points) == int(b.n_points)
    np.testing.assert_allclose(np.asarray(a.y), np.asarray(b.y), rtol=0, atol=1e-12)


def test_bad_resolution_names_the_parameter():
    with pytest.raises(ValueError, match="resolution"):
        hj.continuation(SYSTEM, 0.5, 1.0, hb=HB, resolution=0.5)

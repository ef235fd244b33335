"""Backbone B_wbar by HBM against the exact period quadrature of the conservative 1-DOF model,
T(E) = 2 ∫ dθ / sqrt(2 (E − V(θ)) / I_f), and the regime bookkeeping of Eqs. (22)-(24)."""

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq
from test_clutch import numpy_torque

import hbmjax as hj
from hbmjax._backbone import backbone, resonance_regimes

ROOT = Path(__file__).resolve().parent.parent

I_F = 0.138
WN = np.sqrt(1838.0 / I_F)
KINKS = [-0.15, -0.09, -0.05, -0.04, 0.05, 0.16, 0.30]


def T_S(th):
    return numpy_torque(np.asarray(th, float), 0.0, H=np.zeros(4))


def V(th):
    pts = [p for p in KINKS if min(0, th) < p < max(0, th)]
    return quad(T_S, 0.0, th, points=pts or None, limit=200, epsabs=1e-14, epsrel=1e-12)[0]


def exact_wbar(A):
    """2 pi / T(E) / omega_n with E = V(A); theta = m + h sin(u) removes the turning-point
    singularities, and E - V(theta) is integrated directly from theta to the turning point."""
    E = V(A)
    lo = brentq(lambda t: V(t) - E, -3.0, -1e-9, xtol=1e-15)
    m, h = 0.5 * (A + lo), 0.5 * (A - lo)

    def gap(th):  # E - V(th) = integral of T_S from th to the nearer turning point
        if th >= 0:
            pts = [p for p in KINKS if th < p < A]
            return quad(T_S, th, A, points=pts or None, limit=200, epsabs=1e-15, epsrel=1e-12)[0]
        pts = [p for p in KINKS if lo < p < th]
        return -quad(T_S, lo, th, points=pts or None, limit=200, epsabs=1e-15, epsrel=1e-12)[0]

    f = lambda u: h * np.cos(u) / np.sqrt(2 * gap(m + h * np.sin(u)) / I_F)
    brk = sorted(np.arcsin((p - m) / h) for p in KINKS if lo < p < A)
    half = quad(f, -np.pi / 2, np.pi / 2, points=brk or None, limit=400, epsabs=1e-13, epsrel=1e-11)[0]
    return 2 * np.pi / (2 * half) / WN


@pytest.mark.slow
def test_backbone_matches_exact_quadrature():
    targets = [0.03, 0.1, 0.25, 0.5, 1.0]  # positive turning angles in stages 1, 2, 3, 4 and far out
    A = np.unique(np.concatenate([np.geomspace(0.01, 0.045, 6), np.linspace(0.05, 1.0, 60), targets]))
    bb = backbone(hj.paper_system(), A)
    assert np.all(bb["converged"])
    assert np.max(np.abs(bb["xi"])) < 1e-8  # the unfolding parameter vanishes on conservative orbits
    for a in targets:
        w_hbm = float(bb["wbar"][np.argmin(np.abs(A - a))])
        w_ex = exact_wbar(a)
        assert abs(w_hbm - w_ex) / w_ex < 1e-4, (a, w_hbm, w_ex)
    assert bb["wbar"][0] == pytest.approx(np.sqrt(10.1 / 1838.0), rel=1e-6)


def test_regimes_from_crossings():
    # a synthetic response and backbone: crossings are where the shifted lines meet
    w = np.linspace(0.2, 2.0, 181)
    rms = np.where(w < 1.0, w, 2.0 - w)  # tent peaking at 1
    bw, br = np.full(50, 1.0), np.linspace(0.0, 1.5, 50)  # vertical backbone at wbar = 1
    r = resonance_regimes(w, rms, bw, br, 0.1)
    assert r["wbar_1"] == pytest.approx(0.9) and r["wbar_2"] == pytest.approx(1.1)
    lab = r["regime"]
    assert set(lab[w < 0.9]) == {"super-harmonic"} and set(lab[(w > 0.9) & (w < 1.1)]) == {"primary"} and set(lab[w > 1.1]) == {"sub-harmonic"}


@pytest.mark.slow
@pytest.mark.parametrize("case", ["k_C3 + 10 %", "4-DOF driveline"])
def test_regimes_are_given_or_a_warning_says_why(case):
    """Where the backbone cannot reach the frequencies the regimes need, `analyse` says so: the
    system with the third stage 10 % stiffer (its backbone stopped after 7 points, every regime
    'none', without a word) and the 4-DOF driveline (a backbone of 0 points)."""
    import equinox as eqx

    from hbmjax._sysfile import load_system

    hb = hj.HarmonicBalance(harmonics=10, samples=512)
    if case.startswith("k_C3"):
        s = hj.paper_system()
        s = eqx.tree_at(lambda t: t.nonlinearity.k_C, s, s.nonlinearity.k_C.at[2].multiply(1.1))
        lo, hi = 0.2, 2.5
    else:
        s = load_system(ROOT / "examples" / "driveline_4dof.toml")
        lo, hi = 0.3, 1.5
    b = hj.continuation(s, lo, hi, hb=hb).trim()
    res = hj.analyse(s, b)
    reg = res.regimes
    given = np.isfinite(reg["wbar_1"]) and np.isfinite(reg["wbar_2"]) and np.any(np.asarray(res.columns["regime"]) != "none")
    said = [w for w in res.warnings if "backbone" in w or "regimes not classified" in w]
    assert given or said, (case, reg["wbar_1"], reg["wbar_2"], res.warnings)
    if not np.asarray(res.backbone["converged"]).all():  # a backbone that stopped short is always reported
        assert any("backbone stopped" in w for w in res.warnings), res.warnings

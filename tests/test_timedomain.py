"""Time domain (diffrax) against SciPy, Lyapunov exponents with known values, return to stable
HBM orbits, and the switched period-2 branch against the time domain's period-2 steady state."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_paper_timedomain import _one as scipy_steady

import hbmjax as hj
from hbmjax._bifurcations import bifurcation_points
from hbmjax._switching import period_doubled_branch
from hbmjax._timedomain import _sim, bifurcation_diagram, lyapunov_exponent, lyapunov_one, period_of


@pytest.mark.slow
def test_poincare_samples_match_scipy_dop853():
    s = hj.paper_system()
    for w in (0.6, 1.5, 2.0):
        pc_scipy, _ = scipy_steady(w, 150, 64)  # theta at t = kT, k = 140..150, from rest
        r = _sim(s, jnp.asarray(w), jnp.zeros(2), transient=140, keep=10)
        got = np.asarray(r["poincare"])[:, 0]
        np.testing.assert_allclose(got, pc_scipy[:10], rtol=1e-6, atol=1e-9)


def _lorenz(t, y, args):
    s, r, b = 10.0, 28.0, 8.0 / 3.0
    return jnp.stack([s * (y[1] - y[0]), y[0] * (r - y[2]) - y[1], y[0] * y[1] - b * y[2]])


@pytest.mark.slow
def test_lyapunov_lorenz_and_linear_oscillator():
    import diffrax

    y = diffrax.diffeqsolve(diffrax.ODETerm(_lorenz), diffrax.Dopri8(), 0.0, 50.0, None, jnp.array([1.0, 1.0, 1.0]),
                            stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-9), max_steps=100000).ys[-1]
    lam, ok = lyapunov_exponent(_lorenz, y, None, t_renorm=0.5, n_renorm=4000, rtol=1e-9, atol=1e-9)
    assert bool(ok)
    assert abs(float(lam) - 0.9056) < 0.02 * 0.9056, float(lam)
    zeta, wn = 0.05, 3.0
    lin = hj.System(M=1.0, C=2 * zeta * wn, K=wn**2, excitation=hj.Excitation(T_p=(1.0,)), omega_ref=wn)
    lam, ok = lyapunov_one(lin, jnp.asarray(0.7), jnp.zeros(2), periods=200)
    assert abs(float(lam) + zeta * wn) < 1e-3, float(lam)


@pytest.mark.slow
def test_time_domain_returns_to_stable_hbm_orbit():
    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=20, samples=2048)
    for w in (0.6, 1.5):
        sol = hj.solve(s, w, hb=hb, throw=True)
        t, q, qd, _ = hb.time_series(sol.theta_c, w, s)
        y0 = jnp.asarray([float(q[0, 0]) + 1e-3, float(qd[0, 0])])
        r = _sim(s, jnp.asarray(w), y0, transient=200, keep=4)
        rms_td = np.asarray(r["rms"])[:, 0]
        np.testing.assert_allclose(rms_td, float(hb.rms(sol.theta_c)[0]), rtol=1e-5)


@pytest.mark.slow
def test_period_doubled_branch_matches_time_domain_period2():
    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=20, samples=2048)
    br = hj.continuation(s, 0.95, 1.2, hb=hb).trim()
    pd = [b for b in bifurcation_points(s, br) if b["type_floquet"] == "period-doubling"]
    assert pd
    b2 = period_doubled_branch(s, pd[0], hb, 1.0, delta=0.005).trim()
    w = 0.99
    d = bifurcation_diagram(s, [w], mode="sweep", transient=300, keep=8, lyapunov_periods=0)
    assert d["period"][0] == 2
    i = int(np.argmin(np.abs(np.asarray(b2.wbar) - w)))
    sol = hj.solve(s, w, hb=b2.hb, guess=np.asarray(b2.theta_c[i]), throw=True)
    rms_hbm = float(b2.hb.rms(np.asarray(sol.theta_c))[0])  # NumPy in, NumPy out: nothing to compile
    r = d["rms"][0][:2]
    assert abs(rms_hbm - np.sqrt(np.mean(r**2))) < 1e-4
    # both Poincaré points: theta(0) and theta(T) of the period-2 orbit
    t, q, _, _ = jax.jit(lambda th: b2.hb.time_series(th, w, s, n_samples=2 * 256))(sol.theta_c)
    hbm_pts = np.sort([float(q[0, 0]), float(q[256, 0])])
    td_pts = np.sort(d["poincare"][0][:2, 0])
    np.testing.assert_allclose(hbm_pts, td_pts, atol=1e-4)


def test_period_detection():
    assert period_of(np.array([1.0, 1.0, 1.0, 1.0])) == 1
    assert period_of(np.array([1.0, 2.0, 1.0, 2.0, 1.0])) == 2
    assert period_of(np.array([1.0, 2.0, 3.0, 4.0, 1.0, 2.0, 3.0, 4.0, 1.0])) == 4
    assert period_of(np.random.default_rng(0).normal(size=40)) == 0
    # not only the doubling cascade's: a period-3 and a period-6 attractor (two clusters of three)
    assert period_of(np.tile([0.1, 0.5, -0.2], 5)) == 3
    assert period_of(np.tile([0.1, 0.5, -0.2, 0.11, 0.49, -0.21], 4)) == 6


@pytest.mark.slow
def test_grid_mode_equals_sweep_from_the_same_states():
    s = hj.paper_system()
    W = [1.5, 2.0]
    g = bifurcation_diagram(s, W, mode="grid", initial_states=[[0.0, 0.0], [0.05, 1.0]], transient=150, keep=4, lyapunov_periods=40)
    assert list(g["state"]) == [0, 1, 0, 1] and np.all(g["ok"])
    for i, w in enumerate(np.repeat(W, 2)):
        r = _sim(s, jnp.asarray(w), jnp.asarray([[0.0, 0.0], [0.05, 1.0]][i % 2]), transient=150, keep=4)
        # vmapped step control rounds differently: equal to the integration accuracy
        np.testing.assert_allclose(g["poincare"][i], np.asarray(r["poincare"]), rtol=1e-7, atol=1e-10)
    assert np.all(g["period"] == 1) and np.all(g["lyapunov"] < 0)

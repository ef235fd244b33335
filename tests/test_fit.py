"""Fitting clutch stages to a synthetic measured response, and the design example (issue 7)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hbmjax as hj
from hbmjax._fit import _model_rms, _Params, fit, minimise_peak

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("fit")]  # tens of seconds each: CI only, not the inner loop;
# one xdist worker for the module, so its module fixtures are computed once, not once per worker

HB = hj.HarmonicBalance(harmonics=10, samples=512)
NAMES = ("k3", "k4", "H3", "H4")
TRUTH = np.array([595.8 * 1.08, 1838.0 * 0.93, 19.6 * 1.1, 26.5 * 0.9])  # perturbed from Table 1


def _system(v):
    return hj.paper_system(clutch=hj.paper_clutch(k_C=(10.1, 61.8, v[0], v[1]), H=(0.98, 1.96, v[2], v[3])))


@pytest.fixture(scope="module")
def measured():
    """50 stable points of the true system's up-sweep, 0.2..2: both sides of the primary jump,
    away from the folds themselves (|dω̄/ds| > 0.3 along the branch)."""
    s = _system(TRUTH)
    b = hj.continuation(s, 0.2, 2.0, hb=HB, detect=False).trim()  # data source: the plain branch
    st = hj.stability(s, b, K_hill=HB.K)
    ok = np.asarray(st.stable) & (np.abs(np.asarray(b.tangent)[:, -1]) > 0.3)
    idx = np.nonzero(ok)[0]
    idx = idx[np.linspace(0, len(idx) - 1, 50).astype(int)]
    return np.asarray(b.wbar)[idx], np.asarray(b.rms())[idx, 0], np.asarray(b.theta_c)[idx]


def _starts(n=10, seed=1):
    rng = np.random.default_rng(seed)
    return [TRUTH * (1 + 0.2 * rng.choice([-1.0, 1.0], 4)) for _ in range(n)]  # every parameter 20 % off


def test_fit_recovers_parameters_noise_free(measured):
    W, R, _ = measured
    assert W.min() < 0.85 and W.max() > 1.0  # the data straddle the primary resonance's jump
    good = 0
    for v0 in _starts():
        r = fit(_system(v0), dict(wbar=W, rms=R), NAMES, hb=HB, max_iter=40)
        good += bool(np.all(np.abs(r.values / TRUTH - 1) < 0.02)) and r.converged
        assert len(r.loss_history) == r.n_iter + 1 and r.param_history.shape == (r.n_iter + 1, 4)
    assert good >= 9


def test_fit_with_noise_single_response(measured):
    """One response at the paper's forcing, 1 % noise (seed 0), 10 starts with every parameter
    20 % off. What these data can pin is computed independently of the fit, from the Fisher
    information at the truth (known 1 % noise): σ(k_C4) < 1 %, so k_C4 must come out within 2 %;
    k_C3, H_3, H_4 move this RMS so little (viscous damping dominates at the paper's c) that
    σ(k_C3) ≈ 5-8 %, σ(H_3) ≈ 10 %, σ(H_4) ≈ 40-60 %: each is checked against 3σ of its bound.
    The loss must reach the noise floor. (This test used to ask k_C3 within 2 % too: with
    σ(k_C3) ≈ 8 % that held for one noise draw and data set, and failed for the next when the
    continuation's step schedule moved the points.) The 2 % recovery of all four needs data
    that see them: `test_fit_with_noise_operating_conditions`."""
    W, R, X = measured
    rng = np.random.default_rng(0)
    Rn = R * (1 + 0.01 * rng.standard_normal(len(R)))
    pm = _Params(NAMES)
    u = pm.encode(_system(TRUTH))
    Jm = jax.jit(jax.jacfwd(lambda v: _model_rms(pm.system(v, _system(TRUTH)), jnp.asarray(W), jnp.asarray(X), HB)[0] / jnp.asarray(R)))(u)
    sigma = 0.01 * np.sqrt(np.diag(np.linalg.inv(np.asarray(Jm).T @ np.asarray(Jm))))  # relative σ of each parameter
    assert sigma[1] < 0.01  # the data pin k_C4 (design check)
    good = 0
    for v0 in _starts():
        r = fit(_system(v0), dict(wbar=W, rms=Rn), NAMES, hb=HB, max_iter=40)
        err = np.abs(r.values / TRUTH - 1)
        good += bool(err[1] < 0.02 and np.all(err <= 3 * sigma + 1e-3) and r.loss_history[-1] < 2e-4)
    assert good >= 9


# Operating conditions (T_m − T_D, T_p1), Nm: a mean torque inside stage 3 (50 Nm lies between
# the stage torques k_C1 Δφ_1 + k_C2 Δφ_2 = 7.3 Nm and 90.7 Nm) or stage 4 (170 Nm, up to 256 Nm),
# each with two alternating torques small enough that the oscillation stays mostly in that stage.
# There the smoothed friction H_i tanh(σ_H θ̇) acts like a viscous term H_i σ_H ≈ 2.2-2.4 N m s/rad,
# larger than c = 1.59, so the resonance level of each stage measures its H_i.
CONDITIONS = ((50.0, 15.0), (50.0, 25.0), (170.0, 20.0), (170.0, 35.0))


@pytest.fixture(scope="module")
def measured_conditions():
    """RMS without the mean of the true system at the four CONDITIONS: 50 stable points each
    around its resonance (RMS ≥ 40 % of the peak, as a measurement would concentrate there),
    away from steep zones (|d ln r/dω̄| < 10 on a fine branch, and at the neighbours): near jumps
    solutions coexist within a few per cent of each other (at 50 Nm / 15 Nm, ω̄ 0.69: 0.0347 and
    0.0368 rad), which would make the test about sheet selection, not identification."""
    from hbmjax._fit import _measure, _with_condition

    s = _system(TRUTH)
    cols = {k: [] for k in ("wbar", "rms_ac", "T_D", "T_p1")}
    X = []
    for M, Tp in CONDITIONS:
        c = dict(T_D=float(s.excitation.T_m) - M, T_p1=Tp)
        sc = _with_condition(s, c)
        b = hj.continuation(sc, 0.2, 2.0, hb=HB, ds_max=0.004, max_points=3000, detect=False).trim()
        W, Xb = np.asarray(b.wbar), np.asarray(b.theta_c)
        r = np.asarray(_measure(b.theta_c, 1, True))
        slope = np.abs(np.gradient(np.log(r), W))
        ok = np.asarray(hj.stability(sc, b, K_hill=HB.K).stable) & (slope < 10) & (r >= 0.4 * r.max())
        ok[1:-1] &= (slope[:-2] < 10) & (slope[2:] < 10)  # and its neighbours
        idx = np.nonzero(ok)[0]
        assert len(idx) >= 50
        idx = idx[np.linspace(0, len(idx) - 1, 50).astype(int)]
        cols["wbar"] += list(W[idx])
        cols["rms_ac"] += list(r[idx])
        cols["T_D"] += [c["T_D"]] * len(idx)
        cols["T_p1"] += [Tp] * len(idx)
        X.append(Xb[idx])
    return {k: np.asarray(v) for k, v in cols.items()}, np.concatenate(X)


def test_fit_with_noise_operating_conditions(measured_conditions):
    """Issue 7's criterion: 1 % noise (seed 0), ≥ 9 of 10 starts with every parameter 20 % off
    recover k_C3, k_C4, H_3, H_4 within 2 %. The data: responses at four operating conditions
    (CONDITIONS). Independent check of the design: the Fisher information at the truth (known
    1 % noise) must put σ(H_3), σ(H_4) below 1 %, and the fit's own standard errors (from its
    residuals) must agree with it to 30 %."""
    data, X = measured_conditions
    assert len(data["wbar"]) == 200
    rng = np.random.default_rng(0)
    noisy = dict(data, rms_ac=data["rms_ac"] * (1 + 0.01 * rng.standard_normal(len(X))))
    pm = _Params(NAMES)
    s = _system(TRUTH)
    C = {k: jnp.asarray(data[k]) for k in ("T_D", "T_p1")}
    model = lambda v: _model_rms(pm.system(v, s), jnp.asarray(data["wbar"]), jnp.asarray(X), HB, C, True)[0]
    Jm = np.asarray(jax.jit(jax.jacfwd(model))(pm.encode(s))) / data["rms_ac"][:, None]
    sigma = 0.01 * np.sqrt(np.diag(np.linalg.inv(Jm.T @ Jm)))  # relative σ of each parameter
    assert np.all(sigma < 0.01), sigma
    good = 0
    for v0 in _starts():
        r = fit(_system(v0), noisy, NAMES, hb=HB, max_iter=40)
        err = np.abs(r.values / TRUTH - 1)
        ok = bool(np.all(err < 0.02)) and r.converged
        good += ok
        if ok:
            assert np.all(np.abs(r.std_error / TRUTH / sigma - 1) < 0.3), (r.std_error / TRUTH, sigma)
    assert good >= 9


def test_fit_conditions_bad_input():
    with pytest.raises(ValueError, match="exactly one of 'rms'"):
        fit(hj.paper_system(), dict(wbar=[0.5], rms=[0.1], rms_ac=[0.1]), ("k3",), hb=HB)
    with pytest.raises(ValueError, match="T_p2"):
        fit(hj.paper_system(), dict(wbar=[0.5], rms=[0.1], T_p2=[1.0]), ("k3",), hb=HB)
    with pytest.raises(ValueError, match="unknown columns"):
        fit(hj.paper_system(), dict(wbar=[0.5], rms=[0.1], zeta=[1.0]), ("k3",), hb=HB)
    with pytest.raises(ValueError, match="T_m"):
        fit(hj.paper_system(), dict(wbar=[0.5], rms=[0.1], T_m=[1.0]), ("T_m",), hb=HB)


def test_fit_bad_input():
    with pytest.raises(ValueError, match="params_to_fit"):
        fit(hj.paper_system(), dict(wbar=[0.5], rms=[0.1]), ("k9",), hb=HB)
    with pytest.raises(ValueError, match="wbar"):
        fit(hj.paper_system(), dict(wbar=[-0.5], rms=[0.1]), ("k3",), hb=HB)


def test_design_lowers_peak_verified_in_time_domain():
    from hbmjax._timedomain import simulate_one

    # stage transitions smoothed over 20 mrad (σ_C = 50 1/rad): with the paper's 1 mrad, RMS(ω̄) is
    # rough at its maximum at N_t = 512, no smooth peak exists and `peak` is NaN (see the next test)
    s = hj.paper_system(clutch=hj.paper_clutch(sigma_C=50.0))
    b = hj.continuation(s, 0.5, 1.5, hb=HB, detect=False).trim()
    R = np.asarray(b.rms())[:, 0]
    i = int(np.argmax(R))
    out = minimise_peak(s, float(b.wbar[i]), np.asarray(b.theta_c)[i], hb=HB, steps=30)
    h = out["history"]
    assert h[-1, 0] < h[0, 0] - 0.01  # peak RMS lowered
    k, phi = out["k"], np.asarray(s.nonlinearity.phi_p)
    gaps = np.diff(np.concatenate([[0.0], phi]))
    assert np.sum(k * gaps) == pytest.approx(np.sum(np.asarray(s.nonlinearity.k_C) * gaps), rel=1e-12)  # capacity kept
    s2 = out["system"]
    # from the HBM orbit at the peak, perturbed by 1e-3 rad (as the other time-domain checks): the
    # peak lies in the bistable range below the jump, so from rest the integration may settle on
    # the coexisting low solution instead
    _, q, qd, _ = HB.time_series(jnp.asarray(out["guess"]), float(h[-1, 1]), s2)
    sim = simulate_one(s2, float(h[-1, 1]), jnp.asarray([float(q[0, 0]) + 1e-3, float(qd[0, 0])]), transient=300, keep=10)
    td = np.asarray(sim["rms"])[:, 0]
    assert np.ptp(td) < 1e-8 * td.mean()  # period-1 steady state
    assert abs(td.mean() - h[-1, 0]) < 1e-3 * h[-1, 0]  # HBM (K = 10) vs time domain at the optimum's peak
    b2 = hj.continuation(s2, 0.5, 1.5, hb=HB).trim()
    assert float(np.max(np.asarray(b2.rms()))) < R[i]  # the whole new response stays below the old peak


def test_fit_cli(tmp_path, measured):
    from hbmjax._cli import main
    from hbmjax._io import read_csv, read_json, write_csv

    W, R, _ = measured
    write_csv(tmp_path / "data.csv", dict(wbar=W, rms=R, weight=np.ones_like(W)))
    out = tmp_path / "fit"
    rc = main(["fit", str(tmp_path / "data.csv"), "--params", "k3,k4", "--harmonics", "10", "--samples", "512", "--out", str(out)])
    assert rc == 0
    j = read_json(out / "fit.json")
    assert j["params"]["k3"] == pytest.approx(TRUTH[0], rel=0.05)  # H3, H4 are not fitted here (left at Table 1)
    h = read_csv(out / "loss_history.csv")
    assert h["loss"][-1] <= h["loss"][0]
    assert (out / "fit.png").stat().st_size > 0
    assert main(["fit", str(tmp_path / "data.csv"), "--params", "kk", "--out", str(tmp_path / "x")]) == 2


def test_fit_cli_operating_conditions(tmp_path, measured_conditions):
    """`hbmjax fit` with rms_ac and per-datum T_D, T_p1 columns, from Table 1 (7-11 % off the
    truth), noise-free: all four back within 0.5 %, standard errors written."""
    from hbmjax._cli import main
    from hbmjax._io import read_json, write_csv

    data, _ = measured_conditions
    write_csv(tmp_path / "data.csv", {k: v[::2] for k, v in data.items()})
    out = tmp_path / "fit"
    rc = main(["fit", str(tmp_path / "data.csv"), "--params", "k3,k4,H3,H4", "--harmonics", "10", "--samples", "512", "--out", str(out)])
    assert rc == 0
    j = read_json(out / "fit.json")
    assert np.allclose([j["params"][n] for n in NAMES], TRUTH, rtol=5e-3)
    assert set(j["std_error"]) == set(NAMES) and j["n_data"] == 100
    assert (out / "fit.png").stat().st_size > 0


@pytest.mark.parametrize("optimizer", ["lbfgs", "adam"])
def test_fit_optax_optimizers(measured, optimizer):
    """The optax paths: from 10 % off in k_C3 and k_C4 (noise-free), the loss falls by > 100x
    and the stop reason is reported."""
    W, R, _ = measured
    v0 = TRUTH * np.array([1.1, 0.9, 1.0, 1.0])
    r = fit(_system(v0), dict(wbar=W, rms=R), ("k3", "k4"), hb=HB, optimizer=optimizer, max_iter=60, learning_rate=0.01)
    assert r.loss_history[-1] < 1e-2 * r.loss_history[0]
    assert np.all(np.abs(r.values / TRUTH[:2] - 1) < 0.02)
    assert isinstance(r.stop_reason, str) and r.stop_reason


def test_fit_across_a_jump_recovers_the_parameters_from_either_start():
    """Thirty stable points of the paper branch over 0.8-1.1, four of them on the lower branch
    inside the bistable range (0.907-0.952): from the true parameters and from a start 15 % off
    (k3 up, k4 down) the fit recovers k_C3, k_C4 to 1e-4. From the 15 % start a single start ends
    in a local minimum (four data matched to the wrong side of the jump); the default multistart
    finds the truth and warns that the result depended on the start."""
    hb = hj.HarmonicBalance(harmonics=12, samples=1024)  # `hbmjax fit`'s defaults
    s = hj.paper_system()
    b = hj.continuation(s, 0.8, 1.1, hb=hb, detect=False).trim()
    stab = np.asarray(hj.stability(s, b, K_hill=hb.K).stable)
    w, r = np.asarray(b.wbar), np.asarray(b.rms())[:, 0]
    tg = np.asarray(b.tangent)[:, -1]
    turns = np.nonzero(np.sign(tg[:-1]) != np.sign(tg[1:]))[0]
    assert len(turns) == 2
    pick = lambda idx, n: list(np.asarray(idx)[np.linspace(0, len(idx) - 1, n).astype(int)])
    lower = [i for i in range(turns[1] + 1, len(w)) if stab[i] and 0.907 <= w[i] <= 0.952]
    sel = sorted(set(pick([i for i in range(turns[0]) if stab[i]], 16) + pick(lower, 4)
                     + pick([i for i in range(turns[1] + 1, len(w)) if stab[i] and w[i] > 0.96], 10)))
    data = dict(wbar=w[sel], rms=r[sel])
    for k3, k4, warned in ((1.0, 1.0, False), (1.15, 0.85, True)):
        start = hj.paper_system(clutch=hj.paper_clutch(k_C=(10.1, 61.8, 595.8 * k3, 1838.0 * k4)))
        res = fit(start, data, ("k3", "k4"), hb=hb)
        np.testing.assert_allclose([res.params["k3"], res.params["k4"]], [595.8, 1838.0], rtol=1e-4)
        assert bool(res.warnings) == warned, res.warnings
    one = fit(start, data, ("k3", "k4"), hb=hb, starts=1)  # the local minimum the multistart avoids
    assert abs(one.params["k3"] / 595.8 - 1) > 1e-2 and not one.warnings

"""Fitting clutch stages to a synthetic measured response, and the design example (issue 7)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hbmjax as hj
from hbmjax._fit import _model_rms, _Params, fit, minimise_peak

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
    b = hj.continuation(s, 0.2, 2.0, hb=HB).trim()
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


def test_fit_with_noise(measured):
    """1 % noise: k_C3, k_C4 within 2 %. H_3, H_4 move the RMS so little that 50 points with 1 %
    noise cannot pin them to 2 % (Fisher information at the truth: σ(H_3) ≈ 5-9 %); they are
    checked against 3σ of that bound instead, and the loss must reach the noise floor."""
    W, R, X = measured
    rng = np.random.default_rng(0)
    Rn = R * (1 + 0.01 * rng.standard_normal(len(R)))
    pm = _Params(NAMES)
    u = pm.encode(_system(TRUTH))
    Jm = jax.jacfwd(lambda v: _model_rms(pm.system(v, _system(TRUTH)), jnp.asarray(W), jnp.asarray(X), HB)[0] / jnp.asarray(R))(u)
    sigma = 0.01 * np.sqrt(np.diag(np.linalg.inv(np.asarray(Jm).T @ np.asarray(Jm))))  # relative σ of each parameter
    good = 0
    for v0 in _starts():
        r = fit(_system(v0), dict(wbar=W, rms=Rn), NAMES, hb=HB, max_iter=40)
        err = np.abs(r.values / TRUTH - 1)
        good += bool(err[0] < 0.02 and err[1] < 0.02 and np.all(err <= 3 * sigma + 1e-3) and r.loss_history[-1] < 2e-4)
    assert good >= 9


def test_fit_bad_input():
    with pytest.raises(ValueError, match="params_to_fit"):
        fit(hj.paper_system(), dict(wbar=[0.5], rms=[0.1]), ("k9",), hb=HB)
    with pytest.raises(ValueError, match="wbar"):
        fit(hj.paper_system(), dict(wbar=[-0.5], rms=[0.1]), ("k3",), hb=HB)


def test_design_lowers_peak_verified_in_time_domain():
    from hbmjax._timedomain import simulate_one

    s = hj.paper_system()
    b = hj.continuation(s, 0.5, 1.5, hb=HB).trim()
    R = np.asarray(b.rms())[:, 0]
    i = int(np.argmax(R))
    out = minimise_peak(s, float(b.wbar[i]), np.asarray(b.theta_c)[i], hb=HB, steps=30)
    h = out["history"]
    assert h[-1, 0] < h[0, 0] - 0.01  # peak RMS lowered
    k, phi = out["k"], np.asarray(s.nonlinearity.phi_p)
    gaps = np.diff(np.concatenate([[0.0], phi]))
    assert np.sum(k * gaps) == pytest.approx(np.sum(np.asarray(s.nonlinearity.k_C) * gaps), rel=1e-12)  # capacity kept
    s2 = out["system"]
    sim = simulate_one(s2, float(h[-1, 1]), jnp.zeros(2), transient=300, keep=10)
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

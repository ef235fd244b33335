"""The 4-DOF driveline of examples/driveline_4dof.toml: HBM against diffrax time integration
(RMS of every DOF at 3 frequencies) and its Floquet multipliers against monodromy matrices from
an independent SciPy integration written from the file's numbers (not from the loaded System)."""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_paper_timedomain import scalar_torque

import hbmjax as hj

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "driveline_4dof.toml"
HB = hj.HarmonicBalance(harmonics=12, samples=1024)
FREQS = (0.35, 0.8, 1.6)


@pytest.fixture(scope="module")
def driveline():
    s = hj.load_system(EXAMPLE)
    br = hj.continuation(s, 0.3, 1.7, hb=HB, ds_max=0.05).trim()
    assert int(br.status) == 0, br.message
    sols = {w: hj.solve(s, w, hb=HB, guess=np.asarray(br.theta_c[int(np.argmin(np.abs(np.asarray(br.wbar) - w)))]), throw=True) for w in FREQS}
    return s, br, sols


def _matrices():
    """M, C, K of the example written out by hand from the file's tables (independent of the loader)."""
    import tomllib

    d = tomllib.loads(EXAMPLE.read_text())
    n = len(d["inertia"]["I"])
    M = np.diag(d["inertia"]["I"])
    K, C = np.zeros((n, n)), np.diag(np.asarray(d["damping"]["c"], float))
    for sh in d["shaft"]:
        i = sh["between"][0] - 1
        j = None if sh["between"][1] == "ground" else sh["between"][1] - 1
        for A, v in ((K, sh["k"]), (C, sh.get("c", 0.0))):
            A[i, i] += v
            if j is not None:
                A[j, j] += v
                A[i, j] -= v
                A[j, i] -= v
    ex = d["excitation"]
    return d, M, C, K, ex


def test_example_file_is_the_template():
    """examples/driveline_4dof.toml is what `hbmjax template --driveline` writes, and it loads
    into the same system as `driveline_4dof()`."""
    from hbmjax._examples import DRIVELINE_NOTE, driveline_4dof
    from hbmjax._sysfile import system_to_toml

    assert EXAMPLE.read_text() == system_to_toml(driveline_4dof(), DRIVELINE_NOTE)
    d, M, C, K, ex = _matrices()
    s = hj.load_system(EXAMPLE)
    np.testing.assert_array_equal(np.asarray(s.M), M)
    np.testing.assert_allclose(np.asarray(s.K), K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(s.C), C, rtol=0, atol=1e-12)
    assert d["clutch"][0]["between"] == [1, 2] and ex["dof"] == 1 and ex["drag_dof"] == 4


@pytest.mark.slow
def test_driveline_rms_matches_diffrax(driveline):
    s, br, sols = driveline
    st = hj.stability(s, np.stack([np.asarray(sols[w].theta_c) for w in FREQS]), np.asarray(FREQS), hb=HB)
    assert np.all(np.asarray(st.stable))  # stable orbits: the time integration settles on them
    for w in FREQS:
        x = np.asarray(sols[w].theta_c)
        t, q, qd, _ = HB.time_series(x, w, s)
        y0 = np.concatenate([np.asarray(q)[0], np.asarray(qd)[0]])
        # start on the HBM orbit, 80 periods of transient: a wrong orbit drifts away from itself
        sim = hj.simulate(s, w, y0, transient=80, keep=4)
        td = np.asarray(sim["rms"])[-1]
        hbm = np.asarray(HB.rms(x, 4))
        np.testing.assert_allclose(hbm, td, rtol=1e-3, err_msg=f"wbar {w}")
        assert np.ptp(np.asarray(sim["rms"]), axis=0).max() < 1e-6 * td.max()  # period 1
    cols = hj.analyse.__globals__["branch_columns"](br)
    assert [k for k in cols if k.startswith("rms") and not k.startswith("rms_ac")] == ["rms", "rms_2", "rms_3", "rms_4"]
    assert [k for k in cols if k.startswith("rms_ac")] == ["rms_ac", "rms_ac_2", "rms_ac_3", "rms_ac_4"]
    np.testing.assert_array_equal(cols["rms_4"], np.asarray(br.rms())[:, 3])


def _scipy_monodromy(theta_c, wbar, omega_ref):
    d, M, C, K, ex = _matrices()
    n = M.shape[0]
    cl = d["clutch"][0]
    ci, cj = cl["between"][0] - 1, cl["between"][1] - 1
    w = wbar * omega_ref
    x = np.asarray(theta_c).reshape(-1, n)  # harmonic-major: row 0 = mean, then (a_k, b_k) rows
    Kh = (x.shape[0] - 1) // 2
    k = np.arange(1, Kh + 1)
    a, b = x[1::2], x[2::2]
    Minv = np.linalg.inv(M)

    def orbit(t):
        cs, sn = np.cos(k * w * t), np.sin(k * w * t)
        return x[0] + cs @ a + sn @ b, w * ((k * cs) @ b - (k * sn) @ a)

    h = 1e-7

    def rhs(t, z):
        q, qd = orbit(t)
        th, thd = q[ci] - q[cj], qd[ci] - qd[cj]
        S = (scalar_torque(th + h, thd) - scalar_torque(th - h, thd)) / (2 * h)
        D = (scalar_torque(th, thd + h) - scalar_torque(th, thd - h)) / (2 * h)
        e = np.zeros(n)
        e[ci], e[cj] = 1.0, -1.0
        Ks, Cs = K + S * np.outer(e, e), C + D * np.outer(e, e)
        A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ Ks, -Minv @ Cs]])
        return (A @ z.reshape(2 * n, 2 * n)).ravel()

    sol = solve_ivp(rhs, (0, 2 * np.pi / w), np.eye(2 * n).ravel(), method="DOP853", rtol=1e-10, atol=1e-12)
    return np.linalg.eigvals(sol.y[:, -1].reshape(2 * n, 2 * n))


@pytest.mark.slow
def test_driveline_multipliers_match_scipy(driveline):
    s, br, sols = driveline
    d = _matrices()[0]
    assert d["clutch"][0]["stiffness"] == [10.1, 61.8, 595.8, 1838.0]  # scalar_torque is Table 1's clutch
    for w in FREQS[:2]:
        x = np.asarray(sols[w].theta_c)
        got = np.sort_complex(np.asarray(hj.stability(s, x[None], np.asarray([w]), hb=HB).multipliers)[0])
        ref = np.sort_complex(_scipy_monodromy(x, w, float(s.omega_ref)))
        assert np.max(np.abs(got - ref)) < 1e-4, (w, got, ref)
        assert math.isclose(np.prod(np.abs(ref)), np.prod(np.abs(got)), rel_tol=1e-4)


def test_alternating_rms_and_twist_columns_match_time_integration():
    """rms_ac of each DOF (RMS about the mean, from the coefficients) equals the standard deviation
    of an independent time integration's angle over one period, from the HBM orbit's state, at
    three stable points of the 4-DOF driveline; twist_ac_1 equals the standard deviation of
    q_1 - q_2 sampled from the orbit."""
    import jax.numpy as jnp

    from hbmjax._analysis import branch_columns

    s = hj.load_system(Path(__file__).parents[1] / "examples" / "driveline_4dof.toml")
    hb = hj.HarmonicBalance(harmonics=16, samples=1024)
    b = hj.continuation(s, 0.7, 1.3, hb=hb, detect=False).trim()
    cols = branch_columns(b, s)
    assert {"rms_ac", "rms_ac_2", "rms_ac_3", "rms_ac_4", "twist_ac_1"} <= set(cols)
    st = hj.stability(s, b, K_hill=16)
    idx = np.flatnonzero(np.asarray(st.stable))
    assert len(idx) >= 3
    for i in idx[np.linspace(0, len(idx) - 1, 3).astype(int)]:
        w = float(b.wbar[i])
        _, q, qd, _ = hb.time_series(jnp.asarray(b.theta_c[i]), w, s)
        r = hj.simulate(s, w, jnp.concatenate([q[0], qd[0]]), transient=0, keep=1, samples_per_period=4096)
        assert bool(r["ok"])
        td = np.asarray(r["rms_ac"])[0]
        hbm = np.array([cols["rms_ac"][i]] + [cols[f"rms_ac_{d}"][i] for d in (2, 3, 4)])
        np.testing.assert_allclose(hbm, td, rtol=0, atol=1e-6)
        np.testing.assert_allclose(cols["twist_ac_1"][i], float(np.std(np.asarray(q[:, 0] - q[:, 1]))), rtol=1e-9)

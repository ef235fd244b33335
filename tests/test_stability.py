"""Stability against independent evidence: known linear answers, Duffing folds, a forced
van der Pol Neimark-Sacker point confirmed in the time domain."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import hbmjax as hj
from hbmjax._bifurcations import bifurcation_points
from hbmjax._examples import duffing
from hbmjax._stability import stability


def test_linear_damped_oscillator_E_d_zero_and_exact_multipliers():
    zeta, wn = 0.05, 3.0
    s = hj.System(M=1.0, C=2 * zeta * wn, K=wn**2, excitation=hj.Excitation(T_p=(1.0,)), omega_ref=wn)
    hb = hj.HarmonicBalance(harmonics=5, samples=32)
    sol = hj.solve(s, 0.8, hb=hb, throw=True)
    st = stability(s, sol.theta_c, 0.8, hb=hb)
    lam_exact = -zeta * wn + 1j * wn * np.sqrt(1 - zeta**2)
    T = 2 * np.pi / (0.8 * wn)
    mu_exact = np.exp(np.array([lam_exact, lam_exact.conjugate()]) * T)
    assert float(st.E_d[0]) == 0.0 and float(st.E_max[0]) == 0.0 and float(st.E_d_phys[0]) == 0.0
    np.testing.assert_allclose(np.sort_complex(np.asarray(st.multipliers[0])), np.sort_complex(mu_exact), atol=1e-10)
    np.testing.assert_allclose(np.sort_complex(np.asarray(st.multipliers_hill[0])), np.sort_complex(mu_exact), atol=1e-10)
    assert bool(st.stable[0]) and bool(st.stable_hill[0])


def test_negative_damping_E_d_one_and_E_max_growth_rate():
    delta, wn = 0.1, 2.0
    # negative viscous damping written as a user nonlinearity: f = -2 delta wn qdot
    s = hj.System(M=1.0, C=0.0, K=wn**2, nonlinearity=lambda q, qd: -2 * delta * wn * qd, excitation=hj.Excitation(T_p=(1.0,)), omega_ref=wn)
    hb = hj.HarmonicBalance(harmonics=5, samples=32)
    sol = hj.solve(s, 0.7, hb=hb, throw=True)
    st = stability(s, sol.theta_c, 0.7, hb=hb)
    assert float(st.E_d_phys[0]) == 1.0 and float(st.E_d[0]) == 1.0
    assert float(st.E_max_phys[0]) == pytest.approx(delta * wn, rel=1e-10)
    assert float(st.E_max[0]) == pytest.approx(delta * wn, rel=1e-10)
    assert not bool(st.stable[0]) and not bool(st.stable_hill[0])


def test_duffing_unstable_exactly_between_folds_and_E_d_phys():
    s = duffing()
    hb = hj.HarmonicBalance(harmonics=7, samples=64)
    br = hj.continuation(s, 0.5, 2.0, hb=hb).trim()
    st = stability(s, br)
    tw = np.asarray(br.tangent)[:, -1]
    between = tw < 0  # the middle branch runs backwards in omega
    np.testing.assert_array_equal(~np.asarray(st.stable), between)
    np.testing.assert_array_equal(np.asarray(st.stable_hill), np.asarray(st.stable))
    assert set(np.asarray(st.E_d_phys)[between]) == {0.5}
    assert set(np.asarray(st.E_d_phys)[~between]) == {0.0}
    np.testing.assert_array_less(np.asarray(st.liouville_error), 1e-8)
    bps = bifurcation_points(s, br, st)
    assert [b["type_floquet"] for b in bps] == ["saddle-node", "saddle-node"]
    # Table 3 from the tangent at the located folds (the secant's angle depends on the step)
    assert [b["type_paper_tangent"] for b in bps] == ["saddle-node", "saddle-node"]
    assert [b["transition"] for b in bps] == ["STU", "UTS"]
    for b in bps:
        assert b["located"] and abs(b["tangent"][-1]) < 1e-6
        assert b["delta_phi_tangent"] < 1e-6


def vdp_system(mu=0.2, F=0.3):
    # x'' - mu (1 - x^2) x' + x = F cos(w t): a self-excited oscillator, forced
    return hj.System(M=1.0, C=0.0, K=1.0, nonlinearity=lambda q, qd: -mu * (1 - q**2) * qd, excitation=hj.Excitation(T_p=(F,)), omega_ref=1.0)


@pytest.mark.slow
def test_forced_van_der_pol_has_a_neimark_sacker_point_and_quasiperiodic_motion_beyond():
    s = vdp_system()
    hb = hj.HarmonicBalance(harmonics=9, samples=128)
    br = hj.continuation(s, 0.6, 1.6, hb=hb).trim()
    assert int(br.status) == 0
    st = stability(s, br)
    bps = bifurcation_points(s, br, st)
    ns = [b for b in bps if b["type_floquet"] == "neimark-sacker"]
    assert ns, [b["type_floquet"] for b in bps]
    b = ns[0]
    assert b["located"]
    m = b["multipliers"]
    assert np.all(np.abs(np.abs(m) - 1) < 1e-6) and np.all(np.abs(m.imag) > 1e-3)
    # beyond it, on the side where the branch is unstable, the time domain is not period-1
    w = b["wbar"] + (-0.03 if b["transition"] == "UTS" else 0.03)
    i = int(np.argmin(np.abs(np.asarray(br.wbar) - w)))
    assert not bool(st.stable[i])
    T = 2 * np.pi / w
    sol = solve_ivp(lambda t, y: [y[1], 0.3 * np.cos(w * t) + 0.2 * (1 - y[0] ** 2) * y[1] - y[0]], (0, 600 * T), [0.1, 0.0],
                    method="DOP853", rtol=1e-10, atol=1e-12, t_eval=T * np.arange(400, 600))
    P = sol.y[0]
    spread = P.max() - P.min()
    assert spread > 1e-2  # no fixed point of the Poincaré map
    # and no short period either: no k <= 8 with P[j+k] == P[j]
    for k in range(1, 9):
        assert np.max(np.abs(P[k:] - P[:-k])) > 1e-3, k


def test_clutch_branch_never_reports_neimark_sacker():
    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=12, samples=1024)
    br = hj.continuation(s, 0.2, 2.5, hb=hb).trim()
    st = stability(s, br, K_hill=24)
    bps = bifurcation_points(s, br, st, locate=False)
    assert len(bps) >= 4
    assert all(b["type_floquet"] != "neimark-sacker" for b in bps)
    # det(Phi) < 1 at every point: complex multipliers cannot reach the unit circle
    assert np.all(np.abs(np.linalg.det(np.asarray(st.monodromy))) < 1)


def test_stored_monodromy_serves_only_the_system_continued():
    """A detected branch carries each point's monodromy; `stability` and `batch_stability` use it
    for the system continued (the same multipliers as computing them again from the orbits), and
    compute afresh for any other system. (The stored path against an independent integration:
    `test_multipliers`, whose session branch goes through it.)"""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=6, samples=256)
    b = hj.continuation(s, 0.2, 1.6, hb=hb).trim()
    assert b.monodromy is not None and b.monodromy.shape == (int(b.n_points), 2, 2)
    st, fresh = stability(s, b), stability(s, b.theta_c, b.wbar, hb=hb)  # a bare array: no stored monodromy
    scale = np.abs(np.asarray(fresh.multipliers)).max()
    np.testing.assert_allclose(np.asarray(st.multipliers), np.asarray(fresh.multipliers), rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(np.asarray(st.liouville_error), np.asarray(fresh.liouville_error), rtol=0, atol=1e-9)
    assert np.array_equal(np.asarray(st.stable), np.asarray(fresh.stable))
    assert np.array_equal(np.asarray(st.E_d), np.asarray(fresh.E_d))
    # another system (a stiffer third stage) at the same orbits: its own monodromy, not the stored one
    s2 = eqx.tree_at(lambda t: t.nonlinearity.k_C, s, s.nonlinearity.k_C.at[2].set(900.0))
    st2, fresh2 = stability(s2, b), stability(s2, b.theta_c, b.wbar, hb=hb)
    np.testing.assert_allclose(np.asarray(st2.multipliers), np.asarray(fresh2.multipliers), rtol=0, atol=1e-11 * scale)
    assert np.abs(np.asarray(st2.multipliers) - np.asarray(st.multipliers)).max() > 1e-3 * scale
    # a batch: the same, point by point, with Hill and monodromy-only
    from hbmjax._batch import batch_continuation, batch_stability

    sy = jax.vmap(s.with_zeta)(jnp.array([0.05, 0.1]))
    br = batch_continuation(sy, 0.2, 1.6, hb=hb)
    bare = eqx.tree_at(lambda t: t.monodromy, br, None, is_leaf=lambda x: x is None)
    for hill in (True, False):
        a, c = batch_stability(sy, br, hill=hill), batch_stability(sy, bare, hill=hill)
        ok = np.isfinite(c["multipliers"])
        assert np.array_equal(ok, np.isfinite(a["multipliers"]))
        np.testing.assert_allclose(a["multipliers"][ok], c["multipliers"][ok], rtol=0, atol=1e-11 * scale)
        assert np.array_equal(a["stable"], c["stable"])


@pytest.mark.parametrize("N,m", [(1, 2), (7, 2), (16, 2), (13, 4)])
def test_ordered_product_equals_the_sequential_product(N, m):
    """Φ = E_N ⋯ E_1 by the pairwise tree (2×2 written out, and m×m) against a plain NumPy loop."""
    import jax.numpy as jnp

    from hbmjax._stability import ordered_product

    E = np.eye(m) + 0.3 * np.random.default_rng(N).standard_normal((N, m, m))
    ref = np.eye(m)
    for Ek in E:
        ref = Ek @ ref
    np.testing.assert_allclose(np.asarray(ordered_product(jnp.asarray(E))), ref, rtol=1e-13, atol=1e-13 * np.abs(ref).max())


def test_interval_exponential_matches_scipy_expm_and_refuses_beyond_its_range():
    """The 2×2 Magnus propagators (series in q² with exact doublings) against SciPy's expm over
    ten decades of scale, their gradient against central differences, and NaN (not a wrong
    matrix) beyond |q²| = 4^7."""
    import jax
    import jax.numpy as jnp
    import scipy.linalg as sl

    from hbmjax._stability import _expm2_last

    rng = np.random.default_rng(3)
    for scale in (1e-7, 1e-4, 1e-2, 0.3, 1.0, 4.0, 20.0):
        O = rng.standard_normal((2, 2, 64)) * scale
        E = np.asarray(_expm2_last(jnp.asarray(O)))
        ref = np.stack([sl.expm(O[..., i]) for i in range(64)], -1)
        err = np.max(np.abs(E - ref) / np.max(np.abs(ref), axis=(0, 1)))
        assert err < 1e-11 * max(1.0, scale), (scale, err)
        # the same matrices given by their rows packed as complex numbers (`exponentials_last`)
        Ec = np.asarray(_expm2_last(jnp.asarray(O[:, 0] + 1j * O[:, 1])))
        assert np.max(np.abs(Ec - ref) / np.max(np.abs(ref), axis=(0, 1))) < 1e-11 * max(1.0, scale)
    O = jnp.asarray(rng.standard_normal((2, 2, 8)) * 0.7)
    dO = jnp.asarray(rng.standard_normal((2, 2, 8)))
    f = lambda O: jnp.sum(jnp.sin(_expm2_last(O)))
    fd = (f(O + 1e-6 * dO) - f(O - 1e-6 * dO)) / 2e-6
    assert abs(float(jnp.sum(jax.grad(f)(O) * dO)) - float(fd)) < 1e-8 * abs(float(fd))
    big = jnp.asarray(np.array([[0.0, 1.0], [4.0**7 + 1.0, 0.0]])[..., None])  # q² = 4^7 + 1
    assert np.all(np.isnan(np.asarray(_expm2_last(big))))
    ok = jnp.asarray(np.array([[0.0, 1.0], [4.0**7 - 1.0, 0.0]])[..., None])
    ref = sl.expm(np.asarray(ok[..., 0]))
    # just inside the range (a growth of e^128): finite and right (SciPy's own error there ~1e-11)
    assert np.max(np.abs(np.asarray(_expm2_last(ok))[..., 0] - ref)) < 1e-9 * np.max(np.abs(ref))

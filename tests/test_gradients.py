"""Implicit-function-theorem derivatives (issue 7) against central finite differences of
re-solved problems, for every float leaf of the System pytree."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hbmjax as hj
from hbmjax._implicit import floquet, fold_frequency, peak, rms_at

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("gradients")]  # tens of seconds each: CI only, not the inner loop;
# one xdist worker for the module, so its module fixtures are computed once, not once per worker

HB = hj.HarmonicBalance(harmonics=10, samples=512)


@pytest.fixture(scope="module")
def branch():
    s = hj.paper_system()
    b = hj.continuation(s, 0.2, 1.6, hb=HB, detect=False).trim()  # data source: the plain branch
    st = hj.stability(s, b, K_hill=2 * HB.K)
    return s, b, np.asarray(st.stable)


def _points(branch):
    s, b, stable = branch
    tw = np.abs(np.asarray(b.tangent)[:, -1])
    W = np.asarray(b.wbar)
    i_s = int(np.argmin(np.abs(W - 0.6) + 10 * ~stable))  # stable, on the low-frequency side
    i_u = int(np.nonzero(~stable & (tw > 0.3))[0][0])  # unstable (period doubling), away from folds
    return [i_s, i_u]


def _fd_check(f, s, args=(), rel_h=1e-5, atol_scale=None):
    """Compare grad (reverse) and jacfwd (forward) of scalar f(system, *args) in the system with
    central differences. The args are arguments, not constants of the compiled programs, so
    calls at other args reuse them (from the persistent compile cache)."""
    g_rev = jax.jit(jax.grad(f))(s, *args)
    g_fwd = jax.jit(jax.jacfwd(f))(s, *args)
    fj = lambda sy, _f=jax.jit(f): _f(sy, *args)
    f0 = abs(float(fj(s)))
    leaves, tdef = jax.tree_util.tree_flatten(s)
    worst = 0.0
    for li, leaf in enumerate(leaves):
        a = np.asarray(leaf, float)
        gr = np.asarray(jax.tree_util.tree_leaves(g_rev)[li])
        gf = np.asarray(jax.tree_util.tree_leaves(g_fwd)[li])
        for idx in np.ndindex(a.shape):
            ref = max(abs(a[idx]), 1e-2)
            h = rel_h * ref

            def at(d):
                b = a.copy()
                b[idx] += d
                L = list(leaves)
                L[li] = jnp.asarray(b)
                return float(fj(jax.tree_util.tree_unflatten(tdef, L)))

            fd = (at(h) - at(-h)) / (2 * h)
            scale = f0 / ref  # per-parameter scale: a relative change of the value per unit relative change
            for g in (gr[idx], gf[idx]):
                err = abs(g - fd) / max(abs(fd), scale)
                worst = max(worst, err)
                assert err <= 1e-5, (li, idx, g, fd)
    return worst


def _rms_at(sy, w, g):
    return rms_at(sy, w, g, hb=HB)


def test_rms_gradient_every_parameter(branch):
    s, b, stable = branch
    for i in _points(branch):
        w, g = jnp.asarray(b.wbar[i]), jnp.asarray(b.theta_c[i])
        _fd_check(_rms_at, s, (w, g))
    # zero where Eq. (1) does not use a value: the last transition angles
    G = jax.jit(jax.grad(_rms_at))(s, jnp.asarray(0.6), jnp.asarray(b.theta_c[_points(branch)[0]]))
    assert float(G.nonlinearity.phi_p[-1]) == 0.0 and float(G.nonlinearity.phi_n[-1]) == 0.0


def test_gradient_jit_vmap(branch):
    s, b, _ = branch
    idx = np.array(_points(branch))
    W, X = jnp.asarray(b.wbar)[idx], jnp.asarray(b.theta_c)[idx]
    gk = jax.jit(jax.vmap(lambda w, x: jax.grad(lambda sy: rms_at(sy, w, x, hb=HB))(s).nonlinearity.k_C))(W, X)
    one_at = jax.jit(lambda w, x: jax.grad(lambda sy: rms_at(sy, w, x, hb=HB))(s).nonlinearity.k_C)  # one point at a time
    for j in range(len(idx)):
        one = one_at(W[j], X[j])
        np.testing.assert_allclose(gk[j], one, rtol=1e-12, atol=0)


# value and forward derivative from one compiled jvp, reverse mode on its own; the system and the
# start are arguments, so the smooth and the rough case below share the two programs
_peak_jvp = jax.jit(lambda s, w0, g0, k3: jax.jvp(lambda k: peak(_with_k3(s, k), w0, g0, hb=HB), (k3,), (jnp.ones_like(k3),)))
_peak_grad = jax.jit(jax.grad(lambda k3, s, w0, g0: peak(_with_k3(s, k3), w0, g0, hb=HB)[0]))


def test_peak_gradient(branch):
    # stage transitions smoothed over 20 mrad (σ_C = 50 1/rad): RMS(ω̄) has a smooth maximum
    s = hj.paper_system(clutch=hj.paper_clutch(sigma_C=50.0))
    b = hj.continuation(s, 0.2, 1.5, hb=HB, detect=False).trim()
    R = np.asarray(b.rms())[:, 0]
    i = int(np.argmax(R))
    w0, g0 = float(b.wbar[i]), jnp.asarray(np.asarray(b.theta_c)[i])
    pk = lambda k3: _peak_jvp(s, w0, g0, jnp.asarray(k3, jnp.float64))[0]
    dpk = lambda k3: _peak_jvp(s, w0, g0, jnp.asarray(k3, jnp.float64))[1]
    f_r = lambda k3: pk(k3)[0]
    f_w = lambda k3: pk(k3)[1]
    k3 = 595.8
    assert abs(float(_peak_grad(k3, s, w0, g0)) - float(dpk(k3)[0])) <= 1e-10 * abs(float(dpk(k3)[0]))  # reverse = forward
    for j, f in enumerate((f_r, f_w)):
        g = float(dpk(k3)[j])
        h = 1e-4 * k3
        fd = (float(f(k3 + h)) - float(f(k3 - h))) / (2 * h)
        assert abs(g - fd) <= 1e-5 * max(abs(fd), abs(float(f(k3))) / k3), (g, fd)
    # the peak is the branch's own maximum, refined: a stationary maximum of the re-solved RMS(ω̄)
    # (central differences; an unconverged ω̄* 1e-5 away would give |dr/dω̄| ≈ 3e-3)
    assert abs(float(f_r(k3)) - R[i]) < 1e-3 * R[i]
    r_at = jax.jit(lambda w: rms_at(s, w, g0, hb=HB))
    r_pk, w_pk, h = float(f_r(k3)), float(f_w(k3)), 1e-4
    r_m, r_p = float(r_at(w_pk - h)), float(r_at(w_pk + h))
    assert abs(r_pk - float(r_at(w_pk))) < 1e-12
    assert r_m < r_pk and r_p < r_pk and abs(r_p - r_m) / (2 * h) < 1e-3 * r_pk / w_pk

    # A start at a smooth local minimum of RMS(ω̄) (the superharmonic dip near ω̄ 0.29, where ω̄ is
    # a local coordinate of the branch): Newton on ∂RMS/∂ω̄ = 0 converges there, to no maximum, and
    # `peak` says so (value and derivatives NaN) instead of returning the minimum.
    tw = np.abs(np.asarray(b.tangent)[:, -1])
    j = next(j for j in range(1, len(R) - 1) if R[j] < R[j - 1] and R[j] < R[j + 1] and tw[j] > 0.1)
    assert float(b.wbar[j]) < 0.5
    v, dv = _peak_jvp(s, float(b.wbar[j]), jnp.asarray(np.asarray(b.theta_c)[j]), jnp.asarray(k3, jnp.float64))
    assert np.all(np.isnan(np.asarray(v))) and np.all(np.isnan(np.asarray(dv)))
    assert np.isnan(float(_peak_grad(k3, s, float(b.wbar[j]), jnp.asarray(np.asarray(b.theta_c)[j]))))

    # The paper clutch (σ_C = 1e3 1/rad: 1 mrad stage transitions) at N_t = 512: RMS(ω̄) is rough
    # at its maximum (wiggles of ~1e-4 rad over ~1e-4 in ω̄). From the branch's largest stored RMS
    # Newton either does not converge — then value and derivatives are NaN — or ends on one of the
    # wiggles' maxima, which must then be a stationary maximum of the re-solved RMS (never where
    # the iterations merely stopped). Which of the two happens depends on where the branch's
    # steps put that start.
    s, b, _ = branch
    i = int(np.argmax(np.asarray(b.rms())[:, 0]))
    w0, g0 = float(b.wbar[i]), jnp.asarray(np.asarray(b.theta_c)[i])
    v, dv = _peak_jvp(s, w0, g0, jnp.asarray(k3, jnp.float64))
    v, dv, gr = np.asarray(v), np.asarray(dv), float(_peak_grad(k3, s, w0, g0))
    if np.any(np.isnan(v)):
        assert np.all(np.isnan(v)) and np.all(np.isnan(dv)) and np.isnan(gr)
    else:
        assert np.all(np.isfinite(dv)) and abs(gr - dv[0]) <= 1e-8 * abs(dv[0])
        r_at = jax.jit(lambda w: rms_at(s, w, g0, hb=HB))
        r_pk, w_pk, h = float(v[0]), float(v[1]), 1e-6
        r_m, r_p = float(r_at(w_pk - h)), float(r_at(w_pk + h))
        # two solves to `solution`'s tol 1e-12 (scaled residual) near the resonance: 1e-11 apart at most
        assert abs(r_pk - float(r_at(w_pk))) < 1e-11
        assert r_m < r_pk and r_p < r_pk and abs(r_p - r_m) / (2 * h) < 1e-3 * r_pk / w_pk


def _with_k3(s, k3):
    import equinox as eqx

    return eqx.tree_at(lambda t: t.nonlinearity.k_C, s, s.nonlinearity.k_C.at[2].set(k3))


def test_fold_frequency_gradient_vs_relocated_folds(branch):
    """d ω̄_fold / dc at the primary resonance's lower fold, against re-continued, re-located folds.
    (Folds that nearly merge in a cusp, like the pair at ω̄ ≈ 0.271, have FD steps that jump
    between the two and are not used.)"""
    import equinox as eqx

    s, b, _ = branch
    folds = [f for f in hj.locate_folds(s, b) if f["lam"] > 0.8]
    f0 = min(folds, key=lambda f: f["lam"])
    with_c = lambda sy, c: eqx.tree_at(lambda t: t.C, sy, jnp.array([[c]]))
    g = float(jax.jit(jax.grad(lambda c: fold_frequency(with_c(s, c), f0["y"], hb=HB)))(1.59))  # one program, not one per primitive

    def fold_w(c):
        sy = with_c(s, c)
        bb = hj.continuation(sy, 0.2, 1.6, hb=HB, detect=False).trim()
        return min((abs(f["lam"] - f0["lam"]), f["lam"]) for f in hj.locate_folds(sy, bb))[1]

    h = 1e-3
    fd = (fold_w(1.59 + h) - fold_w(1.59 - h)) / (2 * h)
    assert abs(g - fd) <= 1e-4 * abs(fd), (g, fd)


def test_floquet_multiplier_gradient(branch):
    s, b, _ = branch
    i = _points(branch)[1]
    w, x = float(b.wbar[i]), np.asarray(b.theta_c)[i]
    f = lambda k3: jnp.max(jnp.abs(floquet(_with_k3(s, k3), w, x, hb=HB)))
    g = float(jax.jit(jax.grad(f))(595.8))  # compiled: eagerly, every primitive of the solve compiles on its own
    fj = jax.jit(f)
    h = 1e-3
    fd = (float(fj(595.8 + h)) - float(fj(595.8 - h))) / (2 * h)
    assert abs(g - fd) <= 1e-5 * max(abs(fd), float(fj(595.8)) / 595.8), (g, fd)

"""Clutch torque (Eqs. 1-8) against an independent NumPy transcription, and its invariants."""

import numpy as np
import pytest

import hbmjax as hj

K_C = np.array([10.1, 61.8, 595.8, 1838.0])
H = np.array([0.98, 1.96, 19.6, 26.5])
PP = np.array([0.05, 0.16, 0.30, 0.39])
PN = np.array([0.04, 0.05, 0.09, 0.15])


def numpy_torque(th, thd, k=K_C, H=H, pp=PP, pn=PN, sC=1e3, sH=0.1, Tpr1=0.0, Tpr2=0.0, phipr=0.0):
    """Eqs. (1)-(8) transcribed term by term, with explicit loops."""
    th = th - phipr
    N = len(k)
    TS = k[0] * th
    for i in range(2, N + 1):  # paper indices
        Tsp = (th - pp[i - 2]) * (np.tanh(sC * (th - pp[i - 2])) + 1)
        Tsn = (th + pn[i - 2]) * (np.tanh(sC * (th + pn[i - 2])) - 1)
        TS = TS + 0.5 * (k[i - 1] - k[i - 2]) * (Tsp - Tsn)
    TH = H[N - 1] / 2 * np.tanh(sH * thd)
    for i in range(2, N + 1):
        THp = np.tanh(sC * (th - pp[i - 2])) * (1 + np.tanh(sH * thd))
        THn = np.tanh(sC * (th + pn[i - 2])) * (1 - np.tanh(sH * thd))
        TH = TH + (H[i - 1] / 4 - H[i - 2] / 4) * (THp + THn)
    TSPr = 0.5 * Tpr1 * (np.tanh(sC * th) + 1) + 0.5 * Tpr2 * (-np.tanh(sC * th) + 1)
    return TS + TH + TSPr


def test_matches_numpy_transcription_all_stages_both_velocity_signs():
    cl = hj.paper_clutch()
    # angles inside every stage on both sides, and right at the transitions
    th = np.concatenate([np.linspace(-0.6, 0.8, 301), PP, -PN, PP + 1e-3, -PN - 1e-3])
    for v in (-250.0, -3.0, -0.01, 0.0, 0.01, 3.0, 250.0):
        got = np.asarray(cl(th, np.full_like(th, v)))
        ref = numpy_torque(th, v)
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_preload_matches_transcription():
    cl = hj.paper_clutch(T_pr1=5.0, T_pr2=-3.0, phi_pr=0.02)
    th = np.linspace(-0.5, 0.5, 201)
    got = np.asarray(cl(th, 2.0 + 0 * th))
    ref = numpy_torque(th, 2.0, Tpr1=5.0, Tpr2=-3.0, phipr=0.02)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def _slope(cl, x, h=1e-6):
    return (float(cl.T_S(np.array(x + h))) - float(cl.T_S(np.array(x - h)))) / (2 * h)


def test_stage_slopes_equal_stiffness():
    # Stage i spans (phi_p(i-1), phi_p(i)) on the positive side and (-phi_n(i), -phi_n(i-1)) on
    # the negative side; stage 1 spans (-phi_n1, phi_p1). Mid-points are >= 0.02 rad from every
    # transition, where the sigma_C = 1e3 smoothing is below 1e-8 of the slope.
    cl = hj.paper_clutch()
    for i, mid in enumerate([0.005, 0.105, 0.23, 0.6]):
        assert abs(_slope(cl, mid) - K_C[i]) < 1e-6 * K_C[i], (i, mid)
    for i, mid in [(2, -0.07), (3, -0.5)]:
        assert abs(_slope(cl, mid) - K_C[i]) < 1e-6 * K_C[i], (i, mid)
    # Negative-side stage 2 is only 0.01 rad wide (-0.05..-0.04): at 5e-3 from its edges the
    # sigma_C = 1e3 transitions still bend the slope by ~0.2 %. With 10x sharper transitions
    # the same point has the tabulated slope to 1e-6.
    sharp = hj.paper_clutch(sigma_C=1e4)
    assert abs(_slope(sharp, -0.045) - K_C[1]) < 1e-6 * K_C[1]


def test_T_S_at_positive_transitions():
    cl = hj.paper_clutch()
    got = np.asarray(cl.T_S(PP[:3]))
    # the piecewise-linear values k1*0.05, +(k2-k1)*0.11, +(k3-k2)*0.14, by hand
    np.testing.assert_allclose(got, [0.505, 7.303, 90.715], atol=1e-6)
    # and the rounded values quoted for the model (90.72 is 90.715 rounded)
    np.testing.assert_allclose(got, [0.505, 7.303, 90.72], rtol=1e-4)


def test_stage1_hysteresis_loop_spans_half_H1():
    cl = hj.paper_clutch()
    th = np.linspace(-0.03, 0.04, 50)
    up = np.asarray(cl.T_H(th, 1e4 + 0 * th))
    down = np.asarray(cl.T_H(th, -1e4 + 0 * th))
    np.testing.assert_allclose(up, H[0] / 2, atol=1e-9)
    np.testing.assert_allclose(down, -H[0] / 2, atol=1e-9)


def test_last_transition_angles_do_not_enter_torque():
    a = hj.paper_clutch()
    b = hj.paper_clutch(phi_p=(0.05, 0.16, 0.30, 0.9), phi_n=(0.04, 0.05, 0.09, 0.7))
    th = np.linspace(-1.0, 1.0, 101)
    np.testing.assert_array_equal(np.asarray(a(th, 1.0 + 0 * th)), np.asarray(b(th, 1.0 + 0 * th)))


def test_any_number_of_stages():
    k = [5.0, 50.0, 500.0, 1000.0, 3000.0, 8000.0]
    pp = [0.02, 0.05, 0.1, 0.2, 0.3, 0.4]
    pn = [0.01, 0.03, 0.06, 0.1, 0.15, 0.2]
    Hs = [0.5, 1.0, 2.0, 4.0, 8.0, 16.0]
    cl = hj.Clutch(k_C=k, H=Hs, phi_p=pp, phi_n=pn)
    th = np.linspace(-0.5, 0.5, 77)
    got = np.asarray(cl(th, -2.0 + 0 * th))
    ref = numpy_torque(th, -2.0, k=np.array(k), H=np.array(Hs), pp=np.array(pp), pn=np.array(pn))
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    one = hj.Clutch(k_C=[7.0], H=[1.0], phi_p=[0.1], phi_n=[0.1])
    np.testing.assert_allclose(np.asarray(one(th, 1.0 + 0 * th)), 7.0 * th + 0.5 * np.tanh(0.1), rtol=1e-12)


@pytest.mark.parametrize(
    "kw, word",
    [
        (dict(phi_n=(-0.04, -0.05, -0.09, -0.15)), "phi_n"),
        (dict(k_C=(10.1, -61.8, 595.8, 1838.0)), "k_C"),
        (dict(H=(0.98, 1.96, -19.6, 26.5)), "H"),
        (dict(phi_p=(0.05, 0.30, 0.16, 0.39)), "phi_p"),
        (dict(phi_p=(0.05, 0.16, 0.30)), "phi_p"),
        (dict(k_C=(10.1, np.nan, 595.8, 1838.0)), "k_C"),
        (dict(sigma_C=0.0), "sigma_C"),
        (dict(sigma_H=-1.0), "sigma_H"),
    ],
)
def test_invalid_clutch_parameters_raise_naming_the_parameter(kw, word):
    with pytest.raises(ValueError, match=word):
        hj.paper_clutch(**kw)


def test_negative_phi_n_message_explains_magnitudes():
    with pytest.raises(ValueError, match="magnitudes"):
        hj.paper_clutch(phi_n=(-0.04, -0.05, -0.09, -0.15))


@pytest.mark.parametrize("stages", [2, 4, 5])
def test_written_out_derivatives_equal_autodiff(stages):
    """`Clutch.value_and_derivatives` (what the harmonic balance evaluates for one DOF) against the
    NumPy transcription for f and forward-mode autodiff of the torque for ∂f/∂θ, ∂f/∂θ̇, including
    samples within 0.1 mrad of every transition and a preload; and its own derivatives (what the
    curves' and gradients' second derivatives use) against autodiff of the autodiff."""
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(stages)
    k = np.sort(rng.uniform(5.0, 2000.0, stages))
    Hs = np.sort(rng.uniform(0.5, 30.0, stages))
    pp, pn = np.sort(rng.uniform(0.02, 0.4, stages)), np.sort(rng.uniform(0.02, 0.2, stages))
    c = hj.Clutch(k_C=k, H=Hs, phi_p=pp, phi_n=pn, T_pr1=3.0, T_pr2=-1.5, phi_pr=0.01)
    edges = np.concatenate([pp, -pn, [0.0]]) + 0.01
    th = np.concatenate([rng.uniform(-0.6, 0.6, 400), (edges[:, None] + 1e-4 * rng.standard_normal((1, 8))).ravel()])
    thd = rng.uniform(-300.0, 300.0, th.size)
    f, fq, fd = (np.asarray(a) for a in c.value_and_derivatives(jnp.asarray(th), jnp.asarray(thd)))
    ref = numpy_torque(th, thd, k, Hs, pp, pn, Tpr1=3.0, Tpr2=-1.5, phipr=0.01)
    np.testing.assert_allclose(f, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    one = jnp.ones(th.size)
    fq0 = np.asarray(jax.jvp(lambda a: c(a, jnp.asarray(thd)), (jnp.asarray(th),), (one,))[1])
    fd0 = np.asarray(jax.jvp(lambda b: c(jnp.asarray(th), b), (jnp.asarray(thd),), (one,))[1])
    np.testing.assert_allclose(fq, fq0, rtol=0, atol=1e-13 * np.abs(fq0).max())
    np.testing.assert_allclose(fd, fd0, rtol=0, atol=1e-13 * np.abs(fd0).max())
    # second derivatives in the parameters (reverse mode), against reverse mode of the jvp
    wq = jnp.asarray(rng.standard_normal(th.size))
    g1 = jax.grad(lambda cc: jnp.sum(wq * cc.value_and_derivatives(jnp.asarray(th), jnp.asarray(thd))[1]))(c)
    g2 = jax.grad(lambda cc: jnp.sum(wq * jax.jvp(lambda a: cc(a, jnp.asarray(thd)), (jnp.asarray(th),), (one,))[1]))(c)
    for a, b in zip(jax.tree_util.tree_leaves(g1), jax.tree_util.tree_leaves(g2)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-11, atol=1e-11 * max(1.0, float(np.abs(np.asarray(b)).max())))

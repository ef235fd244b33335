"""Bad input raises ValueError naming the parameter, before any JIT work."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hbmjax as hj


@pytest.mark.parametrize(
    "build, word",
    [
        (lambda: hj.System(M=0.0, C=1.0), "inertia"),
        (lambda: hj.System(M=-0.138, C=1.0), "inertia"),
        (lambda: hj.System(M=1.0, C=-1.0), "damping"),
        (lambda: hj.System(M=1.0, C=np.nan), "damping"),
        (lambda: hj.System(M=1.0, C=1.0, omega_ref=0.0), "omega_ref"),
        (lambda: hj.System(M=np.eye(2), C=np.eye(2), excitation=hj.Excitation(T_p=(1.0,), load=(1.0,))), "load"),
        (lambda: hj.Excitation(T_p=(1.0, 2.0), phi_p=(0.0,)), "phi_p"),
        (lambda: hj.Excitation(T_m=np.inf), "T_m"),
        (lambda: hj.paper_system(zeta=-0.1), "zeta"),
        (lambda: hj.paper_system(c=-1.0), "damping"),
        (lambda: hj.paper_system(zeta=0.05, c=1.0), "zeta"),
        (lambda: hj.paper_system().with_zeta(np.nan), "zeta"),
    ],
)
def test_invalid_system(build, word):
    with pytest.raises(ValueError, match=word):
        build()


@pytest.mark.parametrize(
    "kw, word",
    [
        (dict(start=0.0, stop=2.0), "wbar_min"),
        (dict(start=-1.0, stop=2.0), "wbar_min"),
        (dict(start=2.0, stop=1.0), "wbar_max"),
        (dict(start=0.2, stop=2.0, direction="sideways"), "direction"),
        (dict(start=0.2, stop=2.0, ds=-0.1), "ds"),
        (dict(start=0.2, stop=2.0, max_points=1), "max_points"),
        (dict(start=0.2, stop=2.0, guess=np.zeros(3)), "guess"),
        (dict(start=0.2, stop=np.nan), "stop"),
    ],
)
def test_invalid_continuation_arguments(kw, word):
    with pytest.raises(ValueError, match=word):
        hj.continuation(hj.paper_system(), hb=hj.HarmonicBalance(harmonics=3, samples=16), **kw)


def test_excitation_harmonic_beyond_K():
    s = hj.paper_system(T_p=(1.0, 1.0, 1.0), phi_p=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="harmonics K"):
        hj.solve(s, 1.0, hb=hj.HarmonicBalance(harmonics=4, samples=16, eta=2))


def test_failed_initial_solve_is_reported_not_stored():
    # a 1-iteration corrector cannot converge on the strongly nonlinear paper system
    # (an explicit guess: without one, a failed first solve is retried via the forcing homotopy)
    br = hj.continuation(hj.paper_system(), 0.9, 1.0, hb=hj.HarmonicBalance(harmonics=5, samples=64), max_iter=1, guess=np.zeros(11))
    assert int(br.status) == 4 and int(br.n_points) == 0
    assert not np.any(np.asarray(br.converged))
    assert "initial point" in br.message


def test_stored_points_satisfy_tolerance_on_recomputation():
    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=8, samples=256)
    br = hj.continuation(s, 0.5, 1.2, hb=hb).trim()
    residual = jax.jit(lambda y: hb.residual(y[:-1], y[-1], s))  # one program, not one per primitive
    for y in np.asarray(br.y):
        r = np.max(np.abs(np.asarray(residual(jnp.asarray(y)))))
        assert r <= 1e-10
    assert np.all(np.isfinite(br.y))


def test_solve_throw():
    with pytest.raises(RuntimeError, match="did not converge"):
        hj.solve(hj.paper_system(), 0.93, hb=hj.HarmonicBalance(harmonics=5, samples=64), max_iter=1, throw=True)


def test_light_damping_first_point_via_forcing_homotopy():
    """At zeta = 0.02, wbar = 0.2 (K = 12) the response is large; the continuation in the forcing
    level reaches it from the unforced solution, and the branch's first point solves the
    full-forcing problem. (Whether plain Newton from zero also converges there depends on the
    CPU's rounding — it fails on some machines, converges on others — so the homotopy itself is
    checked here, not Newton's basin.)"""
    from hbmjax._continuation import forcing_homotopy

    hb = hj.HarmonicBalance(harmonics=12, samples=1024)
    s = hj.paper_system(zeta=0.02)
    g = forcing_homotopy(s, 0.2, hb=hb)
    assert g is not None
    assert float(np.max(np.abs(np.asarray(hb.residual(g, 0.2, s))))) < 1e-9
    assert float(np.max(np.abs(g))) > 0.1  # a large response, far from the zero guess
    br = hj.continuation(s, 0.2, 0.25, hb=hb).trim()
    assert int(br.n_points) > 0 and int(br.status) != 4
    r = hb.residual(np.asarray(br.theta_c)[0], 0.2, s)
    assert float(np.max(np.abs(np.asarray(r)))) < 1e-9


def test_parameter_continuation_reaches_a_light_damping_start_via_forcing_homotopy():
    """A continuation in ζ at ω̄ = 0.2 (K = 12) starting at ζ = 0.01, where the response is large:
    the branch starts (by the forcing homotopy where Newton from zero fails, as it does on this
    machine), its first point solves the full problem at ζ = 0.01, and it equals the
    frequency-continuation start of the same system."""
    from hbmjax._batch import set_zeta

    hb = hj.HarmonicBalance(harmonics=12, samples=1024)
    base = hj.paper_system()
    br = hj.continuation(base, 0.01, 0.012, hb=hb, parameter=set_zeta, parameter_name="zeta", wbar=0.2, max_points=200).trim()
    assert int(br.status) != 4 and int(br.n_points) > 0
    assert abs(float(br.lam[0]) - 0.01) < 1e-12
    s = hj.paper_system(zeta=0.01)
    x0 = np.asarray(br.theta_c)[0]
    assert float(np.max(np.abs(np.asarray(hb.residual(x0, 0.2, s))))) < 1e-9
    assert float(np.max(np.abs(x0))) > 0.1
    ref = np.asarray(hj.continuation(s, 0.2, 0.21, hb=hb).trim().theta_c)[0]
    np.testing.assert_allclose(x0, ref, rtol=0, atol=1e-8)

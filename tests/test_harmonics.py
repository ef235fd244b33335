"""AFT layout and operators against dense matrices built from the definition (Eqs. 12-14)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hbmjax as hj
from hbmjax import harmonics as hm


def dense_H(K, N):
    psi = 2 * np.pi * np.arange(N) / N
    cols = [np.ones(N)]
    for k in range(1, K + 1):
        cols += [np.cos(k * psi), np.sin(k * psi)]
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("K,N", [(3, 7), (5, 16), (10, 64)])
def test_to_time_and_projection_match_dense_H(K, N):
    rng = np.random.default_rng(K)
    c = rng.normal(size=(2 * K + 1, 2))
    H = dense_H(K, N)
    np.testing.assert_allclose(np.asarray(hm.to_time(jnp.asarray(c), N)), H @ c, atol=1e-13)
    Hp = np.linalg.solve(H.T @ H, H.T)
    x = rng.normal(size=(N, 2))
    np.testing.assert_allclose(np.asarray(hm.from_time(jnp.asarray(x), K)), Hp @ x, atol=1e-13)


@pytest.mark.parametrize("K,N,n", [(3, 7, 1), (5, 16, 2), (10, 64, 3)])
def test_packed_transforms_match_dense_H(K, N, n):
    """θ, θ̇ from one complex transform, and Ŝ, D̂ from one: against the dense H, H⁺ (N = 2K + 1 included)."""
    rng = np.random.default_rng(K + n)
    c, d = rng.normal(size=(2, 2 * K + 1, n))
    H = dense_H(K, N)
    q, qd = hm.to_time_pair(jnp.asarray(c), jnp.asarray(d), N)
    np.testing.assert_allclose(np.asarray(q), H @ c, atol=1e-13)
    np.testing.assert_allclose(np.asarray(qd), H @ d, atol=1e-13)
    Hp = np.linalg.solve(H.T @ H, H.T)
    S, D = rng.normal(size=(2, N, n, n))
    GS, GD = (np.asarray(G).reshape(2 * K + 1, n, 2 * K + 1, n) for G in hm.galerkin_pair(jnp.asarray(S), jnp.asarray(D), K))
    for i in range(n):
        for j in range(n):
            np.testing.assert_allclose(GS[:, i, :, j], Hp @ np.diag(S[:, i, j]) @ H, atol=1e-12)
            np.testing.assert_allclose(GD[:, i, :, j], Hp @ np.diag(D[:, i, j]) @ H, atol=1e-12)
    # parts of very different size (θ̇ ~ 10³ θ on the paper branch): each as accurate as alone
    big = 1e5
    q, qd = hm.to_time_pair(jnp.asarray(c), jnp.asarray(big * d), N)
    np.testing.assert_allclose(np.asarray(q), H @ c, rtol=0, atol=1e-13)
    np.testing.assert_allclose(np.asarray(qd) / big, H @ d, rtol=0, atol=1e-13)
    GS, GD = (np.asarray(G).reshape(2 * K + 1, n, 2 * K + 1, n) for G in hm.galerkin_pair(jnp.asarray(big * S), jnp.asarray(D), K))
    np.testing.assert_allclose(GD[:, 0, :, 0], Hp @ np.diag(D[:, 0, 0]) @ H, rtol=0, atol=1e-12)
    np.testing.assert_allclose(GS[:, 0, :, 0] / big, Hp @ np.diag(S[:, 0, 0]) @ H, rtol=0, atol=1e-12)


def test_derivative_operator_matches_time_derivative():
    K, wb = 6, 3.7
    rng = np.random.default_rng(1)
    c = rng.normal(size=(2 * K + 1, 1))
    t = np.linspace(0, 1, 13)
    x = lambda tt: np.asarray(hm.evaluate(jnp.asarray(c), jnp.asarray(tt), wb))
    dx_fd = (x(t + 1e-6) - x(t - 1e-6)) / 2e-6
    dx = np.asarray(hm.evaluate(hm.derivative(jnp.asarray(c), wb), jnp.asarray(t), wb))
    np.testing.assert_allclose(dx, dx_fd, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(hm.derivative_matrix(K, wb) @ c[:, 0], np.asarray(hm.derivative(jnp.asarray(c), wb))[:, 0], atol=1e-14)


@pytest.mark.parametrize("K,N", [(4, 9), (5, 16), (8, 256)])
def test_galerkin_matrix_is_Hplus_diag_H(K, N):
    rng = np.random.default_rng(N)
    S = rng.normal(size=(N, 2, 2))
    H = dense_H(K, N)
    Hp = np.linalg.solve(H.T @ H, H.T)
    G = np.asarray(hm.galerkin_matrix(jnp.asarray(S), K)).reshape(2 * K + 1, 2, 2 * K + 1, 2)
    for i in range(2):
        for j in range(2):
            np.testing.assert_allclose(G[:, i, :, j], Hp @ np.diag(S[:, i, j]) @ H, atol=1e-12)


@pytest.mark.slow
def test_structured_jacobian_equals_autodiff_of_residual():
    s = hj.paper_system()
    for hb in (hj.HarmonicBalance(harmonics=6, samples=13), hj.HarmonicBalance(harmonics=8, samples=128, eta=2)):
        x = jnp.asarray(np.random.default_rng(0).normal(size=2 * hb.K + 1) * 0.1)
        # jitted: eagerly, the two evaluations compiled ~490 one-primitive programs (63 s of a cold CI run)
        _, J, El = jax.jit(lambda y: hb.jacobian(y, 0.7, s))(x)
        Jad = jax.jit(jax.jacfwd(lambda y: hb.residual(y[:-1], y[-1], s)))(jnp.concatenate([x, jnp.array([0.7])]))
        np.testing.assert_allclose(np.asarray(J), np.asarray(Jad[:, :-1]), atol=1e-13 * float(jnp.abs(Jad).max()))
        np.testing.assert_allclose(np.asarray(El), np.asarray(Jad[:, -1]), atol=1e-13 * float(jnp.abs(Jad).max()))


def test_layout_validation():
    with pytest.raises(ValueError, match="samples N_t"):
        hj.HarmonicBalance(harmonics=10, samples=20)
    with pytest.raises(ValueError, match="harmonics K"):
        hj.HarmonicBalance(harmonics=0, samples=20)
    with pytest.raises(ValueError, match="eta"):
        hj.HarmonicBalance(harmonics=5, samples=20, eta=0)
    with pytest.raises(ValueError, match="eta"):
        hj.HarmonicBalance(harmonics=5, samples=20, eta=1.5)


def test_shift_is_time_shift():
    K, wb, dt = 5, 2.3, 0.37
    c = jnp.asarray(np.random.default_rng(3).normal(size=(2 * K + 1, 1)))
    t = jnp.linspace(0, 2, 9)
    np.testing.assert_allclose(np.asarray(hm.evaluate(hm.shift(c, wb * dt), t, wb)), np.asarray(hm.evaluate(c, t + dt, wb)), atol=1e-12)


@pytest.mark.parametrize("K,N_g,r,n", [(3, 7, 1, 1), (7, 16, 5, 2), (25, 64, 256, 1)])
def test_shifted_short_transforms_match_direct_sums(K, N_g, r, n):
    """`to_time_pair_shifted` (the monodromy's Gauss-point orbit) against the trigonometric sums
    evaluated directly at every sample, in time order and in the blocked order, with parts 10³
    apart (as θ and θ̇ on the paper branch)."""
    from hbmjax._harmonics import to_time_pair_shifted

    rng = np.random.default_rng(K + r)
    c, d = rng.normal(size=(2, 2 * K + 1, n))
    d *= 1e3
    phases = rng.uniform(0.0, 2 * np.pi / N_g, r)
    k = np.arange(1, K + 1)
    phi = (2 * np.pi * np.arange(N_g)[:, None] / N_g + phases[None]).reshape(-1)  # sample j·r + m
    direct = lambda x: x[0] + np.cos(np.outer(phi, k)) @ x[1::2] + np.sin(np.outer(phi, k)) @ x[2::2]
    w = 2.0 ** -10
    for blocked in (False, True):
        q, v = (np.asarray(a) for a in to_time_pair_shifted(jnp.asarray(c), jnp.asarray(d), N_g, phases, w, blocked))
        if blocked:  # row m·N_g + j
            q, v = (a.reshape(r, N_g, n).transpose(1, 0, 2).reshape(-1, n) for a in (q, v))
        np.testing.assert_allclose(q, direct(c), rtol=0, atol=1e-13 * np.abs(c).sum())
        np.testing.assert_allclose(v, direct(d), rtol=0, atol=1e-13 * np.abs(d).sum())

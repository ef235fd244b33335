"""Duffing x'' + 0.1x' + x + x^3 = 0.1 cos(wt), K = 7: the branch passes both folds, and the
located folds agree with an independent NumPy HBM solved by scipy fsolve on [eps; det J] = 0."""

import numpy as np
from scipy.optimize import fsolve

import hbmjax as hj
from hbmjax._locate import locate_folds

K, NT = 7, 64


def duffing_system():
    return hj.System(M=1.0, C=0.1, K=1.0, nonlinearity=lambda q, qd: q**3, excitation=hj.Excitation(T_p=(0.1,)), omega_ref=1.0)


def numpy_hbm():
    psi = 2 * np.pi * np.arange(NT) / NT
    H = np.ones((NT, 2 * K + 1))
    for k in range(1, K + 1):
        H[:, 2 * k - 1], H[:, 2 * k] = np.cos(k * psi), np.sin(k * psi)
    Hp = np.linalg.solve(H.T @ H, H.T)
    D = np.zeros((2 * K + 1, 2 * K + 1))
    for k in range(1, K + 1):
        D[2 * k - 1, 2 * k], D[2 * k, 2 * k - 1] = k, -k
    F = np.zeros(2 * K + 1)
    F[1] = 0.1

    def eps(c, w):
        x = H @ c
        return w**2 * D @ D @ c + 0.1 * w * D @ c + c + Hp @ x**3 - F

    def jac(c, w):
        x = H @ c
        return w**2 * D @ D + 0.1 * w * D + np.eye(2 * K + 1) + Hp @ (3 * x[:, None] ** 2 * H)

    return eps, jac


def test_continuation_passes_both_folds_and_folds_match_fsolve():
    s = duffing_system()
    br = hj.continuation(s, 0.5, 2.0, hb=hj.HarmonicBalance(harmonics=K, samples=NT))
    assert int(br.status) == 0
    b = br.trim()
    tw = np.asarray(b.tangent)[:, -1]
    assert np.sum(np.diff(np.sign(tw)) != 0) == 2  # forward, back, forward: two folds
    folds = locate_folds(s, br)
    assert len(folds) == 2 and all(f["converged"] for f in folds)
    eps, jac = numpy_hbm()
    for f in folds:
        c0, w0 = f["y"][:-1], f["y"][-1]

        def G(z):
            # det J with unit-norm columns: the same zero set, and O(1) in size
            J = jac(z[:-1], z[-1])
            return np.concatenate([eps(z[:-1], z[-1]), [np.linalg.det(J / np.linalg.norm(J, axis=0))]])

        # start fsolve visibly off the located point
        z = fsolve(G, np.concatenate([c0 * 1.02, [w0 + 0.01]]), xtol=1e-13)
        # fsolve's own flag can report "slow progress" at machine precision: check the equations
        assert np.max(np.abs(G(z)[:-1])) < 1e-10
        assert abs(G(z)[-1]) < 1e-10
        assert abs(z[-1] - w0) < 1e-6, (z[-1], w0)
        assert abs(f["tangent"][-1]) < 1e-6
    # the two folds bound the hysteresis range of the resonance
    lo, hi = sorted(f["lam"] for f in folds)
    assert 1.0 < lo < hi < 1.6


def test_user_nonlinearity_needs_no_derivatives_and_residual_holds():
    s = duffing_system()
    hb = hj.HarmonicBalance(harmonics=K, samples=NT)
    br = hj.continuation(s, 0.5, 2.0, hb=hb).trim()
    eps, _ = numpy_hbm()
    for y in np.asarray(br.y)[::5]:
        assert np.max(np.abs(eps(y[:-1], y[-1]))) < 1e-9

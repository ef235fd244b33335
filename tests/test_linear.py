"""Linear limits against the analytic frequency response X = F / (K − ω²M + iωC)."""

import numpy as np
import pytest

import hbmjax as hj

I_F, C_F = 0.138, 1.59


def linear_clutch_system(k=600.0, T_D=None, T_p=(251.5,), phi_p=(-1.93,)):
    cl = hj.Clutch(k_C=[k] * 4, H=[0.0] * 4, phi_p=(0.05, 0.16, 0.30, 0.39), phi_n=(0.04, 0.05, 0.09, 0.15))
    return hj.paper_system(clutch=cl, T_D=T_D, T_p=T_p, phi_p=phi_p), k


def analytic_rms(wbar, s, k, mean=0.0):
    w = wbar * float(s.omega_ref)
    tot = mean**2
    for i, (Tp, ph) in enumerate(zip(np.asarray(s.excitation.T_p), np.asarray(s.excitation.phi_p)), start=1):
        X = Tp * np.exp(1j * ph) / (k - I_F * (i * w) ** 2 + 1j * C_F * i * w)
        tot = tot + 0.5 * np.abs(X) ** 2
    return np.sqrt(tot)


@pytest.mark.parametrize("eta", [1, 2])
def test_linear_clutch_sweep_matches_analytic(eta):
    s, k = linear_clutch_system()
    hb = hj.HarmonicBalance(harmonics=4 * eta, samples=64, eta=eta)
    # tol bounds the residual, not the error: near resonance |J^-1| ~ 1/(2 zeta), so ask 1e-12
    br = hj.continuation(s, 0.2, 2.5, hb=hb, tol=1e-12).trim()
    assert int(br.status) == 0 and int(br.n_points) > 20
    rms = np.asarray(br.rms())[:, 0]
    np.testing.assert_allclose(rms, analytic_rms(np.asarray(br.wbar), s, k), rtol=1e-10)
    assert np.all(br.converged) and np.all(np.asarray(br.residual_norm) <= 1e-12)


def test_down_sweep_and_mean_torque_carried_by_clutch():
    s, k = linear_clutch_system(T_D=0.0)  # T_D = 0: the clutch carries T_m, mean = T_m / k
    hb = hj.HarmonicBalance(harmonics=3, samples=32)
    br = hj.continuation(s, 0.3, 2.0, hb=hb, direction="down", tol=1e-12).trim()
    assert int(br.status) == 0
    assert br.wbar[0] == pytest.approx(2.0) and br.wbar[-1] <= 0.3
    rms = np.asarray(br.rms())[:, 0]
    np.testing.assert_allclose(rms, analytic_rms(np.asarray(br.wbar), s, k, mean=168.9 / k), rtol=1e-10)
    np.testing.assert_allclose(np.asarray(br.theta_c)[:, 0], 168.9 / k, rtol=1e-10)


def test_multi_harmonic_excitation_superposes():
    s, k = linear_clutch_system(T_p=(251.5, 80.0, 30.0), phi_p=(-1.93, 0.4, 2.0))
    hb = hj.HarmonicBalance(harmonics=6, samples=64)
    br = hj.continuation(s, 0.2, 2.0, hb=hb, tol=1e-12).trim()
    rms = np.asarray(br.rms())[:, 0]
    np.testing.assert_allclose(rms, analytic_rms(np.asarray(br.wbar), s, k), rtol=1e-10)


def test_two_dof_linear_matches_analytic():
    M = np.diag([0.138, 0.5])
    Kmat = np.array([[600.0, -600.0], [-600.0, 600.0 + 2000.0]])
    C = np.array([[1.0, -1.0], [-1.0, 1.0 + 3.0]])
    ks = Kmat[0, 0]

    # the coupling spring written as a user nonlinearity (here linear), the rest as matrices
    def f(q, qd):
        return ks * np.array([1.0, -1.0]) * (q[0] - q[1])

    K_rest = Kmat.copy()
    K_rest[0, 0] -= ks
    K_rest[0, 1] += ks
    K_rest[1, 0] += ks
    K_rest[1, 1] -= ks
    s = hj.System(M=M, C=C, K=K_rest, nonlinearity=f, excitation=hj.Excitation(T_p=(50.0,), phi_p=(0.3,), load=(1.0, 0.0)), omega_ref=60.0)
    hb = hj.HarmonicBalance(harmonics=3, samples=16)
    br = hj.continuation(s, 0.2, 2.0, hb=hb, tol=1e-12).trim()
    assert int(br.status) == 0
    rms = np.asarray(br.rms())
    for j, wb in enumerate(np.asarray(br.wbar)):
        w = wb * 60.0
        X = np.linalg.solve(Kmat - w**2 * M + 1j * w * C, np.array([50.0 * np.exp(0.3j), 0.0]))
        np.testing.assert_allclose(rms[j], np.abs(X) / np.sqrt(2), rtol=1e-10)

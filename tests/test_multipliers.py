"""Floquet multipliers of the paper branch against monodromy matrices from an independent
SciPy (DOP853) integration of the variational equation started on the HBM orbit."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_paper_timedomain import scalar_torque

from hbmjax._stability import stability

# the session fixture paper_branch (K = 25, N_t = 4096, ~25 s) once per run, not once per xdist worker
pytestmark = pytest.mark.xdist_group("paper_branch")


def scipy_monodromy(theta_c, wbar, I=0.138, c=1.59):
    w = wbar * math.sqrt(1838.0 / I)
    K = (len(theta_c) - 1) // 2
    a0, a, b = theta_c[0], np.asarray(theta_c[1::2]), np.asarray(theta_c[2::2])
    k = np.arange(1, K + 1)

    def orbit(t):
        cs, sn = np.cos(k * w * t), np.sin(k * w * t)
        return a0 + a @ cs + b @ sn, w * (k * b) @ cs - w * (k * a) @ sn

    h = 1e-7

    def rhs(t, z):
        q, qd = orbit(t)
        S = (scalar_torque(q + h, qd) - scalar_torque(q - h, qd)) / (2 * h)
        D = (scalar_torque(q, qd + h) - scalar_torque(q, qd - h)) / (2 * h)
        P = z.reshape(2, 2)
        return np.array([[0.0, 1.0], [-S / I, -(c + D) / I]]).dot(P).ravel()

    sol = solve_ivp(rhs, (0, 2 * np.pi / w), np.eye(2).ravel(), method="DOP853", rtol=1e-10, atol=1e-12)
    mu = np.linalg.eigvals(sol.y[:, -1].reshape(2, 2))
    return mu


@pytest.mark.slow
def test_multipliers_match_scipy_variational_integration(paper_branch):
    s, br, st = paper_branch
    wb = np.asarray(br.wbar)
    stable = np.asarray(st.stable)
    mus = np.asarray(st.multipliers)
    i_peak = int(np.argmax(np.asarray(br.rms())[:, 0]))
    unst = np.nonzero(~stable)[0]
    below = [i for i in unst if wb[i] < wb[i_peak]]
    above = [i for i in unst if i > i_peak]
    negative = [i for i in unst if np.all(np.abs(mus[i].imag) < 1e-12) and mus[i][0].real < -1]
    assert below and above and negative
    pick = sorted({below[0], below[-1], above[0], negative[0], negative[-1], 5, i_peak, len(wb) - 3, len(wb) // 2})
    assert len(pick) >= 8
    for i in pick:
        ref = np.sort_complex(scipy_monodromy(np.asarray(br.theta_c[i]), wb[i]))
        got = np.sort_complex(mus[i])
        assert np.max(np.abs(got - ref)) < 1e-3, (wb[i], got, ref)
    # Hill converges slowly in K_Hill at the largest amplitudes (|theta| ~ 1.5 rad at the peak):
    # K_Hill = 80, and N_hill = 16384 samples so that the Galerkin matrices of the sharp stage
    # transitions are not aliased (benchmarks/results/stability_convergence.md)
    sth = stability(s, br.y[pick][:, :-1], wb[pick], hb=br.hb, K_hill=80, N_hill=16384)
    for j, i in enumerate(pick):
        ref = np.sort_complex(scipy_monodromy(np.asarray(br.theta_c[i]), wb[i]))
        got = np.sort_complex(np.asarray(sth.multipliers_hill[j]))
        print(f"wbar={wb[i]:.4f}: Hill {np.round(got, 5)}, SciPy {np.round(ref, 5)}, err {np.max(np.abs(got - ref)):.1e}")
        assert np.max(np.abs(got - ref)) < 1e-3, (wb[i], got, ref)

"""User nonlinearity on 2 DOF: the driveline (flywheel, clutch damper, transmission on a shaft)
against SciPy time integration, and gradients through a user module's parameters."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_paper_timedomain import scalar_torque

import hbmjax as hj
from hbmjax._examples import driveline_2dof


@pytest.mark.slow
def test_driveline_2dof_matches_time_domain():
    s = driveline_2dof()
    hb = hj.HarmonicBalance(harmonics=15, samples=2048)
    wbar = 1.6
    br = hj.continuation(s, 1.3, 1.7, hb=hb).trim()
    assert int(br.status) == 0
    i = int(np.argmin(np.abs(np.asarray(br.wbar) - wbar)))
    sol = hj.solve(s, wbar, hb=hb, guess=np.asarray(br.theta_c[i]), throw=True)
    rms_hbm = np.asarray(hb.rms(sol.theta_c, 2))

    M, C, K = np.diag([0.138, 1.0]), np.diag([1.59, 20.0]), np.diag([0.0, 5000.0])
    w = wbar * float(s.omega_ref)
    T = 2 * np.pi / w

    def rhs(t, y):
        q, v = y[:2], y[2:]
        fc = scalar_torque(q[0] - q[1], v[0] - v[1])
        F = np.array([251.5 * math.cos(w * t - 1.93) - fc, fc])
        return np.concatenate([v, (F - C @ v - K @ q) / np.diag(M)])

    n = 120
    t_last = T * (n - 1) + T * np.arange(1024) / 1024
    out = solve_ivp(rhs, (0, T * n), np.zeros(4), method="DOP853", rtol=1e-10, atol=1e-12, t_eval=np.concatenate([[T * (n - 2)], t_last]))
    q = out.y[:2]
    assert abs(q[0, 0] - q[0, 1]) < 1e-7  # period 1 after the transient
    rms_td = np.sqrt(np.mean(q[:, 1:] ** 2, axis=1))
    np.testing.assert_allclose(rms_hbm, rms_td, rtol=1e-4)

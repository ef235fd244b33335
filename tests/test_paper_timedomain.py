"""Paper system, eta = 1: HBM RMS against the steady state of SciPy time integration.

The frequencies are ones where integration from rest settles on a period-1 orbit (checked
below from the Poincaré samples, not assumed); there the HBM branch has one solution."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_clutch import numpy_torque

import hbmjax as hj

# the session fixture paper_branch (K = 25, N_t = 4096, ~25 s) once per run, not once per xdist worker
pytestmark = pytest.mark.xdist_group("paper_branch")

WBARS = np.array([0.45, 0.6, 0.75, 1.5, 2.0, 2.4])
I_F, C_F, TP, PHI = 0.138, 1.59, 251.5, -1.93


def integrate_steady_states(wbars, n_transient=150, n_samples=2048):
    """DOP853 from rest over n_transient forcing periods, one frequency at a time (a shared
    step size would follow the stiffest one), in the normalised time tau = omega t; returns
    the Poincaré samples of the last 10 periods and the RMS over the last period."""
    out = [_one(w, n_transient, n_samples) for w in wbars]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def scalar_torque(th, thd, k=(10.1, 61.8, 595.8, 1838.0), H=(0.98, 1.96, 19.6, 26.5), pp=(0.05, 0.16, 0.30), pn=(0.04, 0.05, 0.09)):
    """Eqs. (1)-(6) for one (theta, theta_dot) with Python floats (fast in a scalar ODE RHS);
    checked against `numpy_torque` below."""
    s = math.tanh(0.1 * thd)
    T = k[0] * th + H[3] / 2 * s
    for i in range(3):
        xp, xn = th - pp[i], th + pn[i]
        tp, tn = math.tanh(1e3 * xp), math.tanh(1e3 * xn)
        T += 0.5 * (k[i + 1] - k[i]) * (xp * (tp + 1) - xn * (tn - 1))
        T += (H[i + 1] - H[i]) / 4 * (tp * (1 + s) + tn * (1 - s))
    return T


def _one(wbar, n_transient, n_samples):
    w = wbar * np.sqrt(1838.0 / I_F)
    T = 2 * np.pi / w

    def rhs(t, y):
        th, thd = y
        return [thd, (TP * math.cos(w * t + PHI) - C_F * thd - scalar_torque(th, thd)) / I_F]

    t_pc = T * np.arange(n_transient - 10, n_transient + 1)
    t_last = T * (n_transient - 1) + T * np.arange(n_samples) / n_samples
    t_eval = np.unique(np.concatenate([t_pc, t_last]))
    sol = solve_ivp(rhs, (0, t_eval[-1]), [0.0, 0.0], method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
    assert sol.success
    th = sol.y[0]
    return th[np.isin(t_eval, t_pc)], np.sqrt(np.mean(th[np.isin(t_eval, t_last)] ** 2))


def test_scalar_torque_is_the_transcription():
    th = np.linspace(-0.6, 0.8, 57)
    for v in (-30.0, 0.5, 40.0):
        np.testing.assert_allclose([scalar_torque(a, v) for a in th], numpy_torque(th, v), rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_hbm_rms_matches_time_domain_at_period1_frequencies(paper_branch):
    poincare, rms_td = integrate_steady_states(WBARS)
    # period 1: successive Poincaré samples coincide
    assert np.all(np.max(np.abs(np.diff(poincare, axis=1)), axis=1) < 1e-7), poincare
    system, br, _ = paper_branch  # the defaults of `hbmjax sweep`
    assert int(br.status) == 0
    wb = np.asarray(br.wbar)
    for j, w in enumerate(WBARS):
        near = int(np.argmin(np.abs(wb - w)))
        sol = hj.solve(system, w, hb=br.hb, guess=np.asarray(br.theta_c[near]), throw=True)
        rms = float(br.hb.rms(sol.theta_c)[0])
        print(f"wbar={w}: HBM {rms:.8f}, time domain {rms_td[j]:.8f}, rel. diff {abs(rms - rms_td[j]) / rms_td[j]:.1e}")
        assert abs(rms - rms_td[j]) / rms_td[j] < 1e-4, (w, rms, rms_td[j])

"""Starting where a solution exists (`_start`): a branch's first point at the requested
discretisation wherever a coarse one starts, checked against time integration; a start that
still fails says where, at which discretisation and what was tried."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
import random_systems

import hbmjax as hj

COARSE = hj.HarmonicBalance(harmonics=10, samples=1024)

# The 2-DOF preloaded driveline of the robustness report: 3-stage clutch with a ±40 N m preload
# between DOF 1 and 2, a shaft from DOF 2 to ground, damping per DOF, forcing 80 and 25 N m,
# 60 N m mean torque through the clutch. From ω̄ 0.3 at K = 25, N_t = 4096 Newton from zero and
# the forcing-level continuation both fail; K = 10, N_t = 1024 starts.
SEED = """
schema = 1
[inertia]
I = [0.138, 0.1]
[[clutch]]
between = [1, 2]
stiffness = [10.1, 61.8, 595.8]
hysteresis = [0.98, 1.96, 19.6]
phi_p = [0.05, 0.16, 0.3]
phi_n = [0.04, 0.05, 0.09]
preload = { T_Pr1 = 40.0, T_Pr2 = -40.0, phi_pr = 0.0 }
[[shaft]]
between = [2, "ground"]
k = 1000.0
c = 1.0
[damping]
c = [1.59, 1.0]
[excitation]
T_m = 60.0
T_D = 60.0
T_p = [80.0, 25.0]
phi_p = [0.0, 0.0]
dof = 1
drag_dof = 2
"""


def _first(system, w, hb):
    return hj.continuation(system, w, w + 0.01, hb=hb, max_points=3, detect=False)


def _time_domain_rms(system, w, theta_c, hb):
    """RMS of each DOF over two forcing periods integrated (diffrax Dopri8, rtol 1e-10) from the
    HBM orbit's state at t = 0: an orbit that solves the equations of motion repeats itself."""
    _, q, qd, _ = hb.time_series(jnp.asarray(theta_c), w, system)
    y0 = jnp.concatenate([q[0], qd[0]])
    r = hj.simulate(system, w, y0, transient=0, keep=2, samples_per_period=2048)
    assert bool(r["ok"])
    return np.asarray(r["rms"])


def test_seed_2dof_starts_at_the_defaults_and_solves_the_equations_of_motion(tmp_path: Path):
    f = tmp_path / "seed.toml"
    f.write_text(SEED)
    system = hj.load_system(f)
    hb = hj.HarmonicBalance()  # the defaults, K = 25, N_t = 4096
    b = _first(system, 0.3, hb)
    assert int(b.status) != 4 and int(b.n_points) >= 2, b.message
    rms = np.asarray(b.rms())[0]
    td = _time_domain_rms(system, 0.3, np.asarray(b.theta_c)[0], hb)
    # K = 25 resolves this rough orbit (a 80 N m preload step, beyond the last stage) to ~1e-4:
    # K = 100, N_t = 16384 moves its RMS by 8e-5 and then agrees with the integration to 1e-5
    np.testing.assert_allclose(td, np.broadcast_to(rms, td.shape), rtol=1e-3)
    c = _first(system, 0.3, COARSE)
    assert int(c.n_points) >= 2
    # the same orbit as the coarse start: K = 10 leaves 0.5 % of this rough (preloaded, beyond
    # the last stage) response unresolved, so the RMS agree to that
    np.testing.assert_allclose(np.asarray(c.rms())[0], rms, rtol=1e-2)


FINE = hj.HarmonicBalance(harmonics=50, samples=8192)


def _confirmed(system, w, theta_c, hb):
    """The orbit solves the equations of motion: the RMS of two forcing periods integrated from its
    state equals its own to 1e-3 of its largest RMS (for a rough orbit resolved at `FINE`)."""
    td = _time_domain_rms(system, w, theta_c, hb)
    r = np.asarray(hb.rms(jnp.asarray(theta_c), system.n_dof))
    np.testing.assert_allclose(td, np.broadcast_to(r, td.shape), rtol=0, atol=1e-3 * float(r.max()))


def _refined(system, w, theta_c, hb_from, hb_to):
    """Newton at hb_to from an orbit at hb_from (new harmonics zero, short steps): θ_c or None."""
    from hbmjax._stability import embed

    g = np.asarray(embed(jnp.asarray(theta_c), hb_from.K, hb_to.K, system.n_dof))
    sol = hj.solve(system, w, hb=hb_to, guess=g, max_step=0.005, max_iter=1000)
    return np.asarray(sol.theta_c) if bool(sol.converged) else None


def _start_agrees(data, w):
    """Where the coarse discretisation starts, the defaults start too, on the same orbit: their
    RMS agree to 1e-3. Where they differ by more, K = 10 does not resolve a rough orbit (seed 20
    of the NumPy draws: 2.7e-3 on DOF 1, 1.5 % on DOF 2), or the two starts are different orbits.
    Then the default start's orbit, refined at K = 50, N_t = 8192, is confirmed by time
    integration (K = 25 itself leaves up to 2e-3 of some orbits unresolved, hypothesis found), and
    the coarse orbit refined at the defaults is that orbit (to 1e-8), or another orbit that time
    integration confirms (coexisting responses), or none (the coarse orbit is an artefact of K = 10:
    found by hypothesis, a stiffness ratio of 2 with a 500 N m/rad shaft)."""
    system = random_systems.build(data)
    c = _first(system, w, COARSE)
    if int(c.n_points) == 0:
        assert "tried:" in c.message
        return
    hb = hj.HarmonicBalance()
    b = _first(system, w, hb)
    assert int(b.n_points) >= 1, b.message
    rb, rc = np.asarray(b.rms())[0], np.asarray(c.rms())[0]
    if np.allclose(rb, rc, rtol=1e-3, atol=1e-6):
        return
    xb = np.asarray(b.theta_c)[0]
    xf = _refined(system, w, xb, hb, FINE)
    assert xf is not None
    _confirmed(system, w, xf, FINE)
    xc = _refined(system, w, np.asarray(c.theta_c)[0], COARSE, hb)
    if xc is None:
        return
    rcb = np.asarray(hb.rms(jnp.asarray(xc), system.n_dof))
    if not np.allclose(rcb, rb, rtol=1e-8):
        xcf = _refined(system, w, xc, hb, FINE)
        assert xcf is not None
        _confirmed(system, w, xcf, FINE)


@pytest.mark.parametrize("seed", [3, 11, 20])
def test_random_systems_start_where_the_coarse_discretisation_starts(seed):
    _start_agrees(*random_systems.draw(np.random.default_rng(seed)))


@pytest.mark.long
def test_random_systems_start_hypothesis():
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    @settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
    @given(st.data())
    def run(data):
        _start_agrees(*random_systems.draw(data))

    run()


def test_a_start_that_fails_everywhere_says_where_and_what_was_tried():
    # no periodic solution: the force is NaN wherever q < 10 rad
    system = hj.System(M=1.0, C=0.1, K=1.0, nonlinearity=lambda q, qd: jnp.sqrt(q - 10.0),
                       excitation=hj.Excitation(T_p=(0.1,)), omega_ref=1.0)
    hb = hj.HarmonicBalance(harmonics=12, samples=1100)
    b = hj.continuation(system, 0.5, 0.6, hb=hb, max_points=3, detect=False)
    assert int(b.status) == 4 and int(b.n_points) == 0
    msg = b.message
    for part in ("wbar = 0.5", "K = 12, N_t = 1100", "Newton from zero", "forcing level", "K = 10, N_t = 1024", "Try "):
        assert part in msg, (part, msg)


def test_batch_continuation_reaches_the_same_start(tmp_path: Path):
    f = tmp_path / "seed.toml"
    f.write_text(SEED)
    system = hj.load_system(f)
    hb = hj.HarmonicBalance()
    one = _first(system, 0.3, hb)
    batch = hj.batch_continuation(hj.stack_systems([system]), 0.3, 0.31, hb=hb, max_points=3, detect=False)
    assert int(batch.n_points[0]) >= 2
    np.testing.assert_allclose(np.asarray(batch.theta_c)[0, 0], np.asarray(one.theta_c)[0], rtol=0, atol=1e-9)

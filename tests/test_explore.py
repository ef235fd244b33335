"""explore: every periodic family, each checked against an independent computation.

- deflation on a polynomial system with known roots;
- the 1/3 subharmonic of a hardening Duffing oscillator under strong forcing, against a long SciPy
  integration started on the HBM orbit;
- the paper system above the primary resonance: every attractor a SciPy DOP853 multistart
  reaches lies on a reported stable family of the same period (RMS to 1e-4 relative, Poincaré
  points to 1e-4 rad); the period-3 isola closes on itself; multipliers of the families against
  a SciPy variational integration over p forcing periods.
"""

import math
import re

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_paper_timedomain import I_F, PHI, TP, scalar_torque

import hbmjax as hj
from hbmjax._explore import poincare_points, shifted, true_period

pytestmark = pytest.mark.xdist_group("explore")


def test_deflation_finds_every_root_once():
    # x^2 = 1 and y^3 - 4y = x: three real y for each x = ±1, six roots in all (numpy.roots below)
    import jax.numpy as jnp

    f = lambda u: jnp.stack([u[0] ** 2 - 1.0, u[1] ** 3 - 4.0 * u[1] - u[0]])
    exact = sorted((x, float(y.real)) for x in (1.0, -1.0) for y in np.roots([1.0, 0.0, -4.0, -x]))
    for guesses in (np.random.default_rng(0).uniform(-3, 3, (30, 2)), np.full((12, 2), 0.3)):  # also one guess repeated
        r = hj.find_roots(f, guesses)
        got = sorted(map(tuple, r), key=lambda t: (round(t[0], 6), t[1]))
        assert len(got) == 6  # every root, none twice
        np.testing.assert_allclose(got, exact, atol=1e-9)
    # known roots are deflated: only the others are returned
    r = hj.find_roots(f, np.random.default_rng(1).uniform(-3, 3, (30, 2)), known=[exact[0], exact[1]])
    assert len(r) == 4 and all(min(np.max(np.abs(np.asarray(e) - x)) for x in r) > 1e-3 for e in exact[:2])


def test_time_shift_is_a_solution_and_a_period_of_the_forcing_apart():
    # shifting a period-3 orbit by one forcing period three times gives it back
    c = np.random.default_rng(0).normal(size=2 * 9 + 1)
    c3 = shifted(shifted(shifted(c, 9, 1, 3), 9, 1, 3), 9, 1, 3)
    np.testing.assert_allclose(c3, c, atol=1e-13)


C_D, F_D, W_D = 0.1, 5.0, 4.0  # Duffing x'' + 0.1 x' + x + x^3 = 5 cos(4 t)


def duffing():
    return hj.System(M=1.0, C=C_D, K=1.0, nonlinearity=lambda q, qd: q**3, excitation=hj.Excitation(T_p=(F_D,)), omega_ref=1.0)


def test_duffing_one_third_subharmonic_found_and_equals_a_long_integration():
    # Nayfeh & Mook, Nonlinear Oscillations (1979), sec. 4.1.6: a hardening Duffing oscillator forced
    # near three times its natural frequency has a 1/3 subharmonic once the forcing exceeds a
    # damping-dependent threshold; at c = 0.1, F = 5 it exists at w = 4 (here from 14 of 32 starts of
    # a time integration).
    s = duffing()
    ex = hj.explore(s, (3.9, 4.1), max_period=3, hb=hj.HarmonicBalance(harmonics=9, samples=64), grid=0.1, starts=8, guesses=2,
                    lyapunov_periods=0)
    thirds = [f for f in ex.families if f.eta == 3]
    assert thirds, [(f.eta, f.kind) for f in ex.families]
    f = thirds[0]
    # the family's orbit at w = 4 (Newton from its crossing of w = 4): of period 3, and stable there
    xs = [x for x in f.solutions(s, W_D) if true_period(x, f.hb, 1) == 3]
    assert xs, (f.wbar.min(), f.wbar.max())
    x = xs[0]
    i = int(np.argmin(np.abs(f.wbar - W_D)))
    y0 = poincare_points(x, f.hb, s, W_D)[0]
    T = 2 * np.pi / W_D
    n_per = 3 * 20
    rhs = lambda t, y: [y[1], F_D * math.cos(W_D * t) - C_D * y[1] - y[0] - y[0] ** 3]
    t_eval = np.linspace(0, n_per * T, n_per * 64 + 1)
    r = solve_ivp(rhs, (0, t_eval[-1]), y0, method="DOP853", rtol=1e-12, atol=1e-12, t_eval=t_eval)
    assert r.success
    pc = r.y[:, ::64]  # every forcing period
    # of period 3, not 1: back after three periods, not after one
    assert np.max(np.abs(pc[:, 3:] - pc[:, :-3])) < 1e-6
    assert np.max(np.abs(pc[:, 1:] - pc[:, :-1])) > 0.1
    rms_td = np.sqrt(np.mean(r.y[0, -3 * 64 - 1: -1] ** 2))
    assert abs(float(f.hb.rms(x)[0]) - rms_td) < 1e-6 * rms_td
    assert bool(f.stable[i])  # the integration stayed on it for 60 periods


WBARS = (1.2, 1.35, 1.4)  # where the attractors have periods 1, 2 or 3 (the period-6 families lie in 1.237-1.318, 1.519-1.536)
HB = hj.HarmonicBalance(harmonics=15, samples=1024)  # period p: 15 p harmonics, 1024 p samples


@pytest.fixture(scope="module")
def explored():
    # the range holds the whole period-3 isola (1.13..1.55 at the defaults); periods up to 3 (see WBARS)
    return hj.explore(hj.paper_system(), (1.1, 1.6), hb=HB, grid=0.1, starts=16, guesses=4, lyapunov_periods=0, max_period=3)


def _scipy_attractor(wbar, y0, transient=120, keep=12, S=256):
    w = wbar * math.sqrt(1838.0 / I_F)
    T = 2 * np.pi / w

    def rhs(t, y):
        return [y[1], (TP * math.cos(w * t + PHI) - 1.59 * y[1] - scalar_torque(y[0], y[1])) / I_F]

    a = solve_ivp(rhs, (0, transient * T), y0, method="DOP853", rtol=1e-10, atol=1e-12)
    t_eval = transient * T + T * np.arange(keep * S + 1) / S
    b = solve_ivp(rhs, (t_eval[0], t_eval[-1]), a.y[:, -1], method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
    assert a.success and b.success
    pc = b.y[:, ::S]
    for p in range(1, 7):  # up to 6: an attractor of period 4-6 would fail the test (the fixture searches up to 3)
        if np.max(np.abs(pc[0, p:] - pc[0, :-p])) < 1e-5:
            return p, pc[:, :p].T, float(np.sqrt(np.mean(b.y[0, : p * S] ** 2)))
    return 0, None, None


@pytest.mark.slow
def test_every_scipy_attractor_lies_on_a_reported_stable_family(explored):
    s = hj.paper_system()
    rng = np.random.default_rng(7)
    starts = [np.zeros(2)] + [np.array([rng.uniform(-0.3, 0.4), rng.uniform(-25, 25)]) for _ in range(4)]
    seen = set()
    for w in WBARS:
        for y0 in starts:
            p, pts, rms = _scipy_attractor(w, y0)
            assert p > 0, (w, y0)  # settled (else this check says nothing)
            seen.add((w, p))
            ok = False
            for f in explored.families:
                if f.eta != p:
                    continue
                for i in range(len(f.wbar) - 1):
                    a, b = f.wbar[i], f.wbar[i + 1]
                    if not (min(a, b) <= w <= max(a, b)) or a == b:
                        continue
                    g = f.theta_c[i] + (w - a) / (b - a) * (f.theta_c[i + 1] - f.theta_c[i])
                    sol = hj.solve(s, w, hb=f.hb, guess=g)
                    if not bool(sol.converged):
                        continue
                    hpts = poincare_points(np.asarray(sol.theta_c), f.hb, s, w)[:, 0]
                    same_pts = all(np.min(np.abs(hpts - q)) < 1e-4 for q in pts[:, 0])
                    if same_pts and abs(float(f.hb.rms(sol.theta_c)[0]) - rms) < 1e-4 * rms:
                        assert bool(f.stable[i]) and bool(f.stable[i + 1]), (w, p, f.family_id)
                        ok = True
            assert ok, f"SciPy reaches a period-{p} orbit (RMS {rms:.6f}) at wbar {w} that no reported stable family holds"
    assert {p for _, p in seen} >= {1, 3}  # above resonance: subharmonics, not only period 1


def _scipy_multipliers(c, wbar, K, eta):
    """Multipliers of the ηT map along the HBM orbit c by SciPy DOP853 on the variational equation."""
    w = wbar * math.sqrt(1838.0 / I_F)
    wb = w / eta
    k = np.arange(1, K + 1)
    a0, a, b = c[0], c[1::2], c[2::2]
    h = 1e-7

    def rhs(t, z):
        cs, sn = np.cos(k * wb * t), np.sin(k * wb * t)
        q, qd = a0 + a @ cs + b @ sn, wb * (k * b) @ cs - wb * (k * a) @ sn
        S = (scalar_torque(q + h, qd) - scalar_torque(q - h, qd)) / (2 * h)
        D = (scalar_torque(q, qd + h) - scalar_torque(q, qd - h)) / (2 * h)
        return (np.array([[0.0, 1.0], [-S / I_F, -(1.59 + D) / I_F]]) @ z.reshape(2, 2)).ravel()

    r = solve_ivp(rhs, (0, 2 * np.pi / wb), np.eye(2).ravel(), method="DOP853", rtol=1e-11, atol=1e-13)
    return np.sort_complex(np.linalg.eigvals(r.y[:, -1].reshape(2, 2)))


@pytest.mark.slow
def test_period3_isola_closes_and_every_familys_multipliers_match_scipy(explored):
    s = hj.paper_system()
    iso = [f for f in explored.families if f.eta == 3 and f.closed]
    assert iso, [(f.eta, f.kind, f.ends) for f in explored.families]
    f = iso[0]
    assert f.kind == "isola"
    # the last continued point is its first point (up to a time shift by whole forcing periods)
    first, last = f.theta_c[0], f.theta_c[-1]
    assert f.wbar[-1] == f.wbar[0]
    assert min(np.max(np.abs(last - shifted(first, f.hb.K, 1, 3, k))) for k in range(3)) < 1e-8
    # every family's multipliers (of its ηT map) at three points against SciPy's variational equation along the orbit
    assert {g.eta for g in explored.families} >= {1, 2, 3}
    for g in explored.families:
        for i in (0, len(g.wbar) // 3, (2 * len(g.wbar)) // 3):
            c, wbar = g.theta_c[i], g.wbar[i]
            ref = _scipy_multipliers(c, wbar, g.hb.K, g.eta)
            got = np.sort_complex(np.linalg.eigvals(np.asarray(hj.stability(s, c[None], np.array([wbar]), hb=g.hb).monodromy[0])))
            scale = max(1.0, np.max(np.abs(ref)))
            assert np.max(np.abs(got - ref)) < 1e-6 * scale, (g.family_id, wbar, got, ref)
            assert abs(g.mu_max_abs[i] - np.max(np.abs(ref))) < 1e-6 * scale, (g.family_id, wbar)


def test_explore_writes_every_table(explored, tmp_path):
    explored.write(tmp_path)
    for name, cols in (("families", "family_id,eta,kind,wbar,rms,max_abs,stable,mu_max_abs"),
                       ("attractors", "wbar,start_id,period,rms,lyapunov,family_id"), ("basins", "wbar,family_id,share")):
        assert (tmp_path / f"{name}.csv").read_text().splitlines()[0] == cols
    b = hj.read_csv(tmp_path / "basins.csv")
    for w in np.unique(b["wbar"]):
        assert abs(np.sum(b["share"][b["wbar"] == w]) - 1.0) < 1e-12
    assert (tmp_path / "all.png").stat().st_size > 10_000


def test_explore_command_line_files_and_bad_input(tmp_path, capsys):
    from hbmjax._cli import main

    # 3 frequencies x 16 starts (padded to 64 lanes): the fixture's compiled integration of 64 lanes serves it
    small = ["--harmonics", "15", "--samples", "1024", "--starts", "16", "--grid", "0.02", "--max-period", "3"]  # the fixture's programs
    assert main(["explore", "--wmin", "1.16", "--wmax", "1.2", *small, "--guesses", "2", "--out", str(tmp_path / "e")]) == 0
    for f in ("families.csv", "attractors.csv", "basins.csv", "bifurcations.csv", "all.png", "effort.json", "params.json"):
        assert (tmp_path / "e" / f).exists(), f
    fam = hj.read_csv(tmp_path / "e" / "families.csv")
    assert {1, 3} <= set(int(v) for v in fam["eta"])  # the period-3 orbit above resonance is reported
    for bad, word in ((["--max-period", "0"], "--max-period"), (["--grid", "0.5"], "--grid"), (["--starts", "0"], "--starts")):
        capsys.readouterr()
        assert main(["explore", "--wmin", "1.15", "--wmax", "1.25", *bad, "--out", str(tmp_path / "bad")]) == 2
        err = capsys.readouterr().err
        assert word in err and not re.search(r"Traceback|\b[A-Z][A-Za-z]*(Error|Exception)\b", err), err
        assert not (tmp_path / "bad" / "families.csv").exists()
    # sweep --explore: the column coexisting, with the period-3 response where it coexists with period 1
    assert main(["sweep", "--wmin", "1.16", "--wmax", "1.2", "--explore", *small, "--guesses", "0", "--out", str(tmp_path / "s")]) == 0
    b = hj.read_csv(tmp_path / "s" / "branch.csv")
    co = [[int(float(p)) for p in str(c).split(";") if p not in ("", "nan")] for c in b["coexisting"]]  # "3" reads back as 3.0
    assert all(3 in c for c in co) and not any(1 in c for c in co), co  # period 3 coexists over 1.16-1.2; the branch is not listed
    assert (tmp_path / "s" / "explore" / "families.csv").exists()


@pytest.mark.parametrize("width", [0.1, 0.01, 0.001])
def test_explore_command_line_from_inside_an_instability_window_at_any_width(tmp_path, capsys, width):
    from hbmjax._cli import main

    # 0.30 lies inside the period-1 branch's period-doubling window (0.27-0.34); no --grid: half the range where it is
    # narrower than the default 0.05. The fixture's discretisation and starts: its compiled programs serve these runs
    small = ["--harmonics", "15", "--samples", "1024", "--starts", "16", "--max-period", "3", "--guesses", "2"]
    out = tmp_path / "e"
    assert main(["explore", "--wmin", "0.3", "--wmax", f"{0.3 + width:.6g}", *small, "--out", str(out)]) == 0
    text = capsys.readouterr()
    assert not re.search(r"Traceback|\b[A-Z][A-Za-z]*(Error|Exception)\b", text.out + text.err), text
    assert {"families.csv", "attractors.csv", "basins.csv", "bifurcations.csv", "all.png", "params.json"} <= {p.name for p in out.iterdir()}
    fam = hj.read_csv(out / "families.csv")
    assert 1 in set(int(v) for v in fam["eta"])


@pytest.mark.slow
def test_map_follows_the_period3_isola_period_doubling_window_to_where_the_time_domain_says_it_closes(explored):
    s = hj.paper_system()
    iso = [f for f in explored.families if f.eta == 3 and f.closed][0]
    rm = hj.regime_map(s, "zeta", (float(s.zeta), 0.056), family=iso, wbar_range=(1.2, 1.35), threads=1)
    assert rm.eta == 3 and rm.branch is None
    closes = [c for c in rm.codim2() if "closes" in c["type"]]
    assert closes, rm.codim2()
    z_star = max(c["p"] for c in closes)
    pd = [cv for cv in rm.curves if cv.kind == "period-doubling"][0]
    # just below the closing damping the window is open: the curve's two ω̄ there bracket a period-6 response
    zb = z_star - 0.0015
    ws = [w for w, p in zip(pd.wbar, pd.p) if abs(p - zb) < 2e-4]
    w_mid = 0.5 * (min(ws) + max(ws))
    # start on the period-3 isola's upper sheet there (its orbit at the nominal damping) and integrate long
    upper = max(iso.solutions(s, w_mid), key=lambda c: float(iso.hb.rms(c)[0]))
    start = poincare_points(upper, iso.hb, s, w_mid)[0]
    for z, expect in ((zb, 6), (z_star + 0.0015, 3)):
        r = hj.simulate(s.with_zeta(z), w_mid, start, transient=400, keep=14)
        P = np.asarray(r["poincare"])[:, 0]
        per = next((p for p in range(1, 13) if np.max(np.abs(P[p:] - P[:-p])) < 1e-6), 0)
        assert per == expect, (z, w_mid, per, P)


@pytest.mark.slow
def test_a_study_over_zeta_follows_the_period3_isola_and_its_orbits_solve_the_equations_of_motion(explored, tmp_path):
    s = hj.paper_system()
    iso = [f for f in explored.families if f.eta == 3 and f.closed][0]
    zs = (0.052, 0.07)
    ds = hj.batch_study(s, zs, tmp_path / "b", start=1.1, stop=1.6, family=iso, progress=False)
    sm = hj.study_summary(ds)
    assert (tmp_path / "b" / "batch.nc").exists() and hj.load_dataset(tmp_path / "b" / "batch.nc")["n_points"].values.tolist() == sm["n_points"]
    widths = []
    w_ref = math.sqrt(1838.0 / I_F)
    for j, z in enumerate(zs):
        n = sm["n_points"][j]
        assert n > 10 and sm["status"][j] == 0 and sm["closed"][j]  # still an isola at these damping ratios
        widths.append(sm["wbar_max"][j] - sm["wbar_min"][j])
        # a stable point of the member's family: a period-3 orbit of the equation of motion at damping z (SciPy)
        st = ds["stable"].values[j, :n]
        i = int(np.nonzero(st)[0][len(np.nonzero(st)[0]) // 2])
        w, x = float(ds["wbar"].values[j, i]), ds["theta_c"].values[j, i]
        sz = s.with_zeta(z)
        y0 = poincare_points(x, iso.hb, sz, w)[0]
        om = w * w_ref
        T = 2 * np.pi / om
        rhs = lambda t, y: [y[1], (TP * math.cos(om * t + PHI) - 2 * z * w_ref * I_F * y[1] - scalar_torque(y[0], y[1])) / I_F]
        t_eval = np.linspace(0, 9 * T, 9 * 256 + 1)
        r = solve_ivp(rhs, (0, t_eval[-1]), y0, method="DOP853", rtol=1e-11, atol=1e-12, t_eval=t_eval)
        pc = r.y[:, ::256]
        # back after three forcing periods, not after one (to 1e-4 rad, as the attractors above: the truncation of
        # 15 harmonics per forcing period)
        assert np.max(np.abs(pc[0, 3:] - pc[0, :-3])) < 1e-4 and np.max(np.abs(pc[1, 3:] - pc[1, :-3])) < 1e-4 * om
        assert np.max(np.abs(pc[0, 1:] - pc[0, :-1])) > 1e-2
        rms_td = np.sqrt(np.mean(r.y[0, : 3 * 256] ** 2))
        assert abs(float(ds["rms"].values[j, i, 0]) - rms_td) < 1e-4 * rms_td
    assert widths[1] < widths[0] < iso.wbar.max() - iso.wbar.min()  # the isola shrinks as the damping grows

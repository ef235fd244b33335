"""Two-parameter bifurcation curves (issue 16): the Duffing cusp against the analytic
single-harmonic cusp, fold points against the analytic fold condition and a finite-difference
null vector, the paper's period-doubling curve in (wbar, zeta) against independent single-zeta
branches, the monodromy and a SciPy variational integration, and the zeta where its window closes
against the time domain."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import hbmjax as hj
from hbmjax._cli import main
from hbmjax._curves import FOLD, PD, follow, resolve_at
from hbmjax._stability import monodromy
from hbmjax._timedomain import simulate_one

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("curves")]  # one worker: the PD curve fixture is computed once

K_D, C_D, K3 = 1.0, 0.1, 1.0


def _duffing(F):
    return hj.System(M=1.0, C=C_D, K=K_D, nonlinearity=lambda q, qd: K3 * q**3, excitation=hj.Excitation(T_p=(F,)), omega_ref=1.0)


def _set_F(s, v):
    return eqx.tree_at(lambda s: s.excitation.T_p, s, jnp.atleast_1d(v))


def test_duffing_cusp_matches_the_analytic_single_harmonic_cusp():
    """K = 1 is the single-term harmonic balance, whose amplitude equation
    H(A, w, F) = A[(k - w^2) + 3/4 k3 A]^2 + c^2 w^2 A - F^2 = 0 (A = a^2) has folds where
    dH/dA = 0 and its cusp where also d2H/dA2 = 0: w_c = (sqrt(3) c + sqrt(3 c^2 + 4 k))/2,
    A_c = 2 c w_c / (sqrt(3) g), F_c^2 = A_c (g A_c / 2)^2 + c^2 w_c^2 A_c with g = 3/4 k3."""
    hb = hj.HarmonicBalance(harmonics=1, samples=16)
    s = _duffing(0.5)
    b = hj.continuation(s, 0.5, 3.0, hb=hb).trim()
    folds = hj.locate_folds(s, b)
    assert len(folds) == 2
    start = dict(y=folds[0]["y"], type_floquet=FOLD, p=0.5)
    cv = follow(s, start, _set_F, (0.01, 1.0), hb=hb, wbar_range=(0.3, 4.0), direction=-1, parameter_name="F")
    assert [c["type"] for c in cv.codim2] == ["cusp"]
    g = 0.75 * K3
    w_c = (np.sqrt(3) * C_D + np.sqrt(3 * C_D**2 + 4 * K_D)) / 2
    A_c = 2 * C_D * w_c / (np.sqrt(3) * g)
    F_c = np.sqrt(A_c * (g * A_c / 2) ** 2 + C_D**2 * w_c**2 * A_c)
    assert abs(cv.codim2[0]["p"] - F_c) < 1e-8 and abs(cv.codim2[0]["wbar"] - w_c) < 1e-6
    # both folds of the resonance lie on the one curve through the cusp (jump-up and jump-down)
    assert cv.end == "left the range" and cv.p.max() >= 1.0 - 1e-9
    ends = [w for w in np.asarray(cv.wbar)[np.isclose(cv.p, 0.5, atol=0.02)]]
    assert min(abs(e - folds[0]["lam"]) for e in ends) < 0.05 and min(abs(e - folds[1]["lam"]) for e in ends) < 0.05
    # every stored point satisfies the analytic fold condition dH/dA = 0, and the HBM Jacobian
    # from central finite differences of the residual (no autodiff) is singular there
    res = eqx.filter_jit(hb.residual)  # one program, not one per primitive
    for i in range(0, len(cv.p), 7):
        x, w, F = cv.theta_c[i], cv.wbar[i], cv.p[i]
        A = x[1] ** 2 + x[2] ** 2
        d = K_D - w**2
        assert abs((d + g * A) ** 2 + 2 * g * A * (d + g * A) + C_D**2 * w**2) < 1e-8
        si = _duffing(F)
        h = 1e-6
        Jfd = np.stack([(np.asarray(res(jnp.asarray(x + h * e), jnp.asarray(w), si)) - np.asarray(res(jnp.asarray(x - h * e), jnp.asarray(w), si))) / (2 * h)
                        for e in np.eye(3)], axis=1)
        sv = np.linalg.svd(Jfd, compute_uv=False)
        assert sv[-1] < 1e-6 * sv[0], (F, sv)


def test_a_seed_branch_finds_a_fold_curve_born_inside_the_range():
    """Below the cusp (F = 0.01) the Duffing resonance has no fold, so a map from there finds no
    curve; a seed branch at F = 0.5 gives both folds, and the curve through them passes the cusp
    at the analytic single-harmonic F_c (see the test above); the second fold lies on that curve
    and is not followed again."""
    hb = hj.HarmonicBalance(harmonics=1, samples=16)
    s = _duffing(0.01)
    kw = dict(hb=hb, wbar_range=(0.3, 4.0), threads=1)
    assert len(hj.regime_map(s, _set_F, (0.01, 1.0), **kw).curves) == 0
    with pytest.raises(ValueError, match="seeds"):
        hj.regime_map(s, _set_F, (0.01, 1.0), seeds=(1.5,), **kw)
    m = hj.regime_map(s, _set_F, (0.01, 1.0), seeds=(0.5,), **kw)
    assert len(m.curves) == 2 and all(cv.kind == FOLD for cv in m.curves)  # the first fold up, and down through the cusp
    cusps = [c for c in m.codim2() if c["type"] == "cusp"]
    g = 0.75 * K3
    w_c = (np.sqrt(3) * C_D + np.sqrt(3 * C_D**2 + 4 * K_D)) / 2
    A_c = 2 * C_D * w_c / (np.sqrt(3) * g)
    F_c = np.sqrt(A_c * (g * A_c / 2) ** 2 + C_D**2 * w_c**2 * A_c)
    assert len(cusps) == 1 and abs(cusps[0]["p"] - F_c) < 1e-8 and abs(cusps[0]["wbar"] - w_c) < 1e-6
    assert all(cv.end == "left the range" for cv in m.curves)


HB = hj.HarmonicBalance(harmonics=10, samples=512)
Z0 = 0.05


@pytest.fixture(scope="module")
def pd_curve():
    s = hj.paper_system(zeta=Z0)
    b = hj.continuation(s, 0.95, 1.1, hb=HB).trim()
    pds = [p for p in hj.bifurcation_points(s, b) if p["type_floquet"] == PD]
    assert len(pds) == 2
    cv = follow(hj.paper_system(), dict(pds[0], p=Z0), "zeta", (Z0, 0.1), hb=HB, wbar_range=(0.9, 1.2), direction=1)
    return cv, pds


def test_pd_curve_is_a_period_doubling_at_every_point(pd_curve):
    """The multiplier -1 at every stored point (the Magnus monodromy), and at two points against
    an independent SciPy integration of the variational equation along the orbit."""
    from test_multipliers import scipy_monodromy

    cv, pds = pd_curve
    assert cv.kind == PD and cv.end == "returned to the start value" and len(cv.p) > 20
    mono = eqx.filter_jit(lambda x, w, s: monodromy(x, w, s, HB)[0])  # one program, not one per primitive
    for i in range(len(cv.p)):
        Phi = mono(jnp.asarray(cv.theta_c[i]), jnp.asarray(cv.wbar[i]), hj.paper_system(zeta=cv.p[i]))
        mu = np.linalg.eigvals(np.asarray(Phi))
        assert np.min(np.abs(mu + 1)) < 1e-6, (cv.p[i], mu)
    for i in (len(cv.p) // 4, (3 * len(cv.p)) // 4):
        mu = scipy_monodromy(cv.theta_c[i], cv.wbar[i], c=2 * cv.p[i] * 0.138 * np.sqrt(1838.0 / 0.138))
        assert np.min(np.abs(mu + 1)) < 1e-3, (cv.p[i], mu)
    # it closes: the other period doubling of the starting branch is the curve's other end
    assert abs(resolve_at(hj.paper_system(), cv, Z0, "zeta", hb=HB)[-1]["wbar"] - pds[1]["wbar"]) < 1e-6


def test_came_back_tells_a_retrace_from_a_turn(pd_curve):
    """`_curves._came_back`, which decides whether a period-doubling curve that turned sharply
    in p came back along itself: after the window's closing turn, a point of the other leg (the
    other period doubling of each zeta, 1e-2 or more away in wbar) re-solved from the first leg
    is not itself (False); on a copy of the first leg appended reversed (a retrace by
    construction), the same point is found again (True)."""
    from hbmjax._continuation import check_step_control
    from hbmjax._curves import DS0, SEGMENT, _came_back, _Curve, parameter_setter
    from hbmjax._stability import default_intervals

    cv, _ = pd_curve
    span = 0.1 - Z0
    Y = np.concatenate([cv.theta_c, cv.wbar[:, None], ((cv.p - Z0) / span)[:, None]], axis=1)
    s = hj.paper_system()
    prob = _Curve(hb=HB, kind=PD, setter=parameter_setter("zeta", s)[0], n_intervals=default_intervals(HB))
    data0 = (s, jnp.zeros(1), jnp.zeros(1), jnp.asarray(Z0), jnp.asarray(span))
    mps, _, mit = check_step_control(DS0, 1e-7, 0.02, 1e-10, 0.5, SEGMENT, None, 12, 1e-3)
    i = max(cv.codim2, key=lambda c: c["p"])["index"]
    j = i + 1 + int(np.argmax(np.abs(cv.wbar[i + 1:] - cv.wbar[i]) > 0.01))  # on the other leg
    assert abs(cv.wbar[j] - cv.wbar[i]) > 0.01 and abs(cv.p[j] - cv.p[i]) > 1e-4
    assert not _came_back(prob, s, data0, Y, cv.tangent, i, j, 1e-10, mit, mps)
    Yr = np.concatenate([Y[: i + 1], Y[i - 1:: -1]])  # the first leg, then back along it
    Tr = np.concatenate([cv.tangent[: i + 1], -cv.tangent[i - 1:: -1]])
    jr = i + 1 + (i - 1) // 2
    assert _came_back(prob, s, data0, Yr, Tr, i, jr, 1e-10, mit, mps)


def test_single_zeta_branches_lie_on_the_curve(pd_curve):
    """At 8 damping ratios, the period doublings located on independent single-zeta branches
    (continuation + bifurcation_points) lie on the curve re-solved at that zeta: |dwbar| <= 1e-5."""
    cv, _ = pd_curve
    zc = min(c["p"] for c in cv.codim2)  # below every turning point: two period doublings at each zeta
    for z in np.linspace(Z0 + 0.002, zc - 0.002, 8):
        s = hj.paper_system(zeta=z)
        b = hj.continuation(s, 0.96, 1.06, hb=HB, ds_max=0.004, detect=False).trim()  # steps below the window's width
        got = sorted(p["wbar"] for p in hj.bifurcation_points(s, b, hj.stability(s, b, K_hill=HB.K)) if p["type_floquet"] == PD)
        on = sorted(r["wbar"] for r in resolve_at(hj.paper_system(), cv, z, "zeta", hb=HB) if r["converged"])
        assert len(got) == len(on) == 2, (z, got, on)
        assert np.max(np.abs(np.subtract(got, on))) <= 1e-5, (z, got, on)


def test_fold_curve_passes_a_stall_and_single_zeta_folds_lie_on_it(primary_fold):
    """The primary resonance's jump-down fold (wbar ~ 0.907 at zeta = 0.05, K = 10) followed up
    to zeta = 0.1. Near zeta = 0.0763 the extended system is nearly singular: the steps used to
    shrink there until the curve turned back onto itself and returned to its start, reporting a
    cusp where none is; the folds of independent single-zeta branches (continuation +
    locate_folds) go on past it. Now the curve steps over the stall (`_curves._retrace`), and at 8
    damping ratios every point on it is a fold of the independent branch to 1e-5 in wbar."""
    start = primary_fold
    assert abs(start["wbar"] - 0.907) < 0.005
    cv = follow(hj.paper_system(), dict(start, p=Z0), "zeta", (Z0, 0.1), hb=HB, wbar_range=(0.8, 1.1), direction=1)
    assert cv.end == "left the range" and cv.p.max() >= 0.1 - 1e-9
    assert cv.sampled == len(cv.p)  # all of it by arclength: the step over the stall, not the sampling, got it there
    assert all(abs(c["p"] - 0.0763) > 1e-3 for c in cv.codim2), cv.codim2
    for z in np.linspace(Z0 + 0.002, 0.1 - 0.002, 8):
        _folds_lie_on(cv, z, HB, 1.0)


def _folds_lie_on(cv, z, hb, w_hi):
    """The folds of an independent branch at zeta = z (continuation over 0.85..w_hi +
    locate_folds); asserts that the curve re-solved at z is one of them to 1e-5 in wbar."""
    si = hj.paper_system(zeta=z)
    bi = hj.continuation(si, 0.85, w_hi, hb=hb, detect=False).trim()
    got = np.asarray([p["lam"] for p in hj.locate_folds(si, bi)])
    on = [r["wbar"] for r in resolve_at(hj.paper_system(), cv, z, "zeta", hb=hb) if r["converged"]]
    assert on, z
    assert max(np.min(np.abs(got - w)) for w in on) <= 1e-5, (z, got, on)
    return got


@pytest.fixture(scope="module")
def primary_fold():
    """The primary resonance's jump-down fold (the lowest fold of 0.85-1.0) at zeta = 0.05, K = 10."""
    s = hj.paper_system(zeta=Z0)
    b = hj.continuation(s, 0.85, 1.0, hb=HB).trim()
    return min((p for p in hj.bifurcation_points(s, b) if p["type_floquet"] == FOLD), key=lambda p: p["wbar"])


def test_sampling_beyond_a_stop_finds_the_folds_of_independent_branches(primary_fold):
    """Where a curve's arclength part stops (a singular point or a stall), `follow` goes on by
    sampling p (`_curves._sample_on`): at each next zeta the fold nearest the extrapolated wbar
    on a short branch over wbar +- 0.003. Started from the end of a deliberately short arclength
    part of the primary fold (K = 10, zeta 0.05 -> 0.052), the samples reach zeta = 0.1 one every
    1/40 of the range, and at three of them a full independent branch (continuation over
    0.85-1.0 + locate_folds) has a fold at the sampled wbar to 1e-8."""
    from hbmjax._curves import SAMPLE_DL, _Curve, _sample_on, parameter_setter
    from hbmjax._stability import default_intervals

    s, start, span = hj.paper_system(zeta=Z0), primary_fold, 0.1 - Z0
    cv = follow(hj.paper_system(), dict(start, p=Z0), "zeta", (Z0, 0.1), hb=HB, wbar_range=(0.8, 1.1), max_points=6, sample=False)
    assert cv.sampled == len(cv.p) and not cv.stopped and cv.end == "max points"
    prob = _Curve(hb=HB, kind=FOLD, setter=parameter_setter("zeta", s)[0], n_intervals=default_intervals(HB))
    data0 = (hj.paper_system(), jnp.zeros(1), jnp.zeros(1), jnp.asarray(Z0), jnp.asarray(span))
    Y = np.concatenate([cv.theta_c, cv.wbar[:, None], ((cv.p - Z0) / span)[:, None]], axis=1)[:6]  # stop it at zeta ~ 0.052
    assert np.all(cv.tangent[:6, -1] > 0) and 0.051 < cv.p[5] < 0.055
    Ys, Ts, end = _sample_on(prob, hj.paper_system(), data0, Y, cv.tangent[:6], (0.8, 1.1), returns=False)
    assert end == "left the range" and abs(Ys[-1, -1] - 1.0) < 1e-12
    assert np.allclose(np.diff(Ys[:-1, -1]), SAMPLE_DL) and np.all(Ts[:, -1] > 0)
    for k in (0, len(Ys) // 2, len(Ys) - 1):
        z = Z0 + Ys[k, -1] * span
        si = hj.paper_system(zeta=z)
        bi = hj.continuation(si, 0.85, 1.0, hb=HB, detect=False).trim()
        got = np.asarray([p["lam"] for p in hj.locate_folds(si, bi)])
        assert np.min(np.abs(got - Ys[k, -2])) < 1e-8, (z, got, Ys[k, -2])


def test_window_closes_at_the_located_zeta_time_domain(pd_curve):
    """The critical zeta (a turning point of the PD curve, located to 1e-6 by regula falsi on
    the tangent): a branch just below it still has the window, just above it has none; diffrax
    from the perturbed HBM orbit settles on period 2 just below and on period 1 just above."""
    cv, _ = pd_curve
    assert {c["type"] for c in cv.codim2} <= {"period-doubling window closes", "period-doubling window opens"}
    for c in cv.codim2:  # "closes" at a maximum of the curve in zeta, "opens" at a minimum
        near = cv.p[max(c["index"] - 2, 0): c["index"] + 4]
        assert (np.all(near <= c["p"] + 1e-12) if c["type"].endswith("closes") else np.all(near >= c["p"] - 1e-12)), c
    c2 = max(cv.codim2, key=lambda c: c["p"])  # where the last of the window closes (at K = 10 the right
    zc, wc = c2["p"], c2["wbar"]               # leg also has a small S: two more turning points near 0.069)
    assert c2["type"] == "period-doubling window closes"
    assert c2["converged"] and 0.06 < zc < 0.1
    for z, expect in ((zc - 0.002, 2), (zc + 0.002, 1)):
        s = hj.paper_system(zeta=z)
        b = hj.continuation(s, 0.95, 1.1, hb=HB).trim()
        n_pd = sum(p["type_floquet"] == PD for p in hj.bifurcation_points(s, b))
        assert n_pd == (2 if expect == 2 else 0), (z, n_pd)
        sol = hj.solve(s, wc, hb=HB, guess=np.asarray(b.theta_c[int(np.argmin(np.abs(np.asarray(b.wbar) - wc)))]), throw=True)
        _, q, qd, _ = HB.time_series(sol.theta_c, wc, s)
        r = simulate_one(s, jnp.asarray(wc), jnp.asarray([float(q[0, 0]) + 1e-3, float(qd[0, 0])]), transient=800, keep=16)
        p = np.asarray(r["poincare"])[:, 0]
        d1, d2 = np.abs(np.diff(p)), np.abs(p[2:] - p[:-2])
        if expect == 2:
            assert d1.min() > 1e-4 and d2.max() < 1e-2 * d1.min(), (z, d1.min(), d2.max())
        else:
            assert d1.max() < 1e-5, (z, d1.max())


def test_map_cli_writes_files_and_rejects_bad_names(tmp_path, capsys):
    assert main(["map", "--param", "k9", "--range", "1:2", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "k9" in err and "zeta" in err and "k4" in err and "H4" in err and "T_p1" in err  # the valid names
    assert main(["map", "--param", "zeta", "--range", "0.1:0.05", "--out", str(tmp_path / "x")]) == 2
    assert main(["map", "--param", "zeta", "--range", "0.1", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()
    out = tmp_path / "m"  # a narrow range: both period doublings' curves leave it at zeta = 0.052
    assert main(["map", "--param", "zeta", "--range", "0.05:0.052", "--wmin", "0.95", "--wmax", "1.1", "--harmonics", "10",
                 "--samples", "512", "--out", str(out)]) == 0
    rows = hj.read_csv(out / "curves.csv")
    assert set(rows["type"]) == {PD} and len(set(rows["curve_id"])) == 2
    assert rows["p"].min() >= 0.05 - 1e-9 and rows["p"].max() <= 0.052 + 1e-4
    assert (out / "codim2.csv").read_text().startswith("curve_id,type,p,wbar")
    assert (out / "map.png").stat().st_size > 0 and hj._io.read_json(out / "params.json")["n_curves"] == 2
    # the same map with the curves followed in order on one thread: the same file, byte for byte
    assert main(["map", "--param", "zeta", "--range", "0.05:0.052", "--wmin", "0.95", "--wmax", "1.1", "--harmonics", "10",
                 "--samples", "512", "--threads", "1", "--out", str(tmp_path / "m1")]) == 0
    assert (tmp_path / "m1" / "curves.csv").read_bytes() == (out / "curves.csv").read_bytes()
    assert main(["map", "--param", "zeta", "--range", "0.05:0.06", "--threads", "3", "--out", str(tmp_path / "y")]) == 2
    assert "--threads" in capsys.readouterr().err
    for bad in ("0.07", "0.05", "x"):  # outside (p_lo, p_hi], or not a number
        assert main(["map", "--param", "zeta", "--range", "0.05:0.06", "--seeds", bad, "--out", str(tmp_path / "y")]) == 2
        assert "--seeds" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def test_parallel_follow_keeps_the_serial_decisions():
    """`_follow_parallel` on a made-up queue: curves that end at later points of their kind make
    those points skipped, whatever order the two threads finish in."""
    import threading
    import time

    from hbmjax._curves import FOLD, Curve, _follow_parallel

    # point i's curve returns to the start value at wbar ends[i] (None: leaves the range)
    ends = {0: 2.0, 1: None, 2: None, 3: 5.0, 4: 6.0, 5: None, 6: None}
    kinds = {0: FOLD, 1: PD, 2: FOLD, 3: PD, 4: FOLD, 5: PD, 6: FOLD}
    todo = [(i, dict(wbar=float(i), type_floquet=kinds[i]), kinds[i]) for i in range(7)]
    started, lock, two = [], threading.Lock(), [True]

    def run(i, pt, kind):
        with lock:
            started.append(i)
        t0 = time.monotonic()
        while two[0] and i == 0 and 3 not in started and time.monotonic() - t0 < 30:  # 0 runs until the other thread took 3
            time.sleep(0.01)
        time.sleep(0.02 * (7 - i))  # later points finish first
        e = ends[i]
        w = np.array([pt["wbar"], 9.0] + ([e] if e is not None else []))
        p = np.array([0.0, 1.0] + ([0.0] if e is not None else []))
        return Curve(kind=kind, parameter="p", p=p, wbar=w, rms=w, theta_c=np.zeros((len(w), 1)), tangent=np.zeros((len(w), 3)),
                     codim2=(), end="x", start={}), 0.0

    kept, skipped = _follow_parallel(todo, run, lambda *a: None, 0.0)
    # serial rule: 0 kept (ends at 2, a fold: 2 skipped); 3 kept (ends at 5, a PD: 5 skipped); 4 kept
    # (ends at 6, a fold: 6 skipped); 1 kept
    assert [i for i, _, _ in kept] == [0, 1, 3, 4]
    assert [i for i, _ in skipped] == [2, 5, 6]
    assert 3 in started and 2 not in started  # 2 was not started ahead while 0, the fold before it, was followed
    # one thread (regime_map(threads=1)): the same decisions, every point followed in its turn
    two[0] = False
    started.clear()
    kept1, skipped1 = _follow_parallel(todo, run, lambda *a: None, 0.0, n_threads=1)
    assert [i for i, _, _ in kept1] == [0, 1, 3, 4] and skipped1 == skipped
    assert started == [0, 1, 3, 4]


@pytest.mark.slow
def test_fold_map_from_another_start_value_agrees_with_single_branches():
    """A map over zeta 0.04-0.08 at the defaults (K = 25, N_t = 4096): the primary resonance's
    jump-down fold from wbar 0.955 zig-zagged within 1.5 % of the range above 0.04 and was
    reported as a cusp at zeta 0.0402 that "returned to the start value", while independent
    single-zeta branches at 0.05, 0.06, 0.07 all have the fold. Now the stall is passed
    (`STALL_SPAN`, then sampling) and at each of them the curve re-solved there is a fold of the
    independent branch to 1e-5 in wbar; no cusp below 0.08 (the branches contradict any)."""
    from hbmjax._curves import RegimeMap, band_ends, unstable_bands

    hb = hj.HarmonicBalance()
    s = hj.paper_system(zeta=0.04)
    b = hj.continuation(s, 0.85, 1.1, hb=hb).trim()
    pts = hj.bifurcation_points(s, b)
    folds = sorted((p for p in pts if p["type_floquet"] == FOLD), key=lambda p: p["wbar"])
    start = folds[-1]
    assert abs(start["wbar"] - 0.955) < 0.003
    cv = follow(hj.paper_system(), dict(start, p=0.04), "zeta", (0.04, 0.08), hb=hb, wbar_range=(0.85, 1.1), direction=1)
    assert cv.end == "left the range" and cv.p.max() >= 0.08 - 1e-9, cv.end
    assert not [c for c in cv.codim2 if c["type"] == "cusp"], cv.codim2
    other = follow(hj.paper_system(), dict(folds[0], p=0.04), "zeta", (0.04, 0.08), hb=hb, wbar_range=(0.85, 1.1), direction=1)
    rm = RegimeMap(parameter="zeta", p_range=(0.04, 0.08), wbar_range=(0.85, 1.1), curves=(cv, other), branch=b, points=tuple(pts),
                   skipped=())
    # the up-sweep jumps at the upper fold (right end of the bistable band), the down-sweep at the lower
    assert np.all(band_ends(rm, cv) == 1) and np.all(band_ends(rm, other) == -1)
    zs = (0.05, 0.06, 0.07)
    for z, bands in zip(zs, unstable_bands(rm, FOLD, zs)):
        got = _folds_lie_on(cv, z, hb, 1.1)
        # the shaded band is the bistable interval between the independent branch's two folds
        assert len(bands) == 1 and len(got) == 2, (z, bands, got)
        np.testing.assert_allclose(bands[0], np.sort(got), atol=1e-4)

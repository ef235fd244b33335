"""The benchmark suite: one table, saved as benchmarks/results/latest.json.

    python -m benchmarks [--quick | --smoke] [--out benchmarks/results/latest.json]

Sections: paper sweep vs the NumPy/SciPy implementation (η = 1, 2), cost breakdown per point,
the per-point costs of issue 19 (`benchmarks.per_point`: linearisations per point, linearise vs
its parts, the monodromy and Hill stability pieces vs theirs and vs LAPACK), scaling in K and N_t with fitted growth exponents, compile times and compile counts, batch
scaling (1…256 ζ) with the 64-ζ batch-vs-loop ratio, studies end to end through the CLI
(Dask workers 2 vs 1, 64 ζ with and without Hill, under load, peak memory; `hbmjax sweep` cold/warm), stability (Hill vs LAPACK,
monodromy vs Hill), time-domain diagram vs SciPy. `--quick` runs a reduced suite (< 3 min);
`--smoke` every section at its smallest size, to check that the suite runs and produces every
headline key (CI runs it; its numbers are not measurements and are written to
`benchmarks/results/smoke.json`, never over `latest.json`).
Medians of repeats with (min, max); `headline` maps each goal of the project to its number.
The persistent compilation cache is switched off so that compile times are real.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time

# real compile times: no persistent cache, except for --smoke, whose numbers are not measurements
# (CI runs it after the tests, with their cache)
SMOKE_RUN = "--smoke" in sys.argv[1:]
if not SMOKE_RUN:
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
from hbmjax._xla import configure_process  # noqa: E402

configure_process()  # as the CLI runs: LAPACK single-threaded, XLA's faster compile (before the first computation)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

if not SMOKE_RUN:
    jax.config.update("jax_enable_compilation_cache", False)

import hbmjax as hj  # noqa: E402
from benchmarks._timing import median_time  # noqa: E402

_COMPILES = {"n": 0}


def _listener(event, duration, **kw):
    if event.endswith("backend_compile_duration"):
        _COMPILES["n"] += 1


jax.monitoring.register_event_duration_secs_listener(_listener)


SMOKE = 2  # the suite's size argument q: False full, True quick, SMOKE smallest
SMOKE_KN = (8, 256)  # the smallest at which the NumPy baseline starts the paper branch at 0.2


def _stat(t):
    return dict(median=t[0], min=t[1][0], max=t[1][1])


def _folds(Y):
    """ω̄ between the stored points where ω̄ turns (the folds passed), from the points alone."""
    dw = np.diff(Y[:, -1])
    i = np.where(np.sign(dw[:-1]) != np.sign(dw[1:]))[0] + 1
    return Y[i, -1]


def sweep_section(q, eta):
    from benchmarks.numpy_hbm import NumpyClutchHBM

    K, N = SMOKE_KN if q == SMOKE else (12, 1024) if q else (25, 4096)
    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=K, samples=N, eta=eta)
    run = lambda: hj.continuation(s, 0.2, 2.5, hb=hb, detect=False)  # the baseline has no detection
    t0 = time.perf_counter()
    jax.block_until_ready(run())
    first = time.perf_counter() - t0
    tj = median_time(run, 1 if q == SMOKE else 3 if q else 5)
    n_j = int(tj[2].n_points)
    ref = NumpyClutchHBM(K, N, eta)
    tn = median_time(lambda: ref.continuation(0.2, 2.5), 1 if q else 3)
    n_n = len(tn[2])
    # the same branch: every NumPy point solves hbmjax's equations, and both pass the same folds
    Yn, bj = tn[2], tj[2].trim()
    res = jax.vmap(lambda y: jnp.max(jnp.abs(hb.residual(y[:-1], y[-1], s))))(jnp.asarray(Yn))
    fj = _folds(np.asarray(bj.y))
    fn = _folds(Yn)
    same = bool(float(jnp.max(res)) <= 1e-9 and len(fj) == len(fn) and np.allclose(fj, fn, atol=1e-4))
    return dict(K=K, N_t=N, eta=eta, points=n_j, points_numpy=n_n, same_branch=same, first_call_s=first,
                numpy_max_residual=float(jnp.max(res)), folds=len(fj),
                compile_s=first - tj[0], hbmjax_s=_stat(tj), numpy_s=_stat(tn), hbmjax_ms_per_point=1e3 * tj[0] / n_j,
                numpy_ms_per_point=1e3 * tn[0] / n_n, speedup_per_point=(tn[0] / n_n) / (tj[0] / n_j))


def breakdown_section(q):
    from hbmjax._stability import hill_matrix, monodromy

    K, N = SMOKE_KN if q == SMOKE else (12, 1024) if q else (25, 4096)
    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=K, samples=N)
    br = hj.continuation(s, 0.2, 2.5, hb=hb).trim()
    X, W = jnp.asarray(br.theta_c), jnp.asarray(br.wbar)
    P = X.shape[0]
    lin = jax.jit(jax.vmap(lambda x, w: hb.linearise(x, w, s)[:2]))
    eps, J = lin(X, W)
    t_lin = median_time(lambda: lin(X, W), 3)
    sol = jax.jit(jax.vmap(jnp.linalg.solve))
    sol(J, eps)
    t_sol = median_time(lambda: sol(J, eps), 3)
    its = float(np.mean(np.asarray(br.iterations)[1:]))
    hb_h = hj.HarmonicBalance(harmonics=2 * K, samples=max(4 * N, 8 * K))
    from hbmjax._stability import embed

    Hm = jax.jit(jax.vmap(lambda x, w: hill_matrix(embed(x, K, 2 * K, 1), w, s, hb_h)[0]))
    Bs = Hm(X, W)
    t_hm = median_time(lambda: Hm(X, W), 3)
    eig = jax.jit(jax.vmap(jnp.linalg.eigvals))
    eig(Bs)
    t_eig = median_time(lambda: eig(Bs), 3)
    Bn = np.asarray(Bs)
    t_np = median_time(lambda: [np.linalg.eigvals(b) for b in Bn], 3)
    mono = jax.jit(jax.vmap(lambda x, w: monodromy(x, w, s, hb, 4 * N)[0]))
    mono(X, W)
    t_mono = median_time(lambda: mono(X, W), 3)
    ms = lambda t: 1e3 * t[0] / P
    per_point = (its + 1) * (ms(t_lin) + ms(t_sol))
    total = t_lin[0] / P * (its + 1) + t_sol[0] / P * its
    return dict(K=K, N_t=N, points=P, newton_iterations_per_point=its, residual_jacobian_ms=ms(t_lin), linear_solve_ms=ms(t_sol),
                corrector_ms_per_point_estimate=per_point, hill_matrix_ms=ms(t_hm), hill_eig_ms=ms(t_eig),
                numpy_eig_ms=ms(t_np), hill_eig_over_lapack=t_eig[0] / t_np[0], monodromy_ms=ms(t_mono),
                hill_total_over_monodromy=(t_eig[0] + t_hm[0]) / t_mono[0], corrector_s_estimate=total, K_hill=2 * K)


def _corrector_cost(K, N, reps=3):
    """Seconds per (residual + Jacobian + linear solve) per point, vmapped over 64 points."""
    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=K, samples=N)
    X = jnp.asarray(np.random.default_rng(0).normal(scale=0.05, size=(64, 2 * K + 1)))
    W = jnp.linspace(0.3, 2.0, 64)
    f = jax.jit(jax.vmap(lambda x, w: jnp.linalg.solve(*(lambda e, J: (J, e))(*hb.linearise(x, w, s)[:2]))))
    f(X, W)
    return median_time(lambda: f(X, W), reps)[0] / 64


def scaling_section(q):
    Ks = (3, 6) if q == SMOKE else (5, 10, 20) if q else (5, 10, 20, 40)
    Ns = (64, 128) if q == SMOKE else (256, 1024, 4096) if q else (128, 512, 2048, 8192, 16384)
    N_fix, K_fix = (128, 6) if q == SMOKE else (1024, 10) if q else (4096, 10)
    tK = [_corrector_cost(K, N_fix) for K in Ks]
    tN = [_corrector_cost(K_fix, N) for N in Ns]
    eK = float(np.polyfit(np.log(Ks), np.log(tK), 1)[0])
    eN = float(np.polyfit(np.log(Ns), np.log(tN), 1)[0])
    # O(K^3 + K N log N) bound: the fitted exponents must stay below 3 in K and ~1 (+log) in N_t
    return dict(K=list(Ks), N_t_fixed=N_fix, ms_per_point_vs_K=[1e3 * t for t in tK], exponent_K=eK,
                N_t=list(Ns), K_fixed=K_fix, ms_per_point_vs_N_t=[1e3 * t for t in tN], exponent_N_t=eN,
                within_bound=bool(eK <= 3.2 and eN <= 1.3))


def compile_section(q):
    K, N = (7, 128) if q == SMOKE else (11, 1024) if q else (25, 4096)  # a (K, N_t) not compiled earlier in this process
    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=K, samples=N)
    out = {}

    def first(name, fn):
        t = time.perf_counter()
        r = jax.block_until_ready(fn())
        t1 = time.perf_counter() - t
        t = time.perf_counter()
        jax.block_until_ready(fn())
        out[name + "_compile_s"] = t1 - (time.perf_counter() - t)
        return r

    first("solve", lambda: hj.solve(s, 0.8, hb=hb).theta_c)
    br = first("continuation", lambda: hj.continuation(s, 0.2, 2.5, hb=hb))
    first("stability", lambda: hj.stability(s, br, K_hill=K).E_d)
    systems = jax.vmap(s.with_zeta)(jnp.linspace(0.08, 0.2, 4))
    first("batch_continuation", lambda: hj.batch_continuation(systems, hb=hb).y)
    # interactive use: change every kind of float value; count compilations
    before = _COMPILES["n"]
    variants = [s.with_zeta(0.07), hj.paper_system(T_p=(200.0,), phi_p=(0.4,), T_m=90.0),
                hj.paper_system(clutch=hj.paper_clutch(k_C=(11.0, 66.0, 610.0, 1900.0), H=(1, 2, 21, 28), sigma_C=800.0))]
    for v in variants[:1] if q == SMOKE else variants:
        jax.block_until_ready(hj.continuation(v, 0.3, 2.2, hb=hb, direction="down").y)
    jax.block_until_ready(hj.continuation(s, 0.25, 1.9, hb=hb, ds=0.01, tol=1e-9).y)
    out["recompiles_on_value_change"] = _COMPILES["n"] - before
    # the eager helpers used to build systems compile tiny ops once; count only solver compiles again
    before = _COMPILES["n"]
    jax.block_until_ready(hj.continuation(s.with_zeta(0.09), 0.3, 2.2, hb=hb).y)
    out["recompiles_second_pass"] = _COMPILES["n"] - before
    out.update(K=K, N_t=N)
    return out


def batch_section(q):
    from benchmarks.batch import run as batch_run

    if q == SMOKE:
        r = batch_run(n=2, repeats=1, harmonics=SMOKE_KN[0], samples=SMOKE_KN[1])
    elif q:
        r = batch_run(n=16, repeats=2, harmonics=10, samples=512)
    else:
        r = batch_run(n=64, repeats=2, lockstep=False)  # lock-step vmap at 64 x K = 25 takes minutes; --quick measures it
    from hbmjax._batch import zeta_guesses

    K, N = SMOKE_KN if q == SMOKE else (8, 512) if q else (12, 1024)
    sizes = (1, 2) if q == SMOKE else (1, 4, 16) if q else (1, 4, 16, 64, 256)
    hb = hj.HarmonicBalance(harmonics=K, samples=N)
    base = hj.paper_system()
    per = []
    for B in sizes:
        z = np.linspace(0.05, 0.2, B)
        g = zeta_guesses(base, z, 0.2, hb=hb)
        systems = jax.vmap(base.with_zeta)(jnp.asarray(z))
        fn = lambda: hj.batch_continuation(systems, hb=hb, guess=g).y
        fn()
        per.append(median_time(fn, 1 if q == SMOKE else 2)[0])
    r["scaling"] = dict(K=K, N_t=N, sizes=list(sizes), seconds=per, seconds_per_branch=[t / b for t, b in zip(per, sizes)])
    return r


def per_point_section(q):
    from benchmarks.per_point import main as per_point

    if q == SMOKE:
        return per_point(["--repeats", "1", "--harmonics", str(SMOKE_KN[0]), "--samples", str(SMOKE_KN[1])])
    return per_point(["--repeats", "2", "--harmonics", "12", "--samples", "1024"] if q else ["--repeats", "5"])


def studies_section(q):
    from benchmarks.studies import main as studies

    return studies(["--smoke"] if q == SMOKE else ["--quick"] if q else [])


def timedomain_section(q):
    from benchmarks.timedomain import main as td

    if q == SMOKE:
        return td(["--n", "2", "--periods", "5", "--keep", "4", "--scipy-subset", "1"])
    return td(["--n", "4" if q else "20", "--periods", "50" if q else "200", "--keep", "20" if q else "50", "--scipy-subset", "2" if q else "5"])


def main(argv=None):
    p = argparse.ArgumentParser()
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true")
    g.add_argument("--smoke", action="store_true", help="every section at its smallest size: does the suite run (CI)")
    p.add_argument("--out", default=None, help="default benchmarks/results/latest.json (smoke.json with --smoke)")
    a = p.parse_args(argv)
    a.out = a.out or os.path.join(os.path.dirname(__file__), "results", "smoke.json" if a.smoke else "latest.json")
    q = SMOKE if a.smoke else bool(a.quick)
    t_all = time.perf_counter()
    res = dict(machine=dict(processor=platform.processor() or platform.machine(), cores=os.cpu_count(), python=platform.python_version(),
                            jax=jax.__version__, numpy=np.__version__, backend=jax.default_backend(), devices=len(jax.devices()),
                            date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                            omp_threads=os.environ.get("OMP_NUM_THREADS", "unset"),
                            openblas_threads=os.environ.get("OPENBLAS_NUM_THREADS", "unset"),
                            xla_flags=os.environ.get("XLA_FLAGS", "")), quick=a.quick, smoke=a.smoke)
    for name, fn in [("sweep_eta1", lambda: sweep_section(q, 1)), ("sweep_eta2", lambda: sweep_section(q, 2)),
                     ("breakdown", lambda: breakdown_section(q)), ("per_point", lambda: per_point_section(q)),
                     ("scaling", lambda: scaling_section(q)),
                     ("compile", lambda: compile_section(q)), ("batch", lambda: batch_section(q)),
                     ("timedomain", lambda: timedomain_section(q)), ("studies", lambda: studies_section(q))]:
        t = time.perf_counter()
        print(f"[benchmarks] {name} ...", file=sys.stderr, flush=True)
        res[name] = fn()
        res[name]["section_s"] = time.perf_counter() - t
        print(f"[benchmarks] {name}: {res[name]['section_s']:.1f} s", file=sys.stderr, flush=True)
    b, c, bd, sc = res["batch"], res["compile"], res["breakdown"], res["scaling"]
    res["headline"] = {
        "sweep_speedup_vs_numpy": res["sweep_eta1"]["speedup_per_point"],
        "sweep_eta2_speedup_vs_numpy": res["sweep_eta2"]["speedup_per_point"],
        "hill_eig_over_lapack": bd["hill_eig_over_lapack"],
        "hill_over_monodromy": bd["hill_total_over_monodromy"],
        "batch_unsharded_speedup_vs_loop": b["batch_1dev_speedup_vs_loop"],
        "recompiles_on_value_change": c["recompiles_second_pass"],
        "first_compile_continuation_s": c["continuation_compile_s"],
        "cost_exponent_K": sc["exponent_K"],
        "cost_exponent_N_t": sc["exponent_N_t"],
        "timedomain_grid_speedup_vs_scipy": res["timedomain"]["timedomain_grid_speedup"],
    }
    pp = res["per_point"]
    res["headline"].update({k: pp[k] for k in ("sweep_ms_per_point", "linearise_over_parts", "point_in_linearisations",
                                               "monodromy_over_point", "monodromy_only_stored_over_point",
                                               "stability_stored_over_fresh", "stability_over_lapack")})
    st = res["studies"]
    res["headline"].update({k: st[k] for k in ("batch_workers_speedup", "batch_vs_loop", "batch64_s", "batch64_cold_s", "batch64_nohill_s",
                                               "sweep_cli_warm_s", "sweep_cli_cold_s", "batch_loaded_over_quiet", "batch_peak_rss_gb")})
    res["total_s"] = time.perf_counter() - t_all
    goals = {"sweep_speedup_vs_numpy": ">= 30", "sweep_eta2_speedup_vs_numpy": ">= 30", "hill_eig_over_lapack": "<= 1.5",
             "hill_over_monodromy": ">= 20", "batch_unsharded_speedup_vs_loop": ">= 1",
             "recompiles_on_value_change": "== 0", "first_compile_continuation_s": "<= 10", "cost_exponent_K": "<= 3",
             "cost_exponent_N_t": "~ 1 (N log N)", "timedomain_grid_speedup_vs_scipy": ">= 20",
             "sweep_ms_per_point": "<= 1.3", "linearise_over_parts": "<= 1.3", "point_in_linearisations": "<= 3.3",
             "monodromy_over_point": "<= 1", "monodromy_only_stored_over_point": "<= 1 (#15, with the detection's stored Φ)",
             "stability_stored_over_fresh": "< 1", "stability_over_lapack": "<= 1.25"}
    goals.update(res["studies"]["goals"])
    res["goals"] = goals
    print(f"\n{'headline':38s} {'measured':>10s}   goal")
    for k, v in res["headline"].items():
        print(f"{k:38s} {v:10.3g}   {goals[k]}" if isinstance(v, (int, float)) else f"{k:38s} {str(v):>10s}   {goals[k]}")
    print(f"\nmachine: {res['machine']}; total {res['total_s']:.0f} s; written to {a.out}")
    missing = [k for k in goals if not isinstance(res["headline"].get(k), (int, float)) or not np.isfinite(res["headline"][k])]
    if a.smoke:
        print("sections (s): " + ", ".join(f"{k} {v['section_s']:.1f}" for k, v in res.items() if isinstance(v, dict) and "section_s" in v))
    if missing:
        print(f"benchmarks: headline keys not produced: {', '.join(missing)}", file=sys.stderr)
        sys.exit(1)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    tmp = a.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(res, f, indent=1, default=float)
    os.replace(tmp, a.out)
    return res


if __name__ == "__main__":
    main()

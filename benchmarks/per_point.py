"""Cost of one continuation point, broken down (issue 19).

    python -m benchmarks.per_point [--repeats 5] [--harmonics 25 --samples 4096]

The paper branch (ω̄ 0.2..2.5) at the default step control (`_step`: second-order predictor,
early stops of the corrector, secant test), with detection off (as in the NumPy baseline, the
issue's measurement) and on (the default), side by side in one run:

- linearisations (residual + Jacobian evaluations) per stored point, split into those of
  accepted and of rejected attempts (the branch's own counters; a last iterate checked by its
  residual alone is not a linearisation, but its time is in the time per point);
- time per stored point after compilation (median of repeats);
- one `linearise` alone (jitted, 200 calls) against the sum of its parts, each jitted alone:
  the clutch torque with both derivatives at N_t samples, the FFTs it needs (one complex inverse
  for q, q̇; one real forward for f; one complex forward for the Galerkin matrices of ∂f/∂q and
  ∂f/∂q̇), and the assembly of J;
- a point's time in linearisations (time per point / time per linearisation);
- the stability pieces the same way (`stability_parts`): the monodromy of one point (vmapped in
  the pieces of 16 that `stability` uses) against its parts (the orbit at the Gauss points by
  FFT, the clutch derivatives there, the Magnus exponentials, their ordered product), and the
  whole Hill + monodromy stability of a point against the LAPACK eigenvalue solve of its Hill
  matrix (`numpy.linalg.eigvals`, the issue's reference) plus the other parts.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

import hbmjax as hj
from benchmarks._timing import median_time
from hbmjax import _harmonics as hm
from hbmjax._residual import _force_and_derivatives


def _per_call(f, *args, n=200):
    """Median seconds per call of a jitted f over n calls (3 rounds)."""
    jax.block_until_ready(f(*args))
    ts = []
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(n):
            out = f(*args)
        jax.block_until_ready(out)
        ts.append((time.perf_counter() - t) / n)
    return float(np.median(ts))


def parts(system, hb, theta_c, wbar):
    """Seconds per call of linearise and of its parts (dict)."""
    n = system.n_dof
    x = hb.unflatten(theta_c, n)
    wb = hb.omega_b(wbar, system)
    v = hm.derivative(x, wb)
    w = hm.scale_of(wb)  # the packed transforms' scales, as `linearise` passes them
    q_t, qd_t = hm.to_time_pair(x, v, hb.N_t, 1.0 / w)
    _, S_t, D_t = _force_and_derivatives(system, q_t, qd_t)
    t = {}
    t["linearise"] = _per_call(jax.jit(lambda x, w: hb.linearise(x, w, system)), theta_c, wbar)
    t["residual"] = _per_call(jax.jit(lambda x, w: hb.residual(x, w, system)), theta_c, wbar)
    t["torque+derivatives"] = _per_call(jax.jit(lambda q, qd: _force_and_derivatives(system, q, qd)), q_t, qd_t)
    t["q, qdot (1 complex ifft)"] = _per_call(jax.jit(lambda a, b: hm.to_time_pair(a, b, hb.N_t, 1.0 / w)), x, v)
    t["1 rfft (f)"] = _per_call(jax.jit(lambda f: hm.from_time(f, hb.K)), q_t)
    t["galerkin S, D (1 fft)"] = _per_call(jax.jit(lambda S, D: hm.galerkin_pair(S, D, hb.K, w)), S_t, D_t)
    P1 = jnp.asarray(hm.derivative_matrix(hb.K)) * wb
    I_n, I_h = jnp.eye(n), jnp.eye(2 * hb.K + 1)
    G = hm.galerkin_matrix(S_t, hb.K)

    def assemble(S_hat, D_hat):
        return (jnp.kron(P1 @ P1, system.M) + jnp.kron(P1, system.C) + jnp.kron(I_h, system.K) + S_hat
                + D_hat @ jnp.kron(P1, I_n))

    t["assemble J"] = _per_call(jax.jit(assemble), G, G)
    N1 = theta_c.size + 1
    A = jnp.eye(N1) + 0.01 * jnp.asarray(np.random.default_rng(0).standard_normal((N1, N1)))
    t["solve (N+1)^2"] = _per_call(jax.jit(jnp.linalg.solve), A, jnp.ones(N1))
    return t


def stability_parts(system, hb, X, W, piece: int = 16):
    """Seconds per point of the stability pieces at the defaults of `hbmjax.stability`
    (K_Hill = 2K, N_hill = 4 N_t, 4 N_t Magnus intervals), on the first `piece` points of X
    (P, N), W (P,) (dict). Whole programs are vmapped over the piece, as in `stability` (whose
    Hill eigenvalues run in a program of their own: "stability"; "Hill + monodromy in one program" is
    `point_stability`, as detection and batch workers run it)."""
    from hbmjax._stability import (
        _branch_stability,
        _expm2_last,
        default_hill_harmonics,
        default_intervals,
        embed,
        exponentials_last,
        hill_matrix,
        ordered_product_last,
        point_monodromy,
        point_stability,
    )

    n = system.n_dof
    X, W = jnp.asarray(X[:piece]), jnp.asarray(W[:piece])
    K_h = default_hill_harmonics(hb)
    N_h = max(4 * hb.N_t, 4 * K_h)
    Nm = default_intervals(hb)
    hb_h = hj.HarmonicBalance(harmonics=K_h, samples=N_h, eta=hb.eta)
    per = lambda f, *a: _per_call(jax.jit(jax.vmap(f)), *a, n=10) / piece
    t = {}
    # as `hbmjax.stability` runs a piece: two programs, the Hill eigenvalues in their own
    t["stability (Hill + monodromy)"] = _per_call(lambda x, w: _branch_stability(x, w, system, hb, K_h, N_h, Nm), X, W, n=10) / piece
    t["  Hill + monodromy in one program"] = per(lambda x, w: point_stability(x, w, system, hb, K_hill=K_h, N_hill=N_h, n_intervals=Nm), X, W)
    t["monodromy only"] = per(lambda x, w: point_monodromy(x, w, system, hb, n_intervals=Nm)["multipliers"], X, W)
    t["  orbit at Gauss points"] = per(lambda x, w: _gauss_point_parts(x, w, system, hb, Nm), X, W)
    q, qd = jax.jit(jax.vmap(lambda x, w: _gauss_point_parts(x, w, system, hb, Nm)))(X, W)
    t["  derivatives there"] = per(lambda a, b: _force_and_derivatives(system, a, b)[1:], q, qd)
    if n == 1:
        E = jax.jit(jax.vmap(lambda x, w: exponentials_last(x, w, system, hb, Nm)[0]))(X, W)
        Om = 0.01 * E  # a (2, 2, Nm) stack of the right shape: the exponential is elementwise, a fixed count of operations
        t["  Magnus exponentials"] = per(_expm2_last, Om)
        t["  ordered product"] = per(ordered_product_last, E)
    B = jax.jit(jax.vmap(lambda x, w: hill_matrix(embed(x, hb.K, K_h, n), w, system, hb_h)[0]))(X, W)
    t["  Hill matrix"] = per(lambda x, w: hill_matrix(embed(x, hb.K, K_h, n), w, system, hb_h)[0], X, W)
    t["  Hill eigenvalues (jnp)"] = per(jnp.linalg.eigvals, B)
    Bn = np.asarray(B)
    np.linalg.eigvals(Bn[0])
    ts = []
    for _ in range(3):
        t0 = time.perf_counter()
        for b in Bn:
            np.linalg.eigvals(b)
        ts.append((time.perf_counter() - t0) / piece)
    t["  Hill eigenvalues (numpy LAPACK)"] = float(np.median(ts))
    return t, int(B.shape[-1])


def _gauss_point_parts(theta_c, wbar, system, hb, Nm):
    """q, q̇ at the two Gauss points of every Magnus interval (`gauss_point_orbit`), both sets
    joined ((2 Nm, n) each), for timing the clutch derivatives there in one call."""
    from hbmjax._stability import gauss_point_orbit

    (q1, qd1), (q2, qd2) = gauss_point_orbit(theta_c, wbar, system, hb, Nm)
    return jnp.concatenate([q1, q2]), jnp.concatenate([qd1, qd2])


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--harmonics", type=int, default=25)
    p.add_argument("--samples", type=int, default=4096)
    a = p.parse_args(argv)
    system = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=a.harmonics, samples=a.samples)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}; "
          f"paper branch K={hb.K}, N_t={hb.N_t}, detect=False")
    rows, branches = {}, {}
    for c in (False, True):
        run = lambda: hj.continuation(system, 0.2, 2.5, hb=hb, detect=c)
        jax.block_until_ready(run())
        t, spread, b = median_time(run, a.repeats)
        n = int(b.n_points)
        lin, lrej = int(b.linearisations), int(b.linearisations_rejected)
        tr = b.trim()
        folds = int(np.sum(np.sign(tr.tangent[:-1, -1]) != np.sign(tr.tangent[1:, -1])))
        rows[c] = dict(points=n, rejected=int(b.n_rejected), lin=lin, lin_rejected=lrej, lin_per_point=lin / n,
                       ms_per_point=1e3 * t / n, branch_s=t, folds=folds)
        branches[c] = tr
    ref = branches[False]
    b5 = branches[True]
    # the same curve: the detected branch re-solved at the plain one's middle ω̄
    W = np.asarray(b5.wbar)
    mid = len(ref.wbar) // 2
    w0, r0 = float(ref.wbar[mid]), float(np.asarray(ref.rms())[mid, 0])
    j = int(np.argmin(np.abs(W - w0)))
    sol = hj.solve(system, w0, hb=hb, guess=np.asarray(b5.theta_c)[j], tol=1e-12)
    same = abs(float(np.asarray(hb.rms(sol.theta_c))[0]) - r0)
    i = int(np.argmax(np.asarray(ref.rms())[:, 0]))
    t = parts(system, hb, jnp.asarray(ref.theta_c[i]), jnp.asarray(ref.wbar[i]))
    parts_sum = sum(v for k, v in t.items() if k not in ("linearise", "residual", "solve (N+1)^2"))
    print(f"{'detect':>12} {'points':>6} {'rej':>4} {'lin':>5} {'lin_rej':>7} {'lin/pt':>6} {'folds':>5} {'ms/pt':>6} {'branch s':>8}")
    for c, r in rows.items():
        print(f"{c:>12} {r['points']:6d} {r['rejected']:4d} {r['lin']:5d} {r['lin_rejected']:7d} {r['lin_per_point']:6.2f} "
              f"{r['folds']:5d} {r['ms_per_point']:6.2f} {r['branch_s']:8.3f}")
    print(f"same branch: |RMS(new) - RMS(old)| at wbar {w0:.4f} (re-solved from the new branch): {same:.1e}")
    for k, v in t.items():
        print(f"  {k:22s} {1e6 * v:8.1f} us")
    print(f"  sum of parts           {1e6 * parts_sum:8.1f} us;  linearise / sum of parts = {t['linearise'] / parts_sum:.2f}")
    pt = rows[False]["ms_per_point"] * 1e-3
    print(f"a point costs {pt / t['linearise']:.2f} linearisations' time (detect=False), "
          f"{rows[True]['ms_per_point'] * 1e-3 / t['linearise']:.2f} with detection (its monodromy included)")
    st, m = stability_parts(system, hb, np.asarray(ref.theta_c), np.asarray(ref.wbar))
    print(f"stability per point (vmapped pieces of 16; Hill matrices {m}x{m}):")
    for k, v in st.items():
        print(f"  {k:34s} {1e3 * v:8.3f} ms")
    mono_parts = sum(v for k, v in st.items() if k.startswith("  ") and "Hill" not in k)
    stab_parts = st["monodromy only"] + st["  Hill matrix"] + st["  Hill eigenvalues (numpy LAPACK)"]
    r = dict(monodromy_over_parts=st["monodromy only"] / mono_parts, monodromy_over_point=st["monodromy only"] / pt,
             stability_over_lapack=st["stability (Hill + monodromy)"] / st["  Hill eigenvalues (numpy LAPACK)"],
             stability_over_parts=st["stability (Hill + monodromy)"] / stab_parts,
             hill_eig_over_lapack=st["  Hill eigenvalues (jnp)"] / st["  Hill eigenvalues (numpy LAPACK)"])
    print(f"  monodromy / sum of its parts = {r['monodromy_over_parts']:.2f}; monodromy / continuation point (detect=False) = "
          f"{r['monodromy_over_point']:.2f} (goal <= 1)")
    print(f"  stability / LAPACK eigenvalues = {r['stability_over_lapack']:.2f} (goal <= 1.25); stability / (monodromy + Hill "
          f"matrix + LAPACK) = {r['stability_over_parts']:.2f}; jnp / numpy eigenvalues = {r['hill_eig_over_lapack']:.2f}")
    # the detected branch carries each point's monodromy (Branch.monodromy): `stability` of the
    # branch computes only Hill; monodromy-only stability (`batch_stability(hill=False)`) only
    # the multipliers of the stored Φ
    from hbmjax._stability import monodromy_verdict, stability

    P5 = int(b5.n_points)
    X5, W5 = jnp.asarray(b5.theta_c), jnp.asarray(b5.wbar)
    fresh = lambda: stability(system, X5, W5, hb=hb).multipliers
    stored = lambda: stability(system, b5).multipliers
    verdict = jax.jit(jax.vmap(lambda p: monodromy_verdict(p)["multipliers"]))
    Phi5 = jnp.asarray(b5.monodromy)
    for f in (fresh, stored, lambda: verdict(Phi5)):
        jax.block_until_ready(f())
    tf, _, _ = median_time(fresh, 3)
    ts, _, _ = median_time(stored, 3)
    tv, _, _ = median_time(lambda: verdict(Phi5), a.repeats)
    pt5 = rows[True]["ms_per_point"] * 1e-3
    r.update(stability_stored_over_fresh=ts / tf, monodromy_only_stored_over_point=tv / P5 / pt5,
             stability_fresh_ms=1e3 * tf / P5, stability_stored_ms=1e3 * ts / P5)
    print(f"  detected branch ({P5} points): stability with its stored monodromy {1e3 * ts / P5:.2f} ms a point against "
          f"{1e3 * tf / P5:.2f} computing it ({r['stability_stored_over_fresh']:.2f}); monodromy-only stability from the "
          f"stored Φ {1e6 * tv / P5:.1f} us a point = {r['monodromy_only_stored_over_point']:.4f} of a detected continuation point")
    return dict(rows={str(k): v for k, v in rows.items()}, parts_us={k: 1e6 * v for k, v in t.items()},
                linearise_over_parts=t["linearise"] / parts_sum, point_in_linearisations=pt / t["linearise"],
                sweep_ms_per_point=rows[False]["ms_per_point"], same_branch_rms=same,
                stability_ms={k.strip(): 1e3 * v for k, v in st.items()}, hill_size=m, **r)


if __name__ == "__main__":
    main()

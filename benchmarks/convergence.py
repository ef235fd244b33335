"""Convergence study of the paper branch (docs/model.md §3): RMS and max|θ| versus K and N_t.

    python -m benchmarks.convergence [--quick] [--out benchmarks/results]

A reference branch (K_ref, N_t,ref) is continued once; every (K, N_t) of the grid is then
re-solved by Newton at the ω̄ of a subsample of the reference points, started from the
reference solution truncated to K harmonics, so that the comparison is at equal ω̄ on the same
branch (also inside the multi-valued ranges). Reported: the maximum and median relative RMS
error over those points, the maximum absolute error of max|θ|, and how many points failed to
converge. Writes convergence.csv and convergence.md (the defaults of `hbmjax sweep` come
from this table; see README).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import hbmjax as hj
from hbmjax._io import write_csv


def truncate(theta_c, K_from, K_to):
    if K_to >= K_from:
        return np.concatenate([theta_c, np.zeros(2 * (K_to - K_from))])
    return theta_c[: 2 * K_to + 1]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="smaller grid and reference")
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--points", type=int, default=60, help="reference points compared")
    a = p.parse_args(argv)
    if a.quick:
        K_ref, N_ref = 30, 8192
        Ks, Ns = [10, 20, 30], [512, 2048, 8192]
    else:
        K_ref, N_ref = 40, 16384
        Ks, Ns = [10, 15, 20, 25, 30, 40], [512, 1024, 2048, 4096, 8192, 16384]
    system = hj.paper_system()
    t0 = time.perf_counter()
    ref = hj.continuation(system, 0.2, 2.5, hb=hj.HarmonicBalance(harmonics=K_ref, samples=N_ref), ds_max=0.05).trim()
    print(f"reference K={K_ref} N_t={N_ref}: {int(ref.n_points)} points, {ref.message} ({time.perf_counter() - t0:.1f} s)")
    idx = np.unique(np.linspace(0, int(ref.n_points) - 1, a.points).astype(int))
    rms_ref = np.asarray(ref.rms())[idx, 0]
    max_ref = np.asarray(ref.max_abs())[idx, 0]
    rows = dict(K=[], N_t=[], max_rel_rms_err=[], median_rel_rms_err=[], max_abs_maxtheta_err=[], failed=[], seconds=[])
    for K in Ks:
        for N in Ns:
            if N < 2 * K + 1:
                continue
            hb = hj.HarmonicBalance(harmonics=K, samples=N)
            t1 = time.perf_counter()
            errs, merr, fail = [], [], 0
            for j, i in enumerate(idx):
                g = truncate(np.asarray(ref.theta_c[i]), K_ref, K)
                sol = hj.solve(system, float(ref.wbar[i]), hb=hb, guess=g, max_step=0.05)
                if not bool(sol.converged):
                    fail += 1
                    continue
                r = float(hb.rms(sol.theta_c)[0])
                errs.append(abs(r - rms_ref[j]) / rms_ref[j])
                merr.append(abs(float(hb.max_abs(sol.theta_c)[0]) - max_ref[j]))
            dt = time.perf_counter() - t1
            rows["K"].append(K)
            rows["N_t"].append(N)
            rows["max_rel_rms_err"].append(max(errs) if errs else np.nan)
            rows["median_rel_rms_err"].append(float(np.median(errs)) if errs else np.nan)
            rows["max_abs_maxtheta_err"].append(max(merr) if merr else np.nan)
            rows["failed"].append(fail)
            rows["seconds"].append(dt)
            print(f"K={K:3d} N_t={N:6d}  max rel RMS err {rows['max_rel_rms_err'][-1]:.2e}  median {rows['median_rel_rms_err'][-1]:.2e}  max|θ| err {rows['max_abs_maxtheta_err'][-1]:.2e}  failed {fail}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "convergence.csv", rows)
    lines = [
        "# Convergence of the paper branch in K and N_t",
        "",
        f"Reference: K = {K_ref}, N_t = {N_ref}, {int(ref.n_points)} points on ω̄ ∈ [0.2, 2.5] (η = 1, paper system);",
        f"{len(idx)} reference points re-solved at equal ω̄ for each (K, N_t). Command: `python -m benchmarks.convergence{' --quick' if a.quick else ''}`.",
        f"Machine: {jax.devices()[0].device_kind}, jax {jax.__version__}.",
        "",
        "| K | N_t | max rel. RMS error | median rel. RMS error | max abs. error of max\\|θ\\| (rad) | failed |",
        "|---|---|---|---|---|---|",
    ]
    for i in range(len(rows["K"])):
        lines.append(
            f"| {rows['K'][i]} | {rows['N_t'][i]} | {rows['max_rel_rms_err'][i]:.2e} | {rows['median_rel_rms_err'][i]:.2e} | "
            f"{rows['max_abs_maxtheta_err'][i]:.2e} | {rows['failed'][i]} |"
        )
    (out / "convergence.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'convergence.md'}")


if __name__ == "__main__":
    main()

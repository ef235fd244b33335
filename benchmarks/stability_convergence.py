"""Convergence of the stability verdict and Floquet multipliers (docs/model.md §5).

    python -m benchmarks.stability_convergence [--out benchmarks/results]

On the default paper branch (K = 25, N_t = 4096): the monodromy multipliers at n_intervals =
N_t, 4 N_t against 16 N_t, and Hill's physical multipliers at K_Hill = 25, 50, 80 against the
converged monodromy: how many points change their stability verdict, and the multiplier
error. Writes stability_convergence.md; `stability()` defaults come from it.
"""

import argparse
import time
from pathlib import Path

import numpy as np

import hbmjax as hj
from hbmjax._stability import stability


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--out", default="benchmarks/results")
    p.add_argument("--hill", default="25,50,80")
    a = p.parse_args(argv)
    s = hj.paper_system()
    br = hj.continuation(s, 0.2, 2.5).trim()
    hb = br.hb
    P = int(br.n_points)
    lines = ["# Stability convergence on the paper branch", "", f"Branch: K = {hb.K}, N_t = {hb.N_t}, {P} points (eta = 1). "
             "Command: `python -m benchmarks.stability_convergence`.", ""]
    ref = stability(s, br, K_hill=hb.K, n_intervals=16 * hb.N_t)
    mu_ref = np.asarray(ref.multipliers)
    lines += ["## Monodromy (4th-order Magnus) vs intervals; reference 16 N_t", "", "| intervals | max abs. error of mu | points with a different verdict |", "|---|---|---|"]
    for f in (1, 4):
        st = stability(s, br, K_hill=hb.K, n_intervals=f * hb.N_t)
        err = np.abs(np.asarray(st.multipliers) - mu_ref).max()
        diff = int(np.sum(np.asarray(st.stable) != np.asarray(ref.stable)))
        lines.append(f"| {f} N_t = {f * hb.N_t} | {err:.1e} | {diff} |")
        print(lines[-1])
    lines += ["", "## Hill (half-open strip) vs the converged monodromy", "",
              "| K_Hill | max abs. error of mu | median | points whose verdict differs | max Liouville error (1/s) | seconds |", "|---|---|---|---|---|---|"]
    for Kh in [int(k) for k in a.hill.split(",")]:
        t = time.perf_counter()
        st = stability(s, br, K_hill=Kh, n_intervals=16 * hb.N_t)
        dt = time.perf_counter() - t
        e = np.abs(np.sort_complex(np.asarray(st.multipliers_hill)) - np.sort_complex(mu_ref)).max(axis=1)
        diff = int(np.sum(np.asarray(st.stable_hill) != np.asarray(ref.stable)))
        lines.append(f"| {Kh} | {e.max():.1e} | {np.median(e):.1e} | {diff} of {P} | {float(np.max(st.liouville_error)):.1e} | {dt:.1f} |")
        print(lines[-1])
    lines += ["", f"Unstable points (monodromy): {int(np.sum(~np.asarray(ref.stable)))} of {P}."]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "stability_convergence.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()

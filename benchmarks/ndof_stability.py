"""Stability of an n-DOF driveline against its continuation, at the defaults (K = 25, N_t = 4096).

    python -m benchmarks.ndof_stability [--repeats 3]

The 4-DOF driveline example (`examples/driveline_4dof.toml`), up-sweep 0.2..2.5 with detection:
the warm continuation, then `hj.stability` of its points at K_Hill = K (the default for n > 1 DOFs)
and at 2K (the one-DOF default), medians of repeats in one process, with the agreement of the
stable flags and of the physical exponents' E_d_phys between the two. Prints one table and writes
benchmarks/results/ndof_stability.txt.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from hbmjax._xla import configure_process

configure_process()

import numpy as np  # noqa: E402

import hbmjax as hj  # noqa: E402
from benchmarks._timing import median_time  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    s = hj.load_system(Path(__file__).parents[1] / "examples" / "driveline_4dof.toml")
    hb = hj.HarmonicBalance()
    run = lambda: hj.continuation(s, 0.2, 2.5, hb=hb).trim()
    b = run()
    t_c = median_time(run, a.repeats)
    rows, st = [], {}
    for K_hill in (hb.K, 2 * hb.K):
        f = lambda: hj.stability(s, b, K_hill=K_hill)
        st[K_hill] = f()
        rows.append((K_hill, median_time(f, a.repeats)))
    same = bool(np.array_equal(np.asarray(st[hb.K].stable), np.asarray(st[2 * hb.K].stable)))
    dE = float(np.nanmax(np.abs(np.asarray(st[hb.K].E_d_phys) - np.asarray(st[2 * hb.K].E_d_phys))))
    lines = [f"4-DOF driveline, K = {hb.K}, N_t = {hb.N_t}, {int(b.n_points)} points; medians of {a.repeats} "
             f"(OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')})",
             f"continuation (warm)          : {t_c[0]:.2f} s  (min {t_c[1][0]:.2f}, max {t_c[1][1]:.2f})"]
    for K_hill, t in rows:
        lines.append(f"stability, K_Hill = {K_hill:3d}      : {t[0]:.2f} s  (min {t[1][0]:.2f}, max {t[1][1]:.2f})  "
                     f"-> {t[0] / t_c[0]:.2f} x the continuation")
    lines.append(f"same stable flags: {same}; max |E_d_phys difference|: {dE:.2e}")
    text = "\n".join(lines)
    print(text)
    out = Path(__file__).parent / "results" / "ndof_stability.txt"
    out.write_text(text + "\n")
    return dict(continuation_s=t_c[0], stability_s={k: t[0] for k, t in rows}, same_stable=same, E_d_phys_diff=dE)


if __name__ == "__main__":
    main()

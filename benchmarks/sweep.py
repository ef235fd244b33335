"""Default `hbmjax sweep` branch: hbmjax vs the NumPy/SciPy implementation of the same algorithm.

    python -m benchmarks.sweep [--repeats 5] [--harmonics 25 --samples 4096]

Both continue the paper branch (eta = 1, wbar 0.2..2.5) with the same K, N_t, tolerance and
step control; hbmjax is timed after compilation. Prints medians of repeats, the spread, the
cost per continuation point and the ratio. Both must produce the same branch (checked).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import numpy as np

import hbmjax as hj
from benchmarks._timing import median_time as timeit
from benchmarks.numpy_hbm import NumpyClutchHBM


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--numpy-repeats", type=int, default=3)
    p.add_argument("--harmonics", type=int, default=25)
    p.add_argument("--samples", type=int, default=4096)
    a = p.parse_args(argv)
    system = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=a.harmonics, samples=a.samples)
    t0 = time.perf_counter()
    run = lambda: jax.block_until_ready(hj.continuation(system, 0.2, 2.5, hb=hb, detect=False))  # as the NumPy baseline
    br = run()
    compile_s = time.perf_counter() - t0
    t_jax, spread_jax, br = timeit(run, a.repeats)
    n_jax = int(br.n_points)
    ref = NumpyClutchHBM(a.harmonics, a.samples)
    t_np, spread_np, Y = timeit(lambda: ref.continuation(0.2, 2.5), a.numpy_repeats)
    n_np = len(Y)
    b = br.trim()
    same = n_np == n_jax and np.allclose(Y, np.asarray(b.y), atol=1e-8)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, numpy {np.__version__}")
    print(f"branch: K={a.harmonics}, N_t={a.samples}; hbmjax {n_jax} points, numpy {n_np} points, same branch: {same}")
    print(f"hbmjax first call (compile + run): {compile_s:.2f} s")
    print(f"hbmjax: median {t_jax:.3f} s (min {spread_jax[0]:.3f}, max {spread_jax[1]:.3f}) = {1e3 * t_jax / n_jax:.2f} ms/point")
    print(f"numpy : median {t_np:.3f} s (min {spread_np[0]:.3f}, max {spread_np[1]:.3f}) = {1e3 * t_np / n_np:.2f} ms/point")
    ratio = (t_np / n_np) / (t_jax / n_jax)
    print(f"speed-up per point (numpy / hbmjax): {ratio:.1f}x")
    return dict(points_jax=n_jax, points_numpy=n_np, same_branch=bool(same), compile_s=compile_s, jax_s=t_jax, numpy_s=t_np,
                sweep_speedup_vs_numpy=ratio, jax_ms_per_point=1e3 * t_jax / n_jax)


if __name__ == "__main__":
    main()

"""`hbmjax map` as a user runs it: the paper system over ζ 0.02–0.12 at the defaults (K = 25,
N_t = 4096), end to end in a fresh process, first with an empty compile cache, then again with
the cache that run left.

    python -m benchmarks.map [--range 0.02:0.12] [--repeats 1]

Prints the wall time of each run, the warm/cold ratio, the warm time of `--threads 1` (curves
followed in order on one thread) beside the default two threads, and the map's size (curves,
curve points, codim-2 points); checks that the warm run wrote the same curves and codim-2 points
(to 1e-9) and that `--threads 1` wrote the same curves.csv (exactly). Issue goal: ≤ 90 s on this 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _run(out: Path, cache: Path, rng: str, threads: int = 2) -> float:
    env = dict(os.environ, HBMJAX_CACHE_DIR=str(cache))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import sys; from hbmjax._cli import main; sys.exit(main(sys.argv[1:]))", "map", "--param", "zeta", "--range", rng,
                    "--threads", str(threads), "--out", str(out)], env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def main(argv=None):
    from hbmjax._io import read_csv

    p = argparse.ArgumentParser()
    p.add_argument("--range", default="0.02:0.12")
    p.add_argument("--repeats", type=int, default=1, help="warm runs (median)")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        cold = _run(d / "cold", d / "cache", a.range)
        warm_runs, serial_runs = [], []
        for i in range(a.repeats):  # alternating: the default (2 threads) and --threads 1
            warm_runs.append(_run(d / f"warm{i}", d / "cache", a.range))
            serial_runs.append(_run(d / f"serial{i}", d / "cache", a.range, threads=1))
        warm, serial = float(np.median(warm_runs)), float(np.median(serial_runs))
        c0, c1 = read_csv(d / "cold" / "curves.csv"), read_csv(d / "warm0" / "curves.csv")
        s0 = read_csv(d / "serial0" / "curves.csv")
        same_serial = len(s0["p"]) == len(c1["p"]) and all(np.array_equal(np.asarray(s0[k]), np.asarray(c1[k])) for k in s0)
        k0, k1 = read_csv(d / "cold" / "codim2.csv"), read_csv(d / "warm0" / "codim2.csv")
        same = (len(c0["p"]) == len(c1["p"]) and len(k0["p"]) == len(k1["p"])
                and np.allclose(c0["p"], c1["p"], rtol=0, atol=1e-9) and np.allclose(c0["wbar"], c1["wbar"], rtol=0, atol=1e-9)
                and np.allclose(k0["p"], k1["p"], rtol=0, atol=1e-9))
        n_curves = len(np.unique(c0["curve_id"]))
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; hbmjax map --param zeta --range {a.range} (defaults K=25, N_t=4096)")
    print(f"  cold (empty compile cache)  {cold:7.1f} s")
    print(f"  warm (median of {a.repeats})          {warm:7.1f} s   cold/warm {cold / warm:.2f}")
    print(f"  warm, --threads 1 (median of {a.repeats}) {serial:7.1f} s   1 thread / 2 threads {serial / warm:.2f}; same curves.csv: {same_serial}")
    print(f"  {n_curves} curves, {len(c0['p'])} curve points, {len(k0['p'])} codim-2 points; warm run equal to the cold one: {same}")
    print(f"  goal <= 90 s: cold {'met' if cold <= 90 else 'not met'}, warm {'met' if warm <= 90 else 'not met'}")


if __name__ == "__main__":
    main()

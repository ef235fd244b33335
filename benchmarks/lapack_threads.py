"""LAPACK threads: the Hill eigenvalue solve and a default `hbmjax sweep`'s stability with
SciPy's OpenBLAS single-threaded (what `hbmjax._threads` sets for the CLI) against its default
(a thread per core), side by side in alternating processes.

    python -m benchmarks.lapack_threads [--rounds 3]

Each process builds the Hill matrices of 16 points of the paper branch at the defaults (K = 25,
N_t = 4096, K_Hill = 50: 202 × 202) and times a vmapped `jnp.linalg.eigvals` over them (median
of 15 calls) and `hbmjax.stability` of the whole branch (median of 3).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

_CHILD = r"""
import json, time
import numpy as np, jax, jax.numpy as jnp
import hbmjax as hj
from hbmjax._stability import embed, hill_matrix
s = hj.paper_system(); hb = hj.HarmonicBalance(harmonics=25, samples=4096)
br = hj.continuation(s, 0.2, 2.5, hb=hb, detect=False).trim()
i = np.linspace(0, int(br.n_points) - 1, 16).astype(int)
hb_h = hj.HarmonicBalance(harmonics=50, samples=16384)
B = jax.jit(jax.vmap(lambda x, w: hill_matrix(embed(x, 25, 50, 1), w, s, hb_h)[0]))(jnp.asarray(br.theta_c[i]), jnp.asarray(br.wbar[i]))
eig = jax.jit(jax.vmap(jnp.linalg.eigvals)); jax.block_until_ready(eig(B))
def med(f, n):
    ts = []
    for _ in range(n):
        t = time.perf_counter(); jax.block_until_ready(f()); ts.append(time.perf_counter() - t)
    return float(np.median(ts))
t_eig = med(lambda: eig(B), 15) / 16
jax.block_until_ready(hj.stability(s, br).E_d)
t_st = med(lambda: hj.stability(s, br).E_d, 3)
print(json.dumps(dict(eig_ms=1e3 * t_eig, stability_s=t_st, points=int(br.n_points))))
"""


def _run(threads: str | None) -> dict:
    from hbmjax._threads import THREAD_VARS

    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    if threads is not None:
        env["OPENBLAS_NUM_THREADS"] = threads
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--rounds", type=int, default=3)
    a = p.parse_args(argv)
    rows = {"1": [], "default": []}
    for _ in range(a.rounds):
        rows["1"].append(_run("1"))
        rows["default"].append(_run(None))
    import numpy as np

    res = {}
    for k, r in rows.items():
        res[k] = dict(eig_ms=float(np.median([x["eig_ms"] for x in r])), stability_s=float(np.median([x["stability_s"] for x in r])))
        print(f"OpenBLAS threads {k:8s}: Hill eigenvalues {res[k]['eig_ms']:6.2f} ms per 202x202 matrix, "
              f"stability of the branch ({r[0]['points']} points) {res[k]['stability_s']:.2f} s  (median of {a.rounds} processes)")
    res["eig_default_over_single"] = res["default"]["eig_ms"] / res["1"]["eig_ms"]
    res["stability_default_over_single"] = res["default"]["stability_s"] / res["1"]["stability_s"]
    print(f"default / single-threaded: eigenvalues {res['eig_default_over_single']:.2f}x, stability {res['stability_default_over_single']:.2f}x")
    return res


if __name__ == "__main__":
    main()

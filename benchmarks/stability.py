"""Stability cost: hbmjax's Hill eigenvalues vs numpy.linalg.eigvals on the same matrices, and
the monodromy path vs Hill per point.

    python -m benchmarks.stability [--harmonics 20 --samples 2048 --repeats 3]

Branch: the paper up-sweep at K, N_t. Hill: the vmapped `jnp.linalg.eigvals` of all B
matrices of the branch (K_Hill = K) vs a NumPy loop of `numpy.linalg.eigvals` over the same
matrices (built once, outside the timing). Monodromy: 4th-order Magnus, 4 N_t intervals,
vmapped over the branch. Medians of repeats; BLAS threads as set in the environment.
"""

import argparse
import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import hbmjax as hj
from benchmarks._timing import median_time
from hbmjax._stability import hill_matrix, monodromy


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--harmonics", type=int, default=20)
    p.add_argument("--samples", type=int, default=2048)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    s = hj.paper_system()
    hb = hj.HarmonicBalance(harmonics=a.harmonics, samples=a.samples)
    br = hj.continuation(s, 0.2, 2.5, hb=hb).trim()
    X, W = jnp.asarray(br.theta_c), jnp.asarray(br.wbar)
    P = X.shape[0]
    Bs = eqx.filter_jit(jax.vmap(lambda x, w: hill_matrix(x, w, s, hb)[0]))(X, W)
    Bn = np.asarray(Bs)
    eig_j = jax.jit(jax.vmap(jnp.linalg.eigvals))
    eig_j(Bs).block_until_ready()
    tj = median_time(lambda: eig_j(Bs), a.repeats)
    tn = median_time(lambda: [np.linalg.eigvals(B) for B in Bn], a.repeats)
    mono = eqx.filter_jit(jax.vmap(lambda x, w: monodromy(x, w, s, hb)[0]))
    mono(X, W).block_until_ready()
    tm = median_time(lambda: mono(X, W), a.repeats)
    print(f"branch K={hb.K}, N_t={hb.N_t}: {P} points; Hill matrices {Bn.shape[1]}x{Bn.shape[2]}; OMP/OPENBLAS threads: "
          f"{os.environ.get('OMP_NUM_THREADS', 'default')}/{os.environ.get('OPENBLAS_NUM_THREADS', 'default')}")
    print(f"Hill eigenvalues, hbmjax (vmapped jnp.linalg.eigvals): median {tj[0]:.3f} s ({1e3 * tj[0] / P:.2f} ms/point)")
    print(f"Hill eigenvalues, numpy.linalg.eigvals loop:            median {tn[0]:.3f} s ({1e3 * tn[0] / P:.2f} ms/point)")
    print(f"ratio hbmjax / numpy: {tj[0] / tn[0]:.2f}  (goal <= 1.5)")
    print(f"monodromy (Magnus, {4 * hb.N_t} intervals), vmapped: median {tm[0]:.3f} s ({1e3 * tm[0] / P:.3f} ms/point)")
    print(f"Hill eigenvalues / monodromy per point: {tj[0] / tm[0]:.1f}x  (goal >= 20)")
    # at equal accuracy: Hill needs K_Hill = 80 with 16384 samples to match the monodromy
    # multipliers to 1e-3 on this branch (tests/test_multipliers.py)
    from hbmjax._stability import stability

    sub = slice(0, P, max(1, P // 12))
    stability(s, X[sub], W[sub], hb=hb, K_hill=80, N_hill=16384).stable.block_until_ready()
    th = median_time(lambda: stability(s, X[sub], W[sub], hb=hb, K_hill=80, N_hill=16384).exponents, a.repeats)
    n_sub = X[sub].shape[0]
    print(f"Hill at K_Hill = 80, N_hill = 16384 (matrices 322x322), full stability call: {1e3 * th[0] / n_sub:.1f} ms/point "
          f"= {th[0] / n_sub / (tm[0] / P):.1f}x the monodromy")
    return dict(hill_vs_numpy=tj[0] / tn[0], hill_over_monodromy=tj[0] / tm[0], hill80_over_monodromy=th[0] / n_sub / (tm[0] / P))


if __name__ == "__main__":
    main()

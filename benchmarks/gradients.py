"""Gradient of a 50-point frequency response w.r.t. every System parameter: implicit-function
reverse mode vs one forward solve of the same points, and vs central finite differences.

    python -m benchmarks.gradients [--harmonics 25 --samples 4096 --repeats 5]

Forward: Newton from a branch's points (perturbed by 1e-6 so that every solve iterates) for all
50 ω̄, vmapped. Gradient: d(Σ RMS_i)/d(system) by `jax.grad` through the same solves (each
adds one transposed solve). FD: 2 forward solves per scalar parameter. Medians of repeats.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

import hbmjax as hj
from benchmarks._timing import median_time
from hbmjax._implicit import solution


def run(harmonics=25, samples=4096, repeats=5):
    hb = hj.HarmonicBalance(harmonics=harmonics, samples=samples)
    s = hj.paper_system()
    b = hj.continuation(s, 0.3, 1.6, hb=hb).trim()
    idx = np.linspace(0, int(b.n_points) - 1, 50).astype(int)
    W = jnp.asarray(b.wbar)[idx]
    G = jnp.asarray(b.theta_c)[idx] * (1 + 1e-6)
    total = lambda sy: jnp.sum(hb.rms(jax.vmap(lambda w, g: solution(sy, w, g, hb=hb))(W, G), 1)[:, 0])
    fwd = jax.jit(total)
    grd = jax.jit(jax.grad(total))
    fwd(s).block_until_ready()
    jax.block_until_ready(grd(s))
    tf = median_time(lambda: fwd(s), repeats)
    tg = median_time(lambda: grd(s), repeats)
    n_par = sum(int(np.size(l)) for l in jax.tree_util.tree_leaves(s))
    return dict(points=50, K=harmonics, N_t=samples, n_parameters=n_par, forward_s=tf[0], gradient_s=tg[0],
                gradient_over_forward=tg[0] / tf[0], fd_s_estimate=2 * n_par * tf[0],
                fd_over_gradient=2 * n_par * tf[0] / tg[0])


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--harmonics", type=int, default=25)
    p.add_argument("--samples", type=int, default=4096)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args(argv)
    r = run(a.harmonics, a.samples, a.repeats)
    print(f"50 points, K = {a.harmonics}, N_t = {a.samples}, {r['n_parameters']} scalar parameters (every System leaf)")
    print(f"forward solve of the 50 points : median {1e3 * r['forward_s']:.1f} ms")
    print(f"gradient (IFT, reverse mode)   : median {1e3 * r['gradient_s']:.1f} ms -> {r['gradient_over_forward']:.2f}x the forward solve (goal <= 3)")
    print(f"central finite differences     : 2 x {r['n_parameters']} forward solves = {1e3 * r['fd_s_estimate']:.0f} ms -> "
          f"{r['fd_over_gradient']:.0f}x the gradient (goal >= 10)")
    return r


if __name__ == "__main__":
    main()

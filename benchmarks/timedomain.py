"""Time-domain bifurcation diagram: hbmjax (diffrax Dopri8) vs a SciPy solve_ivp (DOP853) loop.

    python -m benchmarks.timedomain [--n 100 --periods 200 --keep 50 --scipy-subset 5]

Both integrate the paper system over an up-sweep of n frequencies in ω̄ ∈ [0.95, 1.06], with
`periods` transient and `keep` kept forcing periods each, the end state carried over, rtol 1e-10,
atol 1e-12. SciPy (scalar RHS with math.tanh, the fastest scalar form) is timed on a subset of
the frequencies and scaled to n. Also times the vmapped grid mode (all frequencies at once).
"""

import argparse
import math
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

import hbmjax as hj
from hbmjax._timedomain import _sim, _sim_grid


def scalar_torque(th, thd, k=(10.1, 61.8, 595.8, 1838.0), H=(0.98, 1.96, 19.6, 26.5), pp=(0.05, 0.16, 0.30), pn=(0.04, 0.05, 0.09)):
    s = math.tanh(0.1 * thd)
    T = k[0] * th + H[3] / 2 * s
    for i in range(3):
        xp, xn = th - pp[i], th + pn[i]
        tp, tn = math.tanh(1e3 * xp), math.tanh(1e3 * xn)
        T += 0.5 * (k[i + 1] - k[i]) * (xp * (tp + 1) - xn * (tn - 1)) + (H[i + 1] - H[i]) / 4 * (tp * (1 + s) + tn * (1 - s))
    return T


def scipy_run(wbars, periods, keep, samples=64):
    y = [0.0, 0.0]
    for wb in wbars:
        w = wb * math.sqrt(1838.0 / 0.138)
        T = 2 * math.pi / w
        rhs = lambda t, z: [z[1], (251.5 * math.cos(w * t - 1.93) - 1.59 * z[1] - scalar_torque(z[0], z[1])) / 0.138]
        t_eval = T * periods + T * np.arange(keep * samples + 1) / samples
        sol = solve_ivp(rhs, (0, t_eval[-1]), y, method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
        y = list(sol.y[:, -1])


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--periods", type=int, default=200)
    p.add_argument("--keep", type=int, default=50)
    p.add_argument("--scipy-subset", type=int, default=5)
    a = p.parse_args(argv)
    s = hj.paper_system()
    W = np.linspace(0.95, 1.06, a.n)
    kw = dict(transient=a.periods, keep=a.keep)
    jax.block_until_ready(_sim(s, jnp.asarray(W[0]), jnp.zeros(2), **kw)["rms"])  # compile

    def sweep():
        y = jnp.zeros(2)
        for w in W:
            r = _sim(s, jnp.asarray(w), y, **kw)
            y = r["y_end"]
        return jax.block_until_ready(y)

    t = time.perf_counter()
    sweep()
    t_jax = time.perf_counter() - t
    sub = W[:: max(1, a.n // a.scipy_subset)][: a.scipy_subset]
    t = time.perf_counter()
    scipy_run(sub, a.periods, a.keep)
    t_sp = (time.perf_counter() - t) * a.n / len(sub)
    YY = jnp.zeros((a.n, 2))
    jax.block_until_ready(_sim_grid(s, jnp.asarray(W), YY, **kw)["rms"])
    t = time.perf_counter()
    jax.block_until_ready(_sim_grid(s, jnp.asarray(W), YY, **kw)["rms"])
    t_grid = time.perf_counter() - t
    print(f"{a.n} frequencies x ({a.periods} + {a.keep}) periods, rtol 1e-10")
    print(f"hbmjax sweep (sequential, end state carried): {t_jax:.1f} s")
    print(f"hbmjax grid (vmapped, all from rest):         {t_grid:.1f} s")
    print(f"SciPy DOP853 loop (timed on {len(sub)} frequencies, scaled): {t_sp:.1f} s")
    print(f"speed-up sweep: {t_sp / t_jax:.1f}x, grid: {t_sp / t_grid:.1f}x  (goal >= 20)")
    return dict(timedomain_sweep_speedup=t_sp / t_jax, timedomain_grid_speedup=t_sp / t_grid)


if __name__ == "__main__":
    main()

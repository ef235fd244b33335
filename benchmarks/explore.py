"""`explore`: what it finds against how hard it looks, how long the command takes, and the
multistart integration against SciPy.

    python -m benchmarks.explore [--part speed|effort|scipy|all] [--out benchmarks/results/explore.json]

speed: `hbmjax explore --wmin 1.0 --wmax 1.6` (twice: a first run, then with the user's compile
    cache warm) and `--wmin 0.2 --wmax 2.5` (once, after them) of the paper system at the
    defaults, each as a user runs it (a fresh process), with the seconds of each route from effort.json.
effort: families found (and the ω̄ ranges they cover) on 1.0–1.6 against the search effort, one
    setting changed from the defaults (grid 0.05, 16 starts, 8 guesses) at a time: grid 0.1,
    0.025; starts 8, 32; the frequency route off, and 16 guesses.
scipy: time-domain multistart per trajectory: one vmapped diffrax call of 64 runs (200 + 14
    forcing periods, rtol 1e-10, atol 1e-12, the explore settings) against SciPy DOP853 at the
    same tolerances on 4 of them, side by side; the ratio of seconds per trajectory.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from scipy.integrate import solve_ivp

import hbmjax as hj
from hbmjax._timedomain import simulate_many


def _cli(args, env=None):
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "hbmjax._cli", *args], capture_output=True, text=True, env=env)
    if r.returncode:
        raise RuntimeError(r.stderr[-2000:])
    return time.perf_counter() - t, r.stdout


def speed():
    out = {}
    tmp = tempfile.mkdtemp(prefix="hbmjax-explore-")
    for lo, hi, repeats in ((1.0, 1.6, 2), (0.2, 2.5, 1)):
        key = f"{lo}-{hi}"
        runs = []
        for i in range(repeats):  # the first fills the compile cache (as a user's first run); a second is the user's wait
            d = os.path.join(tmp, f"{key}-{i}")
            t, text = _cli(["explore", "--wmin", str(lo), "--wmax", str(hi), "--out", d])
            with open(os.path.join(d, "effort.json")) as f:
                e = json.load(f)
            runs.append(dict(wall_s=t, **{k: e[k] for k in e if k.startswith("seconds")}, families=e["families"], summary=text.splitlines()))
            print(f"[explore] {key} run {i}: {t:.0f} s, {e['families']} families", file=sys.stderr, flush=True)
        out[key] = dict(first=runs[0], warm=runs[-1])
    return out


def _found(ex):
    return sorted((f.eta, f.kind, round(float(f.wbar.min()), 3), round(float(f.wbar.max()), 3)) for f in ex.families)


def effort():
    s = hj.paper_system()
    rows = []
    settings = ([dict(grid=g) for g in (0.1, 0.05, 0.025)] + [dict(starts=m) for m in (8, 32)]
                + [dict(guesses=0), dict(guesses=16)])
    for kw in settings:
        t = time.perf_counter()
        ex = hj.explore(s, (1.0, 1.6), **kw)
        rows.append(dict(settings=kw, seconds=time.perf_counter() - t, families=_found(ex),
                         effort={k: v for k, v in ex.effort.items() if not isinstance(v, dict)}))
        print(f"[explore] {kw}: {len(ex.families)} families in {rows[-1]['seconds']:.0f} s: {rows[-1]['families']}", file=sys.stderr,
              flush=True)
    return rows


def scipy_ratio(n=64, transient=200, keep=14, n_scipy=4):
    s = hj.paper_system()
    rng = np.random.default_rng(0)
    W = np.repeat(np.linspace(1.2, 1.35, n // 16), 16)
    Y = np.c_[rng.uniform(-0.3, 0.4, n), rng.uniform(-25, 25, n)]
    simulate_many(s, W, Y, transient=transient, keep=keep, samples_per_period=16)["ok"].block_until_ready()  # compile
    ts = []
    for _ in range(3):
        t = time.perf_counter()
        simulate_many(s, W, Y * 0.99, transient=transient, keep=keep, samples_per_period=16)["ok"].block_until_ready()
        ts.append(time.perf_counter() - t)
    t_jax = float(np.median(ts)) / n

    from benchmarks.timedomain import scalar_torque

    tsp = []
    for i in range(n_scipy):
        w = W[i * (n // n_scipy)] * math.sqrt(1838.0 / 0.138)
        T = 2 * math.pi / w
        rhs = lambda t, z: [z[1], (251.5 * math.cos(w * t - 1.93) - 1.59 * z[1] - scalar_torque(z[0], z[1])) / 0.138]
        t_eval = T * transient + T * np.arange(keep * 16 + 1) / 16
        t = time.perf_counter()
        solve_ivp(rhs, (0, t_eval[-1]), Y[i * (n // n_scipy)], method="DOP853", rtol=1e-10, atol=1e-12, t_eval=t_eval)
        tsp.append(time.perf_counter() - t)
    t_sp = float(np.median(tsp))
    return dict(trajectories=n, periods=transient + keep, jax_s_per_trajectory=t_jax, scipy_s_per_trajectory=t_sp, ratio=t_sp / t_jax)


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--part", choices=("speed", "effort", "scipy", "all"), default="all")
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "explore.json"))
    a = p.parse_args(argv)
    res = {}
    if os.path.exists(a.out):
        with open(a.out) as f:
            res = json.load(f)
    parts = ("scipy", "effort", "speed") if a.part == "all" else (a.part,)
    for part in parts:
        res[part] = dict(scipy=scipy_ratio, effort=effort, speed=speed)[part]()
        with open(a.out + ".tmp", "w") as f:
            json.dump(res, f, indent=1, default=float)
        os.replace(a.out + ".tmp", a.out)
    print(json.dumps({k: res[k] for k in parts}, indent=1, default=float)[:6000])
    return res


if __name__ == "__main__":
    main()

"""Studies end to end, as a user runs them: the `hbmjax` command in a fresh process, compile
included, with the persistent compilation cache cold (a new folder) or warm (the same folder again).

    python -m benchmarks.studies [--quick] [--out benchmarks/results/studies.json]

Measured side by side in one run (defaults K = 25, N_t = 4096, stability with Hill unless said):
    sweep_cli_cold_s, sweep_cli_warm_s   `hbmjax sweep`
    batch_workers_speedup                16 ζ in 0.02-0.2: --workers 1 over --workers 2 (wall)
    batch_vs_loop                        a loop of single-ζ `continuation` + `stability` calls in one
                                         process (same cache) over the 2-worker batch
    batch64_s, batch64_cold_s            `hbmjax batch --zeta 0.02:0.2:64`, warm and cold
    batch64_nohill_s                     the same with --no-hill (warm)
    batch_loaded_over_quiet              16 ζ on 2 workers while one busy process shares the machine
    batch_peak_rss_gb                    peak resident memory of client + workers together (64 ζ, warm)
The machine is shared and noisy: one run each (these take minutes), ratios from adjacent runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

LOOP = r"""
import sys, time
import numpy as np
from hbmjax._cache import enable_compilation_cache
enable_compilation_cache()
import hbmjax as hj
t0 = time.perf_counter()
lo, hi, n, K, N = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5])
hb = hj.HarmonicBalance(harmonics=K, samples=N)
guess = None
for z in np.linspace(hi, lo, n):  # from heavy to light damping, each branch's first point guesses the next
    s = hj.paper_system(zeta=z)
    b = hj.continuation(s, 0.2, 2.5, hb=hb, guess=guess).trim()
    if int(b.n_points) == 0:  # the guess from a far damping ratio missed: start as the CLI does
        b = hj.continuation(s, 0.2, 2.5, hb=hb).trim()
    guess = np.asarray(b.theta_c[0])
    hj.stability(s, b)
print(time.perf_counter() - t0)
"""


def _tree_rss(p) -> int:
    try:
        procs = [p] + p.children(recursive=True)
    except Exception:  # noqa: BLE001 (the process is gone)
        return 0
    total = 0
    for q in procs:
        try:
            total += q.memory_info().rss
        except Exception:  # noqa: BLE001
            pass
    return total


def run(cmd, cache, *, busy=False):
    """Wall time (s) and peak RSS of the process tree (bytes) of one command."""
    import psutil

    env = dict(os.environ, HBMJAX_CACHE_DIR=cache, MPLBACKEND="Agg")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if busy else None
    try:
        t0 = time.perf_counter()
        p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        pp = psutil.Process(p.pid)
        peak = 0
        while p.poll() is None:
            peak = max(peak, _tree_rss(pp))
            time.sleep(0.1)
        wall = time.perf_counter() - t0
        out = p.stdout.read()
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}):\n{out[-3000:]}")
    return wall, peak, out


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="K = 10, N_t = 512 and fewer ζ (minutes less; not the goals' setting)")
    ap.add_argument("--smoke", action="store_true", help="K = 8, N_t = 256, 2 ζ: does it run (not a measurement; not written)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "studies.json"))
    a = ap.parse_args(argv)
    K, N = (8, 256) if a.smoke else (10, 512) if a.quick else (25, 4096)
    n64 = 2 if a.smoke else 16 if a.quick else 64
    n16 = 2 if a.smoke else 16
    disc = ["--harmonics", str(K), "--samples", str(N)]
    hj = [sys.executable, "-m", "hbmjax._cli"]
    tmp = tempfile.mkdtemp(prefix="hbmjax-bench-")
    cold, warm = os.path.join(tmp, "cache-cold"), os.path.join(tmp, "cache")
    if a.smoke and os.environ.get("JAX_COMPILATION_CACHE_DIR"):  # not a measurement: one cache kept between runs
        cold = warm = os.path.join(os.path.dirname(os.environ["JAX_COMPILATION_CACHE_DIR"].rstrip("/")), "smoke-studies")
    out = lambda name: ["--out", os.path.join(tmp, name)]
    r = dict(K=K, N_t=N, cores=os.cpu_count(), quick=a.quick)

    def say(msg):
        print(f"[studies] {msg}", file=sys.stderr, flush=True)

    say("hbmjax sweep, cold then warm")
    r["sweep_cli_cold_s"] = run(hj + ["sweep", *disc] + out("s0"), cold)[0]
    # --smoke: one cache kept between runs, so the "cold" run is warm already and is not run twice (not a measurement)
    r["sweep_cli_warm_s"] = r["sweep_cli_cold_s"] if a.smoke else min(run(hj + ["sweep", *disc] + out(f"s{i}"), cold)[0] for i in (1, 2))
    r["sweep_warm_speedup"] = r["sweep_cli_cold_s"] / r["sweep_cli_warm_s"]

    say(f"hbmjax batch --zeta 0.02:0.2:{n64}, cold, warm, --no-hill")
    if not a.smoke:  # first, into the empty cache (with --smoke the cache is warm: the run below stands for both)
        r["batch64_cold_s"] = run(hj + ["batch", "--zeta", f"0.02:0.2:{n64}", *disc] + out("b0"), warm)[0]
    t, rss, _ = run(hj + ["batch", "--zeta", f"0.02:0.2:{n64}", *disc] + out("b1"), warm)
    r.setdefault("batch64_cold_s", t)
    r["batch64_s"], r["batch_peak_rss_gb"] = t, rss / 1e9
    r["batch64_nohill_s"] = run(hj + ["batch", "--zeta", f"0.02:0.2:{n64}", "--no-hill", *disc] + out("b2"), warm)[0]

    say(f"{n16} zeta: 1 worker, 2 workers, 2 workers under load, loop of single calls")
    z16 = f"0.02:0.2:{n16}"
    r["batch16_w1_s"] = run(hj + ["batch", "--zeta", z16, "--workers", "1", *disc] + out("c1"), warm)[0]
    if a.smoke and n16 == n64 and os.cpu_count() == 2:  # the same command as batch64's warm run: not run twice
        r["batch16_w2_s"] = r["batch64_s"]
    else:
        r["batch16_w2_s"] = run(hj + ["batch", "--zeta", z16, "--workers", "2", *disc] + out("c2"), warm)[0]
    # --smoke: the same command as batch16_w2 (the busy neighbour changes the timing, not what runs)
    r["batch16_w2_loaded_s"] = (r["batch16_w2_s"] if a.smoke else
                                run(hj + ["batch", "--zeta", z16, "--workers", "2", *disc] + out("c3"), warm, busy=True)[0])
    t_loop, _, text = run([sys.executable, "-c", LOOP, "0.02", "0.2", str(n16), str(K), str(N)], warm)
    r["loop16_s"] = t_loop
    r["batch_workers_speedup"] = r["batch16_w1_s"] / r["batch16_w2_s"]
    r["batch_vs_loop"] = r["loop16_s"] / r["batch16_w2_s"]
    r["batch_loaded_over_quiet"] = r["batch16_w2_loaded_s"] / r["batch16_w2_s"]

    goals = dict(sweep_cli_warm_s="<= 6", sweep_cli_cold_s="<= 15", batch_workers_speedup=">= 1.7", batch_vs_loop=">= 1.0",
                 batch64_s="<= 90", batch64_cold_s="<= 120", batch64_nohill_s="<= 45", batch_loaded_over_quiet="<= 2.5",
                 batch_peak_rss_gb="<= 2")
    r["goals"] = goals
    print(f"\n{'key':26s} {'measured':>10s}   goal  (K = {K}, N_t = {N}{', --quick' if a.quick else ''})")
    for k, g in goals.items():
        print(f"{k:26s} {r[k]:10.3g}   {g}")
    if a.smoke:  # not a measurement: never over the results
        return r
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out + ".tmp", "w") as f:
        json.dump(r, f, indent=1)
    os.replace(a.out + ".tmp", a.out)
    return r


if __name__ == "__main__":
    main()

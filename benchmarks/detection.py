"""Cost of bifurcation detection in the continuation (issue 20), side by side in one run.

    python -m benchmarks.detection [--repeats 3] [--harmonics 25 --samples 4096] [--zeta 0.0499]

Times, after compilation (medians of repeats): the plain continuation + stability of its stored
points, and the continuation with detection + stability of its stored points, on the paper
branch (ω̄ 0.2..2.5). Prints points, rejected steps, bifurcation points found and the ratio.
"""

from __future__ import annotations

import argparse
import json

import jax

import hbmjax as hj
from benchmarks._timing import median_time


def run(repeats=3, harmonics=25, samples=4096, zeta=None):
    s = hj.paper_system() if zeta is None else hj.paper_system(zeta=zeta)
    hb = hj.HarmonicBalance(harmonics=harmonics, samples=samples)
    res = dict(harmonics=harmonics, samples=samples, zeta=float(s.zeta), repeats=repeats)
    for det in (False, True):
        cont = lambda: hj.continuation(s, 0.2, 2.5, hb=hb, detect=det).trim()
        b = cont()
        jax.block_until_ready(hj.stability(s, b).multipliers)  # compile both
        t_c, _, b = median_time(cont, repeats)
        t_s, _, st = median_time(lambda: hj.stability(s, b), repeats)
        bps = hj.bifurcation_points(s, b, st)
        key = "detect" if det else "plain"
        res[key] = dict(continuation_s=t_c, stability_s=t_s, total_s=t_c + t_s, points=int(b.n_points),
                        rejected=int(b.n_rejected), bifurcation_points=len(bps),
                        period_doublings=sum(p["type_floquet"] == "period-doubling" for p in bps))
    res["detect_over_plain"] = res["detect"]["total_s"] / res["plain"]["total_s"]
    res["continuation_detect_over_plain"] = res["detect"]["continuation_s"] / res["plain"]["continuation_s"]
    return res


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--harmonics", type=int, default=25)
    p.add_argument("--samples", type=int, default=4096)
    p.add_argument("--zeta", type=float, default=None)
    a = p.parse_args(argv)
    print(json.dumps(run(a.repeats, a.harmonics, a.samples, a.zeta), indent=1))


if __name__ == "__main__":
    main()

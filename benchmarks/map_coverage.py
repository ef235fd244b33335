"""How much of what independent branches find lies on the regime map's curves (issue 16's first
acceptance item, on the whole paper map rather than one curve).

    python -m benchmarks.map_coverage [--range 0.02:0.12] [--zeta 0.025:0.115:10] [--seeds 0.045]

Computes `regime_map` of the paper system in ζ at the defaults (K = 25, N_t = 4096), then at each
ζ of --zeta an independent branch (`continuation` over ω̄ 0.2–2.5 + `bifurcation_points`), and
checks every located fold and period doubling of those branches against the map's curves of its
kind re-solved at that ζ (`resolve_at`): on a curve if |Δω̄| ≤ 1e-5. Prints the count and each
point that is not on a curve (with the distance to the nearest). A correctness check, not a timing.
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv=None):
    import hbmjax as hj
    from hbmjax._cli import parse_values
    from hbmjax._curves import FOLD, PD, resolve_at

    p = argparse.ArgumentParser()
    p.add_argument("--range", default="0.02:0.12")
    p.add_argument("--zeta", default="0.025:0.115:10", help="start:stop:count of the independent branches")
    p.add_argument("--seeds", default="", help="comma-separated zeta values passed to regime_map(seeds=...)")
    a = p.parse_args(argv)
    hj.enable_compilation_cache()
    lo, hi = (float(v) for v in a.range.split(":"))
    z0, z1, nz = a.zeta.split(":")
    s, hb = hj.paper_system(), hj.HarmonicBalance()
    seeds = tuple(float(v) for v in parse_values("--seeds", a.seeds)) if a.seeds else ()
    m = hj.regime_map(s, "zeta", (lo, hi), seeds=seeds)
    total = on = 0
    missed = []
    for z in np.linspace(float(z0), float(z1), int(nz)):
        sz = hj.paper_system(zeta=float(z))
        b = hj.continuation(sz, 0.2, 2.5, hb=hb).trim()
        pts = [q for q in hj.bifurcation_points(sz, b) if q["type_floquet"] in (FOLD, PD) and q.get("located", False)]
        curve_w = {FOLD: [], PD: []}
        for cv in m.curves:
            curve_w[cv.kind] += [r["wbar"] for r in resolve_at(s, cv, float(z), "zeta", hb=hb) if r["converged"]]
        for q in pts:
            d = min([abs(q["wbar"] - w) for w in curve_w[q["type_floquet"]]] or [np.inf])
            total += 1
            on += d <= 1e-5
            if d > 1e-5:
                missed.append(f"  zeta {z:.4f}: {q['type_floquet']} at wbar {q['wbar']:.6f} (nearest curve {d:.1e})")
    print(f"regime map of the paper system, zeta {a.range}, seeds {seeds}: {len(m.curves)} curves; independent branches at zeta {a.zeta}")
    print(f"  {on} of {total} located folds and period doublings lie on the map's curves to 1e-5 in wbar")
    print("\n".join(missed))


if __name__ == "__main__":
    main()

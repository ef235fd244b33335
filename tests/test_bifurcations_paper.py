"""Bifurcation points of the default paper branch are real: re-solved at the located point,
|1 + mu| < 1e-6 at a period doubling and |t_omega| < 1e-6 at a fold."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hbmjax as hj
from hbmjax._bifurcations import bifurcation_points
from hbmjax._stability import stability

# the session fixture paper_branch (K = 25, N_t = 4096, ~25 s) once per run, not once per xdist worker
pytestmark = pytest.mark.xdist_group("paper_branch")


@pytest.mark.slow
def test_located_points_are_real_and_never_neimark_sacker(paper_branch):
    s, br, st = paper_branch
    bps = bifurcation_points(s, br, st)
    kinds = [b["type_floquet"] for b in bps]
    residual = jax.jit(lambda y: br.hb.residual(y[:-1], y[-1], s))  # one program, not one per primitive
    assert "period-doubling" in kinds and "saddle-node" in kinds
    assert "neimark-sacker" not in kinds
    for b in bps:
        assert b["located"], b["wbar"]
        # the located point is a converged solution of the HBM equations
        r = np.max(np.abs(np.asarray(residual(jnp.asarray(b["y"])))))
        assert r < 1e-9
        i = b["index"]
        # between its two stored points along the branch (pseudo-arclength from point i); at a
        # fold the located wbar is the extremum and may lie outside the two stored wbar
        Y, T = np.asarray(br.y), np.asarray(br.tangent)
        arc = T[i] @ (b["y"] - Y[i])
        assert -1e-12 <= arc <= T[i] @ (Y[i + 1] - Y[i]) + 1e-12
        if b["type_floquet"] == "period-doubling":
            assert np.min(np.abs(1 + b["multipliers"])) < 1e-6
        if b["type_floquet"] == "saddle-node":
            assert abs(b["tangent"][-1]) < 1e-6
    # the paper branch has 10 folds (two S-loops 1e-4 and 2e-5 wide at wbar 0.2708 and 0.4084,
    # issue 19); detection (on by default) passes all of them. A fold next to a period doubling
    # (0.2709 / 0.27082) is classed a branch point (a multiplier at +1 where t_wbar is small).
    folds = lambda pts: sum(r["type_floquet"] in ("saddle-node", "branch-point") for r in pts)
    assert folds(bps) == 10
    # ... and keeps every point the plain continuation finds, located as before (the plain
    # step control passes the S-loop at 0.2708 but steps over the one at 0.4084)
    plain = hj.continuation(s, 0.2, 2.5, detect=False).trim()
    ref = bifurcation_points(s, plain, stability(s, plain))
    assert len(ref) == 12 and folds(ref) == 8
    for r in ref:
        assert min(abs(b["wbar"] - r["wbar"]) for b in bps if b["type_floquet"] == r["type_floquet"]) < 1e-6, r["wbar"]

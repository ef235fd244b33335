r"""Locating events between two stored branch points by re-solving there (docs/model.md §6).

Between stored points y_i and y_{i+1} the branch is parametrised by the pseudo-arclength
s = t_iᵀ (y − y_i); each evaluation solves [ε(y); t_iᵀ(y − y_i) − s] = 0 by Newton and
evaluates a scalar test function g(y, t(y)) there. The root of g in s is found by the Illinois
variant of regula falsi (superlinear, keeps a bracket). Test functions used by the project:
the ω̄-component of the unit tangent (folds) and, in `_stability`, det(Φ ∓ I) (μ = ±1).
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp
import numpy as np

from . import _programs as programs
from ._continuation import Branch, bordered_solve
from ._corrector import SUCCESS
from ._residual import HarmonicBalance, _set_frequency
from ._system import System


@programs.jit
def _point_on_segment(system, hb, setter, wbar_fixed, y_i, t_i, s, guess, tol, max_iter):
    """Solve the branch point at pseudo-arclength s from y_i along the unit t_i, i.e.
    t_iᵀ(y − y_i) = s; return (y, t, ok, r) with t oriented like t_i."""
    z, r, _, res, t, _ = bordered_solve(hb, setter, system, wbar_fixed, t_i, y_i + s * t_i, guess, tol=tol, max_iter=max_iter)
    return z, t, res == SUCCESS, r


def fold_test(y, t):
    """Fold test function: the λ (ω̄) component of the unit tangent."""
    return t[-1]


def locate_on_segment(
    system: System,
    branch: Branch,
    i: int,
    test: Callable = fold_test,
    *,
    setter=_set_frequency,
    wbar_fixed: float = 0.0,
    tol: float = 1e-10,
    xtol: float = 1e-13,
    gtol: float = 1e-10,
    max_evals: int = 40,
):
    """Root of `test(y, t)` between stored points i and i+1 of `branch` (a sign change there).

    Arguments:
        system, branch: as continued; i: index of the left point (0 <= i < n_points − 1).
        test: scalar function of the re-solved point y (N+1,) and its unit tangent t (N+1,).
        tol: Newton tolerance of each re-solve (scaled ‖ε‖∞, rad).
        xtol: stop when the bracket in s is narrower than this. gtol: stop when |g| < gtol.

    Returns dict(y, tangent, s, g, converged, evals). `converged` is False if a re-solve failed
    or no sign change brackets the root.
    """
    hb: HarmonicBalance = branch.hb
    Y = np.asarray(branch.y)
    Tg = np.asarray(branch.tangent)
    y_i, t_i, y_j = jnp.asarray(Y[i]), jnp.asarray(Tg[i]), jnp.asarray(Y[i + 1])
    f64 = lambda v: jnp.asarray(v, jnp.float64)

    def evaluate(s, guess):
        z, t, ok, r = _point_on_segment(system, hb, setter, f64(wbar_fixed), y_i, t_i, f64(s), guess, f64(tol), jnp.asarray(30))
        return z, t, bool(ok), float(test(z, t))

    a, b = 0.0, float(t_i @ (y_j - y_i))
    za, ta, oka, ga = evaluate(a, y_i)
    zb, tb, okb, gb = evaluate(b, y_j)
    evals = 2
    if not (oka and okb) or ga * gb > 0:
        return dict(y=np.asarray(za), tangent=np.asarray(ta), s=a, g=ga, converged=False, evals=evals)
    if abs(ga) < gtol:
        return dict(y=np.asarray(za), tangent=np.asarray(ta), s=a, g=ga, converged=True, evals=evals)
    if abs(gb) < gtol:
        return dict(y=np.asarray(zb), tangent=np.asarray(tb), s=b, g=gb, converged=True, evals=evals)
    best = (za, ta, a, ga)
    while evals < max_evals:
        s = (a * gb - b * ga) / (gb - ga)
        z, t, ok, g = evaluate(s, za + (zb - za) * ((s - a) / (b - a)))
        evals += 1
        if not ok:
            return dict(y=np.asarray(z), tangent=np.asarray(t), s=s, g=g, converged=False, evals=evals)
        best = (z, t, s, g)
        if abs(g) < gtol or abs(b - a) < xtol:
            break
        if g * gb < 0:
            a, za, ga = b, zb, gb
            b, zb, gb = s, z, g
        else:
            b, zb, gb = s, z, g
            ga *= 0.5  # Illinois: halve the retained end so regula falsi keeps converging
    z, t, s, g = best
    return dict(y=np.asarray(z), tangent=np.asarray(t), s=s, g=g, converged=abs(g) < max(gtol, 1e-6), evals=evals)


def locate_folds(system: System, branch: Branch, **kw) -> list[dict]:
    """All folds (saddle-nodes in λ) of a branch: sign changes of the tangent's λ-component,
    each located by `locate_on_segment`. Returns a list of dicts with `index` (left point),
    `y`, `wbar` (= λ for frequency continuation), `tangent`, `converged`."""
    Tg = np.asarray(branch.tangent)[: int(branch.n_points), -1]
    out = []
    for i in np.nonzero(np.sign(Tg[:-1]) * np.sign(Tg[1:]) < 0)[0]:
        r = locate_on_segment(system, branch, int(i), fold_test, **kw)
        r["index"] = int(i)
        r["lam"] = float(r["y"][-1])
        out.append(r)
    return out

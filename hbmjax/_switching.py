r"""Branch switching at a period doubling (docs/model.md §6): from a PD point of an η = 1 branch to the
period-2 branch, continued with η = 2.

The T-periodic solution is re-expressed in harmonics of ω/2 (its harmonics k become 2k). At the
PD point J^(η=2) is singular with a null vector φ of odd harmonics only (the doubled period).
A first period-2 point solves the bordered system [ε(y); φᵀ(θ_c − θ_c,PD) − δ] = 0 in
y = [θ_c; ω̄]; the continuation then starts there, towards the side where it was found.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from . import _programs as programs
from ._continuation import Branch, bordered_solve, continuation
from ._corrector import SUCCESS
from ._residual import HarmonicBalance, _set_frequency
from ._system import System


def to_eta(theta_c, K1: int, n: int, eta: int, K2: int):
    """A T-periodic θ_c (K1 harmonics of ω) in the basis of ω/η with K2 >= η K1 harmonics."""
    c1 = np.asarray(theta_c).reshape(2 * K1 + 1, n)
    c2 = np.zeros((2 * K2 + 1, n))
    c2[0] = c1[0]
    for k in range(1, K1 + 1):
        c2[2 * (eta * k) - 1] = c1[2 * k - 1]
        c2[2 * (eta * k)] = c1[2 * k]
    return c2.reshape(-1)


@programs.jit
def _jacobian(hb, x, wbar, system):
    """hb.jacobian compiled as one program (eagerly it compiled ~140 one-primitive programs)."""
    return hb.jacobian(x, wbar, system)


@programs.jit
def _first_point(system, hb2, y_pd, phi, delta, tol):
    """The period-2 point with φᵀ(θ_c − θ_c,PD) = δ (φ a unit vector), ω̄ free."""
    row = jnp.concatenate([phi, jnp.zeros(1)])
    anchor = y_pd + delta * row
    z, _, _, res, _, _ = bordered_solve(hb2, _set_frequency, system, 0.0, row, anchor, anchor, tol=tol, max_iter=40)
    return z, res == SUCCESS


def doubled_point(system: System, hb2: HarmonicBalance, x2, w_pd: float, delta: float, tol: float):
    """The first point past a period doubling on the doubled family, for branch switching.

    x2 (N2,): the orbit at the period doubling, written in hb2's basis (η doubled); w_pd: its ω̄.
    J of the hb2 problem is singular there along the new (odd) harmonics; φ is its null vector
    (last right singular vector). Solves [ε(y); φᵀ(θ_c − x2) − δ] = 0 in y = [θ_c; ω̄].
    Returns (z (N2+1,), φ (N2,), converged)."""
    _, J, _ = _jacobian(hb2, jnp.asarray(x2), jnp.asarray(w_pd, jnp.float64), system)
    phi = jnp.asarray(np.linalg.svd(np.asarray(J))[2][-1])
    y_pd = jnp.concatenate([jnp.asarray(x2), jnp.asarray([w_pd])])
    z, ok = _first_point(system, hb2, y_pd, phi, jnp.asarray(delta, jnp.float64), jnp.asarray(tol, jnp.float64))
    return np.asarray(z), np.asarray(phi), bool(ok)


def period_doubled_branch(system: System, bp: dict, hb1: HarmonicBalance, stop: float, *, harmonics: int | None = None,
                          samples: int | None = None, delta: float = 0.02, tol: float = 1e-10, **continuation_kw) -> Branch:
    """Continue the period-2 branch born at a period-doubling point `bp` (from
    `bifurcation_points`) of an η = 1 branch computed with `hb1`, up to ω̄ = `stop`.

    Arguments:
        harmonics: K of the η = 2 problem (default 2 K1). samples: its N_t (default 2 N_t1).
        delta: size of the step off the T-periodic orbit along the odd-harmonic null vector (rad).
        **continuation_kw: passed to `continuation` (ds, ds_max, max_points, ...).
    Returns the η = 2 `Branch`, leaving the PD point along the null vector, continued until
    ω̄ passes `stop` (up if stop > ω̄_PD, else down). Raises `RuntimeError` if no
    period-2 point is found next to the PD point."""
    if bp.get("type_floquet") != "period-doubling":
        raise ValueError(f"bp must be a period-doubling point, got type_floquet = {bp.get('type_floquet')!r}")
    n = system.n_dof
    K2 = 2 * hb1.K if harmonics is None else harmonics
    hb2 = HarmonicBalance(harmonics=K2, samples=2 * hb1.N_t if samples is None else samples, eta=2)
    x2 = to_eta(bp["y"][:-1], hb1.K, n, 2, K2)
    w_pd = float(bp["y"][-1])
    z, phi, ok = doubled_point(system, hb2, x2, w_pd, delta, tol)
    if not ok:
        raise RuntimeError(f"no period-2 point found at distance delta = {delta} from the period doubling at wbar = {w_pd:.6f}")
    w0 = float(z[-1])
    # Which side of w_PD the first point lands on is a discretisation detail (the η = 2 problem
    # places the bifurcation ~1e-5 differently): orient the first step away from the T-periodic
    # orbit along φ, and let the continuation run towards `stop`, through folds if need be.
    direction = "up" if stop > w_pd else "down"
    lo, hi = (min(w0, stop), max(w0, stop))
    if direction == "up":
        lo = w0
    else:
        hi = w0
    if not lo < hi:
        raise ValueError(f"stop = {stop} does not leave room beyond the first period-2 point at wbar = {w0:.6f}")
    t_orient = np.concatenate([np.asarray(phi), [0.0]])
    return continuation(system, lo, hi, hb=hb2, direction=direction, guess=z[:-1], tangent=t_orient, tol=tol, **continuation_kw)

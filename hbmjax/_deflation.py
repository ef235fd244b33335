r"""Deflated Newton (Farrell, Birkisson & Funke, SIAM J. Sci. Comput. 37, 2015): roots of F
that Newton from a guess would not return to once they are known.

With known roots r_1 … r_m, Newton runs on the deflated residual

    G(u) = m(u) F(u),   m(u) = Π_i (‖u − r_i‖₂^{−p} + σ),

which has the same roots as F except the r_i (where m → ∞). Its Newton step needs no second
solve: with δ = −J⁻¹F the undeflated step, J_G = m J + F ∇mᵀ gives by Sherman–Morrison

    d = β δ,   β = 1 / (1 − ∇log m · δ),   ∇log m = Σ_i −p ‖u − r_i‖^{−p−2} (u − r_i) / (‖u − r_i‖^{−p} + σ).

Convergence is judged on F itself (‖F‖∞ ≤ tol), so every returned root is a root of F.
Power p = 2 and shift σ = 1 are the paper's defaults.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._validate import as_float_array, check_int, check_range

POWER = 2.0
SHIFT = 1.0


def deflated_newton(fun_and_jac: Callable, y0, roots, active, *, tol, max_iter: int, max_step=jnp.inf, power=POWER, shift=SHIFT):
    """Newton on the deflated residual from y0 (N,), against `roots` (R, N) where `active` (R,)
    is True. Traceable (vmap over y0 for many starts). Returns (y (N,), ‖F(y)‖∞, iterations,
    converged): converged means ‖F(y)‖∞ ≤ tol and y finite."""

    def cond(st):
        return ~st["done"]

    def body(st):
        y = st["y"]
        F, J = fun_and_jac(y)
        r = jnp.max(jnp.abs(F))
        done = (r <= tol) | ~jnp.isfinite(r) | (st["it"] >= max_iter)
        delta = -jnp.linalg.solve(J, F)
        d = y[None, :] - roots
        n2 = jnp.maximum(jnp.sum(d * d, axis=1), 1e-300)
        inv = n2 ** (-0.5 * power)
        coef = jnp.where(active, -power * inv / n2 / (inv + shift), 0.0)
        glog = coef @ d
        beta = 1.0 / (1.0 - glog @ delta)
        step = beta * delta
        size = jnp.max(jnp.abs(step))
        step = step * jnp.minimum(1.0, max_step / jnp.maximum(size, 1e-300))
        return dict(y=jnp.where(done, y, y + step), r=r, it=st["it"] + jnp.where(done, 0, 1), done=done)

    st = dict(y=y0, r=jnp.asarray(jnp.inf, y0.dtype), it=jnp.asarray(0), done=jnp.asarray(False))
    st = jax.lax.while_loop(cond, body, st)
    ok = (st["r"] <= tol) & jnp.all(jnp.isfinite(st["y"]))
    return st["y"], st["r"], st["it"], ok


def distinct(points, known=(), *, rtol: float = 1e-6, copies: Callable | None = None) -> list[np.ndarray]:
    """The points (each (N,)) that differ from every earlier point and every `known` one by more
    than rtol·max(1, ‖·‖∞) in ∞-norm; `copies(p)` lists the points that count as the same as p
    (e.g. its time shifts), p itself included."""
    kept: list[np.ndarray] = []
    seen = [np.asarray(k, float) for k in known]
    for p in points:
        p = np.asarray(p, float)
        same = copies(p) if copies is not None else [p]
        tol = rtol * max(1.0, float(np.max(np.abs(p))))
        if any(float(np.max(np.abs(c - s))) <= tol for c in same for s in seen):
            continue
        kept.append(p)
        seen.extend(same)
    return kept


def find_roots(fun: Callable, guesses, *, known=(), tol: float = 1e-10, max_iter: int = 100, max_step: float = np.inf,
               power: float = POWER, shift: float = SHIFT, rtol: float = 1e-6) -> np.ndarray:
    """Every root of fun: R^N → R^N that deflated Newton reaches from `guesses` (G, N).

    Each guess runs in turn, deflated against the roots known so far (`known`, (R, N), and those
    found from earlier guesses), so that no root is returned twice. The Jacobian is JAX's
    forward-mode `jacfwd` of `fun` (pure JAX). Returns the new roots, shape (m, N), in the order
    found; roots of `known` are not repeated.
    """
    G = as_float_array("guesses", guesses, ndim=2)
    check_range("tol", tol, lo=0.0, lo_open=True)
    max_iter = check_int("max_iter", max_iter, lo=1)
    N = G.shape[1]
    K = np.zeros((0, N)) if len(known) == 0 else as_float_array("known", known, ndim=2)
    fj = lambda y: (fun(y), jax.jacfwd(fun)(y))
    run = jax.jit(lambda y0, R, a: deflated_newton(fj, y0, R, a, tol=tol, max_iter=max_iter, max_step=max_step, power=power,
                                                   shift=shift))
    cap = len(K) + len(G)
    roots = np.zeros((cap, N))
    roots[: len(K)] = K
    n = len(K)
    for g in G:
        y, _, _, ok = run(jnp.asarray(g), jnp.asarray(roots), jnp.arange(cap) < n)
        if bool(ok) and distinct([np.asarray(y)], roots[:n], rtol=rtol):
            roots[n] = np.asarray(y)
            n += 1
    return roots[len(K): n]

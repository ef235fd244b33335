r"""Derivatives of HBM solutions by the implicit function theorem, not through Newton iterations.

At a converged solution ε(θ_c, ω̄, p) = 0 with regular J = ∂ε/∂θ_c,

    dθ_c = −J⁻¹ (∂ε/∂p · dp + ∂ε/∂ω̄ · dω̄).

`solution` carries this as a `custom_jvp` rule, which is linear in the tangents, so JAX derives
reverse mode by transposition (one solve with Jᵀ per point) and both modes compose with jit,
vmap and higher-order derivatives. p is the whole `System` pytree: every float leaf (k_Ci, H_i,
φ_pi, φ_ni, σ's, preload, I_f, c, forcing) gets a derivative.

Derived quantities:
    peak            r* = max_ω̄ RMS: ω̄* solves g = ∂r/∂ω̄ = 0, so dω̄* = −(∂g/∂p dp)/(∂g/∂ω̄) and
                    dr* = ∂r/∂p dp (envelope theorem);
    fold_frequency  ω̄_f with J singular: dω̄_f = −ψᵀ ∂ε/∂p dp / (ψᵀ ∂ε/∂ω̄), ψ the left null vector;
    floquet         monodromy multipliers along the (differentiable) solution, by autodiff through
                    the Magnus product.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from . import _programs as programs
from ._corrector import newton
from ._residual import HarmonicBalance
from ._system import System


@partial(jax.custom_jvp, nondiff_argnums=(0, 4, 5))
def _solution(hb, system, wbar, guess, tol, max_iter):
    def fj(x):
        F, J, _ = hb.jacobian(x, wbar, system)
        return F, J

    x, r, _, res = newton(fj, guess, tol=tol, max_iter=max_iter, max_step=0.2)[:4]
    return jnp.where(res == 0, x, jnp.nan)  # a failed solve is NaN, never a "solution"


@_solution.defjvp
def _solution_jvp(hb, tol, max_iter, primals, tangents):
    system, wbar, guess = primals
    d_sys, d_w, _ = tangents
    x = _solution(hb, system, wbar, guess, tol, max_iter)
    J = hb.jacobian(x, wbar, system)[1]
    _, dF = jax.jvp(lambda s, w: hb.residual(x, w, s), (system, wbar), (d_sys, d_w))
    return x, -jnp.linalg.solve(J, dF)


def solution(system: System, wbar, guess, *, hb: HarmonicBalance, tol: float = 1e-12, max_iter: int = 40):
    """θ_c (n(2K+1),) rad at ω̄ (scalar), by Newton from `guess`, differentiable in `system` and `wbar`.

    NaN (value and derivatives) if Newton does not converge: take guesses from a branch.
    jit/vmap/grad/jacfwd compatible; `tol` (scaled residual, rad) and `max_iter` are static."""
    return _solution_jit(hb, system, jnp.asarray(wbar, jnp.float64), jnp.asarray(guess, jnp.float64), float(tol), int(max_iter))


# Called eagerly (outside any jit), the custom-JVP solve would run op by op and compile ~200
# one-primitive programs per shape; jitted it is one program (and inside a jit it is inlined).
_solution_jit = programs.jit(_solution)


def rms_at(system: System, wbar, guess, *, hb: HarmonicBalance, dof: int = 0, **kw):
    """RMS (rad) of DOF `dof` of the solution at ω̄; differentiable like `solution`."""
    x = solution(system, wbar, guess, hb=hb, **kw)
    return hb.rms(x, system.n_dof)[dof]


def _r_of_w(hb, system, w, guess, dof):
    return rms_at(system, w, guess, hb=hb, dof=dof)


PEAK_TOL = 1e-8  # `peak`: largest last Newton update of ω̄*, relative to ω̄*


@partial(jax.custom_jvp, nondiff_argnums=(0, 4, 5))
def _peak(hb, system, w0, guess, dof, iters):
    g = jax.grad(_r_of_w, argnums=2)
    gw = jax.grad(lambda s, w, x0: g(hb, s, w, x0, dof), argnums=1)

    def body(_, c):
        w, x0, _, _ = c
        curv = gw(system, w, x0)
        dw = g(hb, system, w, x0, dof) / curv
        w = w - dw
        return w, solution(system, w, x0, hb=hb), dw, curv

    nan = jnp.asarray(jnp.nan, w0.dtype)
    w, x0, dw, curv = jax.lax.fori_loop(0, iters, body, (w0, guess, nan, nan))
    # a peak only where Newton converged to a maximum (last update ≤ PEAK_TOL·ω̄, ∂²r/∂ω̄² < 0):
    # near a fold the iteration can run off to ω̄ → ∞ (r → 0), which is no peak of the branch
    ok = (jnp.abs(dw) <= PEAK_TOL * jnp.abs(w)) & (curv < 0) & jnp.all(jnp.isfinite(x0))
    return jnp.where(ok, jnp.stack([_r_of_w(hb, system, w, x0, dof), w]), jnp.nan)


@_peak.defjvp
def _peak_jvp(hb, dof, iters, primals, tangents):
    system, w0, guess = primals
    d_sys = tangents[0]
    out = _peak(hb, system, w0, guess, dof, iters)
    w = out[1]
    x0 = solution(system, w, guess, hb=hb)
    g = lambda s, ww: jax.grad(_r_of_w, argnums=2)(hb, s, ww, x0, dof)
    g_w = jax.grad(g, argnums=1)(system, w)
    _, g_p = jax.jvp(lambda s: g(s, w), (system,), (d_sys,))
    dw = -g_p / g_w
    _, r_p = jax.jvp(lambda s: _r_of_w(hb, s, w, x0, dof), (system,), (d_sys,))
    return out, jnp.stack([r_p, dw])


def peak(system: System, wbar0, guess, *, hb: HarmonicBalance, dof: int = 0, iters: int = 8):
    """(peak RMS (rad), ω̄ of the peak) of a smooth maximum of RMS(ω̄), shape (2,).

    Newton on ∂RMS/∂ω̄ = 0 from ω̄₀ (e.g. the branch's largest stored RMS, with its θ_c as
    `guess`); differentiable in `system`. Not for a maximum at a fold (there ω̄ is not a local
    coordinate of the branch). NaN (value and derivatives) where the Newton iteration did not end
    on a maximum (last update > 1e-8·ω̄*, or ∂²RMS/∂ω̄² ≥ 0): near a fold it can run off in ω̄,
    and from near a local minimum it converges to that minimum. Where RMS(ω̄) is rough (sharp
    stage transitions at a coarse N_t: wiggles of the sampled clutch) it may end on one of the
    wiggles' maxima: a stationary maximum of the discretised problem, which a finer N_t smooths.
    jit/vmap/grad compatible; `dof` and `iters` are static."""
    return _peak(hb, system, jnp.asarray(wbar0, jnp.float64), jnp.asarray(guess, jnp.float64), int(dof), int(iters))


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def _fold(hb, system, y):
    return y[-1]


@_fold.defjvp
def _fold_jvp(hb, primals, tangents):
    system, y = primals
    d_sys = tangents[0]
    x, w = y[:-1], y[-1]
    eps, J, _, _, eps_w = hb.linearise(x, w, system)
    # left null vector of J: the singular vector of the smallest singular value
    U, S, Vt = jnp.linalg.svd(J)
    psi = U[:, -1]
    _, dF = jax.jvp(lambda s: hb.residual(x, w, s), (system,), (d_sys,))
    return w, -(psi @ dF) / (psi @ eps_w)


def fold_frequency(system: System, y_fold, *, hb: HarmonicBalance):
    """ω̄ of a located fold y_fold = [θ_c; ω̄] (from `locate_folds`), differentiable in `system`
    (first order, by the left null vector ψ of J at the fold)."""
    return _fold(hb, system, jnp.asarray(y_fold, jnp.float64))


def floquet(system: System, wbar, guess, *, hb: HarmonicBalance, n_intervals: int | None = None):
    """Floquet multipliers μ (2n,) complex, sorted by modulus, of the solution at ω̄; differentiable
    in `system` and `wbar` (through `solution` and the Magnus monodromy)."""
    from ._stability import _eig2, default_intervals, monodromy

    n_int = default_intervals(hb) if n_intervals is None else int(n_intervals)
    x = solution(system, wbar, guess, hb=hb)
    Phi = monodromy(x, jnp.asarray(wbar, jnp.float64), system, hb, n_int)[0]
    return _eig2(Phi) if system.n_dof == 1 else jnp.linalg.eigvals(Phi)

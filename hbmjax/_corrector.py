r"""Newton corrector, compiled as one `lax.while_loop`.

    y ← y − J(y)⁻¹ F(y)    until ‖F(y)‖∞ ≤ tol

Used for single solves at fixed ω̄ (F = ε, y = θ_c) and, inside the continuation, for the
bordered system F = [ε(y); tᵀ(y − y_pred)]. The returned residual norm is the one evaluated
at the returned y, so "converged" is never claimed for a point that was not checked. A step
can be limited to ‖Δy‖∞ ≤ max_step (a crude trust region for far-off initial guesses).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from . import _programs as programs
from ._residual import HarmonicBalance
from ._system import System
from ._validate import as_float_array, check_int, check_range

# Result codes of a solve (as optimistix's RESULTS, plain ints so they vmap).
SUCCESS = 0
MAX_ITERATIONS = 1
NONFINITE = 2
SLOW_CONTRACTION = 3
TURNED = 4
RESULT_MESSAGES = {SUCCESS: "converged", MAX_ITERATIONS: "Newton did not converge within max_iter", NONFINITE: "residual became NaN/inf",
                   SLOW_CONTRACTION: "Newton stopped early: its updates did not contract",
                   TURNED: "Newton stopped early: the tangent at its iterate turned by more than max_turn"}


def newton(fun_and_jac, y0, *, tol, max_iter, max_step=jnp.inf, max_contraction=jnp.inf, turn_row=None, cos_turn=-jnp.inf):
    """Generic Newton loop. `fun_and_jac(y) -> (F, J)`; returns (y, ‖F‖∞, iterations, result, J, τ),
    J the Jacobian of the last evaluation and τ = J⁻¹ e_last from its factorisation (with turn_row;
    zeros without).

    max_contraction: stop early (result `SLOW_CONTRACTION`) when an update is not at least this
    much smaller than the one before, θ = ‖Δy_k‖∞/‖Δy_{k−1}‖∞ > max_contraction, while ‖F‖∞ > tol:
    Newton from a good predictor contracts quadratically (θ ≪ 1), and one that does not will
    rarely converge within max_iter; the continuation then halves the step at once instead of
    spending max_iter linearisations on a step it rejects anyway (as Deuflhard's monotonicity test).

    turn_row, cos_turn (the bordered corrector of a continuation step, whose last row is the old
    tangent t): each iteration also solves J τ = e_last with the same factorisation (τ is the
    tangent at the iterate, oriented along t) and, from the second evaluation on, stops early
    (result `TURNED`) when tᵀτ/‖τ‖ < cos_turn while ‖F‖∞ > tol: after one Newton update the
    iterate is close enough to the solution that its tangent tells whether the step will be
    rejected for turning too far, one or two linearisations before convergence would."""
    # One evaluation site, at the top of the loop body (the first evaluation included): the
    # residual and its Jacobian appear once in the compiled program, not twice (an evaluation
    # before the loop and one in it), which halves the compile of the extended systems (a
    # period-doubling curve's program: 9.2 -> 5.7 s of compile at K = 25). The last body also solves for an
    # update it does not take (one linear solve per call).
    F_shape, J_shape = jax.eval_shape(fun_and_jac, y0)

    def cond(st):
        return ~st[4]

    def body(st):
        y, _, _, it, _, d_last, d_before, _, _ = st
        F, J = fun_and_jac(y)
        r = jnp.max(jnp.abs(F))
        slow = (it >= 2) & (d_last > max_contraction * d_before) & (r > tol)
        if turn_row is None:
            dy = jnp.linalg.solve(J, F)
            tau = jnp.zeros_like(F)
        else:
            X = jnp.linalg.solve(J, jnp.stack([F, jnp.zeros_like(F).at[-1].set(1.0)], axis=1))  # one factorisation
            dy, tau = X[:, 0], X[:, 1]
            turned = (it >= 1) & (r > tol) & (turn_row @ tau < cos_turn * jnp.linalg.norm(tau))
            slow = slow | turned
        done = (r <= tol) | ~jnp.isfinite(r) | slow | (it >= max_iter)
        d = jnp.max(jnp.abs(dy))
        scale = jnp.minimum(1.0, max_step / jnp.maximum(d, 1e-300))
        y = jnp.where(done, y, y - scale * dy)
        return (y, F, J, it + jnp.where(done, 0, 1), done, jnp.where(done, d_last, d), jnp.where(done, d_before, d_last), slow,
                tau)

    inf = jnp.asarray(jnp.inf, F_shape.dtype)
    init = (y0, jnp.zeros(F_shape.shape, F_shape.dtype), jnp.zeros(J_shape.shape, J_shape.dtype), jnp.asarray(0),
            jnp.asarray(False), inf, inf, jnp.asarray(False), jnp.zeros(F_shape.shape, F_shape.dtype))
    y, F, J, it, _, d_last, d_before, slow, tau = jax.lax.while_loop(cond, body, init)
    r = jnp.max(jnp.abs(F))
    early = jnp.where((it >= 2) & (d_last > max_contraction * d_before), SLOW_CONTRACTION, TURNED)
    result = jnp.where(~jnp.isfinite(r), NONFINITE, jnp.where(r <= tol, SUCCESS, jnp.where(slow, early, MAX_ITERATIONS)))
    return y, r, it, result, J, tau


class Solution(eqx.Module):
    """A periodic solution at fixed ω̄.

    Fields: theta_c (n(2K+1),) rad; wbar (); residual_norm () (scaled ‖ε‖∞, rad);
    iterations (); result () int code (0 converged, 1 max iterations, 2 NaN/inf);
    converged () bool; hb (`HarmonicBalance`, static).
    """

    theta_c: Float[Array, " N"]
    wbar: Float[Array, ""]
    residual_norm: Float[Array, ""]
    iterations: Int[Array, ""]
    result: Int[Array, ""]
    hb: HarmonicBalance = eqx.field(static=True)

    @property
    def converged(self) -> Bool[Array, ""]:
        return self.result == SUCCESS

    @property
    def message(self) -> str:
        return RESULT_MESSAGES[int(self.result)]


@programs.jit
def _solve(system, hb, wbar, guess, tol, max_iter, max_step):
    def fj(y):
        F, Jx, _ = hb.jacobian(y, wbar, system)
        return F, Jx

    y, r, it, res, _, _ = newton(fj, guess, tol=tol, max_iter=max_iter, max_step=max_step)
    return Solution(theta_c=y, wbar=wbar, residual_norm=r, iterations=it, result=res, hb=hb)


def solve(
    system: System,
    wbar,
    *,
    hb: HarmonicBalance | None = None,
    guess=None,
    tol: float = 1e-10,
    max_iter: int = 50,
    max_step: float = 0.2,
    throw: bool = False,
) -> Solution:
    """Solve ε(θ_c, ω̄) = 0 at one normalised frequency by (step-limited) Newton.

    Arguments:
        system: the `System`.
        wbar: ω̄ = ω/ω_ref > 0.
        hb: discretisation (default `HarmonicBalance()`).
        guess: initial θ_c, shape (n(2K+1),), rad (default zeros).
        tol: tolerance on the scaled residual ‖ε‖∞ (rad).
        max_iter: Newton iteration limit. max_step: largest ‖Δθ_c‖∞ per iteration, rad.
        throw: raise `RuntimeError` if the solve did not converge.

    Returns a `Solution` (check `.converged`).
    """
    hb = HarmonicBalance() if hb is None else hb
    check_range("wbar", wbar, lo=0.0, lo_open=True)
    check_range("tol", tol, lo=0.0, lo_open=True)
    check_range("max_step", max_step, lo=0.0, lo_open=True)
    max_iter = check_int("max_iter", max_iter, lo=1)
    N = hb.n_unknowns(system)
    g = jnp.zeros(N) if guess is None else jnp.asarray(as_float_array("guess", guess, shape=(N,)))
    f64 = lambda v: jnp.asarray(v, jnp.float64)
    sol = _solve(system, hb, f64(wbar), g, f64(tol), jnp.asarray(max_iter), f64(max_step))
    if throw and not bool(sol.converged):
        raise RuntimeError(f"solve at wbar={float(wbar)}: {sol.message} (residual {float(sol.residual_norm):.3e})")
    return sol

r"""Newton corrector, compiled as one `lax.while_loop`.

    y ← y − J(y)⁻¹ F(y)    until ‖F(y)‖∞ ≤ tol

Used for single solves at fixed ω̄ (F = ε, y = θ_c) and, inside the continuation, for the
bordered system F = [ε(y); tᵀ(y − y_pred)]. The returned residual norm is the one evaluated
at the returned y, so "converged" is never claimed for a point that was not checked. A step
can be limited to ‖Δy‖∞ ≤ max_step (a crude trust region for far-off initial guesses).
"""

from __future__ import annotations

from typing import NamedTuple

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


class NewtonResult(NamedTuple):
    """What `newton` returns: the iterate y, ‖F(y)‖∞ (evaluated at y), the updates taken, the
    result code, J of the last linearisation and τ = J⁻¹ e_last from its factorisation (zeros
    without turn_row), and the linearisations done (residual-only checks not counted)."""

    y: Array
    r: Array
    iterations: Array
    result: Array
    J: Array
    tau: Array
    linearisations: Array


def newton(fun_and_jac, y0, *, tol, max_iter, max_step=jnp.inf, max_contraction=jnp.inf, turn_row=None, cos_turn=-jnp.inf,
           residual=None, residual_on=True) -> NewtonResult:
    """Generic Newton loop on `fun_and_jac(y) -> (F, J)`; returns a `NewtonResult`.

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
    rejected for turning too far, one or two linearisations before convergence would.

    residual (`y -> F`, optional): the last iterate is checked by a residual alone. When the
    residuals of the last two linearisations, r_{k−1} and r_k, predict (quadratic convergence,
    r_{k+1} ≈ r_k³/r_{k−1}²) r_{k+1} <= tol/100, the update is taken and y_{k+1} is checked by F
    alone: converged if ‖F(y_{k+1})‖∞ <= tol (J and τ then come from y_k), else Newton goes on
    from y_{k+1}. τ comes from y_k also when y_{k+1} was linearised and converged, so the result
    does not depend on which check ran. residual_on (traced bool): False turns the check off for
    this call (a branch's first point: its last update from a far guess is not small, and its
    tangent is taken at the point). An accepted step of two updates costs two linearisations and one residual
    instead of three linearisations."""
    # One evaluation site, at the top of the loop body (the first evaluation included): the
    # residual and its Jacobian appear once in the compiled program, not twice (an evaluation
    # before the loop and one in it), which halves the compile of the extended systems (a
    # period-doubling curve's program: 9.2 -> 5.7 s of compile at K = 25). The last body also solves for an
    # update it does not take (one linear solve per call).
    F_shape, J_shape = jax.eval_shape(fun_and_jac, y0)
    predict = residual is not None

    def cond(st):
        return ~(st["done"] | st["pause"])

    def body(st):
        y, it, d_last, d_before = st["y"], st["it"], st["d_last"], st["d_before"]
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
        if predict:
            pause = residual_on & ~done & (it >= 1) & (r**3 <= 0.01 * tol * st["r_last"] ** 2)
            # converged here: keep τ of the linearisation before, as a residual-only check would
            # have (so whether the last iterate was checked by its residual or linearised never
            # changes the result: a batched lane and a single run may decide that differently)
            tau = jnp.where(residual_on & (r <= tol) & (it >= 1), st["tau"], tau)
        else:
            pause = jnp.asarray(False)
        return dict(y=jnp.where(done, y, y - scale * dy), F=F, J=J, tau=tau, it=it + jnp.where(done, 0, 1), done=done,
                    pause=pause, d_last=jnp.where(done, d_last, d), d_before=jnp.where(done, d_before, d_last), slow=slow,
                    r_last=r, lin=st["lin"] + 1)

    inf = jnp.asarray(jnp.inf, F_shape.dtype)
    st = dict(y=y0, F=jnp.zeros(F_shape.shape, F_shape.dtype), J=jnp.zeros(J_shape.shape, J_shape.dtype), tau=jnp.zeros(F_shape.shape, F_shape.dtype),
              it=jnp.asarray(0), done=jnp.asarray(False), pause=jnp.asarray(False), d_last=inf, d_before=inf, slow=jnp.asarray(False),
              r_last=inf, lin=jnp.asarray(0))
    if not predict:
        st = jax.lax.while_loop(cond, body, st)
    else:
        def check(st):  # y_{k+1} by its residual alone; not converged: Newton goes on from it
            F = residual(st["y"])
            ok = jnp.max(jnp.abs(F)) <= tol
            return dict(st, F=jnp.where(ok, F, st["F"]), done=ok, pause=jnp.asarray(False))

        def outer(st):
            st = jax.lax.while_loop(cond, body, st)
            return jax.lax.cond(st["pause"], check, lambda s: s, st)

        st = jax.lax.while_loop(lambda st: ~st["done"], outer, st)
    y, F, it, slow = st["y"], st["F"], st["it"], st["slow"]
    r = jnp.max(jnp.abs(F))
    early = jnp.where((it >= 2) & (st["d_last"] > max_contraction * st["d_before"]), SLOW_CONTRACTION, TURNED)
    result = jnp.where(~jnp.isfinite(r), NONFINITE, jnp.where(r <= tol, SUCCESS, jnp.where(slow, early, MAX_ITERATIONS)))
    return NewtonResult(y, r, it, result, st["J"], st["tau"], st["lin"])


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

    y, r, it, res = newton(fj, guess, tol=tol, max_iter=max_iter, max_step=max_step)[:4]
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

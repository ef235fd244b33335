r"""Pseudo-arclength continuation (Keller), one compiled `lax.while_loop` per branch. SPEC §4.

Unknowns y = [θ_c; λ], λ = ω̄ by default (or any scalar system parameter via `parameter=`).

    predictor   y_p = y_i + Δs t_i,    [J  ε_λ; t_{i−1}ᵀ] t_i = [0; 1],  ‖t_i‖ = 1
    corrector   Newton on [ε(y); t_iᵀ (y − y_p)] = 0

Solving the bordered system for the tangent keeps t_iᵀ t_{i−1} > 0, so the loop walks through
folds in either direction without sign logic. Step control: Δs ← Δs·clip(√(4/iters), ½, 2) on
success, Δs ← Δs/2 on failure or when the tangent turns by more than `max_turn` (a heuristic
that stops the predictor from jumping onto a neighbouring branch near the σ_C = 1e3 stage
kinks). A whole branch is one XLA loop: no Python per point, so it can be vmapped (batch).
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._corrector import newton
from ._residual import HarmonicBalance, _set_frequency
from ._system import System
from ._validate import as_float_array, check_choice, check_int, check_range

REACHED_END = 0
MAX_POINTS = 1
STEP_TOO_SMALL = 2
LEFT_RANGE = 3
INITIAL_FAILED = 4
MAX_STEPS = 5
STATUS_MESSAGES = {
    REACHED_END: "reached the end of the parameter range",
    MAX_POINTS: "stopped: max_points stored before reaching the end of the range",
    STEP_TOO_SMALL: "stopped: corrector failed with the step at ds_min",
    LEFT_RANGE: "stopped: the branch turned back and left the range on the start side",
    INITIAL_FAILED: "stopped: the initial point did not converge",
    MAX_STEPS: "stopped: max_steps continuation attempts used",
}


class Branch(eqx.Module):
    """A continuation branch, padded to `max_points` rows; the first `n_points` are stored points.

    Fields (P = max_points, N = n(2K+1)):
        y: (P, N+1) stored points [θ_c (rad); λ].
        wbar: (P,) ω̄ of each point (= λ for frequency continuation).
        tangent: (P, N+1) unit tangent at each point.
        step: (P, N+1) secant y_i − y_{i−1} (zero at the first point).
        residual_norm: (P,) scaled ‖ε‖∞ at the stored point (rad); NaN on padding.
        iterations: (P,) corrector iterations.
        converged: (P,) bool; False on padding. A stored point is converged by construction.
        n_points: () number of stored points. n_rejected: () rejected continuation attempts.
        status: () why the branch ended (see `STATUS_MESSAGES`).
        hb: `HarmonicBalance` (static). parameter: name of λ (static). n_dof: n (static).
    """

    y: Float[Array, "P N1"]
    wbar: Float[Array, " P"]
    tangent: Float[Array, "P N1"]
    step: Float[Array, "P N1"]
    residual_norm: Float[Array, " P"]
    iterations: Int[Array, " P"]
    converged: Bool[Array, " P"]
    n_points: Int[Array, ""]
    n_rejected: Int[Array, ""]
    status: Int[Array, ""]
    hb: HarmonicBalance = eqx.field(static=True)
    parameter: str = eqx.field(static=True)
    n_dof: int = eqx.field(static=True)

    @property
    def theta_c(self) -> Float[Array, "P N"]:
        return self.y[..., :-1]

    @property
    def lam(self) -> Float[Array, " P"]:
        return self.y[..., -1]

    @property
    def message(self) -> str:
        return STATUS_MESSAGES[int(self.status)]

    def rms(self) -> Float[Array, "P n"]:
        """RMS of each DOF over the response period, rad."""
        return self.hb.rms(self.theta_c, self.n_dof)

    def max_abs(self) -> Float[Array, "P n"]:
        """max_t |q(t)| of each DOF, rad."""
        return self.hb.max_abs(self.theta_c, self.n_dof)

    def select(self, i: int) -> "Branch":
        """Branch i of a batched `Branch` (leading axis B, from `batch_continuation`)."""
        return jax.tree_util.tree_map(lambda a: a[i], self)

    def trim(self) -> "Branch":
        """The same branch with padding removed (NumPy arrays; outside jit only)."""
        n = int(self.n_points)
        cut = lambda a: np.asarray(a)[:n] if (hasattr(a, "ndim") and a.ndim >= 1) else a
        return jax.tree_util.tree_map(cut, self)


def bordered_solve(hb, setter, system, wbar_fixed, row, anchor, guess, *, tol, max_iter, max_step=jnp.inf):
    """Newton on the bordered system [ε(z); rowᵀ(z − anchor)] = 0 in z = [θ_c; λ].

    Used by the continuation step (row = tangent, anchor = predictor), the event locator and
    branch switching. Returns (z, ‖G‖∞, iterations, result code, unit tangent t at z), where t
    solves [J ε_λ; rowᵀ] t = [0; 1], so it is oriented with rowᵀt > 0."""

    def fj(z):
        F, Jx, Jl = hb.extended(z, setter, system, wbar_fixed)
        G = jnp.concatenate([F, (row @ (z - anchor))[None]])
        A = jnp.concatenate([jnp.concatenate([Jx, Jl[:, None]], axis=1), row[None]], axis=0)
        return G, A

    z, r, its, res, A = newton(fj, guess, tol=tol, max_iter=max_iter, max_step=max_step)
    t = jnp.linalg.solve(A, jnp.zeros_like(z).at[-1].set(1.0))
    return z, r, its, res, t / jnp.linalg.norm(t)


def _run(system, hb, setter, lam_start, lam_end, wbar_fixed, guess, dirn, t_orient, ds0, ds_min, ds_max, tol, max_iter, cos_turn, max_points, max_steps):
    N = guess.shape[0]

    def ext(y):
        return hb.extended(y, setter, system, wbar_fixed)

    # Initial point at λ = λ_start, fixed λ, from the guess.
    def fj0(x):
        Fv, Jx, _ = ext(jnp.concatenate([x, lam_start[None]]))
        return Fv, Jx

    x0, r0, it0, res0, _ = newton(fj0, guess, tol=tol, max_iter=4 * max_iter, max_step=0.2)
    y0 = jnp.concatenate([x0, lam_start[None]])
    F0, Jx0, Jl0 = ext(y0)
    e_lam = jnp.zeros(N + 1).at[-1].set(1.0)
    # initial tangent: the null vector of [J, ε_λ] oriented along t_orient (default dirn e_λ)
    A0 = jnp.concatenate([jnp.concatenate([Jx0, Jl0[:, None]], axis=1), t_orient[None]], axis=0)
    t0 = jnp.linalg.solve(A0, e_lam)
    t0 = t0 / jnp.linalg.norm(t0)
    ok0 = res0 == 0

    P = max_points
    Y = jnp.zeros((P, N + 1)).at[0].set(y0)
    T = jnp.zeros((P, N + 1)).at[0].set(t0)
    S = jnp.zeros((P, N + 1))
    R = jnp.full((P,), jnp.nan).at[0].set(jnp.where(ok0, r0, jnp.nan))
    IT = jnp.zeros((P,), jnp.int32).at[0].set(it0.astype(jnp.int32))
    C = jnp.zeros((P,), bool).at[0].set(ok0)
    status0 = jnp.where(ok0, -1, INITIAL_FAILED)
    n0 = jnp.where(ok0, 1, 0)

    def cond(st):
        return st["status"] < 0

    def body(st):
        y, t, ds = st["y"], st["t"], st["ds"]
        y_pred = y + ds * t
        z, r, its, res, t_new = bordered_solve(hb, setter, system, wbar_fixed, t, y_pred, y_pred, tol=tol, max_iter=max_iter)
        turn_ok = (t_new @ t >= cos_turn) | (ds <= ds_min * 1.000001)
        ok = (res == 0) & turn_ok & jnp.all(jnp.isfinite(t_new))
        k = st["n"]
        Y, T, S, R, IT, C = st["Y"], st["T"], st["S"], st["R"], st["IT"], st["C"]
        # `buf.at[k].set(where(ok, new, old))` keeps updates in place under vmap.
        Y = Y.at[k].set(jnp.where(ok, z, Y[k]))
        T = T.at[k].set(jnp.where(ok, t_new, T[k]))
        S = S.at[k].set(jnp.where(ok, z - y, S[k]))
        R = R.at[k].set(jnp.where(ok, r, R[k]))
        IT = IT.at[k].set(jnp.where(ok, its.astype(jnp.int32), IT[k]))
        C = C.at[k].set(C[k] | ok)
        n = k + ok.astype(k.dtype)
        grow = jnp.clip(jnp.sqrt(4.0 / jnp.maximum(its, 1)), 0.5, 2.0)
        ds_next = jnp.where(ok, jnp.clip(ds * grow, ds_min, ds_max), ds * 0.5)
        lam = z[-1]
        status = jnp.where(ok & ((lam - lam_end) * dirn >= 0), REACHED_END, -1)
        span = jnp.abs(lam_end - lam_start)
        status = jnp.where((status < 0) & ok & ((lam - lam_start) * dirn < -0.05 * span), LEFT_RANGE, status)
        status = jnp.where((status < 0) & (ds_next < ds_min * 0.999999), STEP_TOO_SMALL, status)
        status = jnp.where((status < 0) & (n >= P), MAX_POINTS, status)
        status = jnp.where((status < 0) & (st["steps"] + 1 >= max_steps), MAX_STEPS, status)
        return dict(
            y=jnp.where(ok, z, y), t=jnp.where(ok, t_new, t), ds=jnp.maximum(ds_next, ds_min * 0.5),
            n=n, steps=st["steps"] + 1, rejected=st["rejected"] + (~ok).astype(jnp.int32), status=status.astype(jnp.int32),
            Y=Y, T=T, S=S, R=R, IT=IT, C=C,
        )

    st = dict(
        y=y0, t=t0, ds=ds0, n=jnp.asarray(n0, jnp.int32), steps=jnp.asarray(0, jnp.int32),
        rejected=jnp.asarray(0, jnp.int32), status=jnp.asarray(status0, jnp.int32), Y=Y, T=T, S=S, R=R, IT=IT, C=C,
    )
    st = jax.lax.while_loop(cond, body, st)
    wbar = jax.vmap(lambda lam: setter(system, lam, wbar_fixed)[0])(st["Y"][:, -1])
    return st, wbar


_run_jit = eqx.filter_jit(_run)


def check_step_control(ds, ds_min, ds_max, tol, max_turn, max_points, max_steps, max_iter):
    """Validate the step-control arguments of `continuation` / `batch_continuation` (before any
    JIT work); returns (max_points, max_steps, max_iter) as ints."""
    check_range("ds", ds, lo=0.0, lo_open=True)
    check_range("ds_min", ds_min, lo=0.0, lo_open=True)
    check_range("ds_max", ds_max, lo=ds_min)
    check_range("tol", tol, lo=0.0, lo_open=True)
    check_range("max_turn", max_turn, lo=0.0, hi=np.pi, lo_open=True)
    max_points = check_int("max_points", max_points, lo=2)
    max_steps = 4 * max_points if max_steps is None else check_int("max_steps", max_steps, lo=1)
    return max_points, max_steps, check_int("max_iter", max_iter, lo=1)


def continuation(
    system: System,
    start: float = 0.2,
    stop: float = 2.5,
    *,
    hb: HarmonicBalance | None = None,
    direction: str = "up",
    ds: float = 0.02,
    ds_min: float = 1e-5,
    ds_max: float = 0.1,
    max_points: int = 2000,
    max_steps: int | None = None,
    tol: float = 1e-10,
    max_iter: int = 12,
    max_turn: float = 0.5,
    guess=None,
    tangent=None,
    parameter: Callable | None = None,
    parameter_name: str = "param",
    wbar: float | None = None,
) -> Branch:
    """Continue periodic solutions from λ = start to λ = stop (pseudo-arclength).

    Arguments:
        system: the `System` (a pytree; changing its float values never recompiles).
        start, stop: the range of λ. For frequency continuation λ = ω̄ (0 < start, stop); the
            up-sweep goes from min(start, stop) to max, the down-sweep the other way.
        hb: discretisation K, N_t, η (default `HarmonicBalance()`).
        direction: "up" (λ increasing) or "down".
        ds, ds_min, ds_max: initial, minimum and maximum arclength step in y = [θ_c (rad); λ].
        max_points: rows of the preallocated branch (static: changing it recompiles).
        max_steps: limit on continuation attempts (default 4·max_points).
        tol: scaled residual tolerance ‖ε‖∞ (rad). max_iter: corrector iterations per step.
        max_turn: largest angle (rad) between successive tangents before the step is halved.
        guess: θ_c at the first point, shape (n(2K+1),) (default zeros).
        tangent: orientation of the first step, shape (N+1,) in y = [θ_c; λ] (default ±e_λ by
            `direction`); used for branch switching, where the branch must leave along a null vector.
        parameter: continue in a system parameter instead of ω̄: a function
            `(system, value) -> system` (static; define it once so repeated calls share the
            compiled code), with `wbar` the fixed ω̄ and `parameter_name` its label.

    Returns a `Branch` (padded; use `.trim()`), whose `status` says why it ended.
    """
    hb = HarmonicBalance() if hb is None else hb
    check_choice("direction", direction, ("up", "down"))
    start = float(as_float_array("start", start, ndim=0))
    stop = float(as_float_array("stop", stop, ndim=0))
    if parameter is None:
        check_range("wbar_min", min(start, stop), lo=0.0, lo_open=True)
        if not start < stop:
            raise ValueError(f"need 0 < wbar_min < wbar_max, got wbar_min = {start}, wbar_max = {stop}")
        setter = _set_frequency
        name = "wbar"
        wbar_fixed = 0.0
    else:
        if wbar is None:
            raise ValueError("wbar (the fixed frequency) is required when continuing in a parameter")
        check_range("wbar", wbar, lo=0.0, lo_open=True)
        if not start < stop:
            raise ValueError(f"need start < stop for parameter continuation, got {start}, {stop}")
        setter = _ParamSetter(parameter)
        name = parameter_name
        wbar_fixed = float(wbar)
    lo, hi = (start, stop)
    lam_start, lam_end, dirn = (lo, hi, 1.0) if direction == "up" else (hi, lo, -1.0)
    max_points, max_steps, max_iter = check_step_control(ds, ds_min, ds_max, tol, max_turn, max_points, max_steps, max_iter)
    N = hb.n_unknowns(system)
    g = jnp.zeros(N) if guess is None else jnp.asarray(as_float_array("guess", guess, shape=(N,)))
    f64 = lambda v: jnp.asarray(v, jnp.float64)
    t_or = jnp.zeros(N + 1).at[-1].set(dirn) if tangent is None else jnp.asarray(as_float_array("tangent", tangent, shape=(N + 1,)))
    args = (f64(lam_end), f64(wbar_fixed))
    rest = (f64(dirn), t_or, f64(min(ds, ds_max)), f64(ds_min), f64(ds_max), f64(tol), jnp.asarray(max_iter),
            f64(np.cos(max_turn)), max_points, jnp.asarray(max_steps))
    st, wb = _run_jit(system, hb, setter, f64(lam_start), *args, g, *rest)
    if int(st["status"]) == INITIAL_FAILED and guess is None and parameter is None:
        # Newton from θ_c = 0 can fail where the response is large (light damping): reach the
        # first point by continuation in the forcing level instead, then start again from it.
        g2 = forcing_homotopy(system, lam_start, hb=hb, tol=tol)
        if g2 is not None:
            st, wb = _run_jit(system, hb, setter, f64(lam_start), *args, jnp.asarray(g2), *rest)
    return Branch(
        y=st["Y"], wbar=wb, tangent=st["T"], step=st["S"], residual_norm=st["R"], iterations=st["IT"],
        converged=st["C"], n_points=st["n"], n_rejected=st["rejected"], status=st["status"], hb=hb, parameter=name,
        n_dof=system.n_dof,
    )


def _scale_forcing(system, lam):
    e = system.excitation
    e = eqx.tree_at(lambda x: (x.T_m, x.T_p, x.T_D), e, (lam * e.T_m, lam * e.T_p, lam * e.T_D))
    return eqx.tree_at(lambda s: s.excitation, system, e)


def forcing_homotopy(system: System, wbar: float, *, hb: HarmonicBalance, tol: float = 1e-10):
    """θ_c at ω̄ = `wbar`, reached by pseudo-arclength continuation in the forcing level λ ∈ [0, 1]
    (all of T_m, T_p, T_D scaled by λ) from the unforced solution θ_c = 0 (exact when f(0, 0) = 0).
    Returns None if the homotopy does not reach λ = 1."""
    from ._corrector import solve

    b = continuation(system, 0.0, 1.0, hb=hb, parameter=_scale_forcing, parameter_name="forcing level", wbar=float(wbar),
                     ds=0.05, ds_max=0.2, max_points=2000, tol=tol).trim()
    if int(b.status) != REACHED_END:
        return None
    sol = solve(system, float(wbar), hb=hb, guess=np.asarray(b.theta_c)[-1], tol=tol)
    return np.asarray(sol.theta_c) if bool(sol.converged) else None


class _ParamSetter(eqx.Module):
    """Adapter `(system, λ, ω̄) -> (ω̄, system')` for continuation in a system parameter."""

    fn: Callable = eqx.field(static=True)

    def __call__(self, system, lam, wbar_fixed):
        return wbar_fixed, self.fn(system, lam)

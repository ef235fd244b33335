r"""Pseudo-arclength continuation (Keller) of periodic solutions. docs/model.md §4.

Unknowns y = [θ_c; λ], λ = ω̄ by default (or any scalar system parameter via `parameter=`).

    predictor   y_p = y_i + Δs t_i,    [J  ε_λ; t_{i−1}ᵀ] t_i = [0; 1],  ‖t_i‖ = 1
    corrector   Newton on [ε(y); t_iᵀ (y − y_p)] = 0

Solving the bordered system for the tangent keeps t_iᵀ t_{i−1} > 0, so the loop walks through
folds in either direction without sign logic. The step (predictor, corrector, step control and
the bifurcation detection that keeps instability windows from being stepped over) is
`_step.step`; the loop is `_loop.run_queue`, the same one the batch work queue runs, here with
one job and one lane. A whole branch is one XLA loop: no Python per point.
"""
from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._loop import batched, run_queue_jit
from ._residual import HarmonicBalance, _set_frequency
from ._stability import default_intervals
from ._start import failure_message, reach_start
from ._step import (  # noqa: F401  (re-exported: the status codes and the bordered Newton live in _step)
    COS_SECANT,
    INITIAL_FAILED,
    LEFT_RANGE,
    MAX_POINTS,
    MAX_STEPS,
    REACHED_END,
    STATUS_MESSAGES,
    STEP_TOO_SMALL,
    StepControl,
    bordered_solve,
)
from ._system import System, fingerprint
from ._validate import as_float_array, check_choice, check_int, check_range


class Branch(eqx.Module):
    """A continuation branch, padded to `max_points` rows; the first `n_points` are stored points.

    Fields (P = max_points, N = n(2K+1)):
        y: (P, N+1) stored points [θ_c (rad); λ].
        wbar: (P,) ω̄ of each point (= λ for frequency continuation).
        tangent: (P, N+1) unit tangent at each point, from the Jacobian one Newton update before
            it (at the first point, from the point itself): on the paper branch within 6e-7 of the
            exact tangent at the median point, 2e-3 at the worst, at a stage kink.
        step: (P, N+1) secant y_i − y_{i−1} (zero at the first point).
        residual_norm: (P,) scaled ‖ε‖∞ at the stored point (rad); NaN on padding.
        iterations: (P,) corrector iterations.
        converged: (P,) bool; False on padding. A stored point is converged by construction.
        n_points: () number of stored points. n_rejected: () rejected continuation attempts.
        linearisations: () residual + Jacobian evaluations of every attempt (each Newton
            iteration and each attempt's first evaluation; a last iterate checked by its residual
            alone is not counted); linearisations_rejected: () those of the rejected attempts
            (the cost the step control wasted).
        status: () why the branch ended (see `STATUS_MESSAGES`).
        monodromy: (P, 2n, 2n) the monodromy Φ at each stored point, as the detection computed it
            (`n_intervals` Magnus intervals), NaN on padding; None without detection.
            `stability` uses it instead of computing it again. trace_mean: (P,)
            ⟨tr M⁻¹(C + D)⟩ (1/s) along each stored orbit, with it (None without detection).
        hb: `HarmonicBalance` (static). parameter: name of λ (static). n_dof: n (static).
        n_intervals: Magnus intervals of the stored monodromy (static; 0 without it).
        system_key: `fingerprint` of the system continued (static; "" without a stored
            monodromy): `stability` reuses the stored monodromy only for that system.
        note: where the initial point did not converge, where and at which discretisation, what
            was tried (`_start`) and what to change (static; "" otherwise); part of `message`.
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
    linearisations: Int[Array, ""]
    linearisations_rejected: Int[Array, ""]
    hb: HarmonicBalance = eqx.field(static=True)
    parameter: str = eqx.field(static=True)
    n_dof: int = eqx.field(static=True)
    monodromy: Float[Array, "P m m"] | None = None
    trace_mean: Float[Array, " P"] | None = None
    n_intervals: int = eqx.field(static=True, default=0)
    system_key: str = eqx.field(static=True, default="")
    note: str = eqx.field(static=True, default="")

    @property
    def theta_c(self) -> Float[Array, "P N"]:
        return self.y[..., :-1]

    @property
    def lam(self) -> Float[Array, " P"]:
        return self.y[..., -1]

    @property
    def message(self) -> str:
        """Why the branch ended, in words (with the start's `note` where the first point failed)."""
        if int(self.status) == INITIAL_FAILED and self.note:
            return f"stopped: {self.note}"
        return STATUS_MESSAGES[int(self.status)]

    def rms(self) -> Float[Array, "P n"]:
        """RMS of each DOF over the response period, rad."""
        return self.hb.rms(self.theta_c, self.n_dof)

    def rms_ac(self) -> Float[Array, "P n"]:
        """RMS of each DOF about its mean over the response period (the alternating part), rad."""
        return self.hb.rms_ac(self.theta_c, self.n_dof)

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


RESOLUTION = 1e-3  # detection's default resolution, where ds_max allows it


def default_resolution(resolution, ds_max):
    """`resolution` as given, or (None) the default: min(RESOLUTION, ds_max), so that a smaller
    ds_max never makes the default refuse itself."""
    return min(RESOLUTION, float(ds_max)) if resolution is None else resolution


def check_step_control(ds, ds_min, ds_max, tol, max_turn, max_points, max_steps, max_iter, resolution=None):
    """Validate the step-control arguments of `continuation` / `batch_continuation` (before any
    JIT work); returns (max_points, max_steps, max_iter) as ints. `resolution` is checked if
    given (pass it through `default_resolution` first)."""
    check_range("ds", ds, lo=0.0, lo_open=True)
    check_range("ds_min", ds_min, lo=0.0, lo_open=True)
    check_range("ds_max", ds_max, lo=ds_min)
    check_range("tol", tol, lo=0.0, lo_open=True)
    check_range("max_turn", max_turn, lo=0.0, hi=np.pi, lo_open=True)
    if resolution is not None:
        check_range("resolution", resolution, lo=ds_min, hi=ds_max)
    max_points = check_int("max_points", max_points, lo=2)
    max_steps = 4 * max_points if max_steps is None else check_int("max_steps", max_steps, lo=1)
    return max_points, max_steps, check_int("max_iter", max_iter, lo=1)


CONTRACTION = 0.5  # default: a corrector whose update does not halve stops (benchmarks/per_point.py)


def step_control(lam_start, lam_end, wbar_fixed, dirn, ds, ds_min, ds_max, tol, max_iter, max_turn, max_steps, resolution,
                 contraction=CONTRACTION, curvature=True, secant=True, early_turn=True):
    """The `StepControl` pytree of validated settings (float64 / int32 arrays). curvature, secant,
    early_turn (bools): the second-order predictor, the secant test and the corrector's early stop
    on a turned tangent (`_step`); all on by default."""
    f64 = lambda v: jnp.asarray(v, jnp.float64)
    return StepControl(
        lam_start=f64(lam_start), lam_end=f64(lam_end), wbar_fixed=f64(wbar_fixed), dirn=f64(dirn), ds0=f64(min(ds, ds_max)),
        ds_min=f64(ds_min), ds_max=f64(ds_max), tol=f64(tol), max_iter=jnp.asarray(max_iter, jnp.int32),
        cos_turn=f64(np.cos(max_turn)), max_steps=jnp.asarray(max_steps, jnp.int32), resolution=f64(resolution),
        contraction=f64(contraction), curvature=f64(1.0 if curvature else 0.0),
        cos_secant=f64(COS_SECANT if secant else -2.0), early_turn=jnp.asarray(bool(early_turn)),
    )


def branch_from_buffers(out, hb, parameter, n_dof, squeeze=False, n_intervals: int = 0, system_key: str = "",
                        note: str = "") -> Branch:
    """A `Branch` from the loop's buffers (leading axis J; `squeeze` drops it for one job);
    n_intervals, system_key: of the detection's monodromy, if the buffers hold it (PHI, TRM)."""
    # job 0 taken on the host: indexed eagerly in jnp, each buffer was a program to lower and load
    g = (lambda k: jax.device_put(np.asarray(out[k])[0])) if squeeze else (lambda k: jnp.asarray(out[k]))
    mono = "PHI" in out
    return Branch(
        y=g("Y"), wbar=g("wbar"), tangent=g("T"), step=g("S"), residual_norm=g("R"), iterations=g("IT"),
        converged=g("C"), n_points=g("n_out"), n_rejected=g("rej_out"), status=g("status_out"), hb=hb,
        linearisations=g("lin_out"), linearisations_rejected=g("linrej_out"),
        parameter=parameter, n_dof=n_dof, monodromy=g("PHI") if mono else None, trace_mean=g("TRM") if mono else None,
        n_intervals=int(n_intervals) if mono else 0, system_key=system_key if mono else "", note=note,
    )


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
    detect: bool | None = None,
    resolution: float | None = None,
    contraction: float = CONTRACTION,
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
        max_turn: largest angle (rad) between successive tangents; a step that turns further is
            rejected and shrunk (by ½, ¼ or ⅛ from its angle; see `_step`).
        guess: θ_c at the first point, shape (n(2K+1),) (default zeros).
        tangent: orientation of the first step, shape (N+1,) in y = [θ_c; λ] (default ±e_λ by
            `direction`); used for branch switching, where the branch must leave along a null vector.
        parameter: continue in a system parameter instead of ω̄: a function
            `(system, value) -> system` (static; define it once so repeated calls share the
            compiled code), with `wbar` the fixed ω̄ and `parameter_name` its label.
        detect: evaluate the monodromy's test functions det(Φ ∓ I), Π(μ_iμ_j − 1) at every
            trial point and let them control the step, so that no interval of instability wider
            than `resolution` is stepped over (see `_step`). Default: on for frequency
            continuation, off in a parameter. `detect=False` gives the plain continuation.
        resolution: the arclength step (≥ |Δω̄|) down to which detection refines, in
            [ds_min, ds_max]; windows narrower than it may be missed (default min(1e-3, ds_max)).
        contraction: a corrector whose update is not this much smaller than the previous one
            (θ = ‖Δy_k‖/‖Δy_{k−1}‖ > contraction) stops and the step is halved at once, in
            (0, inf]; default 0.5; inf: a failing corrector always runs to max_iter.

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
    detect = (parameter is None) if detect is None else bool(detect)
    lo, hi = (start, stop)
    lam_start, lam_end, dirn = (lo, hi, 1.0) if direction == "up" else (hi, lo, -1.0)
    resolution = default_resolution(resolution, ds_max)
    max_points, max_steps, max_iter = check_step_control(ds, ds_min, ds_max, tol, max_turn, max_points, max_steps, max_iter,
                                                         resolution)
    N = hb.n_unknowns(system)
    # built in NumPy: each eager jnp operation is a program to lower and load in every process
    g = np.zeros(N) if guess is None else as_float_array("guess", guess, shape=(N,))
    t_or = jax.device_put((np.eye(N + 1)[-1] * dirn if tangent is None else as_float_array("tangent", tangent, shape=(N + 1,)))[None])
    if not (isinstance(contraction, (int, float)) and contraction > 0):  # inf allowed: no early stop
        raise ValueError(f"contraction must be a number in (0, inf], got {contraction!r}")
    ctl = step_control(lam_start, lam_end, wbar_fixed, dirn, ds, ds_min, ds_max, tol, max_iter, max_turn, max_steps, resolution,
                       contraction)
    one = batched(system)
    n_int = default_intervals(hb)
    run = lambda g0: run_queue_jit(one, jax.device_put(np.asarray(g0)[None]), t_or, ctl, hb, setter, max_points, 1, detect, n_int)
    out = run(g)
    note = ""
    if int(out["status_out"][0]) == INITIAL_FAILED and guess is None and parameter is not _scale_forcing:
        # Newton from θ_c = 0 can fail where the response is large (light damping) or the
        # discretisation fine: reach the first point (ω̄ and the system there) by the fallbacks
        # of `_start`, then start again from it. (Not for the forcing continuation itself: it
        # starts unforced. Not from a user's guess: that may aim at another branch.)
        first_w, first_system = setter(system, lam_start, wbar_fixed)
        g2, tried = reach_start(first_system, float(first_w), hb=hb, tol=tol, homotopy=forcing_fallback(tol))
        if g2 is not None:
            out = run(g2)
        if int(out["status_out"][0]) == INITIAL_FAILED:
            where = f"wbar = {lam_start:.6g}" if parameter is None else f"{name} = {lam_start:.6g}, wbar = {wbar_fixed:.6g}"
            note = failure_message(where, hb, tried)
    return branch_from_buffers(out, hb, name, system.n_dof, squeeze=True, n_intervals=n_int,
                               system_key=fingerprint(system) if detect and parameter is None else "", note=note)


def forcing_fallback(tol):
    return lambda system, wbar, hb: forcing_homotopy(system, wbar, hb=hb, tol=tol)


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

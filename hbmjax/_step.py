r"""One continuation step: predictor, bordered corrector, step control and bifurcation detection.

This is the only place the step control is written; the one loop (`_loop.run_queue`) calls it
for a single branch (`continuation`) and for every lane of the batch work queue.

A step from the stored point y_i with unit tangent t_i and arclength Δs:

    predictor    y_p = y_i + Δs t_i + ½Δs² κ_i,   κ_i = (t_i − t_{i−1})/h_{i−1}   (‖½Δs²κ_i‖ ≤ ½Δs)
    corrector    Newton on [ε(z); t_iᵀ(z − y_p)] = 0        (`bordered_solve`)
    tangent      [J ε_λ; t_iᵀ] t = [0; 1], normalised      (oriented along t_i)

The second-order term (the curvature from the last two tangents, h_{i−1} = ‖y_i − y_{i−1}‖)
leaves a predictor error O(Δs³) instead of O(Δs²); on a branch's first step it is zero.

It is accepted when Newton converged, the tangent turned by less than `max_turn`, the secant
z − y_i lies within 15° of both end tangents (an S-shaped loop of the branch, two folds, hidden
in the step would break this: the paper branch has one 2e-5 wide at ω̄ ≈ 0.4084 and one 1e-4 wide
at 0.2708) and — with detection on — the bifurcation test functions were resolved by the step
(below). Accepted: Δs ← Δs·clip(√(4/iters), ½, 2). Rejected, by cause:

- the tangent turned by α > max_turn: Δs ← Δs·2⁻ᵏ, k = clip(⌈log₂(α/(0.8·max_turn))⌉, 1, 3)
  (about the step at which a smooth turn would be 0.8·max_turn; a corner of the branch, whose
  turn does not shrink with Δs, is reached in fewer halvings; powers of ½, so that step sizes
  stay products of fixed factors and a branch's schedule does not depend on rounding). The
  corrector checks the tangent at its iterate after each update and stops early when it has already turned too far (`_corrector.newton`, TURNED);
- the secant or detection test failed: Δs halved, not below the resolution Δs_res (at Δs ≤ Δs_res
  both tests are waived);
- Newton failed (max_iter, or an update that did not halve: `contraction`): Δs halved.

The corrector checks its last iterate by the residual alone where quadratic convergence predicts
it converged (`_corrector.newton`, residual). The new tangent comes from the Jacobian one
update before the point, whichever check ran (so that a batched lane and a single run, which may
decide that differently in the last bits, take the same steps; a branch's first point is
linearised there): on the paper branch within 6e-7 of the exact tangent at the median point,
4e-5 at the 90th percentile, 2e-3 at the worst, at a stage kink (MATCONT's `newtcorr` takes one more Jacobian at the converged point for
its tangent; the step here uses the tangent for its predictor, turn and secant tests, where
2e-3 rad is far below max_turn, and fold detection, where the locator re-solves with exact
tangents). On the paper branch (K = 25,
N_t = 4096, detection off) this control stores 174 points with 519 linearisations (655 with a
linearisation at every last iterate: 0.89 × the time) and passes 8 folds (the S-loop at 0.4084 lies inside steps below the resolution;
with detection, the default, all 10); the control before it (tangent predictor, halving on every
rejection, no early stops, no secant test without detection) stored 161 with 784 and also passed
8 (`benchmarks/per_point.py`).

Detection (on by default). Test functions of the monodromy Φ at every trial point:

    g_1 = det(Φ − I)   (a real multiplier at +1: fold or branch point)
    g_2 = det(Φ + I)   (a real multiplier at −1: period doubling)
    g_3 = Π_{i<j} (μ_i μ_j − 1)   (a complex pair on the unit circle: Neimark–Sacker; det Φ − 1 for n = 1)

A stability change between two stored points is a sign change of some g_k; the step must not
hide two sign changes (an instability window) inside it. The step is rejected (Δs halved, not
below the resolution Δs_res) when, for some g_k with the same sign at both ends,

    |g''| h² / 8   > β · min(|g_i|, |g_new|)      (curvature from the last three points, β = ½)

— the quadratic through the last three values could dip through zero inside the step — or, on a
branch's first step (no curvature yet), when |g_new − g_i| > α·max(min(|g_i|, |g_new|), g_floor)
(α = ½, g_floor = ¼). Steps that show a sign change are accepted (the crossing is then located
by `bifurcation_points`).

Guarantee, and its limit: an interval of instability wider than Δs_res in arclength (so in ω̄)
gets stored points inside it, provided every g_k is resolved by its values at the last three
points (its second derivative does not change much within one step). Windows or S-loops narrower
than Δs_res may be missed, as may test functions with structure finer than the steps. Measured:
the paper branch (ζ = 0.0499, defaults) keeps every bifurcation point of the plain continuation
and gains the fold pair of the S-loop at ω̄ ≈ 0.4084 that the plain step control steps over (all
10 folds); at ζ = 0.075 the window 1.0055–1.0183 that the plain continuation steps over is found.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from ._corrector import TURNED, newton

# Branch status codes (why a branch ended); -1 while running.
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

N_TESTS = 3
ALPHA = 0.5  # first step of a branch: test-function change allowed, relative to the smaller end value ...
G_FLOOR = 0.25  # ... or to this floor
COS_SECANT = float(np.cos(np.radians(15.0)))  # the secant within 15° of both end tangents
BETA = 0.5  # curvature excursion allowed, relative to the smaller end value


class StepControl(eqx.Module):
    """Scalar settings of the loop, as float64/int arrays (a pytree: changing a value never
    recompiles). λ range [lam_start → lam_end] in direction dirn (±1); ds0, ds_min, ds_max,
    resolution: arclength steps in y = [θ_c (rad); λ]; tol: Newton tolerance (rad); max_iter:
    corrector iterations; cos_turn: cos of the largest tangent turn; max_steps: attempts per
    branch; wbar_fixed: ω̄ when continuing in a system parameter; contraction: the corrector
    stops (and the step is halved) when an update is not this much smaller than the one before
    (inf: never; see `_corrector.newton`); curvature: weight (1 or 0) of the predictor's
    second-order term; cos_secant: cos of the largest secant–tangent angle (−2: no secant test);
    early_turn: the corrector stops once its iterate's tangent has turned past max_turn."""

    lam_start: Float[Array, ""]
    lam_end: Float[Array, ""]
    wbar_fixed: Float[Array, ""]
    dirn: Float[Array, ""]
    ds0: Float[Array, ""]
    ds_min: Float[Array, ""]
    ds_max: Float[Array, ""]
    tol: Float[Array, ""]
    max_iter: Int[Array, ""]
    cos_turn: Float[Array, ""]
    max_steps: Int[Array, ""]
    resolution: Float[Array, ""]
    contraction: Float[Array, ""]
    curvature: Float[Array, ""]
    cos_secant: Float[Array, ""]
    early_turn: Bool[Array, ""]


def bordered_solve(hb, setter, system, wbar_fixed, row, anchor, guess, *, tol, max_iter, max_step=jnp.inf, t_row=None,
                   max_contraction=jnp.inf, cos_turn=None, check_by_residual=False, residual_on=True):
    """Newton on the bordered system [ε(z); rowᵀ(z − anchor)] = 0 in z = [θ_c; λ].

    Used by the continuation step (row = tangent, anchor = predictor), the event locator and
    branch switching. Returns (z, ‖G‖∞, iterations, result code, unit tangent t at z,
    linearisations), where t spans the kernel of [J ε_λ] at z, oriented with t_rowᵀt > 0 (t_row
    defaults to row).
    cos_turn (given): stop early, result `TURNED`, once the tangent at an iterate has turned from
    row by more than arccos(cos_turn) (`_corrector.newton`); t is then the tangent at that iterate,
    taken from the corrector's last factorisation (no second one: a step of the paper branch
    does one LU of (N+1)² fewer). None (the locator, branch switching): no tangent per
    iteration; t solves [J ε_λ; t_rowᵀ] t = [0; 1] after the loop.
    check_by_residual (with cos_turn, and where hb has `extended_residual`): the last iterate is
    checked by its residual alone (`newton`'s residual); t then comes from the iterate before
    it, one Newton update (‖Δz‖ ~ 1e-8 on the paper branch) away."""

    def fj(z):
        F, Jx, Jl = hb.extended(z, setter, system, wbar_fixed)
        G = jnp.concatenate([F, (row @ (z - anchor))[None]])
        A = jnp.concatenate([jnp.concatenate([Jx, Jl[:, None]], axis=1), row[None]], axis=0)
        return G, A

    res_fn = None
    if check_by_residual and cos_turn is not None and hasattr(hb, "extended_residual"):
        res_fn = lambda z: jnp.concatenate([hb.extended_residual(z, setter, system, wbar_fixed), (row @ (z - anchor))[None]])
    z, r, its, res, A, tau, lin = newton(fj, guess, tol=tol, max_iter=max_iter, max_step=max_step, max_contraction=max_contraction,
                                         turn_row=None if cos_turn is None else row,
                                         cos_turn=-jnp.inf if cos_turn is None else cos_turn, residual=res_fn,
                                         residual_on=residual_on)
    if cos_turn is not None:
        # τ = A⁻¹ e_last from the corrector's last factorisation spans the kernel of [J ε_λ]
        # (rowᵀτ = 1): the tangent, oriented along t_row, with no second factorisation
        t = tau if t_row is None else tau * jnp.sign(t_row @ tau)
        return z, r, its, res, t / jnp.linalg.norm(t), lin
    if t_row is not None:
        A = A.at[-1].set(t_row)
    t = jnp.linalg.solve(A, jnp.zeros_like(z).at[-1].set(1.0))
    return z, r, its, res, t / jnp.linalg.norm(t), lin


def test_functions(theta_c, wbar, system, hb, n_intervals: int):
    """(G, Φ, ⟨tr M⁻¹(C + D)⟩) at one solution: G = [det(Φ − I), det(Φ + I), Π_{i<j}(μ_i μ_j − 1)]
    (3,) of its monodromy Φ (2n, 2n) (`_stability.monodromy`), which the loop stores with each
    accepted point so that `stability` does not compute it again."""
    from ._stability import monodromy

    Phi, trace_mean, _ = monodromy(theta_c, wbar, system, hb, n_intervals)
    return _tests_of(Phi), Phi, trace_mean


def _tests_of(Phi) -> Float[Array, " 3"]:
    m = Phi.shape[0]
    eye = jnp.eye(m)
    g1 = jnp.linalg.det(Phi - eye)
    g2 = jnp.linalg.det(Phi + eye)
    if m == 2:
        g3 = jnp.linalg.det(Phi) - 1.0
    else:
        mu = jnp.linalg.eigvals(Phi)
        i, j = jnp.triu_indices(m, 1)
        g3 = jnp.real(jnp.prod(mu[i] * mu[j] - 1.0))
    return jnp.stack([g1, g2, g3])


def detection_ok(G_old, G_new, G_prev, h, h_prev, has_prev) -> Bool[Array, ""]:
    """True if the step from G_old to G_new (length h, previous step h_prev from G_prev) resolves
    every test function (see the module docstring)."""
    same = jnp.sign(G_new) == jnp.sign(G_old)
    lo = jnp.minimum(jnp.abs(G_old), jnp.abs(G_new))
    first = ~has_prev & (jnp.abs(G_new - G_old) > ALPHA * jnp.maximum(lo, G_FLOOR))  # no curvature yet
    c2 = 2.0 * ((G_new - G_old) / h - (G_old - G_prev) / jnp.maximum(h_prev, 1e-300)) / (h + h_prev)
    curv = has_prev & (jnp.abs(c2) * h * h / 8.0 > BETA * lo)
    return ~jnp.any(same & (first | curv))


class LaneState(eqx.Module):
    """Per-branch state carried between steps: point y, tangent t (t_prev at the point before),
    next step ds, test functions at the point (G) and at the point before (G_prev), the step
    length that joined them (h_prev); with detection, the monodromy Φ (2n, 2n) and
    ⟨tr M⁻¹(C + D)⟩ at the point (zeros without)."""

    y: Float[Array, " N1"]
    t: Float[Array, " N1"]
    t_prev: Float[Array, " N1"]
    ds: Float[Array, ""]
    G: Float[Array, " 3"]
    G_prev: Float[Array, " 3"]
    h_prev: Float[Array, ""]
    has_prev: Bool[Array, ""]
    Phi: Float[Array, "m m"]
    trace_mean: Float[Array, ""]


def step(system, lane: LaneState, start, y_first, orient, ctl: StepControl, *, hb, setter, detect: bool, n_intervals: int):
    """One continuation attempt of one branch (or, with `start`, the solve of its first point at
    λ = λ_start from the guess y_first, its tangent oriented along `orient`).

    Returns (ok, z, r, its, linearisations, new LaneState): ok says whether z is accepted as the next stored point;
    the new state already holds the next step size (and is unchanged otherwise but for ds)."""
    N1 = lane.y.shape[0]
    e_lam = jnp.zeros(N1).at[-1].set(1.0)
    # the step that would pass λ_end while heading for it ends on λ_end: its predictor is
    # shortened to reach λ_end and its corrector fixes λ there (as the first point's does), so a
    # branch ends at the end of its range instead of up to a step beyond it
    t_lam = lane.t[-1] * ctl.dirn
    to_end = (ctl.lam_end - lane.y[-1]) * ctl.dirn
    last = (~start) & (t_lam > 0) & (lane.ds * t_lam > to_end) & (to_end > 0)
    ds = jnp.where(last, to_end / jnp.maximum(t_lam, 1e-300), lane.ds)
    row = jnp.where(start | last, e_lam, lane.t)
    # second-order predictor: y + Δs t + ½Δs² κ, κ ≈ (t_i − t_{i−1})/h_{i−1}, the term at most ½Δs long
    kappa = jnp.where(lane.has_prev, (lane.t - lane.t_prev) / jnp.maximum(lane.h_prev, 1e-300), 0.0)
    bend = 0.5 * ds**2 * kappa * ctl.curvature
    bend = bend * jnp.minimum(1.0, 0.5 * ds / jnp.maximum(jnp.linalg.norm(bend), 1e-300))
    anchor = jnp.where(start, y_first, lane.y + ds * lane.t + bend)
    anchor = jnp.where(last, anchor.at[-1].set(ctl.lam_end), anchor)
    at_min = lane.ds <= ctl.ds_min * 1.000001
    z, r, its, res, tn, n_lin = bordered_solve(
        hb, setter, system, ctl.wbar_fixed, row, anchor, anchor, tol=ctl.tol,
        max_iter=jnp.where(start, 4 * ctl.max_iter, ctl.max_iter), max_step=jnp.where(start, 0.2, jnp.inf),
        t_row=jnp.where(start, orient, lane.t), max_contraction=jnp.where(start, jnp.inf, ctl.contraction),
        cos_turn=jnp.where(start | at_min | ~ctl.early_turn, -jnp.inf, ctl.cos_turn), check_by_residual=True,
        residual_on=~start,
    )
    converged = (res == 0) & jnp.all(jnp.isfinite(tn))
    cos_t = tn @ lane.t
    turned = (res == TURNED) | (converged & (cos_t < ctl.cos_turn))
    turn_ok = ~turned | at_min
    h = jnp.linalg.norm(z - lane.y)
    at_floor = lane.ds <= ctl.resolution * 1.000001
    d = (z - lane.y) / jnp.maximum(h, 1e-300)
    straight = at_floor | (jnp.minimum(d @ lane.t, d @ tn) >= ctl.cos_secant)
    if detect:
        wbar, s = setter(system, z[-1], ctl.wbar_fixed)
        G, Phi, trace_mean = test_functions(z[:-1], wbar, s, hb, n_intervals)
        det_ok = jnp.all(jnp.isfinite(G)) & (at_floor | detection_ok(lane.G, G, lane.G_prev, h, lane.h_prev, lane.has_prev))
    else:
        G, Phi, trace_mean = jnp.zeros(N_TESTS), lane.Phi, lane.trace_mean
        det_ok = jnp.asarray(True)
    ok = converged & (start | (turn_ok & straight & det_ok))
    grow = jnp.clip(jnp.sqrt(4.0 / jnp.maximum(its, 1)), 0.5, 2.0)
    # rejected: turned too far -> by the angle (a corner of the branch turns as far at half the step);
    # resolved only too coarsely (secant, detection) -> halved, not below the resolution; else halved
    # (a power of ½, so that step sizes stay products of fixed factors and a branch's schedule
    # does not depend on rounding: a batched lane and a single run take the same steps)
    angle = jnp.arccos(jnp.clip(cos_t, -1.0, 1.0))
    k = jnp.clip(jnp.ceil(jnp.log2(angle / (0.8 * jnp.arccos(ctl.cos_turn)))), 1.0, 3.0)
    by_angle = 2.0 ** -k
    refine = converged & turn_ok & ~(straight & det_ok)
    shrink = jnp.where(refine, jnp.maximum(lane.ds * 0.5, jnp.minimum(ctl.resolution, lane.ds)),
                       lane.ds * jnp.where(turned & ~at_min, by_angle, 0.5))
    ds_next = jnp.where(start, lane.ds, jnp.where(ok, jnp.clip(lane.ds * grow, ctl.ds_min, ctl.ds_max), shrink))
    new = LaneState(
        y=jnp.where(ok, z, lane.y), t=jnp.where(ok, tn, lane.t), t_prev=jnp.where(ok, lane.t, lane.t_prev), ds=ds_next,
        G=jnp.where(ok, G, lane.G), G_prev=jnp.where(ok, lane.G, lane.G_prev),
        h_prev=jnp.where(ok, h, lane.h_prev), has_prev=jnp.where(ok, ~start, lane.has_prev),
        Phi=jnp.where(ok, Phi, lane.Phi), trace_mean=jnp.where(ok, trace_mean, lane.trace_mean),
    )
    return ok, z, r, its, n_lin, new


def branch_status(start, ok, lam, n_new, steps, ds_next, ctl: StepControl, max_points: int):
    """Status after a step: −1 running, else one of STATUS_MESSAGES' codes."""
    run = jnp.asarray(-1, jnp.int32)
    status = jnp.where(start, jnp.where(ok, run, INITIAL_FAILED), run)
    stepped = ~start
    span = jnp.abs(ctl.lam_end - ctl.lam_start)
    # the last step ends on λ_end (`step`): reached within the rounding of its corrector's update
    status = jnp.where(stepped & ok & ((lam - ctl.lam_end) * ctl.dirn >= -1e-12 * (1.0 + jnp.abs(ctl.lam_end))), REACHED_END, status)
    status = jnp.where(stepped & (status < 0) & ok & ((lam - ctl.lam_start) * ctl.dirn < -0.05 * span), LEFT_RANGE, status)
    status = jnp.where(stepped & (status < 0) & (ds_next < ctl.ds_min * 0.999999), STEP_TOO_SMALL, status)
    status = jnp.where((status < 0) & (n_new >= max_points), MAX_POINTS, status)
    status = jnp.where(stepped & (status < 0) & (steps >= ctl.max_steps), MAX_STEPS, status)
    return status.astype(jnp.int32)

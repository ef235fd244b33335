r"""Two-parameter bifurcation curves: saddle-node (fold) and period-doubling points followed in
(ω̄, p), for a scalar system parameter p (ζ, c, T_p1, k_Ci, H_i, φ_pi, …).

Both use a *minimally augmented* system (Govaerts; as MATCONT): the state u = [θ_c; ω̄] and the
normalised parameter λ = (p − p_lo)/(p_hi − p_lo) solve N + 1 equations

    ε(θ_c, ω̄, p) = 0,        g(θ_c, ω̄, p) = 0,

where g is the last component of the solution of the bordered system

    [A  b] [v]   [0]
    [cᵀ 0] [g] = [1],

with A = ∂ε/∂θ_c (fold: a singular Jacobian) or A = Φ + I (period doubling: a Floquet
multiplier at −1, Φ the Magnus monodromy that `stability` and `bifurcation_points` use, so the
curves pass through the points those locate). g vanishes exactly where A is singular, is smooth
there and changes sign; its gradient comes from reverse-mode autodiff through the Jacobian (JVPs
of the residual) or through the monodromy, never by hand. The borders b, c are the singular
vectors of A at the start of each segment of the curve (recomputed every `segment` points).

The curve is continued by the project's one step function and loop (`_step.step`,
`_loop.run_queue`) with this extended residual in place of the HBM residual: pseudo-arclength in
y = [θ_c; ω̄; λ]. Along each curve, codim-2 points are turning points in p (the p-component of
the tangent changes sign): on a fold curve a cusp (two folds merge: the jump disappears), on a
period-doubling curve the closing of the window (its two period doublings merge). Each is
located by regula falsi on that tangent component, re-solving the extended system between the
stored points (`_locate.locate_on_segment`); on a PD curve a maximum in p closes the window, a
minimum opens one.

Where the arclength continuation stops (a singular point it cannot step over, a stall), the curve
goes on by sampling p (`_sample_on`): each next point is the fold or period doubling nearest the
extrapolated ω̄ on a short independent frequency branch at that p.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _programs as programs
from ._residual import HarmonicBalance
from ._system import System

FOLD = "saddle-node"
STALL_SPAN = 0.05  # a loop or return to p_lo within this fraction of the range is a stall (`follow`)
DS0, SEGMENT = 0.005, 60  # `follow`'s first step and points per segment (`_warm_up` compiles for these)
_COS_JUMP = float(np.cos(np.radians(30.0)))  # a stored step's secant within 30° of both end tangents
PD = "period-doubling"
# The corrector's early stop (`_corrector.newton`, max_contraction) on each kind of curve. Period
# doubling: 0.5, so a step that will be rejected costs ~3 linearisations instead of up to 13 (the
# paper map over zeta 0.02-0.12, K = 25: the curves' period-doubling segments 38.0 -> 28.3 s,
# linearisations 5548 -> 4158, the same 32 codim-2 points to 1e-6 in zeta). Fold: none; with 0.5
# the closed fold curve near wbar 0.977 of that map ended after 49 of its 246 points, missing two
# of its three cusps (and its linearisations cost ~1 ms, a seventh of a period-doubling one).
CONTRACTION = {FOLD: float("inf"), PD: 0.5}


class _NamedSetter(eqx.Module):
    """setter(system, value) -> system for one parameter name. Equal names give equal (hashable)
    setters, so compiled programs that take the setter as a static argument are reused."""

    name: str = eqx.field(static=True)

    def __call__(self, system, value):
        if self.name == "zeta":
            return system.with_zeta(value)
        from ._fit import _param

        return _param(self.name, system)[1](system, value)


def parameter_setter(name: str, system: System):
    """(setter(system, value) -> system, name) for a parameter name: zeta, c, I_f, T_m, T_p1..,
    k1.., H1.., phip1.., phin1.., sigma_C, sigma_H, T_pr1, T_pr2, phi_pr. ValueError listing the
    valid names otherwise."""
    if name != "zeta":
        from ._fit import _param

        try:
            _param(name, system)
        except ValueError:
            raise ValueError(f"--param: unknown parameter {name!r}; valid names: {', '.join(parameter_names(system))}") from None
    return _NamedSetter(name), name


def parameter_names(system: System) -> list:
    """The scalar parameter names `parameter_setter` accepts for this system."""
    names = ["zeta", "c", "I_f", "T_m"] + [f"T_p{i + 1}" for i in range(system.excitation.n_max)]
    nl = system.nonlinearity
    if hasattr(nl, "k_C"):
        N = int(np.shape(nl.k_C)[0])
        for pre in ("k", "H", "phip", "phin"):
            names += [f"{pre}{i + 1}" for i in range(N)]
        names += ["sigma_C", "sigma_H", "T_pr1", "T_pr2", "phi_pr"]
    return names


class _Curve(eqx.Module):
    """The extended problem, in the place of a HarmonicBalance in `_loop.run_queue` (static)."""

    hb: HarmonicBalance = eqx.field(static=True)
    kind: str = eqx.field(static=True)
    setter: Callable = eqx.field(static=True)
    n_intervals: int = eqx.field(static=True)

    def system_at(self, data, lam):
        system, b, c, p_lo, p_span = data
        return self.setter(system, p_lo + lam * p_span)

    def matrix(self, x, wbar, s):
        if self.kind == FOLD:
            return self.hb.linearise(x, wbar, s)[1]
        from ._stability import monodromy

        Phi, _, _ = monodromy(x, wbar, s, self.hb, self.n_intervals)
        return Phi + jnp.eye(Phi.shape[0])

    def test(self, u, lam, data):
        """g(θ_c, ω̄, λ), the bordered test function (differentiable in u and λ)."""
        _, b, c, _, _ = data
        x, wbar = u[:-1], u[-1]
        s = self.system_at(data, lam)
        if self.kind == FOLD:
            return _bordered_g(self.hb.linearise(x, wbar, s)[1], b, c)
        # Period doubling: dg = −wᵀ dΦ v (w, v: the bordered solutions), and
        # wᵀ dΦ v = Σ_k l_kᵀ dE_k r_k with r_k = E_{k−1}⋯E_1 v, l_k = (E_N⋯E_{k+1})ᵀ w. So the
        # gradient is that of a sum over intervals with l, r frozen: no reverse pass through the
        # product scan (about 2x cheaper than differentiating `monodromy`, measured at K = 12).
        # The intervals on the last axis (m, m, N): for one DOF every product is elementwise on
        # the stack, ~30 % cheaper with its gradient than stacks (N, 2, 2) (`exponentials_last`).
        from ._stability import mul_last, mv_last, propagators_last

        E = propagators_last(x, wbar, s, self.hb, self.n_intervals)[0]
        m = E.shape[0]
        Es = jax.lax.stop_gradient(E)
        P = jax.lax.associative_scan(lambda a, b: mul_last(b, a), Es, axis=2)  # P_k = E_k ⋯ E_1
        Q = jax.lax.associative_scan(lambda a, b: mul_last(a, b), Es, axis=2, reverse=True)  # E_N ⋯ E_k
        vg, w = _bordered_pair(P[..., -1] + jnp.eye(m), b, c)
        v = vg[:m]
        r = jnp.concatenate([v[:, None], mv_last(P[..., :-1], v[:, None])], axis=1)  # r_k = P_{k−1} v
        l = jnp.concatenate([mv_last(jnp.swapaxes(Q[..., 1:], 0, 1), w[:, None]), w[:, None]], axis=1)  # (E_N ⋯ E_{k+1})ᵀ w
        S = -jnp.sum(l * mv_last(E, r))
        return jax.lax.stop_gradient(vg[-1]) + (S - jax.lax.stop_gradient(S))

    def extended(self, y, setter, data, wbar_fixed):
        """(F, ∂F/∂u, ∂F/∂λ) at y = [θ_c; ω̄; λ] (the `HarmonicBalance.extended` signature)."""
        u, lam = y[:-1], y[-1]
        x, wbar = u[:-1], u[-1]
        s = self.system_at(data, lam)
        eps, J, _, _, eps_w = self.hb.linearise(x, wbar, s)
        _, eps_l = jax.jvp(lambda l: self.hb.residual(x, wbar, self.system_at(data, l)), (lam,), (jnp.ones_like(lam),))
        g, (gu, gl) = jax.value_and_grad(self.test, argnums=(0, 1))(u, lam, data)
        F = jnp.concatenate([eps, g[None]])
        Jx = jnp.concatenate([jnp.concatenate([J, eps_w[:, None]], axis=1), gu[None]], axis=0)
        return F, Jx, jnp.concatenate([eps_l, gl[None]])


def _bordered(A, b, c):
    """The bordered matrix [A b; cᵀ 0] and e_{m+1}."""
    m = A.shape[0]
    return jnp.block([[A, b[:, None]], [c[None, :], jnp.zeros((1, 1))]]), jnp.zeros(m + 1).at[-1].set(1.0)


def _bordered_pair(A, b, c):
    """[v; g] solving [A b; cᵀ 0][v; g] = e_{m+1}, and w, the first m entries of the transposed solve."""
    M, e = _bordered(A, b, c)
    return jnp.linalg.solve(M, e), jnp.linalg.solve(M.T, e)[: A.shape[0]]


def _bordered_g(A, b, c):
    """g, the last entry of the solution of [A b; cᵀ 0] x = e_{m+1}."""
    M, e = _bordered(A, b, c)
    return jnp.linalg.solve(M, e)[-1]


def _curve_setter(data, lam, wbar_fixed):
    return lam, data


@programs.jit
def _matrix_at(problem: _Curve, y, data0):
    return problem.matrix(y[:-2], y[-2], problem.system_at(data0, y[-1]))


@programs.jit
def _resolve(problem: _Curve, data, lam, u0, tol):
    """Newton in u = [θ_c; ω̄] on the extended system at fixed λ (compiled once per problem)."""
    from ._corrector import newton

    def fj(u):
        F, Jx, _ = problem.extended(jnp.concatenate([u, lam[None]]), _curve_setter, data, 0.0)
        return F, Jx

    return newton(fj, u0, tol=tol, max_iter=30)[:4]


def _borders(problem: _Curve, y, data0):
    """b, c: left and right singular vectors of A's smallest singular value at y."""
    A = np.asarray(_matrix_at(problem, jnp.asarray(y, jnp.float64), data0))
    U, S, Vt = np.linalg.svd(A)
    return jnp.asarray(U[:, -1]), jnp.asarray(Vt[-1]), float(S[-1] / max(S[0], 1e-300))


class Curve(eqx.Module):
    """A two-parameter bifurcation curve (host arrays).

    Fields:
        kind: "saddle-node" or "period-doubling".
        parameter: the parameter's name; p: (M,) its values; wbar: (M,) ω̄; rms: (M,) RMS of DOF 1
            (rad); theta_c: (M, N) the solutions; tangent: (M, N+2) unit tangents in
            [θ_c; ω̄; λ], λ = (p − p_lo)/(p_hi − p_lo).
        codim2: tuple of dicts (type, p, wbar, rms, index) located on the curve.
        end: why the curve stopped: "left the range", "returned to the start value" (a closed
            U-shaped curve ends on p = p_lo), "closed loop" (back at its start), "max points",
            "step too small", or "singular point" (it turned back onto itself at a point it
            could not step over in two tries, `_retrace`; it stops before that point).
        start: dict(wbar, p) of the bifurcation point it was started from.
        sampled: index of the first point found by sampling p after the curve stopped (`follow`,
            `_sample_on`; len(p) if none); those points are located on independent frequency
            branches, one per sampled p, and carry secant tangents; no codim-2 point is located
            among them. stopped: why the arclength part stopped ("singular point", "step too
            small") when it was sampled on, else "". `end` then says how the sampling ended
            ("left the range", "returned to the start value", or "lost": no such point near the
            extrapolated ω̄ at the next sample).
    """

    kind: str = eqx.field(static=True)
    parameter: str = eqx.field(static=True)
    p: np.ndarray
    wbar: np.ndarray
    rms: np.ndarray
    theta_c: np.ndarray
    tangent: np.ndarray
    codim2: tuple
    end: str = eqx.field(static=True)
    start: dict
    sampled: int = eqx.field(static=True, default=-1)
    stopped: str = eqx.field(static=True, default="")


def follow(system: System, point: dict, parameter, p_range, *, hb: HarmonicBalance, wbar_range=(0.0, np.inf), kind=None,
           direction: int = 1, ds: float = DS0, ds_max: float = 0.02, tol: float = 1e-10, max_points: int = 2000,
           segment: int = SEGMENT, n_intervals: int | None = None, parameter_name: str | None = None, sample: bool = True) -> Curve:
    """Follow one fold or period-doubling point of a frequency branch in (ω̄, p).

    Arguments:
        system: the system at p = p_range[0] or wherever `point` was located (its p is read back).
        point: a located bifurcation point from `bifurcation_points` (keys y, type_floquet), or
            dict(y=[θ_c; ω̄], type_floquet=kind, p=value).
        parameter: a name (see `parameter_names`) or a setter(system, value) -> system.
        p_range: (p_lo, p_hi), the parameter range; wbar_range: the ω̄ range (the curve stops
            when it leaves either).
        direction: +1 to start towards larger p, −1 towards smaller.
        ds, ds_max: arclength steps in y = [θ_c (rad); ω̄; λ] (λ: p normalised to the range).
        segment: points per segment (the borders are recomputed at each segment's start).
        sample: where the curve stops at a singular point or a stall, go on by sampling p
            (`_sample_on`: the fold or period doubling near the extrapolated ω̄ on a short
            independent frequency branch every 1/40 of the range); False: stop there.
    Returns a `Curve` (codim-2 points located on its arclength part).
    """
    from ._continuation import check_step_control
    from ._stability import default_intervals

    if isinstance(parameter, str):
        setter, pname = parameter_setter(parameter, system)
    else:
        setter, pname = parameter, parameter_name or getattr(parameter, "__name__", "p")
    kind = kind or point["type_floquet"]
    if kind not in (FOLD, PD):
        raise ValueError(f"follow: a saddle-node or period-doubling point is needed, got {kind!r}")
    p_lo, p_hi = (float(v) for v in p_range)
    if not p_hi > p_lo:
        raise ValueError(f"p_range: need p_lo < p_hi, got {p_range}")
    n_int = default_intervals(hb) if n_intervals is None else int(n_intervals)
    prob = _Curve(hb=hb, kind=kind, setter=setter, n_intervals=n_int)
    span = p_hi - p_lo
    p0 = float(point.get("p", p_lo))
    from_lo = abs(p0 - p_lo) < 1e-12 * max(1.0, abs(p_lo))  # a curve from p_lo may return to it
    y_start = np.concatenate([np.asarray(point["y"], float), [(p0 - p_lo) / span]])
    N1 = y_start.size - 1
    f64 = lambda v: jnp.asarray(v, jnp.float64)
    data0 = (system, jnp.zeros(1), jnp.zeros(1), f64(p_lo), f64(span))
    max_points_seg, max_steps, max_iter = check_step_control(ds, 1e-7, ds_max, tol, 0.5, segment, None, 12, 1e-3)
    Ys, Ts = [], []
    y, orient = y_start, np.zeros(N1 + 1)
    orient[-1] = float(np.sign(direction) or 1.0)
    end = "max points"
    first = True
    seg_ds_max, jumps, retraces, ds_next, genuine = ds_max, 0, 0, ds, set()
    while sum(len(a) for a in Ys) < max_points:
        b, c, _ = _borders(prob, y, data0)
        out = _segment(prob, system, b, c, p_lo, span, y, orient, min(ds_next, seg_ds_max), seg_ds_max, tol, max_iter, max_steps,
                       max_points_seg)
        ds_next = ds
        n = int(out["n_out"][0])
        Yseg, Tseg = np.asarray(out["Y"][0, :n]), np.asarray(out["T"][0, :n])
        if n == 0:
            end = "start point did not converge" if first else "step too small"
            break
        # a step that landed on another part of the curve (the two legs of a U-shaped curve can
        # lie closer than a step): its secant leaves the end tangents. Keep the points before it
        # and go on from there with smaller steps.
        d = np.diff(Yseg, axis=0)
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        cos = np.minimum(np.sum(d * Tseg[:-1], axis=1), np.sum(d * Tseg[1:], axis=1))
        bad = np.nonzero(cos < _COS_JUMP)[0]
        cut = int(bad[0]) + 1 if len(bad) else n
        status = int(out["status_out"][0]) if not len(bad) else -1
        Yseg, Tseg = Yseg[:cut], Tseg[:cut]
        if len(bad):
            jumps += 1
            seg_ds_max = max(seg_ds_max / 4, 1e-4)
            if jumps > 20:
                end = "step too small"
                break
        else:
            seg_ds_max = min(seg_ds_max * 2, ds_max)
        if not first:
            Yseg, Tseg = Yseg[1:], Tseg[1:]  # the segment's first point is the previous segment's last
        # the curve ends where it leaves the range (λ outside [0, 1], ω̄ outside wbar_range): nothing
        # after the first point outside is kept or looked at (a retrace beyond it included)
        lam, w = Yseg[:, -1], Yseg[:, -2]
        out_of = (lam < -1e-12) | (lam > 1 + 1e-12) | (w < wbar_range[0]) | (w > wbar_range[1])
        k_out = int(np.argmax(out_of)) if np.any(out_of) else None
        if k_out is not None:
            Yseg, Tseg = Yseg[: k_out + 1], Tseg[: k_out + 1]
        # a stall that turned the curve back onto itself (`_retrace`): drop the points from a little
        # before it and step over it from there, with fresh borders (further back each time)
        # On a period-doubling curve a turn after which the curve runs on beside its earlier points
        # is kept when its later leg is another solution (`_came_back`): a genuine sharp turning
        # point (a window opening or closing within 1e-5 of arclength, legs 2e-4 apart in ω̄).
        Y_all, T_all = np.concatenate(Ys + [Yseg]), np.concatenate(Ts + [Tseg])
        final = k_out is not None
        r = _retrace(Y_all, T_all, DS0, skip=genuine, final=final)
        while r is not None and kind == PD and not _came_back(prob, system, data0, Y_all, T_all, *r, tol, max_iter, max_points_seg):
            genuine.add(r[0])
            r = _retrace(Y_all, T_all, DS0, skip=genuine, final=final)
        if r is not None:
            r = r[0]
            retraces += 1
            i0 = _back_from(Y_all, r, 2 * DS0 * retraces)
            genuine = {k for k in genuine if k < i0}
            Ys, Ts = [Y_all[: i0 + 1]], [T_all[: i0 + 1]]
            if retraces > 2:
                end = "singular point"
                break
            y, orient = Y_all[i0], T_all[i0]
            ds_next = min(1.5 * float(np.linalg.norm(Y_all[r] - Y_all[i0])), ds_max)
            seg_ds_max = max(seg_ds_max, ds_next)
            first = False
            continue
        if k_out is not None:
            Ys.append(Yseg)
            Ts.append(Tseg)
            end = "returned to the start value" if Yseg[-1, -1] < 0 and from_lo else "left the range"
            break
        # a closed curve (an isola of folds, say) comes back to its start, or to a point it
        # already passed in the same direction: stop after one lap
        if sum(len(a) for a in Ys) > 10 and len(Yseg):
            back = np.linalg.norm(Yseg - y_start, axis=1) < 0.5 * ds_max
            old_Y, old_T = np.concatenate(Ys)[:-5], np.concatenate(Ts)[:-5]
            if len(old_Y):
                dist = np.linalg.norm(Yseg[:, None, :] - old_Y[None], axis=2)
                same = (dist < 1e-3) & (np.einsum("ki,ji->kj", Tseg, old_T) > 0.99)
                back |= np.any(same, axis=1)
            if np.any(back):
                k = int(np.argmax(back))
                Ys.append(Yseg[: k + 1])
                Ts.append(Tseg[: k + 1])
                end = "closed loop"
                break
        Ys.append(Yseg)
        Ts.append(Tseg)
        if status == 2:
            end = "step too small"
            break
        if len(Yseg):
            y, orient = Yseg[-1], Tseg[-1]
        first = False
    Y = np.concatenate(Ys) if Ys else np.zeros((0, N1 + 1))
    T = np.concatenate(Ts) if Ts else np.zeros((0, N1 + 1))
    if end in ("closed loop", "returned to the start value") and len(Y) >= 3 and from_lo:
        # a "loop" or a return to p_lo that never left the start's neighbourhood is the curve
        # zig-zagging at a stall, not an isola or a U-shaped curve: keep it up to its first turn
        # in p and go on as from a singular point (on the paper map in zeta from 0.04 the
        # primary fold zig-zags between zeta 0.0403 and 0.0406, 1.5 % of the range, while single
        # branches at 0.05, 0.07, 0.09 all have the fold)
        turns = np.nonzero(np.sign(T[:-1, -1]) * np.sign(T[1:, -1]) < 0)[0]
        if len(turns) and float(np.max(Y[:, -1])) < STALL_SPAN:
            Y, T = Y[: int(turns[0]) + 1], T[: int(turns[0]) + 1]
            end = "singular point"
    n_arc, stopped = len(Y), ""
    if sample and end in ("singular point", "step too small") and len(Y) >= 1:
        # go on by sampling: the point of this kind near the predicted ω̄ on an independent
        # frequency branch at each next p (`_sample_on`); also from a start where the arclength
        # part stopped at once (a fold of a ladder of tiny folds at the stage transitions, each
        # pair meeting in a cusp close by)
        Ysm, Tsm, end_s = _sample_on(prob, system, data0, Y, T, wbar_range, returns=from_lo)
        stopped, end = end, end_s
        if len(Ysm):
            Y, T = np.concatenate([Y, Ysm]), np.concatenate([T, Tsm])
    if end == "returned to the start value" and len(Y) >= 2 and not stopped:
        # end exactly on p = p_lo: regula falsi on λ along the last step (re-solving on the curve
        # there, so the end is the point of this leg, not a nearby fold or PD of another)
        from ._locate import locate_on_segment

        b, c, _ = _borders(prob, Y[-2], data0)
        r = locate_on_segment((system, b, c, f64(p_lo), f64(span)), _Seg(hb=prob, y=Y, tangent=T), len(Y) - 2, lambda y, t: y[-1],
                              setter=_curve_setter, tol=tol, gtol=1e-13, xtol=1e-15)
        if r["converged"]:
            Y[-1], T[-1] = np.asarray(r["y"]), np.asarray(r["tangent"])
    n_dof = system.n_dof
    rms = hb.rms(Y[:, :-2], n_dof)[:, 0] if len(Y) else np.zeros(0)  # Y is NumPy: no JAX dispatch
    p = p_lo + Y[:, -1] * span
    curve = Curve(kind=kind, parameter=pname, p=p, wbar=Y[:, -2], rms=rms, theta_c=Y[:, :-2], tangent=T, codim2=(), end=end,
                  start=dict(wbar=float(y_start[-2]), p=p0), sampled=n_arc, stopped=stopped)
    return eqx.tree_at(lambda c: c.codim2, curve, tuple(_codim2(prob, system, curve, (p_lo, span), tol)))


SAMPLE_DL, W_WINDOW, W_NEAR = 0.025, 0.003, 1e-3  # `_sample_on`: λ step; ω̄ half-window; match


def _sample_on(prob, system, data0, Y, T, wbar_range, returns: bool):
    """Continue a curve that stopped (a singular point, a stall) by sampling p: at each next
    λ_k = λ_last ± k·SAMPLE_DL (p moves by SAMPLE_DL·span per sample, in the direction of travel)
    the fold or period doubling nearest the ω̄ extrapolated from the last two points is located
    on an independent frequency branch over that ω̄ ± W_WINDOW (`_locate_near`), and kept if
    within W_NEAR of it. Stops at the range's end ("left the range", or "returned to the start
    value" at p_lo for a curve that started there) or where none is found ("lost": the curve
    turned, ended in a codim-2 point or moved faster than the extrapolation, between the last
    sample and the next; not located). The fold near ω̄ 0.97 of the paper map in ζ stalls at
    ζ = 0.023 (the arclength steps shrink through zig-zags 1e-3 wide in θ_c, 1e-6 in ω̄) but is a
    fold of every single-ζ branch up to ζ = 0.12: the samples find it at each ζ.
    Returns (Y (k, N+2), unit secant tangents (k, N+2) with the travel's λ-sign, end)."""
    p_lo, span = float(data0[3]), float(data0[4])
    sgn = float(np.sign(T[-1, -1]) or 1.0)
    lam, w = Y[-1, -1], Y[-1, -2]
    back = np.nonzero(np.abs(Y[:-1, -1] - lam) >= 0.25 * SAMPLE_DL)[0]
    if not len(back) and abs(Y[0, -1] - lam) > 1e-12:  # a short arclength part: its secant from the start
        back = np.asarray([0])
    hist = [(Y[back[-1], -1], Y[back[-1], -2]) if len(back) else (lam, w), (lam, w)]
    theta, out, end = Y[-1, :-2], [], "lost"
    while True:
        lam_n = min(max(lam + sgn * SAMPLE_DL, 0.0), 1.0)
        if lam_n == lam:
            end = "returned to the start value" if lam_n == 0.0 and returns else "left the range"
            break
        (l1, w1), (l2, w2) = hist[-2:]
        wp = w2 + ((w2 - w1) / (l2 - l1) * (lam_n - l2) if abs(l2 - l1) > 1e-12 else 0.0)
        if not wbar_range[0] + W_WINDOW < wp < wbar_range[1] - W_WINDOW:
            end = "left the range"
            break
        r = _locate_near(prob, prob.setter(system, jnp.asarray(p_lo + lam_n * span, jnp.float64)), theta, wp)
        if r is None:
            break
        w, theta = r
        out.append(np.concatenate([theta, [w, lam_n]]))
        hist.append((lam_n, w))
        lam = lam_n
    Ys = np.asarray(out).reshape(-1, Y.shape[1])
    if not len(Ys):
        return Ys, Ys.copy(), end
    d = np.diff(np.concatenate([Y[-1:], Ys]), axis=0)
    d *= sgn * np.sign(d[:, -1:])
    return Ys, d / np.linalg.norm(d, axis=1, keepdims=True), end


def _locate_near(prob, s, theta, wp):
    """(ω̄, θ_c) of the fold (or period doubling) of system s nearest wp within W_NEAR, or None:
    a frequency branch over wp ± W_WINDOW (detection off, arclength steps ≤ 0.1, 0.02 for period
    doubling, in y = [θ_c; ω̄], from both ends,
    starting from the orbit theta), its folds (the tangent's ω̄-component changes sign) or
    period doublings (det(Φ + I) changes sign) located as `locate_folds` / `bifurcation_points` do."""
    from ._bifurcations import _mono_det
    from ._continuation import continuation
    from ._locate import fold_test, locate_on_segment

    hb, n_int = prob.hb, prob.n_intervals
    guess = jnp.asarray(theta, jnp.float64)
    for direction in ("up", "down"):
        b = continuation(s, wp - W_WINDOW, wp + W_WINDOW, hb=hb, direction=direction, guess=guess, ds=W_WINDOW / 2,
                         ds_max=0.1 if prob.kind == FOLD else 0.02, detect=False).trim()
        n = int(b.n_points)
        if n < 2:
            continue
        Yb = np.asarray(b.y)[:n]
        if prob.kind == FOLD:
            g, test = np.asarray(b.tangent)[:n, -1], fold_test
        else:
            test = lambda y, t: float(_mono_det(jnp.asarray(y), s, hb, n_int, -1.0)[0])
            g = np.asarray([test(y, None) for y in Yb])
        found = []
        for k in np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0)[0]:
            if min(abs(Yb[k, -1] - wp), abs(Yb[k + 1, -1] - wp)) > W_NEAR + abs(Yb[k + 1, -1] - Yb[k, -1]):
                continue  # far from the prediction
            r = locate_on_segment(s, b, int(k), test)
            if r["converged"] and abs(float(r["y"][-1]) - wp) <= W_NEAR:
                found.append((float(r["y"][-1]), np.asarray(r["y"])[:-1]))
        if found:
            return min(found, key=lambda f: abs(f[0] - wp))
    return None


def _retrace(Y, T, rho: float, skip=(), final: bool = False):
    """(i, j) for a stored point i where the curve turned back onto itself, or None (turning
    points in `skip` passed over).

    Near a point where the extended system is almost singular the step control can shrink the
    steps below the width of the singular zone; the tangent then turns by 180° within it and the
    curve comes back along its own points (measured on the paper system's primary fold at K = 10,
    ζ ≈ 0.0763: the independent single-ζ branches keep the fold beyond it). Its signature: the
    λ-component of the tangent changes sign at i (as at a genuine turning point in p), but j, the
    first later point at distance ≥ 2 rho from Y[i], lies within 0.2 × that distance of the
    points before i (there: 0.004 × ). At a genuine turning point (a cusp, a closing window) the
    curve usually goes on in ω̄ and θ_c, away from its earlier points; where its legs stay that
    close (period-doubling curves of the paper map at ζ 0.0677 and 0.0429), `_came_back` tells.
    `final`: Y ends there (the curve left the range): a retrace shorter than 2 rho is judged by
    its last point (on the paper map in ζ from 0.04, the primary fold stalled at ζ 0.040178 and
    came back along itself to ζ = 0.04: without this a cusp and "returned to the start value")."""
    tl = T[:, -1]
    for i in np.nonzero(np.sign(tl[:-1]) * np.sign(tl[1:]) < 0)[0]:
        if int(i) in skip:
            continue
        d = np.linalg.norm(Y[i + 1:] - Y[i], axis=1)
        far = np.nonzero(d >= 2 * rho)[0]
        if not len(far):
            if not (final and len(d) and d[-1] > 0):
                continue  # not decided yet: the next segment will tell
            far = np.asarray([len(d) - 1])
        j = i + 1 + int(far[0])
        if _distance_to_polyline(Y[j], Y[: i + 1]) < 0.2 * d[far[0]]:
            return int(i), int(j)
    return None


def _came_back(prob, system, data0, Y, T, i: int, j: int, tol, max_iter, max_points_seg) -> bool:
    """True if, after turning point i (flagged by `_retrace`), the later point Y[j] is a point the
    curve had passed: the curve before i re-solved at j's λ (`_resolve_from_polyline`, from each
    of the nearest earlier segments that reach that λ) gives Y[j] again, to 1e-6 in y (or no
    re-solve converges). False: the leg after the turn is another solution (a sharp turn; on fold
    curves also zig-zags with legs 1e-3 apart in θ_c, so `follow` asks only on PD curves)."""
    zs = [z for z in _resolve_from_polyline(prob, system, data0, Y[j], Y[: i + 1], T[j], tol, max_iter, max_points_seg)
          if z is not None]
    return not zs or any(np.linalg.norm(z - Y[j]) <= 1e-6 for z in zs)


def _resolve_from_polyline(prob, system, data0, x, P, t, tol, max_iter, max_points_seg, n_max: int = 4):
    """The extended system re-solved at x's λ from the polyline P interpolated at that λ, from each
    of the (at most n_max) bracketing segments nearest x, nearest first: a list of points (None
    where Newton failed; empty if P never reaches that λ). The solve is the loop's first-point
    solve at fixed λ (`_segment` with one step allowed), so no other program is compiled."""
    lam = x[-1]
    cand = []
    for k in np.nonzero((P[:-1, -1] - lam) * (P[1:, -1] - lam) <= 0)[0]:
        a, b_ = P[k], P[k + 1]
        w = 0.0 if b_[-1] == a[-1] else (lam - a[-1]) / (b_[-1] - a[-1])
        q = a + w * (b_ - a)
        q[-1] = lam
        cand.append((float(np.linalg.norm(q - x)), q))
    out = []
    p_lo, span = float(data0[3]), float(data0[4])
    for _, q in sorted(cand, key=lambda c: c[0])[:n_max]:
        b, c, _ = _borders(prob, q, data0)
        seg = _segment(prob, system, b, c, p_lo, span, q, t, DS0, DS0, tol, max_iter, 1, max_points_seg)
        out.append(np.asarray(seg["Y"][0, 0]) if int(seg["n_out"][0]) >= 1 else None)
    return out


def _distance_to_polyline(x, P):
    """Distance from point x to the polyline through the rows of P."""
    if len(P) == 1:
        return float(np.linalg.norm(x - P[0]))
    a, b = P[:-1], P[1:]
    ab = b - a
    t = np.clip(np.sum((x - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-300), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - x, axis=1)))


def _back_from(Y, i: int, dist: float) -> int:
    """The last stored point before i at distance >= dist from Y[i] (0 if none)."""
    k = np.nonzero(np.linalg.norm(Y[: i + 1] - Y[i], axis=1) >= dist)[0]
    return int(k[-1]) if len(k) else 0


def _segment(prob: _Curve, system, b, c, p_lo, span, y, orient, ds, ds_max, tol, max_iter, max_steps, max_points_seg):
    """One segment of a curve (fixed borders b, c) from y along orient: the one loop's buffers."""
    from ._continuation import step_control
    from ._loop import run_queue_jit

    f64 = lambda v: jnp.asarray(v, jnp.float64)
    data = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None] if eqx.is_array_like(a) else a, (system, b, c, f64(p_lo), f64(span)))
    ctl = step_control(float(y[-1]), float(y[-1]) + 1e6, 0.0, 1.0, ds, 1e-7, ds_max, tol, max_iter, 0.5, max_steps, 1e-3,
                       contraction=CONTRACTION[prob.kind])
    return run_queue_jit(data, jnp.asarray(y[:-1], jnp.float64)[None], jnp.asarray(orient, jnp.float64)[None],
                         jax.tree_util.tree_map(jnp.asarray, ctl), prob, _curve_setter, max_points_seg, 1, False, prob.n_intervals)


class _Seg(eqx.Module):
    hb: object = eqx.field(static=True)
    y: np.ndarray
    tangent: np.ndarray


def _codim2(prob, system, curve: Curve, lo_span, tol):
    """Turning points in p along the curve (sign changes of the tangent's λ-component), located."""
    from ._locate import locate_on_segment

    p_lo, span = lo_span
    tl = curve.tangent[:, -1]
    out = []
    if len(tl) < 2:
        return out
    Y = np.concatenate([curve.theta_c, curve.wbar[:, None], ((curve.p - p_lo) / span)[:, None]], axis=1)
    n_arc = curve.sampled if curve.sampled >= 0 else len(tl)  # turning points of the arclength part only
    for i in np.nonzero(np.sign(tl[: n_arc - 1]) * np.sign(tl[1:n_arc]) < 0)[0]:
        b, c, _ = _borders(prob, Y[i], (system, jnp.zeros(1), jnp.zeros(1), jnp.asarray(p_lo), jnp.asarray(span)))
        data = (system, b, c, jnp.asarray(p_lo, jnp.float64), jnp.asarray(span, jnp.float64))
        seg = _Seg(hb=prob, y=Y, tangent=curve.tangent)
        r = locate_on_segment(data, seg, int(i), lambda y, t: t[-1], setter=_curve_setter, tol=tol, gtol=1e-12, xtol=1e-14)
        y = np.asarray(r["y"])
        if any(abs(o["p"] - (p_lo + y[-1] * span)) < 1e-9 * max(1.0, abs(p_lo)) and abs(o["wbar"] - y[-2]) < 1e-7 for o in out):
            continue  # the same point met again (a closed curve)
        # a PD curve's turning point: its two period doublings merge; a maximum in p closes the
        # window between them (none above), a minimum opens one (none below)
        kind = "cusp" if curve.kind == FOLD else ("period-doubling window closes" if tl[i] > 0 else "period-doubling window opens")
        out.append(dict(type=kind, p=float(p_lo + y[-1] * span),
                        wbar=float(y[-2]), rms=float(prob.hb.rms(np.asarray(y[:-2], float), system.n_dof)[0]), index=int(i),
                        converged=bool(r["converged"]), y=y))
    return out


def _ends_at(cv, wbar, p) -> bool:
    """True if curve cv starts or (returned to p) ends at (ω̄, p): a point it already follows."""
    if len(cv.p) == 0:
        return False
    ends = [(cv.p[0], cv.wbar[0]), (cv.p[-1], cv.wbar[-1])]
    return any(abs(pe - p) <= 1e-9 * max(1.0, abs(p)) and abs(we - wbar) < 1e-6 for pe, we in ends)


def resolve_at(system: System, curve: Curve, p: float, parameter, *, hb: HarmonicBalance, tol: float = 1e-10, n_intervals=None):
    """The points of `curve` at parameter value p, re-solved on the extended system with p fixed
    (Newton in [θ_c; ω̄] from the point interpolated between the stored points that bracket p;
    where that fails, near a stall of the curve, located on a short frequency branch about it as
    the sampling does, `_locate_near`): list of dicts (wbar, theta_c, converged, residual)."""
    from ._stability import default_intervals

    setter = parameter_setter(parameter, system)[0] if isinstance(parameter, str) else parameter
    n_int = default_intervals(hb) if n_intervals is None else int(n_intervals)
    prob = _Curve(hb=hb, kind=curve.kind, setter=setter, n_intervals=n_int)
    p_lo, span = float(curve.p.min()), max(float(np.ptp(curve.p)), 1e-12)
    out = []
    P, W = curve.p, curve.wbar
    for i in range(len(P) - 1):
        # each crossing once: a segment holds its left end, the last segment its right end too
        # (a stored point exactly at p, as a sample can be, is not re-solved twice)
        last = i == len(P) - 2
        if ((P[i] - p) * (P[i + 1] - p) < 0 or P[i] == p or (last and P[i + 1] == p)) and P[i] != P[i + 1]:
            t = (p - P[i]) / (P[i + 1] - P[i])
            u0 = np.concatenate([curve.theta_c[i] * (1 - t) + curve.theta_c[i + 1] * t, [W[i] * (1 - t) + W[i + 1] * t]])
            lam = (p - p_lo) / span
            b, c, _ = _borders(prob, np.concatenate([u0, [lam]]), (system, jnp.zeros(1), jnp.zeros(1), jnp.asarray(p_lo), jnp.asarray(span)))
            data = (system, b, c, jnp.asarray(p_lo, jnp.float64), jnp.asarray(span, jnp.float64))
            u, r, _, res = _resolve(prob, data, jnp.asarray(lam, jnp.float64), jnp.asarray(u0, jnp.float64), jnp.asarray(tol, jnp.float64))
            if int(res) != 0:  # near a stall the extended system is nearly singular: locate on a short branch, as sampling does
                near = _locate_near(prob, setter(system, jnp.asarray(p, jnp.float64)), u0[:-1], float(u0[-1]))
                if near is not None:
                    out.append(dict(wbar=near[0], theta_c=near[1], converged=True, residual=np.nan))
                    continue
            out.append(dict(wbar=float(u[-1]), theta_c=np.asarray(u[:-1]), converged=int(res) == 0, residual=float(r)))
    return out


class RegimeMap(eqx.Module):
    """Every fold and period-doubling curve followed from one branch, in (ω̄, p).

    Fields: parameter (name), p_range (p_lo, p_hi), wbar_range, curves (tuple of `Curve`),
    branch (the frequency branch at p_lo; None for a map of `explore` families), points (its
    located bifurcation points), skipped (points not followed: on an earlier curve, or not
    located), eta (the period of the orbits whose curves these are: 1, or the families').
    """

    parameter: str = eqx.field(static=True)
    p_range: tuple
    wbar_range: tuple
    curves: tuple
    branch: object
    points: tuple
    skipped: tuple
    eta: int = eqx.field(static=True, default=1)

    def codim2(self) -> list:
        """All codim-2 points of all curves: dicts (curve_id, type, p, wbar, rms)."""
        return [dict(curve_id=i, **{k: v for k, v in c2.items() if k in ("type", "p", "wbar", "rms")})
                for i, cv in enumerate(self.curves) for c2 in cv.codim2]

    def columns(self) -> dict:
        """curves.csv columns: curve_id, type, p, wbar, rms (one row per stored curve point)."""
        cols = dict(curve_id=[], type=[], p=[], wbar=[], rms=[])
        for i, cv in enumerate(self.curves):
            m = len(cv.p)
            cols["curve_id"] += [i] * m
            cols["type"] += [cv.kind] * m
            cols["p"] += list(cv.p)
            cols["wbar"] += list(cv.wbar)
            cols["rms"] += list(cv.rms)
        return {k: np.asarray(v, dtype=object if k == "type" else (int if k == "curve_id" else float)) for k, v in cols.items()}

    def write(self, out, overlay=None) -> list:
        """curves.csv, codim2.csv and map.png into folder `out` (atomic); `overlay`: optional
        (wbar, p, type) arrays of located points of a study, drawn over the curves."""
        from pathlib import Path

        from ._io import save_figure, write_csv

        out = Path(out)
        write_csv(out / "curves.csv", self.columns())
        c2 = self.codim2()
        write_csv(out / "codim2.csv", dict(curve_id=np.asarray([c["curve_id"] for c in c2], int),
                                           type=np.asarray([c["type"] for c in c2], dtype=object),
                                           p=np.asarray([c["p"] for c in c2], float), wbar=np.asarray([c["wbar"] for c in c2], float)))
        save_figure(plot_map(self, overlay=overlay), out / "map.png")
        return [out / "curves.csv", out / "codim2.csv", out / "map.png"]


def _warm_up(system, setter, hb, p_lo, p_hi, wbar_range, ds_max, tol):
    """Compile the fold and the period-doubling curve programs (a segment from a NaN start: the
    loop ends at its first residual) and `_locate_near`'s short branches (one over 1e-9 in ω̄)
    so that they are in this process's jit caches, ready, when the curves start; `regime_map`
    runs it beside the branch."""
    from ._continuation import check_step_control, continuation
    from ._stability import default_intervals

    y = np.concatenate([np.zeros(hb.n_unknowns(system)), [0.5 * (wbar_range[0] + wbar_range[1]), 0.0]])
    f64 = lambda v: jnp.asarray(v, jnp.float64)
    data0 = (system, jnp.zeros(1), jnp.zeros(1), f64(p_lo), f64(p_hi - p_lo))
    max_points_seg, max_steps, max_iter = check_step_control(DS0, 1e-7, ds_max, tol, 0.5, SEGMENT, None, 12, 1e-3)
    # the short frequency branches of `_locate_near` (detection off): one over a range of 1e-9
    w = wbar_range[1] if np.isfinite(wbar_range[1]) else 2.0 * wbar_range[0]
    continuation(setter(system, jnp.asarray(p_lo, jnp.float64)), w - 1e-9, w, hb=hb, detect=False)
    for kind in (FOLD, PD):
        prob = _Curve(hb=hb, kind=kind, setter=setter, n_intervals=default_intervals(hb))
        b, c, _ = _borders(prob, y, data0)
        # a NaN start: the first residual is not finite, the loop ends at once
        _segment(prob, system, b, c, p_lo, p_hi - p_lo, np.full_like(y, np.nan), np.zeros_like(y), DS0, ds_max, tol, max_iter,
                 max_steps, max_points_seg)


def regime_map(system: System, parameter, p_range, *, hb: HarmonicBalance | None = None, wbar_range=(0.2, 2.5), ds_max: float = 0.02,
               max_points: int = 1500, tol: float = 1e-10, progress=None, threads: int = 2, seeds=(), family=None) -> RegimeMap:
    """Two-parameter regime map: from the frequency branch at p = p_range[0], every located fold
    and period-doubling point is followed in (ω̄, p) up the range (`follow`), with its codim-2
    points (cusps, closing period-doubling windows) located.

    Arguments:
        system: the system (its value of the parameter is replaced by p_lo).
        parameter: a name (`parameter_names(system)`: zeta, c, k3, H4, T_p1, ...) or a setter.
        p_range: (p_lo, p_hi). wbar_range: (ω̄_lo, ω̄_hi) of the branch and the curves.
        hb: discretisation (default K = 25, N_t = 4096).
        threads: 2 (default) follows the curves on two threads (compiled programs run without
            the GIL, so on two cores at once) and compiles the curve programs while the branch is
            computed; 1 does everything in order. The result is the same (`_follow_parallel`):
            the keep/skip decisions are taken in order either way; a thread may only follow a
            later point ahead of its turn, at the cost of a discarded curve if it is skipped.
            Only the main thread runs batched LU factorisations (stability, bifurcation points);
            the curve threads factorise one matrix at a time, so the two never wait on each
            other in XLA's thread pool (the deadlock that `_study._CHUNK_LOCK` prevents).
        seeds: more values of p inside the range whose branches seed curves too: each located fold
            or period doubling of such a branch that no curve found so far passes through (re-solved
            there, `resolve_at`, 1e-6 in ω̄) is followed both ways in p (two curves, or one when
            the first comes back to its start: an isola).
        family: an `explore` `Family` (or a sequence of families of one period) of the system at
            p = p_lo: its located folds and period doublings are followed instead of the period-1
            branch's (so a subharmonic family's jumps and period doublings are mapped); `hb` is
            then the family's, and `seeds` is not allowed with it.
    Returns a `RegimeMap` (`write(out)` writes curves.csv, codim2.csv, map.png).
    Curves that are born inside the range (an isola, a window opening at p > p_lo) are not found
    from the branch at p_lo; seed a branch where they exist (`seeds`), or overlay a study
    (`batch_study`) to see them.
    """
    from concurrent.futures import ThreadPoolExecutor

    from ._bifurcations import bifurcation_points
    from ._continuation import continuation
    from ._stability import stability

    say = progress or (lambda m: None)
    hb = HarmonicBalance() if hb is None else hb
    if isinstance(parameter, str):
        setter, pname = parameter_setter(parameter, system)
    else:
        setter, pname = parameter, getattr(parameter, "__name__", "p")
    p_lo, p_hi = (float(v) for v in p_range)
    w_lo, w_hi = (float(v) for v in wbar_range)
    if not (np.isfinite(p_lo) and np.isfinite(p_hi) and p_lo < p_hi):
        raise ValueError(f"--range: need finite p_lo < p_hi, got {p_range}")
    if not 0 < w_lo < w_hi:
        raise ValueError(f"wbar range: need 0 < wbar_lo < wbar_hi, got {wbar_range}")
    if threads not in (1, 2):
        raise ValueError(f"threads: 1 or 2, got {threads!r}")
    seeds = tuple(float(v) for v in np.atleast_1d(np.asarray(seeds, float)))
    bad = [v for v in seeds if not (np.isfinite(v) and p_lo < v <= p_hi)]
    if bad:
        raise ValueError(f"seeds: each must lie in ({p_lo:g}, {p_hi:g}], got {bad}")
    fams = () if family is None else (tuple(family) if isinstance(family, (list, tuple)) else (family,))
    if fams:
        if seeds:
            raise ValueError("seeds: not with family (the curves start from the family's points at p_lo)")
        if len({f.hb for f in fams}) != 1:
            raise ValueError(f"family: the families must share one discretisation (one period), got periods {[f.eta for f in fams]}")
        hb = fams[0].hb
    s0 = setter(system, jnp.asarray(p_lo, jnp.float64))
    import time

    pool = ThreadPoolExecutor(1) if threads == 2 else None  # the warm-up, beside the branch
    try:
        warm = pool.submit(_warm_up, system, setter, hb, p_lo, p_hi, (w_lo, w_hi), ds_max, tol) if pool else None
        t0 = time.perf_counter()
        if fams:
            br = None
            pts = [b for f in fams for b in f.bifurcations if w_lo <= b["wbar"] <= w_hi]
            say(f"{len(fams)} period-{fams[0].eta} famil{'y' if len(fams) == 1 else 'ies'} at {pname} = {p_lo:g}: {len(pts)} bifurcation points")
        else:
            br = continuation(s0, w_lo, w_hi, hb=hb).trim()
            st = stability(s0, br)
            pts = bifurcation_points(s0, br, st)
            say(f"branch at {pname} = {p_lo:g}: {int(br.n_points)} points, {len(pts)} bifurcation points ({time.perf_counter() - t0:.1f} s)")
        skipped, todo = [], []
        for i, pt in enumerate(pts):
            kind = _kind_to_follow(pt)
            if kind is None:
                skipped.append((i, dict(wbar=pt["wbar"], type=pt["type_floquet"], why="not a located fold or period doubling")))
            else:
                todo.append((i, pt, kind))

        t_curves = time.perf_counter()

        def run(i, pt, kind):
            t1 = time.perf_counter()
            cv = follow(system, dict(pt, p=p_lo), setter, (p_lo, p_hi), hb=hb, wbar_range=(w_lo, w_hi), kind=kind, direction=1,
                        ds_max=ds_max, tol=tol, max_points=max_points, parameter_name=pname)
            return cv, time.perf_counter() - t1

        def report(pt, kind, cv, dt):
            found = ", ".join(f"{c['type']} at {pname} = {c['p']:.6g}, wbar = {c['wbar']:.5f}" for c in cv.codim2) or "no codim-2 point"
            say(f"{kind} curve from wbar = {pt['wbar']:.5f}: {len(cv.p)} points, {cv.end}; {found} ({dt:.1f} s)")

        if pool:
            warm.result()
        kept, more = _follow_parallel(todo, run, report, p_lo, threads)
        say(f"{len(kept)} curves followed in {time.perf_counter() - t_curves:.1f} s")
        for ps in seeds:  # in order, after the curves from p_lo (a point on one of them is not followed again)
            t1 = time.perf_counter()
            ss = setter(system, jnp.asarray(ps, jnp.float64))
            bs = continuation(ss, w_lo, w_hi, hb=hb).trim()
            seed_pts = bifurcation_points(ss, bs, stability(ss, bs))
            on_curve = {}  # index in kept -> the curve's ω̄ at ps (re-solved once per curve and seed)
            n_new = 0
            for pt in seed_pts:
                kind = _kind_to_follow(pt)
                if kind is None:
                    continue
                for j, (_, k, cv) in enumerate(kept):
                    if k == kind and j not in on_curve:
                        on_curve[j] = [r["wbar"] for r in resolve_at(system, cv, ps, setter, hb=hb, tol=tol) if r["converged"]]
                if any(abs(w - pt["wbar"]) < 1e-6 for j, ws in on_curve.items() if kept[j][1] == kind for w in ws):
                    continue
                n_new += 1
                for direction in ((1, -1) if ps < p_hi else (-1,)):
                    cv = follow(system, dict(pt, p=ps), setter, (p_lo, p_hi), hb=hb, wbar_range=(w_lo, w_hi), kind=kind,
                                direction=direction, ds_max=ds_max, tol=tol, max_points=max_points, parameter_name=pname)
                    kept.append((None, kind, cv))
                    report(pt, kind, cv, time.perf_counter() - t1)
                    if cv.end == "closed loop":  # an isola: one lap has both directions
                        break
            say(f"seed branch at {pname} = {ps:g}: {int(bs.n_points)} points, {len(seed_pts)} bifurcation points, "
                f"{n_new} on no curve yet, followed ({time.perf_counter() - t1:.1f} s)")
    finally:
        if pool:
            pool.shutdown(wait=True)
    skipped = sorted(skipped + more, key=lambda ic: ic[0])
    return RegimeMap(parameter=pname, p_range=(p_lo, p_hi), wbar_range=(w_lo, w_hi), curves=tuple(cv for _, _, cv in kept),
                     branch=br, points=tuple(pts), skipped=tuple(s_ for _, s_ in skipped), eta=fams[0].eta if fams else 1)


def _kind_to_follow(pt):
    """FOLD or PD for a located saddle-node, branch point or period doubling of
    `bifurcation_points`; None for any other point (not followed)."""
    if not pt.get("located", False):
        return None
    return {"saddle-node": FOLD, "branch-point": FOLD, "period-doubling": PD}.get(pt["type_floquet"])


def _follow_parallel(todo, run, report, p_lo, n_threads: int = 2):
    """The serial rule of `regime_map` (in order, a point is skipped when a kept curve of its kind
    ends at it, else its curve is followed and kept) on n_threads threads (1: strictly in order,
    nothing followed ahead, in the calling thread). Curves are deterministic
    functions of their start, so a thread may follow a later point ahead of its turn; the
    decisions are still taken in order, so the result is the serial one. A point is not started
    ahead while the point before it (of its kind) is being followed: the two ends of a U-shaped
    curve are neighbours, and the later would most likely be skipped."""
    import threading

    cond = threading.Condition()
    done, running, decided = {}, set(), {}  # done: i -> (curve, seconds); decided: i -> "keep" | "skip"
    kinds = {i: k for i, _, k in todo}
    order = {k: [i for i, _, kk in todo if kk == k] for k in set(kinds.values())}
    pts = {i: pt for i, pt, _ in todo}
    errors = []

    def decide():
        for k, idx in order.items():
            for i in idx:
                if i in decided:
                    continue
                kept = [done[j][0] for j in idx if decided.get(j) == "keep"]
                if any(_ends_at(cv, pts[i]["wbar"], p_lo) for cv in kept):
                    decided[i] = "skip"
                elif i in done:
                    decided[i] = "keep"
                    report(pts[i], k, *done[i])
                else:
                    break

    def pick():
        for i, _, k in todo:
            if i in decided or i in done or i in running:
                continue
            idx = order[k]
            pos = idx.index(i)
            first_open = next(j for j in idx if j not in decided)
            if i == first_open or not (pos and idx[pos - 1] in running):
                return i
        return None

    def worker():
        while True:
            with cond:
                while True:
                    decide()
                    if errors or len(decided) == len(todo):
                        cond.notify_all()
                        return
                    i = pick()
                    if i is not None:
                        running.add(i)
                        break
                    cond.wait()
            try:
                res = run(i, pts[i], kinds[i])
            except BaseException as e:  # noqa: BLE001 (raised in the caller)
                with cond:
                    errors.append(e)
                    running.discard(i)
                    cond.notify_all()
                return
            with cond:
                done[i] = res
                running.discard(i)
                cond.notify_all()

    if n_threads == 1:
        worker()
    else:
        threads = [threading.Thread(target=worker, daemon=True) for _ in range(n_threads)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    if errors:
        raise errors[0]
    kept = [(i, kinds[i], done[i][0]) for i, _, _ in todo if decided.get(i) == "keep"]
    skipped = [(i, dict(wbar=pts[i]["wbar"], type=pts[i]["type_floquet"], why="on an earlier curve")) for i, _, _ in todo
               if decided.get(i) == "skip"]
    return kept, skipped



def _wbar_panels(rmap: RegimeMap, split: bool):
    """ω̄ limits of the map's panels: one spanning the curves (5 % margin, within wbar_range);
    with split, two where the curves' ω̄ fall in two groups, each at least 10 % of that span
    wide, with an empty gap wider than 40 % of it between them (each panel its own 5 % margin)."""
    W = np.concatenate([np.asarray(cv.wbar) for cv in rmap.curves if len(cv.wbar)] or [np.asarray(rmap.wbar_range, float)])
    W = np.sort(W)
    r_lo, r_hi = rmap.wbar_range

    def lims(a, b):
        a, b = max(r_lo, float(a)), min(r_hi, float(b))
        pad = 0.05 * max(b - a, 1e-3)
        return max(r_lo, a - pad), min(r_hi, b + pad)

    gaps, span = np.diff(W), W[-1] - W[0]
    if split and len(gaps) and gaps.max() > 0.4 * span:
        g = int(np.argmax(gaps))
        # only between two groups each at least 10 % of the span wide: two narrow curves far
        # apart (the two period doublings that bound one window, say) stay in one panel
        if min(W[g] - W[0], W[-1] - W[g + 1]) >= 0.1 * span:
            return [lims(W[0], W[g]), lims(W[g + 1], W[-1])]
    return [lims(W[0], W[-1])]


def plot_map(rmap: RegimeMap, overlay=None, ax=None):
    """The (ω̄, p) plane: fold curves (where an up-sweep and where a down-sweep jumps marked,
    `band_ends`), period-doubling curves, the regions between them shaded (`unstable_bands`:
    period-1 orbit unstable in the PD windows; bistable between the folds), codim-2 points labelled (the highest of each curve, overlapping
    labels dropped), a cross where a curve stopped at a singular point, optional overlay (wbar, p,
    type). The ω̄ axis spans the curves (5 % margin). Without `ax`, curves that lie in two groups
    far apart in ω̄ (`_wbar_panels`: an empty gap wider than 40 % of their span, each group at
    least 10 % of it, as in the paper map: ω̄ 0.2–0.42 and 0.88–1.05) are drawn in two panels
    side by side, each as wide as its ω̄ range, sharing the p axis; with `ax`, in that one axis.
    Returns the figure."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    spans = _wbar_panels(rmap, split=ax is None)
    if ax is None:
        fig, axes = plt.subplots(1, len(spans), figsize=(7.5 if len(spans) == 1 else 9.0, 5.0), sharey=True, squeeze=False,
                                 gridspec_kw=dict(width_ratios=[b - a for a, b in spans], wspace=0.05))
        axes = list(axes[0])
    else:
        fig, axes = ax.figure, [ax]
    p_lo, p_hi = rmap.p_range
    ylim = (p_lo - 0.02 * (p_hi - p_lo), p_hi + 0.02 * (p_hi - p_lo))
    for ax, xlim in zip(axes, spans):
        _draw_map(ax, rmap, xlim, ylim, overlay, Polygon)
    if len(axes) == 2:  # a broken ω̄ axis: the facing spines hidden, diagonal marks on the break
        axes[0].spines["right"].set_visible(False)
        axes[1].spines["left"].set_visible(False)
        axes[1].tick_params(left=False)
        for a, x in ((axes[0], 1.0), (axes[1], 0.0)):
            for y in (0.0, 1.0):
                a.plot([x - 0.008 * (1 + (x == 1.0)), x + 0.008 * (1 + (x == 0.0))], [y - 0.015, y + 0.015], transform=a.transAxes,
                       color="k", lw=0.8, clip_on=False)
    handles = {}
    for a in axes:
        h, lab = a.get_legend_handles_labels()
        handles.update(zip(lab, h))
    axes[0].legend(handles.values(), handles.keys(), fontsize=7, loc="best")
    axes[0].set_ylabel(rmap.parameter)
    for a in axes:
        a.set_xlabel(r"$\bar\omega$")
    title = f"Regime map: shaded where the period-{rmap.eta} orbit is unstable ({rmap.parameter} from {p_lo:g})"
    if len(axes) == 2:
        fig.suptitle(title, fontsize=9)
    else:
        axes[0].set_title(title, fontsize=9)
    return fig


def band_ends(rmap: RegimeMap, cv: Curve) -> np.ndarray:
    """Which end of an unstable band of the period-1 orbit each point of `cv` is, at its p:
    −1 the left (lower-ω̄) end, +1 the right end; shape (M,). On a fold curve +1 is the fold at
    which an up-sweep jumps (ω̄ a maximum along the branch), −1 where a down-sweep jumps; on a
    period-doubling curve −1 is where the orbit loses stability as ω̄ increases. Taken at the
    curve's start from the map's branch (the sign of its ω̄-tangent there, and for a period
    doubling whether stability is lost or regained along it) and flipped at each codim-2 point,
    where the two ends of a band merge; a curve started elsewhere (a seed) is given the end its
    ω̄ has relative to the nearest other curve of its kind at its first p."""
    side = None
    if abs(cv.start["p"] - rmap.p_range[0]) <= 1e-12 and rmap.branch is not None:
        tg = np.asarray(rmap.branch.tangent)[:, -1]
        kinds = ("saddle-node", "branch-point") if cv.kind == FOLD else ("period-doubling",)
        for pt in rmap.points:
            if pt.get("type_floquet") in kinds and abs(pt["wbar"] - cv.start["wbar"]) < 1e-9:
                forward = tg[int(pt["index"])] > 0
                if cv.kind == FOLD:
                    side = 1.0 if forward else -1.0
                else:
                    side = -1.0 if forward == (pt["transition"] == "STU") else 1.0
                break
    if side is None:
        others = [float(w) for c in rmap.curves if c.kind == cv.kind and c is not cv for w, q in zip(c.wbar, c.p)
                  if abs(q - cv.p[0]) <= 1e-9]
        side = 1.0 if not others or cv.wbar[0] > min(others, key=lambda w: abs(w - cv.wbar[0])) else -1.0
    flips = np.zeros(len(cv.p))
    for c2 in cv.codim2:
        flips[int(c2["index"]) + 1:] += 1
    return side * (-1.0) ** flips


def unstable_bands(rmap: RegimeMap, kind: str, p_grid) -> list[list[tuple[float, float]]]:
    """The ω̄ intervals at each p of `p_grid` where the period-1 orbit is unstable by `kind`:
    between the folds of a pair (bistable; FOLD) or inside a period-doubling window (PD). At
    each p the crossings of the curves of that kind are sorted in ω̄, and each left end
    (`band_ends` −1) bounds a band with the next crossing if that is a right end: so that curves
    which are separate lines (a map in a stiffness, where the two folds never meet) bound a band
    as well as the two legs of one U-shaped curve do, and a curve that ends inside the range
    bounds none."""
    out = []
    curves = [(c, band_ends(rmap, c)) for c in rmap.curves if c.kind == kind and len(c.p) >= 2]
    for p in p_grid:
        xs = []
        for c, ends in curves:
            P, W = np.asarray(c.p), np.asarray(c.wbar)
            for i in np.nonzero((P[:-1] - p) * (P[1:] - p) <= 0)[0]:
                if P[i + 1] != P[i] and ends[i] == ends[i + 1]:
                    xs.append((float(W[i] + (p - P[i]) / (P[i + 1] - P[i]) * (W[i + 1] - W[i])), ends[i]))
        xs.sort()
        out.append([(a, b) for (a, ea), (b, eb) in zip(xs[:-1], xs[1:]) if ea < 0 < eb])
    return out


def _draw_bands(ax, rmap: RegimeMap, ylim, Polygon):
    p_lo, p_hi = rmap.p_range
    grid = np.linspace(p_lo, p_hi, 201)
    dp = grid[1] - grid[0]
    for kind, colour, alpha in ((FOLD, "tab:blue", 0.12), (PD, "tab:red", 0.18)):
        for p, bands in zip(grid, unstable_bands(rmap, kind, grid)):
            for a, b in bands:
                y0, y1 = max(p - dp / 2, p_lo), min(p + dp / 2, p_hi)
                ax.add_patch(Polygon([(a, y0), (b, y0), (b, y1), (a, y1)], closed=True, facecolor=colour, alpha=alpha, edgecolor="none"))


def _draw_map(ax, rmap: RegimeMap, xlim, ylim, overlay, Polygon):
    """`plot_map`'s content in one axis over ω̄ in xlim (labels only for points inside it)."""
    _draw_bands(ax, rmap, ylim, Polygon)
    for cv in rmap.curves:
        if len(cv.p) < 2:
            continue
        if cv.kind == PD:
            col, lab = "tab:red", "period doubling"
            ax.plot(cv.wbar, cv.p, "-", color=col, lw=1.4, label=lab)
        else:
            up = band_ends(rmap, cv) > 0
            ax.plot(np.where(up, cv.wbar, np.nan), np.where(up, cv.p, np.nan), "--", color="tab:blue", lw=1.4,
                    label="fold where an up-sweep jumps")
            ax.plot(np.where(~up, cv.wbar, np.nan), np.where(~up, cv.p, np.nan), "-", color="tab:blue", lw=1.4,
                    label="fold where a down-sweep jumps")
        for c2 in cv.codim2:
            ax.plot(c2["wbar"], c2["p"], "k*", ms=7)
        if cv.end == "singular point":  # where the curve stopped, not where it ends (`follow`)
            ax.plot(cv.wbar[-1], cv.p[-1], "kx", ms=6, mew=1.5, label="curve stopped (singular point)")
        if cv.stopped:  # the arclength part stopped there; sampled on beyond it (`_sample_on`)
            k = cv.sampled
            ax.plot(cv.wbar[k - 1], cv.p[k - 1], "kx", ms=6, mew=1.5, label="arclength stopped, sampled beyond")
            ax.plot(cv.wbar[k:], cv.p[k:], ".", color="tab:red" if cv.kind == PD else "tab:blue", ms=3)
    # label the highest codim-2 point of each curve (where its window or jump finally goes), once per
    # point (two curves can end at the same cusp) and not on top of a label already placed
    tops = sorted((max(cv.codim2, key=lambda c: c["p"]) for cv in rmap.curves if cv.codim2), key=lambda c: -c["p"])
    placed = []
    for top in tops:
        if not xlim[0] <= top["wbar"] <= xlim[1]:
            continue
        xy = ((top["wbar"] - xlim[0]) / (xlim[1] - xlim[0]), (top["p"] - ylim[0]) / (ylim[1] - ylim[0]))
        if any(abs(xy[0] - a) < 0.12 and abs(xy[1] - b) < 0.10 for a, b in placed):
            continue
        placed.append(xy)
        short = "cusp" if top["type"] == "cusp" else top["type"].replace("period-doubling", "PD")
        right = xy[0] > 0.75  # near the panel's right edge: the label to the left of its point
        ax.annotate(f"{short}\n{rmap.parameter} = {top['p']:.5g}", (top["wbar"], top["p"]), xytext=(-3 if right else 3, 2),
                    textcoords="offset points", fontsize=7, va="bottom", ha="right" if right else "left", multialignment="left",
                    bbox=dict(boxstyle="square,pad=0.1", fc="white", ec="none", alpha=0.75))
    if overlay is not None:
        w, p, t = overlay
        t = np.asarray(t)
        for kind, mk in ((PD, "rx"), (FOLD, "b+")):
            m = t == kind
            ax.plot(np.asarray(w)[m], np.asarray(p)[m], mk, ms=5, label=f"{kind} (study)")
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    ax.grid(alpha=0.3)

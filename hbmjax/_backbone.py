r"""Backbone curve of the conservative system and the resonance regimes, docs/model.md §7 (Eqs. 20–24).

Conservative system: M q̈ + K q + f_c(q) = b (T_m − T_D) (no damping, no hysteresis, no
alternating forcing). Free periodic orbits by HBM with unknowns (θ_c, ω̄, ξ):

    ε(θ_c, ω̄) + ξ ω_b (M⊗P′) θ_c / s_ref = 0        (ξ: unfolding "artificial damping")
    θ̇(0) = Σ_k k b_k = 0                            (phase condition)
    θ(0) = Σ_k a_k + a_0 = A                         (the positive turning angle, continued in A)

Energy conservation makes one HB equation redundant; ξ removes that singularity and
converges to 0 (Muñoz-Almaraz et al. 2003; NLvib's NMA). The turning angle A is monotone in
energy, unlike a harmonic amplitude across the stage kinks.

Regimes (Fig. 5b): B_ω̄1 = B_ω̄ − ζ, B_ω̄2 = B_ω̄ + ζ (Eq. 24); ω̄_1 is the lowest crossing of
the forced RMS response with B_ω̄1, ω̄_2 the highest with B_ω̄2; ω̄ < ω̄_1 super-harmonic,
ω̄_1 <= ω̄ <= ω̄_2 primary, ω̄ > ω̄_2 sub-harmonic.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _harmonics as hm
from . import _programs as programs
from ._clutch import Clutch
from ._corrector import SUCCESS, newton
from ._network import ClutchNetwork
from ._residual import HarmonicBalance
from ._system import System


def conservative(system: System) -> System:
    """Copy of the system without damping, hysteresis (H_i = 0 for a `Clutch` or `ClutchNetwork`) and alternating
    forcing (T_p = 0); T_m − T_D is kept."""
    s = eqx.tree_at(lambda s: s.C, system, jnp.zeros_like(system.C))
    s = eqx.tree_at(lambda s: s.excitation.T_p, s, jnp.zeros_like(system.excitation.T_p))
    if isinstance(system.nonlinearity, Clutch):
        s = eqx.tree_at(lambda s: s.nonlinearity.H, s, jnp.zeros_like(system.nonlinearity.H))
    elif isinstance(system.nonlinearity, ClutchNetwork):
        s = eqx.tree_at(lambda s: s.nonlinearity, s, system.nonlinearity.without_hysteresis())
    return s


@programs.jit
def _local_stiffness(system):
    """∂f_0/∂q_0 at q = q̇ = 0, Nm/rad (one program: evaluated eagerly, its operations were a
    dozen programs to load in every process)."""
    n = system.n_dof
    return jax.jacfwd(lambda q: system.nonlinearity(q, jnp.zeros_like(q))[0])(jnp.zeros(n))[0]


@programs.jit
def _backbone_point(system, hb, A, z0, tol, max_iter):
    n = system.n_dof
    N = hb.n_unknowns(system)
    k = jnp.asarray(hm.harmonic_numbers(hb.K), jnp.float64)
    is_a = jnp.asarray(np.r_[1.0, np.tile([1.0, 0.0], hb.K)])
    is_b = jnp.asarray(np.r_[0.0, np.tile([0.0, 1.0], hb.K)])
    # DOF 0 carries the phase and amplitude conditions
    sel0 = jnp.zeros(n).at[0].set(1.0)
    phase_row = jnp.kron(k * is_b, sel0)
    amp_row = jnp.kron(is_a, sel0)
    P1 = jnp.asarray(hm.derivative_matrix(hb.K))

    def G(z):
        x, wbar, xi = z[:N], z[N], z[N + 1]
        wb = hb.omega_b(wbar, system)
        unfold = xi * wb * (jnp.kron(P1, system.M) @ x) / hb.scale(system)
        return jnp.concatenate([hb.residual(x, wbar, system) + unfold, (phase_row @ x)[None], (amp_row @ x - A)[None]])

    def fj(z):
        return G(z), jax.jacfwd(G)(z)

    z, r, it, res = newton(fj, z0, tol=tol, max_iter=max_iter)[:4]
    return z, r, res == SUCCESS


def backbone(system: System, amplitudes, *, hb: HarmonicBalance | None = None, tol: float = 1e-10, max_iter: int = 30) -> dict:
    """Backbone B_ω̄ of the conservative version of `system` (see `conservative`), continued in
    the positive turning angle A (rad) over the increasing `amplitudes` (shape (P,)).

    Returns dict(amplitude (P,), wbar (P,), rms (P,) of DOF 0 in rad, xi (P,), theta_c
    (P, N), converged (P,) bool). Points after the first failure are NaN and not converged."""
    from ._validate import as_float_array, check_increasing

    hb = HarmonicBalance() if hb is None else hb
    A = as_float_array("amplitudes", amplitudes, ndim=1)
    check_increasing("amplitudes", A)
    if A[0] <= 0:
        raise ValueError(f"amplitudes must be positive turning angles in (0, inf) rad, got {A[0]}")
    cons = conservative(system)
    n = system.n_dof
    N = hb.n_unknowns(system)
    # small-amplitude start: linear oscillation in the local stiffness at q = 0
    kq = float(_local_stiffness(cons)) + float(cons.K[0, 0])
    w0 = np.sqrt(max(kq, 1e-12) / float(cons.M[0, 0])) / float(cons.omega_ref)
    x = np.zeros(N)
    x[n * 1] = A[0]  # a_1 of DOF 0
    z = np.concatenate([x, [w0, 0.0]])
    out = dict(amplitude=A, wbar=np.full(A.size, np.nan), rms=np.full(A.size, np.nan), xi=np.full(A.size, np.nan),
               theta_c=np.full((A.size, N), np.nan), converged=np.zeros(A.size, bool))
    prev = None
    f64 = lambda v: jnp.asarray(v, jnp.float64)
    for i, a in enumerate(A):
        # secant predictor in A from the last two points
        guess = z if prev is None else z + (z - prev) * (a - A[i - 1]) / (A[i - 1] - A[i - 2])
        zn, r, ok = _backbone_point(cons, hb, f64(a), jnp.asarray(guess), f64(tol), jnp.asarray(max_iter))
        if not bool(ok):
            zn, r, ok = _backbone_point(cons, hb, f64(a), jnp.asarray(z), f64(tol), jnp.asarray(max_iter))
        if not bool(ok):
            break
        prev, z = z, np.asarray(zn)
        out["wbar"][i], out["xi"][i] = z[N], z[N + 1]
        out["theta_c"][i] = z[:N]
        out["rms"][i] = float(hb.rms(np.asarray(z[:N], float), n)[0])
        out["converged"][i] = True
    return out


def _segment_intersections(x1, y1, x2, y2):
    """x of all intersections of polylines (x1, y1) and (x2, y2)."""
    xs = []
    for i in range(len(x1) - 1):
        p, r = np.array([x1[i], y1[i]]), np.array([x1[i + 1] - x1[i], y1[i + 1] - y1[i]])
        q = np.stack([x2[:-1], y2[:-1]], 1)
        s = np.stack([np.diff(x2), np.diff(y2)], 1)
        den = r[0] * s[:, 1] - r[1] * s[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((q[:, 0] - p[0]) * s[:, 1] - (q[:, 1] - p[1]) * s[:, 0]) / den
            u = ((q[:, 0] - p[0]) * r[1] - (q[:, 1] - p[1]) * r[0]) / den
        ok = (den != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
        xs.extend(list(p[0] + t[ok] * r[0]))
    return np.asarray(xs)


def resonance_regimes(wbar, rms, bb_wbar, bb_rms, zeta) -> dict:
    """ω̄_1, ω̄_2 (Eqs. 22–24) from the forced response (wbar, rms) and the backbone, and the
    regime label of every branch point: 'super-harmonic', 'primary', 'sub-harmonic', or
    'none' where a crossing is missing."""
    wbar, rms = np.asarray(wbar), np.asarray(rms)
    ok = np.isfinite(bb_wbar) & np.isfinite(bb_rms)
    bw, br = np.asarray(bb_wbar)[ok], np.asarray(bb_rms)[ok]
    x1 = _segment_intersections(wbar, rms, bw - zeta, br)
    x2 = _segment_intersections(wbar, rms, bw + zeta, br)
    w1 = float(x1.min()) if x1.size else np.nan
    w2 = float(x2.max()) if x2.size else np.nan
    labels = np.full(wbar.shape, "none", dtype=object)
    if np.isfinite(w1) and np.isfinite(w2):
        labels[wbar < w1] = "super-harmonic"
        labels[(wbar >= w1) & (wbar <= w2)] = "primary"
        labels[wbar > w2] = "sub-harmonic"
    return dict(wbar_1=w1, wbar_2=w2, regime=labels)

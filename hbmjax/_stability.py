r"""Stability of periodic solutions: Hill's method (the paper's) and the monodromy matrix. docs/model.md §5.

Perturb q = q* + e^{λt} s(t), s in the same harmonic basis. Galerkin projection of the
linearised equation M p̈ + (C + D(t)) ṗ + (K + S(t)) p = 0 gives the quadratic Hill problem

    (λ² Δ2 + λ Δ1 + Δ0) s_c = 0,   Δ2 = I⊗M,  Δ1 = I⊗C + 2 P′⊗M + D̂,  Δ0 = J

with Ŝ, D̂ = H⁺ diag(∂f/∂q, ∂f/∂q̇) H from the same autodiff linearisation as the corrector
(D̂ is essential: the hysteresis depends on θ̇). Linearised: B = [[0, I], [−Δ2⁻¹Δ0, −Δ2⁻¹Δ1]].
λ in 1/s; multipliers of the ηT map μ = exp(λ 2π/ω_b). The 2n physical exponents are those in
the half-open strip −ω_b/2 + tol < Im λ ≤ ω_b/2 + tol with the smallest |Im λ| (the plain
smallest-|Im| rule picks one multiplier twice when they are real and negative).

Monodromy (sorting-free, the `stable` flag): Φ = Π_j exp(Ω_j) over N_m intervals of the
response period, Ω_j the 4th-order Magnus step of A(t) = [[0, I], [−M⁻¹(K+S), −M⁻¹(C+D)]]
evaluated exactly on the HBM orbit (a trigonometric polynomial) at the two Gauss points.
Cost O(N_m) per point; for n = 1 the 2×2 exponentials in closed form, elementwise with the
intervals on the last axis (`exponentials_last`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Complex, Float

from . import _harmonics as hm
from . import _programs as programs
from ._residual import HarmonicBalance, _force_and_derivatives
from ._system import System


class Stability(eqx.Module):
    """Stability of one point, or of every point of a branch (leading axis P).

    Fields:
        exponents: (..., 2n) complex physical Floquet exponents from Hill, 1/s.
        multipliers_hill: (..., 2n) complex exp(λ T_b) of those exponents.
        multipliers: (..., 2n) complex eigenvalues of the monodromy matrix Φ (ηT map).
        monodromy: (..., 2n, 2n) Φ.
        stable: (...) bool, max |μ| <= 1 from Φ (the project's stability flag).
        stable_hill: (...) bool, all physical Hill exponents Re λ <= 0 (the paper's method).
        agree: (...) bool, stable == stable_hill.
        E_d, E_max: (...) Eq. (28) over the whole Hill spectrum (E_max in 1/s, 0 if none > 0).
        E_d_phys, E_max_phys: (...) the same over the 2n physical exponents.
        liouville_error: (...) |Re Σλ_phys + tr M⁻¹(C + ⟨D⟩)|, 1/s (should be ~0).
        det_error: (...) |log det Φ + T_b tr M⁻¹(C + ⟨D⟩)| (Liouville for Φ; ~0).
        omega_b: (...) base frequency ω/η, rad/s.
    """

    exponents: Complex[Array, "... m"]
    multipliers_hill: Complex[Array, "... m"]
    multipliers: Complex[Array, "... m"]
    monodromy: Float[Array, "... m m"]
    stable: Bool[Array, "..."]
    stable_hill: Bool[Array, "..."]
    agree: Bool[Array, "..."]
    E_d: Float[Array, "..."]
    E_max: Float[Array, "..."]
    E_d_phys: Float[Array, "..."]
    E_max_phys: Float[Array, "..."]
    liouville_error: Float[Array, "..."]
    det_error: Float[Array, "..."]
    omega_b: Float[Array, "..."]


def embed(theta_c, K_from: int, K_to: int, n: int):
    """θ_c with K_from harmonics embedded in (or truncated to) K_to harmonics."""
    c = theta_c.reshape(2 * K_from + 1, n)
    if K_to >= K_from:
        c = jnp.concatenate([c, jnp.zeros((2 * (K_to - K_from), n), c.dtype)], axis=0)
    else:
        c = c[: 2 * K_to + 1]
    return c.reshape(-1)


def hill_matrix(theta_c, wbar, system: System, hb: HarmonicBalance):
    """The linearised Hill matrix B, shape (2N, 2N), N = n(2K+1), in 1/s; and ω_b."""
    _, J, _, D_hat, _ = hb.linearise(theta_c, wbar, system)
    s_ref = hb.scale(system)
    wb = hb.omega_b(wbar, system)
    P1 = jnp.asarray(hm.derivative_matrix(hb.K)) * wb
    I_h = jnp.eye(2 * hb.K + 1)
    Delta0 = J * s_ref
    Delta1 = jnp.kron(I_h, system.C) + 2.0 * jnp.kron(P1, system.M) + D_hat
    Minv = jnp.linalg.inv(system.M)
    Dinv = jnp.kron(I_h, Minv)
    N = Delta0.shape[0]
    B = jnp.block([[jnp.zeros((N, N)), jnp.eye(N)], [-Dinv @ Delta0, -Dinv @ Delta1]])
    return B, wb


def physical_exponents(lam: Complex[Array, " m"], omega_b, n: int, tol_factor=1e-6):
    """The 2n eigenvalues in −ω_b/2 + tol < Im λ <= ω_b/2 + tol with the smallest |Im λ|."""
    tol = tol_factor * omega_b
    inside = (lam.imag > -omega_b / 2 + tol) & (lam.imag <= omega_b / 2 + tol)
    key = jnp.where(inside, jnp.abs(lam.imag), jnp.inf)
    idx = jnp.argsort(key)[: 2 * n]
    sel = lam[idx]
    # order: by real part, descending (the most unstable first)
    return sel[jnp.argsort(-sel.real)]


_MAX_SQUARINGS = 16


def _expm_small(Om):
    """exp of a stack of small real matrices (..., m, m) by scaling and squaring: each Ω is
    scaled by 2^−s to ‖Ω‖₁ ≤ 1/4, exponentiated by its degree-12 Taylor polynomial (truncation
    < 3e-18 relative) and squared s times (s <= 16, as `jax.scipy.linalg.expm`; NaN beyond:
    ‖Ω‖₁ > 16384). A fixed loop, so reverse-mode differentiable; cheaper to compile and run
    than a vmapped `jax.scipy.linalg.expm`, which evaluates every Padé order under vmap."""
    Om = jax.lax.optimization_barrier(Om)  # as `_expm2_last`: Ω's producers are not computed again in the loop's fusions
    m = Om.shape[-1]
    eye = jnp.eye(m, dtype=Om.dtype)
    nrm = jnp.max(jnp.sum(jnp.abs(Om), axis=-2), axis=-1)
    s = jnp.maximum(0, jnp.ceil(jnp.log2(jnp.maximum(nrm, 1e-300) / 0.25))).astype(jnp.int32)
    X = Om * jnp.exp2(-jnp.minimum(s, _MAX_SQUARINGS).astype(Om.dtype))[..., None, None]
    E = eye + X / 12.0
    for k in range(11, 0, -1):  # Horner: I + X/1 (I + X/2 (⋯ (I + X/12)))
        E = eye + bmm(X, E) / k
    E = jax.lax.fori_loop(0, _MAX_SQUARINGS, lambda j, E: jnp.where((j < s)[..., None, None], bmm(E, E), E), E)
    return jnp.where((s > _MAX_SQUARINGS)[..., None, None], jnp.nan, E)


def monodromy(theta_c, wbar, system: System, hb: HarmonicBalance, n_intervals: int | None = None):
    """Monodromy Φ (2n×2n) of the response period 2π/ω_b by 4th-order Magnus steps along the
    HBM orbit; n_intervals defaults to 4 hb.N_t. Returns (Φ, ⟨tr M⁻¹(C + D)⟩, T_b)."""
    # the intervals in blocks (`gauss_point_orbit`, blocked): each block's product first
    if system.n_dof == 1:
        E, trace_mean, Tb, r = _exponentials_last(theta_c, wbar, system, hb, n_intervals, blocked=True)
        E = E.reshape(2, 2, r, -1)
        while E.shape[2] > 1:  # E[..., m, j] is interval j·r + m
            if E.shape[2] % 2:
                E = jnp.concatenate([E, jnp.broadcast_to(jnp.eye(2, dtype=E.dtype)[:, :, None, None], (2, 2, 1, E.shape[3]))], axis=2)
            E = mul_last(E[:, :, 1::2], E[:, :, 0::2])
        return ordered_product_last(E[:, :, 0]), trace_mean, Tb
    E, trace_mean, Tb, r = _interval_exponentials(theta_c, wbar, system, hb, n_intervals, blocked=True)
    E = E.reshape((r, -1) + E.shape[1:])
    while E.shape[0] > 1:
        if E.shape[0] % 2:
            E = jnp.concatenate([E, jnp.broadcast_to(jnp.eye(E.shape[-1], dtype=E.dtype), (1,) + E.shape[1:])], axis=0)
        E = bmm(E[1::2], E[0::2])
    return ordered_product(E[0]), trace_mean, Tb


def _mul2(b, a):
    """b @ a for stacks of 2×2 matrices, written out (XLA CPU runs tiny batched dots slowly)."""
    r0 = jnp.stack([b[..., 0, 0] * a[..., 0, 0] + b[..., 0, 1] * a[..., 1, 0], b[..., 0, 0] * a[..., 0, 1] + b[..., 0, 1] * a[..., 1, 1]], -1)
    r1 = jnp.stack([b[..., 1, 0] * a[..., 0, 0] + b[..., 1, 1] * a[..., 1, 0], b[..., 1, 0] * a[..., 0, 1] + b[..., 1, 1] * a[..., 1, 1]], -1)
    return jnp.stack([r0, r1], -2)


def bmm(b, a):
    """b @ a for (stacks of) small square matrices (..., m, m), broadcasting: written out for
    m = 2 (XLA CPU runs stacks of tiny dots slowly: 0.5 against 1.2 ms for Horner's 11
    products of 16384 2×2 matrices), else `jnp.matmul`."""
    if b.shape[-2:] == (2, 2) and a.shape[-2:] == (2, 2):
        return _mul2(b, a)
    return jnp.matmul(b, a)


def bmv(A, v):
    """A @ v for a stack of small matrices A (..., m, m) and vectors v (..., m), broadcasting;
    written out for m = 2, as `bmm`."""
    if A.shape[-1] == 2:
        return jnp.stack([A[..., 0, 0] * v[..., 0] + A[..., 0, 1] * v[..., 1], A[..., 1, 0] * v[..., 0] + A[..., 1, 1] * v[..., 1]], -1)
    return jnp.matmul(A, v[..., None])[..., 0]


def ordered_product(E):
    """E_N ⋯ E_2 E_1 of a stack E (N, m, m), by pairwise products (a tree of depth log₂ N; only
    the total is formed, not the prefix products of a scan). The paper orbit's monodromy at
    N = 16384: 3.33 ms against 3.87 ms with `associative_scan` (single-threaded XLA)."""
    while E.shape[0] > 1:
        if E.shape[0] % 2:
            E = jnp.concatenate([E, jnp.eye(E.shape[-1], dtype=E.dtype)[None]], axis=0)
        E = bmm(E[1::2], E[0::2])
    return E[0]


def mul_last(b, a):
    """b @ a for stacks of small square matrices with the stack on the last axis, (m, m, ...),
    broadcasting; written out for m = 2 (elementwise on the stack)."""
    if b.shape[0] == 2:
        return jnp.stack([jnp.stack([b[0, 0] * a[0, 0] + b[0, 1] * a[1, 0], b[0, 0] * a[0, 1] + b[0, 1] * a[1, 1]]),
                          jnp.stack([b[1, 0] * a[0, 0] + b[1, 1] * a[1, 0], b[1, 0] * a[0, 1] + b[1, 1] * a[1, 1]])])
    return jnp.sum(b[:, :, None] * a[None], axis=1)


def mv_last(A, v):
    """A @ v for matrices A (m, m, ...) and vectors v (m, ...), the stack on the last axes,
    broadcasting; written out for m = 2."""
    if A.shape[0] == 2:
        return jnp.stack([A[0, 0] * v[0] + A[0, 1] * v[1], A[1, 0] * v[0] + A[1, 1] * v[1]])
    return jnp.sum(A * v[None], axis=1)


def propagators_last(theta_c, wbar, system: System, hb: HarmonicBalance, n_intervals: int | None = None):
    """The Magnus propagators with the intervals on the last axis, E (2n, 2n, n_intervals), for
    any n (`exponentials_last` for n = 1, else `interval_exponentials` moved), ⟨tr M⁻¹(C + D)⟩, T_b."""
    if system.n_dof == 1:
        return exponentials_last(theta_c, wbar, system, hb, n_intervals)
    E, trace_mean, Tb = interval_exponentials(theta_c, wbar, system, hb, n_intervals)
    return jnp.moveaxis(E, 0, -1), trace_mean, Tb


def ordered_product_last(E):
    """E_N ⋯ E_1 of a stack E (2, 2, N) of 2×2 matrices (stack last), by pairwise products."""
    while E.shape[-1] > 1:
        if E.shape[-1] % 2:
            E = jnp.concatenate([E, jnp.eye(2, dtype=E.dtype)[..., None]], axis=-1)
        E = mul_last(E[..., 1::2], E[..., 0::2])
    return E[..., 0]


_EXPM2_HALVINGS = 8  # the argument's root halved 8 times: the series below covers |q²| <= 4^7
_EXPM2_TERMS = 7


def _expm2_last(O):
    """exp of real 2×2 matrices O (2, 2, ...), stack last, or given by their rows packed as
    complex numbers, O (2, ...) = [a + ib, c + id] for [[a, b], [c, d]]: e^{τ/2}[c(q²) I + s(q²)(Ω − τ/2 I)]
    with q² = τ²/4 − det Ω, c(x) = cosh √x, s(x) = sinh √x / √x (cos, sin of √−x for x < 0).

    c and s are entire in x, so no square root, no case split and no transcendental is needed
    beyond e^{τ/2}: both are evaluated by their Taylor series at x = q²/4⁸ (|x| <= ¼: 7 terms,
    truncation < 1e-17) and brought back by 8 exact doublings, c − 1 carried as δ (δ ← 2δ(2 + δ),
    s ← s(1 + δ): no cancellation of 1 against c when q² is small, as it is on every interval
    of a finely divided period). A fixed number of elementwise multiply-adds, reverse-mode
    differentiable; as accurate as the closed form with cosh, sinh, cos, sin and a square root
    under `jnp.where` (against 40-digit mpmath), and jitted alone 0.28 against 1.27 ms for
    16 × 16384 intervals per point (2-core Xeon). Valid for |q²| <= 4⁷ (|√q²| <= 128,
    a growth of e^128 within one interval); NaN beyond, never a silently wrong propagator.

    O is materialised first (`optimization_barrier`): otherwise XLA fuses O's producers (the
    clutch derivatives at the Gauss points) into the fusions before and after the doubling loop,
    computing them twice: the paper orbit's monodromy was 2.59 against 1.35 ms per point
    (vmapped over 16 points, N_m = 16384, 2-core Xeon)."""
    O = jax.lax.optimization_barrier(O)
    if jnp.iscomplexobj(O):
        a, b, c, d = O[0].real, O[0].imag, O[1].real, O[1].imag
    else:
        a, b, c, d = O[0, 0], O[0, 1], O[1, 0], O[1, 1]
    h = 0.5 * (a + d)
    q2 = h * h - (a * d - b * c)
    x = q2 * 4.0 ** (-_EXPM2_HALVINGS)
    delta = jnp.ones_like(x)  # δ(x) = c(x) − 1 = x/2! + x²/4! + ⋯,  s(x) = 1 + x/3! + x²/5! + ⋯
    sh = jnp.ones_like(x)
    for k in range(_EXPM2_TERMS, 1, -1):
        delta = 1.0 + x * delta / ((2 * k) * (2 * k - 1))
        sh = 1.0 + x * sh / ((2 * k + 1) * (2 * k))
    delta = 0.5 * x * delta
    sh = 1.0 + x * sh / 6.0

    def double(_, ds):  # c(4x) = 2c(x)² − 1, s(4x) = s(x) c(x)
        delta, sh = ds
        return 2.0 * delta * (2.0 + delta), sh * (1.0 + delta)

    delta, sh = jax.lax.fori_loop(0, _EXPM2_HALVINGS, double, (delta, sh))
    ch = 1.0 + delta
    e = jnp.where(jnp.abs(q2) <= 4.0 ** (_EXPM2_HALVINGS - 1), jnp.exp(h), jnp.nan)
    return jnp.stack([jnp.stack([e * (ch + sh * (a - h)), e * sh * b]), jnp.stack([e * sh * c, e * (ch + sh * (d - h))])])


def gauss_point_orbit(theta_c, wbar, system: System, hb: HarmonicBalance, n_intervals: int, blocked: bool = False):
    """The orbit at the two Gauss points of each of `n_intervals` Magnus intervals of one
    response period: ((q, q̇) at the first points (1/2 − g) h, the same at the second points
    (1/2 + g) h), each (n_intervals, n) in rad, rad/s (g = √3/6), by FFT of rotated coefficients
    (exact for the trigonometric polynomial). Where n_intervals = r·N_g with N_g > 2K
    (`_short_grid`; the default 4 N_t), by r short transforms of N_g points
    (`to_time_pair_shifted`: 0.72 × the time of two transforms of n_intervals points, vmapped
    over 16 points of the paper branch); `blocked`: then in their order, interval
    j·r + m at row m·N_g + j (`monodromy` multiplies each block first)."""
    c = theta_c.reshape(2 * hb.K + 1, system.n_dof)
    wb = hb.omega_b(wbar, system)
    g = np.sqrt(3.0) / 6.0
    cd = hm.derivative(c, wb)
    w = hm.scale_of(1.0 / wb)  # cd ~ ω_b c: the packed parts balanced (`to_time_pair`)
    N_g = _short_grid(n_intervals, hb.K)
    if N_g < n_intervals:  # r = n_intervals / N_g short transforms of rotated spectra per set
        r = n_intervals // N_g
        return tuple(hm.to_time_pair_shifted(c, cd, N_g, (np.arange(r) + off) * (2.0 * np.pi / n_intervals), w, blocked)
                     for off in (0.5 - g, 0.5 + g))
    dphi = 2.0 * jnp.pi / n_intervals
    return tuple(hm.to_time_pair(hm.shift(c, off * dphi), hm.shift(cd, off * dphi), n_intervals, w) for off in (0.5 - g, 0.5 + g))


def _short_grid(n_intervals: int, K: int) -> int:
    """The smallest divisor of n_intervals above 2K (a power of two for the defaults 4 N_t)."""
    for d in range(2 * K + 1, n_intervals + 1):
        if n_intervals % d == 0:
            return d
    return n_intervals


def _gauss_point_derivatives(theta_c, wbar, system: System, hb: HarmonicBalance, n_intervals, blocked=False):
    """(N_m, T_b, h, (∂f/∂q, ∂f/∂q̇) at the first, the same at the second Gauss points, r) on
    the orbit (`gauss_point_orbit`), each derivative (N_m, n, n); r: the blocks of the intervals'
    order (1: time order; see `gauss_point_orbit`, blocked).
    The two sets are evaluated apart: one (2 N_m)-sample evaluation sliced into halves again made
    the Magnus step's assembly, jitted alone, 3.5 against 1.0 ms per point (paper orbit,
    N_m = 16384). With the series exponential the whole monodromy is 2.1–2.25 against 2.33–2.75
    ms per point (four alternating process pairs, vmapped over 16 points)."""
    Nm = default_intervals(hb) if n_intervals is None else n_intervals
    Tb = 2.0 * jnp.pi / hb.omega_b(wbar, system)
    sets = [_force_and_derivatives(system, q, qd)[1:] for q, qd in gauss_point_orbit(theta_c, wbar, system, hb, Nm, blocked)]
    N_g = _short_grid(Nm, hb.K)
    return Nm, Tb, Tb / Nm, sets[0], sets[1], (Nm // N_g if blocked and N_g < Nm else 1)


def exponentials_last(theta_c, wbar, system: System, hb: HarmonicBalance, n_intervals: int | None = None):
    """`interval_exponentials` of a one-DOF system with the intervals on the last axis: E (2, 2,
    n_intervals), ⟨tr M⁻¹(C + D)⟩, T_b. Every step is elementwise on (n_intervals,) arrays; XLA
    CPU runs stacks of 2×2 matrices with the stack first (shape (N, 2, 2)) several times slower,
    above all in the reverse pass (the period-doubling curves' gradients)."""
    E, trace_mean, Tb, _ = _exponentials_last(theta_c, wbar, system, hb, n_intervals)
    return E, trace_mean, Tb


@jax.custom_jvp
def _materialised(xs, gate):
    """xs (a tuple of arrays), unchanged, written to memory as a unit: XLA's CPU compiler drops
    `optimization_barrier`, and fuses an expensive elementwise producer into every consumer
    fusion, evaluating it once per consumer output element. A while loop whose trip count it
    cannot know (1 where gate > 0, else 0; gate: a traced positive scalar) and whose body
    multiplies by a factor it cannot know (1.0) keeps xs as its materialised input. Exact (x · 1.0
    = x), any dtype of float or complex; differentiable (the tangents pass through unchanged)."""
    once = (gate > 0).astype(jnp.int32)
    one = jnp.where(gate > 0, 1.0, 2.0)
    return jax.lax.while_loop(lambda c: c[0] < once, lambda c: (c[0] + 1,) + tuple(x * one for x in c[1:]),
                              (jnp.int32(0),) + tuple(xs))[1:]


@_materialised.defjvp
def _materialised_jvp(primals, tangents):
    xs, gate = primals
    return _materialised(xs, gate), tuple(tangents[0])


def _exponentials_last(theta_c, wbar, system, hb, n_intervals, blocked=False):
    """`exponentials_last` and r; `blocked`: E in the blocked order of `gauss_point_orbit`
    (in time order otherwise)."""
    Nm, Tb, h, (S1, D1), (S2, D2), r = _gauss_point_derivatives(theta_c, wbar, system, hb, n_intervals, blocked)
    m_inv = 1.0 / system.M[0, 0]
    # A(t) = [[0, 1], [p, r]] at the first (p1, r1) and second (p2, r2) Gauss points
    p1, p2 = (-m_inv * (system.K[0, 0] + S[:, 0, 0]) for S in (S1, S2))
    r1, r2 = (-m_inv * (system.C[0, 0] + D[:, 0, 0]) for D in (D1, D2))
    k = np.sqrt(3.0) / 12.0 * h * h  # Ω = h/2 (A1 + A2) + √3/12 h² [A2, A1]
    # Ω by rows packed as complex numbers: XLA CPU computes Ω in one loop fusion that evaluates
    # each output element on its own, the clutch derivatives with it, so each packed row computes
    # them once for two entries (as a stack of four entries it computed them for each): the
    # monodromy 0.83-0.93 × the time (three A/B runs of 9 alternating calls in one process,
    # vmapped over 16 points, N_m = 16384; Φ the same to 1.6e-16)
    # A(t) of each Gauss set packed as p + i r and materialised (`_materialised`): each is then one
    # fusion that evaluates its set's clutch derivatives once a sample (8 tanh for the paper
    # clutch); fused into the Ω assembly, each of its packed rows evaluated both sets' (32 tanh an
    # interval instead of 16): the monodromy 0.81-0.83 × the time (two A/B runs in one process,
    # vmapped over 16 points, N_m = 16384; Φ the same to 4e-17)
    Z1, Z2 = _materialised((jax.lax.complex(p1, r1), jax.lax.complex(p2, r2)), Tb)
    p1, r1, p2, r2 = Z1.real, Z1.imag, Z2.real, Z2.imag
    O = jnp.stack([jax.lax.complex(k * (p1 - p2), h + k * (r1 - r2)),
                   jax.lax.complex(0.5 * h * (p1 + p2) + k * (r2 * p1 - r1 * p2), 0.5 * h * (r1 + r2) + k * (p2 - p1))])
    E = _expm2_last(O)
    # ⟨tr M⁻¹(C + D)⟩ = −⟨r_1 + r_2⟩/2 = −⟨tr Ω⟩/h (the commutator is traceless) = −⟨log det E⟩/h
    # (det e^Ω = e^{tr Ω}; `_expm2_last` keeps it to rounding). From E: a mean of the clutch
    # derivatives (or of Ω) made XLA split their one fusion into 14 arrays read by both consumers
    # (Φ with the mean 2.2–3.5 against 1.3–1.9 ms a point without, vmapped over 16, N_m = 16384).
    trace_mean = -jnp.mean(jnp.log(E[0, 0] * E[1, 1] - E[0, 1] * E[1, 0])) / h
    return E, trace_mean, Tb, r


def interval_exponentials(theta_c, wbar, system: System, hb: HarmonicBalance, n_intervals: int | None = None):
    """The Magnus propagators E_k (n_intervals, 2n, 2n) of the intervals of one response period
    (Φ = E_N ⋯ E_1), ⟨tr M⁻¹(C + D)⟩ and T_b (s)."""
    if system.n_dof == 1:
        E, trace_mean, Tb = exponentials_last(theta_c, wbar, system, hb, n_intervals)
        return jnp.moveaxis(E, -1, 0), trace_mean, Tb
    E, trace_mean, Tb, _ = _interval_exponentials(theta_c, wbar, system, hb, n_intervals)
    return E, trace_mean, Tb


def _interval_exponentials(theta_c, wbar, system, hb, n_intervals, blocked=False):
    """`interval_exponentials` (n > 1) and r; `blocked` as `_exponentials_last`."""
    n = system.n_dof
    Nm, Tb, h, (S1, D1), (S2, D2), r = _gauss_point_derivatives(theta_c, wbar, system, hb, n_intervals, blocked)
    Minv = jnp.linalg.inv(system.M)
    top = jnp.broadcast_to(jnp.concatenate([jnp.zeros((n, n)), jnp.eye(n)], axis=1), (Nm, n, 2 * n))
    A1, A2 = (jnp.concatenate([top, jnp.concatenate([-bmm(Minv, system.K + S), -bmm(Minv, system.C + D)], axis=2)], axis=1)
              for S, D in ((S1, D1), (S2, D2)))  # (Nm, 2n, 2n) each
    comm = bmm(A2, A1) - bmm(A1, A2)
    Om = 0.5 * h * (A1 + A2) + (np.sqrt(3.0) / 12.0) * h * h * comm
    E = _expm_small(Om)
    trace_mean = jnp.trace(Minv @ system.C) + 0.5 * sum(jnp.mean(jnp.trace(Minv[None] @ D, axis1=1, axis2=2)) for D in (D1, D2))
    return E, trace_mean, Tb, r


def _eig2(Phi):
    tr = Phi[0, 0] + Phi[1, 1]
    det = Phi[0, 0] * Phi[1, 1] - Phi[0, 1] * Phi[1, 0]
    disc = jnp.sqrt(tr * tr / 4.0 - det + 0j)
    mu = jnp.stack([tr / 2.0 + disc, tr / 2.0 - disc])
    return mu[jnp.argsort(-jnp.abs(mu))]


def hill_inputs(theta_c, wbar, system: System, hb: HarmonicBalance, *, K_hill: int, N_hill: int):
    """The Hill matrix B (2n(2K_hill+1) square) of one solution and ω_b (rad/s)."""
    hb_h = HarmonicBalance(harmonics=K_hill, samples=N_hill, eta=hb.eta)
    return hill_matrix(embed(theta_c, hb.K, K_hill, system.n_dof), wbar, system, hb_h)


def stability_inputs(theta_c, wbar, system: System, hb: HarmonicBalance, *, K_hill: int, N_hill: int, n_intervals: int):
    """What the stability of one solution needs besides the Hill eigenvalues: the Hill matrix B
    (2n(2K_hill+1) square), ω_b (rad/s), the monodromy Φ (2n, 2n) and ⟨tr M⁻¹(C + D)⟩ (1/s)."""
    B, wb = hill_inputs(theta_c, wbar, system, hb, K_hill=K_hill, N_hill=N_hill)
    Phi, trace_mean, _ = monodromy(theta_c, wbar, system, hb, n_intervals)
    return B, wb, Phi, trace_mean


def stability_from(lam_all, wb, Phi, trace_mean, n: int, unstable_tol=1e-9) -> Stability:
    """The `Stability` of one solution from the eigenvalues λ of its Hill matrix (all of them,
    1/s), ω_b, Φ and ⟨tr M⁻¹(C + D)⟩ (`stability_inputs`); n: degrees of freedom."""
    lam = physical_exponents(lam_all, wb, n)
    Tb = 2.0 * jnp.pi / wb
    mu_h = jnp.exp(lam * Tb)
    mu = _eig2(Phi) if n == 1 else (lambda m: m[jnp.argsort(-jnp.abs(m))])(jnp.linalg.eigvals(Phi))
    stable = jnp.max(jnp.abs(mu)) <= 1.0 + unstable_tol
    stable_hill = jnp.max(lam.real) <= unstable_tol / Tb
    pos_all = lam_all.real > 0
    pos = lam.real > 0
    return Stability(
        exponents=lam,
        multipliers_hill=mu_h,
        multipliers=mu,
        monodromy=Phi,
        stable=stable,
        stable_hill=stable_hill,
        agree=stable == stable_hill,
        E_d=jnp.mean(pos_all.astype(jnp.float64)),
        E_max=jnp.maximum(jnp.max(lam_all.real), 0.0),
        E_d_phys=jnp.mean(pos.astype(jnp.float64)),
        E_max_phys=jnp.maximum(jnp.max(lam.real), 0.0),
        liouville_error=jnp.abs(jnp.sum(lam.real) + trace_mean),
        det_error=jnp.abs(jnp.log(jnp.abs(jnp.linalg.det(Phi))) + Tb * trace_mean),
        omega_b=wb,
    )


def point_stability(theta_c, wbar, system: System, hb: HarmonicBalance, *, K_hill: int, N_hill: int, n_intervals: int, unstable_tol=1e-9):
    """Stability of one solution (θ_c at discretisation hb), Hill at (K_hill, N_hill), in one
    program (`stability` splits it in two: `_branch_inputs`, `_branch_finish`)."""
    B, wb, Phi, trace_mean = stability_inputs(theta_c, wbar, system, hb, K_hill=K_hill, N_hill=N_hill, n_intervals=n_intervals)
    return stability_from(jnp.linalg.eigvals(B), wb, Phi, trace_mean, system.n_dof, unstable_tol)


def point_monodromy(theta_c, wbar, system: System, hb: HarmonicBalance, *, n_intervals: int, unstable_tol=1e-9) -> dict:
    """Monodromy-only stability of one solution: dict(stable, multipliers (2n,) sorted by modulus)."""
    Phi, _, _ = monodromy(theta_c, wbar, system, hb, n_intervals)
    return monodromy_verdict(Phi, unstable_tol)


def monodromy_verdict(Phi, unstable_tol=1e-9) -> dict:
    """dict(stable, multipliers (2n,) sorted by modulus) of a monodromy Φ (2n, 2n)."""
    mu = _eig2(Phi) if Phi.shape[0] == 2 else (lambda m: m[jnp.argsort(-jnp.abs(m))])(jnp.linalg.eigvals(Phi))
    return dict(stable=jnp.max(jnp.abs(mu)) <= 1.0 + unstable_tol, multipliers=mu)


@programs.jit
def _branch_inputs(theta_c, wbar, mono, system, hb, K_hill, N_hill, n_intervals):
    def one(x, w, m):
        if m is None:
            return stability_inputs(x, w, system, hb, K_hill=K_hill, N_hill=N_hill, n_intervals=n_intervals)
        return (*hill_inputs(x, w, system, hb, K_hill=K_hill, N_hill=N_hill), *m)

    return jax.vmap(one)(theta_c, wbar, mono)


@programs.jit
def _branch_finish(B, wb, Phi, trace_mean, n):
    return jax.vmap(lambda b, w, p, t: stability_from(jnp.linalg.eigvals(b), w, p, t, n))(B, wb, Phi, trace_mean)


def _branch_stability(theta_c, wbar, system, hb, K_hill, N_hill, n_intervals, mono=None):
    """`point_stability` of a piece of points, as two programs: the Hill eigenvalues in a program
    of their own, whose input (the Hill matrices) is a program argument. There jaxlib's LAPACK
    kernel spreads the piece's 16 solves over XLA's CPU threads; computed inside the program
    that forms the matrices, it ran them one after the other: 202 × 202, 2 cores, 6.7–7.3
    against 12.3–13.1 ms a matrix. mono: None, or each point's (Φ, ⟨tr M⁻¹(C + D)⟩)
    as the continuation's detection stored them, used instead of computing the monodromy."""
    B, wb, Phi, trace_mean = _branch_inputs(theta_c, wbar, mono, system, hb, K_hill, N_hill, n_intervals)
    return _branch_finish(B, wb, Phi, trace_mean, system.n_dof)


def stored_monodromy(system: System, branch, n_intervals: int):
    """(Φ, ⟨tr M⁻¹(C + D)⟩) of every point of `branch` as its detection stored them, or None
    where they cannot stand for a fresh computation: no stored monodromy, other Magnus
    intervals, a branch not in ω̄, a system other than the one continued (`fingerprint`), or a
    point without a finite Φ."""
    from ._system import fingerprint

    if getattr(branch, "monodromy", None) is None or branch.n_intervals != n_intervals or branch.parameter != "wbar":
        return None
    if not branch.system_key or branch.system_key != fingerprint(system):
        return None
    Phi, trm = np.asarray(branch.monodromy), np.asarray(branch.trace_mean)
    n = np.asarray(branch.n_points)
    stored = np.arange(trm.shape[-1]) < n[..., None]  # (P,) or, batched, (B, P)
    if not (np.all(np.isfinite(Phi[stored])) and np.all(np.isfinite(trm[stored]))):
        return None
    return Phi, trm


def default_intervals(hb: HarmonicBalance) -> int:
    """Magnus intervals of the monodromy when not given: 4 N_t. On the paper branch (K = 25,
    N_t = 4096) N_t intervals leave ~2e-4 error on μ at the stage kinks, 4 N_t ~1e-7 (against a
    SciPy DOP853 variational integration along the same orbit)."""
    return 4 * hb.N_t


def default_hill_harmonics(hb: HarmonicBalance, n_dof: int = 1) -> int:
    """K_Hill used when not given: 2K for one DOF (the E_d, E_max indicators of the whole Hill
    spectrum converge there: benchmarks/results/stability_convergence.md), K for n > 1 DOFs. The
    Hill matrix is 2n(2K_Hill + 1) square and its eigenvalues cost its size cubed: on the 4-DOF
    driveline example at K = 25, 2K made the stability of 88 points 30 s against 8.6 s for the
    continuation, K 5.6 s, with the same stable flags (the monodromy's) and the same physical
    exponents (E_d_phys) at every point (`python -m benchmarks.ndof_stability`)."""
    return 2 * hb.K if n_dof == 1 else hb.K


def stability(system: System, branch_or_theta, wbar=None, *, hb: HarmonicBalance | None = None, K_hill: int | None = None,
              N_hill: int | None = None, n_intervals: int | None = None) -> Stability:
    """Hill and monodromy stability of every stored point of a `Branch` (vmapped), or of a
    batch θ_c (P, N) at ω̄ (P,) with `hb`.

    Arguments:
        K_hill: harmonics of the Hill matrix (>= K; default `default_hill_harmonics`: 2K for one DOF, K for more). N_hill: AFT samples of its
            Galerkin matrices (default max(4 N_t, 4 K_hill): with N_t samples the sharp stage
            transitions alias into Ŝ, D̂ and Hill converges in K_Hill to a wrong value). n_intervals: Magnus intervals of the monodromy
            (default 4 N_t).
    Returns a `Stability` with leading axis P (a `Branch` is trimmed first). The points are
    evaluated in fixed pieces of 16 (`_in_pieces`): one compiled program for any number of points.
    A `Branch` continued in ω̄ with detection (the default) carries the monodromy of each point,
    computed with the default intervals; for the same `system` and n_intervals it is used, not
    computed again (`stored_monodromy`): the same Φ, the Magnus cost paid once.
    """
    from ._validate import check_int

    stored = None
    if hasattr(branch_or_theta, "theta_c") and hasattr(branch_or_theta, "trim"):  # a Branch (duck-typed: no import of _continuation)
        b = branch_or_theta.trim()
        hb = b.hb
        X, W = jnp.asarray(b.theta_c), jnp.asarray(b.wbar)
        stored = b
    else:
        if hb is None or wbar is None:
            raise ValueError("give a Branch, or theta_c with wbar and hb")
        X = jnp.atleast_2d(jnp.asarray(branch_or_theta, jnp.float64))
        W = jnp.atleast_1d(jnp.asarray(wbar, jnp.float64))
    K_hill = default_hill_harmonics(hb, system.n_dof) if K_hill is None else check_int("K_hill", K_hill, lo=hb.K)
    N_hill = max(4 * hb.N_t, 4 * K_hill) if N_hill is None else check_int("N_hill", N_hill, lo=2 * K_hill + 1)
    n_intervals = default_intervals(hb) if n_intervals is None else check_int("n_intervals", n_intervals, lo=16)
    mono = None if stored is None else stored_monodromy(system, stored, n_intervals)  # the detection's, if it stands
    mono = () if mono is None else tuple(jnp.asarray(a) for a in mono)
    return _in_pieces(lambda x, w, *m: _branch_stability(x, w, system, hb, K_hill, N_hill, n_intervals, m or None), X, W, *mono)


PIECE = 16


def _in_pieces(f, *args, piece: int = PIECE):
    """f(*args) evaluated in fixed-shape pieces of `piece` points along the leading axis of every
    argument (fewer points: the next power of two), the last piece padded with its last point and
    cut off again. One compiled program serves every number of points (a trimmed branch's P varies
    from call to call), and memory stays bounded. Used by `stability` and `batch_stability`."""
    M = args[0].shape[0]
    if M == 0:
        return f(*args)
    size = piece if M >= piece else 1 << (M - 1).bit_length()
    # gathers, cuts and joins on the host: as JAX ops each would compile a program per branch length
    host = [np.asarray(x) for x in args]
    parts = []
    for a in range(0, M, size):
        idx = np.minimum(np.arange(a, a + size), M - 1)
        k = min(size, M - a)
        parts.append(jax.tree_util.tree_map(lambda v: np.asarray(v)[:k], f(*(jnp.asarray(x[idx]) for x in host))))
    return jax.tree_util.tree_map(lambda *v: jnp.asarray(np.concatenate(v)), *parts)

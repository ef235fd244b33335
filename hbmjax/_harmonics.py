r"""Harmonic layout (Eq. 13), derivative operator P′ and the AFT (Eqs. 12, 14). All index
arithmetic of the project lives here.

Layout (per DOF; n DOF are harmonic-major blocks, i.e. an array of shape (2K+1, n)):

    θ_c = [a_0, a_1, b_1, …, a_K, b_K],   θ(t) = a_0 + Σ_k a_k cos(k ω t/η) + b_k sin(k ω t/η)

K is the number of harmonics of the base frequency ω_b = ω/η kept (the paper's ηN_max).
Sign convention: P′ = ω_b blkdiag(0, k[[0, 1], [−1, 0]]) acting on (a_k, b_k), and P″ = (P′)²,
which is negative semi-definite and already contains ω_b² (the paper's Eq. 11 writes −ω² H P″
with a positive P″; its Eq. 14 "H″ = −ω² H P′" is a typo for H P″).

AFT: samples t_j = j T_r / N_t, j = 0..N_t−1, of one response period T_r = 2πη/ω, by irfft;
the Galerkin projection H⁺ back to coefficients by rfft. For K < N_t/2 this is the exact
discrete inverse of H on trigonometric polynomials.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._validate import check_int


def n_coefficients(K: int) -> int:
    """2K + 1, the length of θ_c per DOF."""
    return 2 * K + 1


def check_layout(K, N_t, eta) -> tuple[int, int, int]:
    """Validate (K, N_t, η): K >= 1, η >= 1, N_t >= 2K + 1 (all integers)."""
    K = check_int("harmonics K", K, lo=1)
    eta = check_int("eta", eta, lo=1)
    N_t = check_int("samples N_t", N_t, lo=2 * K + 1)
    return K, N_t, eta


def harmonic_numbers(K: int) -> np.ndarray:
    """k of each slot of θ_c: [0, 1, 1, 2, 2, …, K, K], shape (2K+1,)."""
    return np.concatenate([[0], np.repeat(np.arange(1, K + 1), 2)])


def _to_complex(c: Float[Array, "2K+1 n"]):
    a0, a, b = c[0], c[1::2], c[2::2]
    return a0, a, b


def to_time(c: Float[Array, "2K+1 n"], N_t: int) -> Float[Array, "N_t n"]:
    """θ(t_j) = H θ_c on N_t equidistant samples of one response period (Eq. 12), by irfft.

    Every FFT in this module is 1-D, one per DOF (n is small and static): XLA's CPU FFT
    rejects some operand layouts of batched transforms inside loops (a RET_CHECK in fft_thunk)."""
    a0, a, b = _to_complex(c)
    K = a.shape[0]
    n = c.shape[1]
    spec = jnp.concatenate(
        [N_t * a0[:, None] + 0j, 0.5 * N_t * (a.T - 1j * b.T), jnp.zeros((n, N_t // 2 - K), jnp.complex128)], axis=1
    )
    return jnp.stack([jnp.fft.irfft(spec[i], n=N_t) for i in range(n)], axis=1)


def to_time_pair(c: Float[Array, "2K+1 n"], d: Float[Array, "2K+1 n"], N_t: int, w=None):
    """(H c, H d): two real signals on N_t samples from one complex inverse FFT per DOF, of the
    spectrum of c + i w d (the real and imaginary parts of the result). XLA's CPU FFT takes about
    as long for a complex transform of N_t points as for a real one (4096 points: 25–27 µs
    against 27–32 µs), so θ and θ̇ of an AFT cost one transform instead of two.

    w: a power of two that makes w·d about as large as c, so that neither part's rounding swamps
    the other (θ̇ = ω_b θ′ is ~10³ θ on the paper branch); the AFT passes `scale_of`(1/ω_b).
    None: taken from max|c|/max|d| (two reductions more to compile and run)."""
    w = _balance(c, d) if w is None else w
    a0, a, b = _to_complex(c)
    e0, e, f = _to_complex(d * w)
    K, n = a.shape[0], c.shape[1]
    lo = jnp.concatenate([(a0 + 1j * e0)[:, None], 0.5 * ((a.T - 1j * b.T) + 1j * (e.T - 1j * f.T))], axis=1)  # bins 0..K
    hi = 0.5 * ((a.T + 1j * b.T) + 1j * (e.T + 1j * f.T))  # bins N_t−1..N_t−K (conjugate halves), as k = 1..K
    spec = jnp.concatenate([lo, jnp.zeros((n, N_t - 2 * K - 1), jnp.complex128), hi[:, ::-1]], axis=1)
    z = jnp.stack([jnp.fft.ifft(spec[i]) for i in range(n)], axis=1) * N_t
    return z.real, z.imag / w


def to_time_pair_shifted(c: Float[Array, "2K+1 n"], d: Float[Array, "2K+1 n"], N_g: int, phases, w, blocked: bool = False):
    """`to_time_pair` at the samples φ = 2πj/N_g + phases[m] (rad, j < N_g), for static phases
    (r,) (NumPy): two real arrays (N_g·r, n), sample (j, m) at row j·r + m (`blocked`: at row
    m·N_g + j, the transforms' own order, for consumers that do not need time order). Exact for the
    trigonometric polynomial when N_g > 2K. Each phase is a rotation of the packed spectrum by
    constant factors e^{ikφ_m}, and the r transforms are short (N_g points): with phases
    (m + ½ ± √3/6)·2π/(N_g r) it gives the Magnus intervals' Gauss points of a period divided into
    N_g·r intervals, at a fraction of the cost of two transforms of N_g·r points."""
    a0, a, b = _to_complex(c)
    e0, e, f = _to_complex(d * w)
    K, n = a.shape[0], c.shape[1]
    lo = jnp.concatenate([(a0 + 1j * e0)[:, None], 0.5 * ((a.T - 1j * b.T) + 1j * (e.T - 1j * f.T))], axis=1)  # (n, K+1)
    hi = 0.5 * ((a.T + 1j * b.T) + 1j * (e.T + 1j * f.T))  # (n, K): bins −1..−K
    ph = np.asarray(phases, np.float64)[:, None]
    rot_lo = np.exp(1j * ph * np.arange(K + 1)[None])  # (r, K+1)
    rot_hi = np.exp(-1j * ph * np.arange(K, 0, -1)[None])  # (r, K): bins −K..−1 (N_g−K..N_g−1)
    r = ph.shape[0]
    z = []
    for i in range(n):
        spec = jnp.concatenate([lo[i][None] * rot_lo, jnp.zeros((r, N_g - 2 * K - 1), jnp.complex128), hi[i][::-1][None] * rot_hi],
                               axis=1)  # (r, N_g)
        zi = jnp.fft.ifft(spec, axis=1) * N_g  # (r, N_g)
        z.append(zi.reshape(N_g * r) if blocked else zi.T.reshape(N_g * r))
    z = jnp.stack(z, axis=1)
    return z.real, z.imag / w


def scale_of(x):
    """2^round(log2 x) for a positive scalar x, without a gradient (an exact scaling factor)."""
    return jax.lax.stop_gradient(jnp.exp2(jnp.round(jnp.log2(x))))


def _balance(u, v):
    """2^round(log2(max|u| / max|v|)) (1 where either is 0), without a gradient: v·w is as large as
    u, so packed into one complex transform neither part's rounding swamps the other (θ̇ = ω_b·θ′
    is ~10³ × θ on the paper branch), and the scaling itself is exact."""
    mu, mv = jnp.max(jnp.abs(u)), jnp.max(jnp.abs(v))
    ok = (mu > 0) & (mv > 0) & jnp.isfinite(mu) & jnp.isfinite(mv)
    e = jnp.round(jnp.log2(jnp.where(ok, mu, 1.0) / jnp.where(ok, mv, 1.0)))
    return jax.lax.stop_gradient(jnp.exp2(e))


def from_time(x: Float[Array, "N_t n"], K: int) -> Float[Array, "2K+1 n"]:
    """θ_c = H⁺ θ(t_j): Galerkin projection of samples on K harmonics, by rfft."""
    N_t = x.shape[0]
    X = jnp.stack([jnp.fft.rfft(x[:, i]) for i in range(x.shape[1])], axis=1)
    a0 = X[0].real / N_t
    ab = X[1 : K + 1] * (2.0 / N_t)
    out = jnp.stack([ab.real, -ab.imag], axis=1).reshape(2 * K, x.shape[1])
    return jnp.concatenate([a0[None], out], axis=0)


def derivative(c: Float[Array, "2K+1 n"], omega_b) -> Float[Array, "2K+1 n"]:
    """P′ θ_c: coefficients of dθ/dt, with ω_b = ω/η in rad/s (a_k′ = kω_b b_k, b_k′ = −kω_b a_k)."""
    K = (c.shape[0] - 1) // 2
    k = jnp.arange(1, K + 1, dtype=c.dtype)[:, None] * omega_b
    a, b = c[1::2], c[2::2]
    ab = jnp.stack([k * b, -k * a], axis=1).reshape(2 * K, c.shape[1])
    return jnp.concatenate([jnp.zeros_like(c[:1]), ab], axis=0)


def derivative_matrix(K: int, omega_b=1.0) -> np.ndarray:
    """Dense P′ for one DOF, shape (2K+1, 2K+1) (for the Hill matrices and tests)."""
    P = np.zeros((2 * K + 1, 2 * K + 1))
    for k in range(1, K + 1):
        P[2 * k - 1, 2 * k] = k * omega_b
        P[2 * k, 2 * k - 1] = -k * omega_b
    return P


def forcing_coefficients(T_m_minus_T_D, T_p, phi_p, load, K: int, eta: int) -> Float[Array, "2K+1 n"]:
    """Coefficients of b (T_E − T_D): T_m − T_D in the DC slot, harmonic i of ω in slots
    (a_{iη}, b_{iη}) as (T_pi cos φ_pi, −T_pi sin φ_pi). Shapes: T_p, phi_p (N_max,), load (n,)."""
    n_max = T_p.shape[0]
    if n_max * eta > K:
        raise ValueError(
            f"harmonics K = {K} cannot represent excitation harmonic N_max = {n_max} with eta = {eta}; "
            f"need K >= eta * N_max = {eta * n_max}"
        )
    f = jnp.zeros((2 * K + 1,), dtype=jnp.float64)
    f = f.at[0].set(T_m_minus_T_D)
    idx = eta * np.arange(1, n_max + 1)
    f = f.at[2 * idx - 1].set(T_p * jnp.cos(phi_p))
    f = f.at[2 * idx].set(-T_p * jnp.sin(phi_p))
    return f[:, None] * load[None, :]


def _xp(x):
    """numpy for NumPy arrays (and scalars), jax.numpy for JAX arrays and tracers."""
    return np if isinstance(x, (np.ndarray, np.generic, float, int)) else jnp


def rms(c: Float[Array, "... 2K+1 n"]) -> Float[Array, "... n"]:
    """RMS over one response period: √(a_0² + ½ Σ_k (a_k² + b_k²)) per DOF (docs/model.md §2).
    NumPy in, NumPy out (a trimmed branch has a new length each time: no JAX compile per shape)."""
    xp = _xp(c)
    return xp.sqrt(c[..., 0, :] ** 2 + 0.5 * xp.sum(c[..., 1:, :] ** 2, axis=-2))


def rms_ac(c: Float[Array, "... 2K+1 n"]) -> Float[Array, "... n"]:
    """RMS about the mean over one response period, √(½ Σ_k (a_k² + b_k²)) per DOF: the
    alternating part, which a driveline's mean wind-up does not hide (NumPy in, NumPy out)."""
    xp = _xp(c)
    return xp.sqrt(0.5 * xp.sum(c[..., 1:, :] ** 2, axis=-2))


def amplitudes(c: Float[Array, "... 2K+1 n"]) -> Float[Array, "... K+1 n"]:
    """Harmonic amplitudes [|a_0|, √(a_1² + b_1²), …, √(a_K² + b_K²)] per DOF (NumPy in, NumPy out)."""
    xp = _xp(c)
    a, b = c[..., 1::2, :], c[..., 2::2, :]
    return xp.concatenate([xp.abs(c[..., :1, :]), xp.sqrt(a**2 + b**2)], axis=-2)


def shift(c: Float[Array, "2K+1 n"], phase) -> Float[Array, "2K+1 n"]:
    """Coefficients of θ(t + δ) for phase = ω_b δ (rad): rotate each harmonic by k·phase."""
    K = (c.shape[0] - 1) // 2
    kp = jnp.arange(1, K + 1, dtype=jnp.float64)[:, None] * phase
    a, b = c[1::2], c[2::2]
    ab = jnp.stack([a * jnp.cos(kp) + b * jnp.sin(kp), b * jnp.cos(kp) - a * jnp.sin(kp)], axis=1).reshape(2 * K, c.shape[1])
    return jnp.concatenate([c[:1], ab], axis=0)


def evaluate(c: Float[Array, "2K+1 n"], t: Float[Array, " T"], omega_b) -> Float[Array, "T n"]:
    """θ(t) at arbitrary times t (s), base frequency ω_b = ω/η (rad/s). Dense, for plotting."""
    K = (c.shape[0] - 1) // 2
    k = jnp.arange(1, K + 1, dtype=jnp.float64)
    ph = omega_b * t[:, None] * k[None, :]
    return c[0][None, :] + jnp.cos(ph) @ c[1::2] + jnp.sin(ph) @ c[2::2]


def galerkin_matrix(S: Float[Array, "*B N_t n n"], K: int) -> Float[Array, "*B (2K+1)n (2K+1)n"]:
    """H⁺ diag(S) H for a sampled n×n matrix signal S(t_j): the Galerkin matrix of
    multiplication by S, flattened harmonic-major, matching `theta_c.reshape(2K+1, n)`.
    Leading axes B are a batch of signals.

    From one rfft of every entry at once: with ŝ_j = R_j + i I_j the DFT coefficients of an
    entry (ŝ_{−j} = conj ŝ_j; indices mod N_t, so exact for any N_t >= 2K+1), the product of
    s(t) with x = c_0 + Σ a_m cos + b_m sin has, by the trigonometric product rules,

        c_0 row:  R_0 c_0 + Σ_m [(R_{−m} + R_m)/2 a_m + (I_{−m} − I_m)/2 b_m]
        a_k row:  2R_k c_0 + Σ_m [(R_{k−m} + R_{k+m}) a_m + (I_{k−m} − I_{k+m}) b_m]
        b_k row: −2I_k c_0 + Σ_m [−(I_{k−m} + I_{k+m}) a_m + (R_{k−m} − R_{k+m}) b_m]

    so the matrix is gathered from 4K+1 numbers per entry (no complex matrix products)."""
    B = S.shape[:-3]
    N_t = S.shape[-3]
    j = np.arange(-2 * K, 2 * K + 1)
    idx = np.mod(j, N_t)
    lower = idx <= N_t // 2
    src = np.where(lower, idx, N_t - idx)  # rfft holds 0..N_t/2; the rest by conjugate symmetry
    sgn = np.where(lower, 1.0, -1.0)
    X = jnp.fft.rfft(S, axis=-3) / N_t  # (*B, N_t/2+1, n, n): every entry, one transform
    X = jnp.moveaxis(X, -3, -1)  # (*B, n, n, N_t/2+1)
    return _galerkin_from_spectrum(X.real[..., src], sgn * X.imag[..., src], K, len(B))


def galerkin_pair(S: Float[Array, "N_t n n"], D: Float[Array, "N_t n n"], K: int, w=None):
    """(`galerkin_matrix`(S), `galerkin_matrix`(D)) of two real matrix signals from one complex
    FFT of S + i w D per entry: with Z = FFT(S + i w D), ŝ_j = (Z_j + conj Z_{−j})/2 and
    w d̂_j = (Z_j − conj Z_{−j})/(2i). One transform instead of two (see `to_time_pair`). w: as
    there; the linearisation passes `scale_of`(ω_b): D̂ enters J as D̂ P′, P′ ∝ ω_b, so its
    rounding is then as small in J as Ŝ's (compiled, 0.04 s less than measuring max|S|, max|D|)."""
    N_t, n = S.shape[-3], S.shape[-1]
    j = np.arange(-2 * K, 2 * K + 1)
    ip, im = np.mod(j, N_t), np.mod(-j, N_t)
    w = _balance(S, D) if w is None else w
    Z = jnp.moveaxis(S + 1j * (D * w), 0, -1)  # (n, n, N_t)
    Z = jnp.stack([jnp.stack([jnp.fft.fft(Z[r, q]) for q in range(n)]) for r in range(n)]) / N_t
    Zp, Zm = Z[..., ip], jnp.conj(Z[..., im])
    X = jnp.stack([0.5 * (Zp + Zm), (-0.5j / w) * (Zp - Zm)])  # ŝ, d̂ as one batch: the gathers once in the program
    G = _galerkin_from_spectrum(X.real, X.imag, K, 1)
    return G[0], G[1]


def _galerkin_from_spectrum(R, I, K: int, nb: int):
    """The Galerkin matrix from R + i I = ŝ_j, j = −2K..2K, of each entry, shape (*B, n, n, 4K+1)
    (nb batch axes B); see `galerkin_matrix`."""
    B = R.shape[:nb]
    n = R.shape[-2]
    c = 2 * K  # position of j = 0
    k = np.arange(1, K + 1)
    dm, sm = c + k[:, None] - k[None, :], c + k[:, None] + k[None, :]
    L = R.shape[:-1]
    il = lambda u, v: jnp.stack([u, v], axis=-1).reshape(u.shape[:-1] + (2 * K,))  # (a_m, b_m) interleaved
    top = jnp.concatenate([R[..., c][..., None], il((R[..., c - k] + R[..., c + k]) / 2, (I[..., c - k] - I[..., c + k]) / 2)], -1)
    Rd, Rs, Id, Is = R[..., dm], R[..., sm], I[..., dm], I[..., sm]  # (*L, K, K)
    ra = jnp.concatenate([2 * R[..., c + k][..., None], il(Rd + Rs, Id - Is)], axis=-1)  # (*L, K, 2K+1)
    rb = jnp.concatenate([-2 * I[..., c + k][..., None], il(-(Id + Is), Rd - Rs)], axis=-1)
    rows = jnp.stack([ra, rb], axis=-2).reshape(L + (2 * K, 2 * K + 1))
    G = jnp.concatenate([top[..., None, :], rows], axis=-2)  # (*B, n, n, 2K+1, 2K+1)
    G = jnp.moveaxis(G, (nb, nb + 1, nb + 2, nb + 3), (nb + 1, nb + 3, nb, nb + 2))  # (*B, 2K+1, n, 2K+1, n)
    return G.reshape(B + ((2 * K + 1) * n, (2 * K + 1) * n))

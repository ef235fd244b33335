r"""The harmonic-balance residual (Eq. 11), written as one pure JAX function.

    ε(θ_c, ω̄) = [ M P″θ_c + C P′θ_c + K θ_c + H⁺ f(Hθ_c, HP′θ_c) − F̂ ] / s_ref

with ω = ω̄ ω_ref, base frequency ω_b = ω/η, the layout and AFT of `_harmonics`, and
s_ref = M₀₀ ω_ref² so that ε is in units of θ (rad) and Newton tolerances mean the same for
any system. Exact Jacobians J = ∂ε/∂θ_c, ∂ε/∂ω̄ come from autodiff; nothing is hand-derived.
For Hill's method the same residual is exposed as R(x̂, v̂, â) (v̂ = P′θ_c, â = P″θ_c).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from . import _harmonics as hm
from . import _programs as programs
from ._system import System


class HarmonicBalance(eqx.Module):
    """Discretisation of one HBM problem: K harmonics of ω/η sampled on N_t points. Static.

    Arguments (keyword):
        harmonics: K >= 1, harmonics of the base frequency ω/η kept (highest K ω/η).
        samples: N_t >= 2K + 1, AFT samples per response period (σ_C = 1e3 needs hundreds to
            thousands; see the convergence study in `benchmarks/convergence.py`).
        eta: sub-harmonic index η >= 1 (1: primary/super-harmonic; 2: 1/2 sub-harmonic).
    """

    K: int = eqx.field(static=True)
    N_t: int = eqx.field(static=True)
    eta: int = eqx.field(static=True)

    def __init__(self, *, harmonics: int = 25, samples: int = 4096, eta: int = 1):
        self.K, self.N_t, self.eta = hm.check_layout(harmonics, samples, eta)

    def n_unknowns(self, system: System) -> int:
        """Length of θ_c: n (2K + 1)."""
        return system.n_dof * hm.n_coefficients(self.K)

    def unflatten(self, theta_c: Float[Array, " N"], n: int) -> Float[Array, "2K+1 n"]:
        return theta_c.reshape(hm.n_coefficients(self.K), n)

    def omega_b(self, wbar, system: System):
        """Base frequency ω_b = ω̄ ω_ref / η, rad/s."""
        return wbar * system.omega_ref / self.eta

    def residual_xva(self, x, v, a, wbar, system: System) -> Float[Array, " N"]:
        """R(x̂, v̂, â): the residual with displacement, velocity and acceleration coefficients
        as independent arguments (each shape (2K+1, n)); ε(θ_c) = R(θ_c, P′θ_c, P″θ_c)."""
        f_t = system.force(*hm.to_time_pair(x, v, self.N_t, hm.scale_of(1.0 / self.omega_b(wbar, system))))
        return self._balance(x, v, a, f_t, system)

    def _balance(self, x, v, a, f_t, system: System):
        """[M â + C v̂ + K x̂ + H⁺ f − F̂] / s_ref, flattened: the one place the balance is written."""
        ex = system.excitation
        F = hm.forcing_coefficients(ex.T_m - ex.T_D, ex.T_p, ex.phi_p, ex.load, self.K, self.eta)
        F = F.at[0].add((ex.load - ex.drag_load) * ex.T_D)  # drag on other DOFs than the input (exactly 0 when d = b)
        eps = a @ system.M.T + v @ system.C.T + x @ system.K.T + hm.from_time(f_t, self.K) - F
        return (eps / self.scale(system)).reshape(-1)

    def residual(self, theta_c: Float[Array, " N"], wbar, system: System) -> Float[Array, " N"]:
        """ε(θ_c, ω̄) of Eq. (11), scaled by 1/(M₀₀ ω_ref²); θ_c shape (n(2K+1),), rad."""
        x = self.unflatten(theta_c, system.n_dof)
        wb = self.omega_b(wbar, system)
        v = hm.derivative(x, wb)
        a = hm.derivative(v, wb)
        return self.residual_xva(x, v, a, wbar, system)

    def scale(self, system: System):
        """s_ref = M₀₀ ω_ref², the residual scale (Nm/rad for the clutch)."""
        return system.M[0, 0] * system.omega_ref**2

    def linearise(self, theta_c, wbar, system: System):
        """(ε, J, Ŝ, D̂, ε_ω̄): residual, Jacobian ∂ε/∂θ_c, the Galerkin matrices of ∂f/∂q and
        ∂f/∂q̇ (unscaled, N×N), and ∂ε/∂ω̄. J = [M⊗P″ + C⊗P′ + K + Ŝ + D̂ (P′⊗I)] / s_ref;
        ω̄ enters only through v̂ = P′θ_c ∝ ω̄ and â ∝ ω̄², so ε_ω̄ = (2Mâ + (C + D̂)v̂)/(ω̄ s_ref).

        Per-sample derivatives of f come from autodiff; the Galerkin products from one FFT
        (`galerkin_pair`), which is much cheaper than pushing N tangents through the AFT. Three
        transforms in all: q, q̇ from one complex inverse FFT, f by rfft, Ŝ and D̂ from one
        complex FFT (five real ones before; the paper branch takes 0.83 × the time, median of 10
        alternating runs in one process)."""
        n = system.n_dof
        x = self.unflatten(theta_c, n)
        wb = self.omega_b(wbar, system)
        v = hm.derivative(x, wb)
        a = hm.derivative(v, wb)
        w = hm.scale_of(wb)  # v ~ ω_b x, D̂ P′ ~ ω_b D̂: the parts of each packed transform balanced
        q_t, qd_t = hm.to_time_pair(x, v, self.N_t, 1.0 / w)  # one complex transform for both
        f_t, S_t, D_t = _force_and_derivatives(system, q_t, qd_t)
        s_ref = self.scale(system)
        eps = self._balance(x, v, a, f_t, system)
        S_hat, D_hat = hm.galerkin_pair(S_t, D_t, self.K, w)  # one complex transform per entry for both
        P1 = jnp.asarray(hm.derivative_matrix(self.K)) * wb
        I_n = jnp.eye(n)
        J = (jnp.kron(P1 @ P1, system.M) + jnp.kron(P1, system.C) + jnp.kron(jnp.eye(2 * self.K + 1), system.K)
             + S_hat + D_hat @ jnp.kron(P1, I_n)) / s_ref
        eps_w = (2.0 * (a @ system.M.T).reshape(-1) + (v @ system.C.T).reshape(-1) + D_hat @ v.reshape(-1)) / (wbar * s_ref)
        return eps, J, S_hat, D_hat, eps_w

    def jacobian(self, theta_c, wbar, system: System):
        """(ε, ∂ε/∂θ_c, ∂ε/∂ω̄); shapes (N,), (N, N), (N,). ∂ε/∂ω̄ by a forward-mode JVP."""
        return self.extended(jnp.concatenate([theta_c, jnp.atleast_1d(wbar)]), _set_frequency, system, 0.0)

    def extended(self, y, setter, system: System, wbar_fixed):
        """(ε, ∂ε/∂θ_c, ∂ε/∂λ) at y = [θ_c; λ], with `setter(system, λ, wbar_fixed) -> (ω̄, system)`."""
        x, lam = y[:-1], y[-1]
        wbar, sys = setter(system, lam, wbar_fixed)
        eps, J, _, _, eps_w = self.linearise(x, wbar, sys)
        if setter is _set_frequency:
            return eps, J, eps_w

        def at(l):
            wb, s = setter(system, l, wbar_fixed)
            return self.residual(x, wb, s)

        _, eps_lam = jax.jvp(at, (lam,), (jnp.ones_like(lam),))
        return eps, J, eps_lam

    def extended_residual(self, y, setter, system: System, wbar_fixed):
        """ε at y = [θ_c; λ] alone (no Jacobian), with `setter` as in `extended`."""
        wbar, sys = setter(system, y[-1], wbar_fixed)
        return self.residual(y[:-1], wbar, sys)

    # Response measures, on coefficients of shape (..., n(2K+1)).
    def rms(self, theta_c, n: int = 1):
        """RMS over the response period (docs/model.md §2), shape (..., n), rad."""
        return hm.rms(theta_c.reshape(*theta_c.shape[:-1], hm.n_coefficients(self.K), n))

    def rms_ac(self, theta_c, n: int = 1):
        """RMS about the mean (the alternating part) over the response period, shape (..., n), rad."""
        return hm.rms_ac(theta_c.reshape(*theta_c.shape[:-1], hm.n_coefficients(self.K), n))

    def max_abs(self, theta_c, n: int = 1):
        """max_t |θ(t)| over the N_t samples, shape (..., n), rad."""
        return _max_abs(self, theta_c, n)

    def time_series(self, theta_c, wbar, system: System, n_samples: int | None = None):
        """(t, q, q̇, f) over one response period: t shape (S,) s, the rest (S, n)."""
        S = self.N_t if n_samples is None else n_samples
        x = self.unflatten(theta_c, system.n_dof)
        wb = self.omega_b(wbar, system)
        q = hm.to_time(x, S)
        qd = hm.to_time(hm.derivative(x, wb), S)
        t = jnp.arange(S) * (2 * jnp.pi / wb) / S
        return t, q, qd, system.force(q, qd)


@programs.jit
def _max_abs(hb: HarmonicBalance, theta_c, n: int):
    c = theta_c.reshape(-1, hm.n_coefficients(hb.K), n)
    out = jax.vmap(lambda cc: jnp.max(jnp.abs(hm.to_time(cc, hb.N_t)), axis=0))(c)
    return out.reshape(*theta_c.shape[:-1], n)


def _set_frequency(system, lam, wbar_fixed):
    return lam, system


def _force_and_derivatives(system: System, q, qd):
    """f, ∂f/∂q, ∂f/∂q̇ at every sample; shapes (N_t, n), (N_t, n, n), (N_t, n, n)
    ([..., i, j] = ∂f_i/∂q_j). The nonlinearity is called per sample (shape (n,) arguments),
    or, for one DOF, once on the samples by its `value_and_derivatives` where it has one
    (elementwise (f, ∂f/∂q, ∂f/∂q̇), as `Clutch.value_and_derivatives`).

    Column j of each derivative is the JVP of the sample-wise map in direction e_j (2n columns).
    For n = 1 each is its own `jax.jvp` (the fastest forward pass: each tangent fuses with its own
    primal; paper clutch, 4096 samples: 74 µs against 100 with `linearize`); for n > 1 the map is
    linearised once (`jax.linearize`: the nonlinearity traced once instead of 2n + 1 times, which
    halves the compile of a 4-DOF driveline's continuation) and the linear map applied to each
    direction. Never a vmap over the directions (nor `vmap(jacfwd(·))`): reverse mode through
    the columns (the second derivatives of period-doubling curves and Floquet gradients) stays
    elementwise this way and is ~60x the cost under vmap (1.5 against 73 ms at 32768 samples)."""
    n = q.shape[-1]
    fn = system.nonlinearity
    if n == 1 and hasattr(fn, "value_and_derivatives"):  # written out (`Clutch.value_and_derivatives`)
        f, fq, fd = fn.value_and_derivatives(q[:, 0], qd[:, 0])
        return f[:, None], fq[:, None, None], fd[:, None, None]
    per = lambda a, b: jnp.asarray(fn(a, b)).reshape(n)
    # samples on the last axis ((n, N_t) arrays): the same per-sample calls, but XLA CPU lays out
    # the reverse pass of an (N_t, 1) batch badly (the PD curves' second derivatives at 32768
    # samples, n = 1: 2.9 against 6.5 ms, forward unchanged)
    F = jax.vmap(per, in_axes=1, out_axes=1)
    qT, qdT = q.T, qd.T
    z = jnp.zeros_like(qT)
    e = lambda j: z.at[j].set(1.0)
    if n == 1:
        f = F(qT, qdT)
        Sq = [jax.jvp(lambda a: F(a, qdT), (qT,), (e(0),))[1]]
        Sd = [jax.jvp(lambda b: F(qT, b), (qdT,), (e(0),))[1]]
    else:
        f, lin = jax.linearize(F, qT, qdT)
        Sq = [lin(e(j), z) for j in range(n)]
        Sd = [lin(z, e(j)) for j in range(n)]
    return f.T, jnp.stack([c.T for c in Sq], axis=-1), jnp.stack([c.T for c in Sd], axis=-1)

r"""Multistage clutch-damper torque, Yoon & Kim (2022) Eqs. (1)–(8), exactly as printed.

    T_S(θ)    = k_C1 θ + ½ Σ_{i=2..N} (k_Ci − k_C(i−1)) (T_sp(i−1) − T_sn(i−1))          (1)
    T_sp(i)   = (θ − φ_pi) [tanh(σ_C (θ − φ_pi)) + 1]                                     (2)
    T_sn(i)   = (θ + φ_ni) [tanh(σ_C (θ + φ_ni)) − 1]                                     (3)
    T_H(θ, θ̇) = H_N/2 tanh(σ_H θ̇) + Σ_{i=2..N} (H_i/4 − H_(i−1)/4) [T_Hp(i−1) + T_Hn(i−1)] (4)
    T_Hp(i)   = tanh(σ_C (θ − φ_pi)) [1 + tanh(σ_H θ̇)]                                    (5)
    T_Hn(i)   = tanh(σ_C (θ + φ_ni)) [1 − tanh(σ_H θ̇)]                                    (6)
    T_SPr(θ₁) = ½ T_Pr1 [tanh(σ_C θ₁) + 1] + ½ T_Pr2 [−tanh(σ_C θ₁) + 1]                   (7)
    f_n(θ, θ̇) = T_S(θ₁) + T_H(θ₁, θ̇) + T_SPr(θ₁),   θ₁ = θ − φ_pr                         (8)

Conventions fixed by docs/model.md §1: φ_n are positive *magnitudes* (Table 1 prints the locations −φ_n);
the sums use φ_(i−1), so φ_pN and φ_nN never enter the torque (they are kept for plots and
validation); the hysteresis loop of the outer stages is not symmetric about zero torque (that
is the paper's model, kept as printed); preload defaults to zero (not published).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._validate import as_float_array, check_increasing, check_range, is_traced
from ._validate import f64_leaf as _f64

# Table 1 of the paper (SI units).
TABLE1_K_C = (10.1, 61.8, 595.8, 1838.0)  # Nm/rad
TABLE1_H = (0.98, 1.96, 19.6, 26.5)  # Nm
TABLE1_PHI_P = (0.05, 0.16, 0.30, 0.39)  # rad
TABLE1_PHI_N = (0.04, 0.05, 0.09, 0.15)  # rad (magnitudes; locations are −φ_n)


class Clutch(eqx.Module):
    """Parameters of the N-stage clutch damper (Table 1; Eqs. 1–8). A pytree of float64 leaves.

    Arguments (all keyword):
        k_C: stage stiffnesses k_Ci, shape (N,), Nm/rad, each >= 0.
        H: stage hysteresis torques H_i, shape (N,), Nm, each >= 0.
        phi_p: positive-side transition angles φ_pi, shape (N,), rad, > 0 and increasing.
        phi_n: negative-side transition angle *magnitudes* φ_ni, shape (N,), rad, > 0 and
            increasing (the transitions sit at θ = −φ_ni).
        sigma_C: stiffness smoothing factor σ_C, 1/rad, > 0 (paper: 1e3).
        sigma_H: hysteresis smoothing factor σ_H, s/rad, > 0 (paper: 0.1).
        T_pr1, T_pr2: preload torques of Eq. (7), Nm (default 0: not published).
        phi_pr: preload angle φ_pr, rad (default 0).

    φ_pN and φ_nN do not enter the torque as printed (the sums run over φ_(i−1)).
    """

    k_C: Float[Array, " N"]
    H: Float[Array, " N"]
    phi_p: Float[Array, " N"]
    phi_n: Float[Array, " N"]
    sigma_C: Float[Array, ""]
    sigma_H: Float[Array, ""]
    T_pr1: Float[Array, ""]
    T_pr2: Float[Array, ""]
    phi_pr: Float[Array, ""]

    def __init__(self, *, k_C, H, phi_p, phi_n, sigma_C=1e3, sigma_H=0.1, T_pr1=0.0, T_pr2=0.0, phi_pr=0.0):
        self.k_C = _f64(k_C)
        self.H = _f64(H)
        self.phi_p = _f64(phi_p)
        self.phi_n = _f64(phi_n)
        self.sigma_C = _f64(sigma_C)
        self.sigma_H = _f64(sigma_H)
        self.T_pr1 = _f64(T_pr1)
        self.T_pr2 = _f64(T_pr2)
        self.phi_pr = _f64(phi_pr)

    def __check_init__(self):
        if any(is_traced(v) for v in (self.k_C, self.H, self.phi_p, self.phi_n)):
            return
        k = as_float_array("k_C", self.k_C, ndim=1)
        n = k.size
        if n < 1:
            raise ValueError("k_C must have at least one stage (shape (N,), N >= 1)")
        for name, v in (("H", self.H), ("phi_p", self.phi_p), ("phi_n", self.phi_n)):
            a = as_float_array(name, v, ndim=1)
            if a.size != n:
                raise ValueError(f"{name} has {a.size} stages but k_C has {n}; all stage arrays must have the same length N")
        check_range("k_C", k, lo=0.0, unit="Nm/rad")
        check_range("H", self.H, lo=0.0, unit="Nm")
        check_range("phi_p", self.phi_p, lo=0.0, lo_open=True, unit="rad")
        if np.any(np.asarray(self.phi_n) <= 0):
            raise ValueError(
                f"phi_n = {np.asarray(self.phi_n)} must be positive magnitudes in (0, inf) rad: the transitions sit at "
                "theta = -phi_n (Table 1 prints the locations -phi_n; pass their magnitudes)"
            )
        check_increasing("phi_p", self.phi_p)
        check_increasing("phi_n", self.phi_n)
        check_range("sigma_C", self.sigma_C, lo=0.0, lo_open=True, unit="1/rad")
        check_range("sigma_H", self.sigma_H, lo=0.0, lo_open=True, unit="s/rad")
        for name in ("T_pr1", "T_pr2", "phi_pr"):
            as_float_array(name, getattr(self, name), ndim=0)

    @property
    def n_stages(self) -> int:
        return int(self.k_C.shape[0])

    # The three torque components, each a pure function of (θ, θ̇) for any array shape.
    # The stage sums are unrolled in Python (N is static): XLA on CPU is several times slower
    # on a broadcast-and-reduce over a trailing axis of length N−1 = 3.
    def T_S(self, theta: Float[Array, "..."]) -> Float[Array, "..."]:
        """Spring torque T_S(θ) of Eqs. (1)–(3), Nm; θ in rad, any shape (no preload shift)."""
        out = self.k_C[0] * theta
        for i in range(1, self.n_stages):
            xp = theta - self.phi_p[i - 1]
            xn = theta + self.phi_n[i - 1]
            T_sp = xp * (jnp.tanh(self.sigma_C * xp) + 1.0)
            T_sn = xn * (jnp.tanh(self.sigma_C * xn) - 1.0)
            out = out + 0.5 * (self.k_C[i] - self.k_C[i - 1]) * (T_sp - T_sn)
        return out

    def T_H(self, theta: Float[Array, "..."], theta_dot: Float[Array, "..."]) -> Float[Array, "..."]:
        """Hysteresis (dry friction) torque T_H(θ, θ̇) of Eqs. (4)–(6), Nm; θ rad, θ̇ rad/s."""
        s = jnp.tanh(self.sigma_H * theta_dot)
        out = self.H[-1] / 2.0 * s
        for i in range(1, self.n_stages):
            T_Hp = jnp.tanh(self.sigma_C * (theta - self.phi_p[i - 1])) * (1.0 + s)
            T_Hn = jnp.tanh(self.sigma_C * (theta + self.phi_n[i - 1])) * (1.0 - s)
            out = out + (self.H[i] / 4.0 - self.H[i - 1] / 4.0) * (T_Hp + T_Hn)
        return out

    def T_SPr(self, theta_1pr: Float[Array, "..."]) -> Float[Array, "..."]:
        """Preload torque T_SPr(θ₁pr) of Eq. (7), Nm; θ₁pr = θ − φ_pr in rad."""
        t = jnp.tanh(self.sigma_C * theta_1pr)
        return 0.5 * self.T_pr1 * (t + 1.0) + 0.5 * self.T_pr2 * (1.0 - t)

    def __call__(self, theta: Float[Array, "..."], theta_dot: Float[Array, "..."]) -> Float[Array, "..."]:
        """Total clutch torque f_n(θ, θ̇) = T_C of Eq. (8), Nm; θ rad, θ̇ rad/s, broadcast shapes."""
        th1 = theta - self.phi_pr
        return self.T_S(th1) + self.T_H(th1, theta_dot) + self.T_SPr(th1)

    def value_and_derivatives(self, theta: Float[Array, "..."], theta_dot: Float[Array, "..."]):
        """(f_n, ∂f_n/∂θ (Nm/rad), ∂f_n/∂θ̇ (Nm s/rad)) of Eq. (8), elementwise, each the shape of
        θ, θ̇ broadcast: the derivatives of `__call__` written out, so that each tanh is evaluated
        once for the torque and both derivatives (two `jax.jvp`s of the torque left XLA with two
        copies of most of them: 14 tanh a sample instead of 8). The harmonic balance uses it for
        one-DOF systems whose nonlinearity has it; it is differentiable like any jnp code."""
        th1 = theta - self.phi_pr
        sC = self.sigma_C
        s = jnp.tanh(self.sigma_H * theta_dot)
        ds = self.sigma_H * (1.0 - s * s)
        f = self.k_C[0] * th1 + self.H[-1] / 2.0 * s
        f_q = self.k_C[0] + 0.0 * th1
        hyst = self.H[-1] / 2.0 + 0.0 * th1  # ∂T_H/∂s
        for i in range(1, self.n_stages):
            xp = th1 - self.phi_p[i - 1]
            xn = th1 + self.phi_n[i - 1]
            tp, tn = jnp.tanh(sC * xp), jnp.tanh(sC * xn)
            gp, gn = sC * (1.0 - tp * tp), sC * (1.0 - tn * tn)  # d tanh(σ_C x)/dx
            dk = 0.5 * (self.k_C[i] - self.k_C[i - 1])
            dh = self.H[i] / 4.0 - self.H[i - 1] / 4.0
            f = f + dk * (xp * (tp + 1.0) - xn * (tn - 1.0)) + dh * (tp * (1.0 + s) + tn * (1.0 - s))
            f_q = f_q + dk * ((tp + 1.0) + xp * gp - (tn - 1.0) - xn * gn) + dh * (gp * (1.0 + s) + gn * (1.0 - s))
            hyst = hyst + dh * (tp - tn)
        t = jnp.tanh(sC * th1)
        f = f + 0.5 * self.T_pr1 * (t + 1.0) + 0.5 * self.T_pr2 * (1.0 - t)
        f_q = f_q + 0.5 * sC * (1.0 - t * t) * (self.T_pr1 - self.T_pr2)
        return f, f_q, hyst * ds


def paper_clutch(**overrides) -> Clutch:
    """The clutch of Table 1 (σ_C = 1e3 1/rad, σ_H = 0.1 s/rad, no preload); keyword overrides."""
    kw = dict(k_C=TABLE1_K_C, H=TABLE1_H, phi_p=TABLE1_PHI_P, phi_n=TABLE1_PHI_N)
    kw.update(overrides)
    return Clutch(**kw)

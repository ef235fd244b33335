"""Example systems beyond the paper's: user-written nonlinearities and more DOFs.

Each nonlinearity is a plain pure-JAX function of one sample (q, q̇) -> force, shapes (n,);
the engine differentiates it, so no derivative is written by hand.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._clutch import Clutch, paper_clutch
from ._system import PAPER_C_F, PAPER_I_F, TABLE2_PHI_P1, TABLE2_T_P1, Excitation, System


class _Cubic(eqx.Module):
    k3: jnp.ndarray

    def __call__(self, q, q_dot):
        return self.k3 * q**3


def duffing(*, m=1.0, c=0.1, k=1.0, k3=1.0, F=0.1) -> System:
    """Duffing oscillator m x″ + c x′ + k x + k3 x³ = F cos(ω t); ω_ref = √(k/m)."""
    return System(M=m, C=c, K=k, nonlinearity=_Cubic(jnp.asarray(k3, jnp.float64)), excitation=Excitation(T_p=(F,)), omega_ref=float(np.sqrt(k / m)))


class DrivelineClutch(eqx.Module):
    """The clutch between flywheel (DOF 0) and transmission (DOF 1): torque f_n(θ_f − θ_t,
    θ̇_f − θ̇_t) acts +f_n on the flywheel and −f_n on the transmission."""

    clutch: Clutch

    def __call__(self, q, q_dot):
        T = self.clutch(q[0] - q[1], q_dot[0] - q_dot[1])
        return jnp.stack([T, -T])


def driveline_2dof(*, I_t=1.0, k_s=5000.0, c_t=20.0, clutch: Clutch | None = None) -> System:
    """2-DOF driveline: flywheel I_f (paper values, c_f to ground), clutch damper, transmission
    inertia I_t (kg m²) on a shaft of stiffness k_s (Nm/rad) and damping c_t (N m s/rad) to
    ground (the wheels). Forcing: the paper's T_p1 on the flywheel; ω_ref = ω_n of the paper."""
    clutch = paper_clutch() if clutch is None else clutch
    M = np.diag([PAPER_I_F, I_t])
    C = np.diag([PAPER_C_F, c_t])
    K = np.diag([0.0, k_s])
    exc = Excitation(T_p=(TABLE2_T_P1,), phi_p=(TABLE2_PHI_P1,), load=(1.0, 0.0))
    return System(M=M, C=C, K=K, nonlinearity=DrivelineClutch(clutch), excitation=exc, omega_ref=float(np.sqrt(1838.0 / PAPER_I_F)))

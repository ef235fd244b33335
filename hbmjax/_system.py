r"""The forced system, docs/model.md §2–§3:  M q̈ + C q̇ + K q + f(q, q̇) = b · (T_E(t) − T_D).

    T_E(t) = T_m + Σ_{i=1..N_max} T_pi cos(i ω t + φ_pi)                       (Eq. 10)

The paper's clutch system (Eq. 9) is n = 1, M = I_f, C = c, K = 0, f = f_n, b = 1.
Frequencies are reported as ω̄ = ω / ω_ref; for the clutch ω_ref = ω_n = √(k_C4 / I_f) of the
nominal Table 1 stiffness, kept as a field so that changing k_C4 later (fitting) does not move
the ω̄ axis. ζ = c / (2 I_f ω_ref); for n DOF, `with_zeta` sets mass-proportional C = 2 ζ ω_ref M.
"""

from __future__ import annotations

from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._clutch import Clutch, paper_clutch
from ._validate import as_float_array, check_range, is_traced
from ._validate import f64_leaf as _f64

# Table 2 and the system constants of the paper (SI units).
TABLE2_T_M = 168.9  # Nm
TABLE2_T_P1 = 251.5  # Nm
TABLE2_PHI_P1 = -1.93  # rad
PAPER_I_F = 0.138  # kg m^2
PAPER_C_F = 1.59  # N m s/rad


class Excitation(eqx.Module):
    """Input torque of Eq. (10) and drag torque T_D, applied along the load vector b.

    Arguments (keyword):
        T_m: mean input torque, Nm.
        T_p: alternating amplitudes T_pi, shape (N_max,), Nm (harmonic i has frequency i ω).
        phi_p: phases φ_pi, shape (N_max,), rad.
        T_D: drag torque, Nm (paper: T_D = T_m, so the default right-hand side has zero mean).
        load: load vector b, shape (n,) (default: all of it on DOF 0), on which T_E(t) acts.
        drag_load: load vector d on which −T_D acts, shape (n,) (default: `load`). A driveline
            that carries its mean torque through the clutch puts T_m on the engine and T_D on
            the vehicle: the right-hand side is b T_E(t) − d T_D.
    """

    T_m: Float[Array, ""]
    T_p: Float[Array, " N_max"]
    phi_p: Float[Array, " N_max"]
    T_D: Float[Array, ""]
    load: Float[Array, " n"]
    drag_load: Float[Array, " n"]

    def __init__(self, *, T_m=0.0, T_p=(0.0,), phi_p=None, T_D=None, load=(1.0,), drag_load=None):
        self.T_m = _f64(T_m)
        self.T_p = _f64(jnp.atleast_1d(jnp.asarray(T_p, jnp.float64)) if not is_traced(T_p) else T_p)
        if phi_p is None:
            phi_p = np.zeros(np.shape(np.atleast_1d(T_p)))
        self.phi_p = _f64(jnp.atleast_1d(jnp.asarray(phi_p, jnp.float64)) if not is_traced(phi_p) else phi_p)
        self.T_D = self.T_m if T_D is None else _f64(T_D)
        self.load = _f64(load)
        self.drag_load = self.load if drag_load is None else _f64(drag_load)

    def __check_init__(self):
        if any(is_traced(v) for v in (self.T_m, self.T_p, self.phi_p, self.T_D, self.load, self.drag_load)):
            return
        as_float_array("T_m", self.T_m, ndim=0)
        as_float_array("T_D", self.T_D, ndim=0)
        tp = as_float_array("T_p", self.T_p, ndim=1)
        if tp.size < 1:
            raise ValueError("T_p must have at least one excitation harmonic (shape (N_max,), N_max >= 1)")
        as_float_array("phi_p", self.phi_p, shape=tp.shape)
        ld = as_float_array("load", self.load, ndim=1)
        as_float_array("drag_load", self.drag_load, shape=ld.shape)

    def mean_forcing(self):
        """Mean right-hand side b (T_m − T_D) + (b − d) T_D, shape (n,), Nm (= b (T_m − T_D) when d = b)."""
        return (self.T_m - self.T_D) * self.load + (self.load - self.drag_load) * self.T_D

    @property
    def n_max(self) -> int:
        """N_max, the number of excitation harmonics (static)."""
        return int(self.T_p.shape[0])


class System(eqx.Module):
    """An n-DOF forced system M q̈ + C q̇ + K q + f(q, q̇) = b (T_E(t) − T_D). A pytree.

    Arguments (keyword):
        M, C, K: mass, damping, stiffness matrices, shape (n, n) (kg m², N m s/rad, Nm/rad for
            the torsional case). M symmetric positive definite, C with non-negative symmetric part.
        nonlinearity: f(q, q̇) -> force, written for one time sample: q, q̇ of shape (n,) in,
            shape (n,) out, in pure JAX. An `eqx.Module` (its float fields become differentiable
            parameters, like `Clutch`) or a plain function (static).
        excitation: `Excitation`.
        omega_ref: reference frequency ω_ref in rad/s; results use ω̄ = ω / ω_ref.
    """

    M: Float[Array, "n n"]
    C: Float[Array, "n n"]
    K: Float[Array, "n n"]
    nonlinearity: Callable
    excitation: Excitation
    omega_ref: Float[Array, ""]

    def __init__(self, *, M, C, K=None, nonlinearity=None, excitation=None, omega_ref=1.0):
        self.M = _f64(jnp.atleast_2d(jnp.asarray(M, jnp.float64)) if not is_traced(M) else M)
        n = self.M.shape[0]
        self.C = _f64(jnp.atleast_2d(jnp.asarray(C, jnp.float64)) if not is_traced(C) else C)
        if K is None:
            K = np.zeros((n, n))
        self.K = _f64(jnp.atleast_2d(jnp.asarray(K, jnp.float64)) if not is_traced(K) else K)
        self.nonlinearity = _zero_force if nonlinearity is None else nonlinearity
        self.excitation = Excitation(load=np.eye(n)[0]) if excitation is None else excitation
        self.omega_ref = _f64(omega_ref)

    def __check_init__(self):
        if any(is_traced(v) for v in (self.M, self.C, self.K, self.omega_ref)):
            return
        M = as_float_array("M (inertia)", self.M, ndim=2)
        n = M.shape[0]
        if M.shape != (n, n) or n < 1:
            raise ValueError(f"M (inertia) must be a square (n, n) matrix, got shape {M.shape}")
        if not np.allclose(M, M.T):
            raise ValueError("M (inertia) must be symmetric")
        ev = np.linalg.eigvalsh(M)
        if np.any(ev <= 0):
            raise ValueError(f"M (inertia, I_f) must be positive definite; eigenvalues {ev} are not all in (0, inf) kg m^2")
        C = as_float_array("C (damping)", self.C, shape=(n, n))
        evc = np.linalg.eigvalsh(0.5 * (C + C.T))
        if np.any(evc < -1e-12 * max(1.0, np.abs(C).max())):
            raise ValueError(f"C (damping c) must have non-negative symmetric part; eigenvalues {evc}, allowed [0, inf) N m s/rad")
        as_float_array("K (stiffness)", self.K, shape=(n, n))
        check_range("omega_ref", self.omega_ref, lo=0.0, lo_open=True, unit="rad/s")
        if not callable(self.nonlinearity):
            raise ValueError(f"nonlinearity must be callable f(q, qdot) -> force, got {type(self.nonlinearity).__name__}")
        if not is_traced(self.excitation.load) and np.shape(self.excitation.load) != (n,):
            raise ValueError(f"excitation.load must have shape (n,) = ({n},), got {np.shape(self.excitation.load)}")
        if not is_traced(self.excitation.drag_load) and np.shape(self.excitation.drag_load) != (n,):
            raise ValueError(f"excitation.drag_load must have shape (n,) = ({n},), got {np.shape(self.excitation.drag_load)}")

    @property
    def n_dof(self) -> int:
        return int(self.M.shape[-1])  # [-1]: also right for a batched System (B, n, n)

    @property
    def zeta(self):
        """Damping ratio ζ = C₀₀ / (2 M₀₀ ω_ref) (exact for n = 1)."""
        return self.C[0, 0] / (2.0 * self.M[0, 0] * self.omega_ref)

    def with_zeta(self, zeta) -> "System":
        """Copy with C = 2 ζ ω_ref M (for n = 1: c = 2 ζ I_f ω_n). ζ >= 0, dimensionless."""
        check_range("zeta", zeta, lo=0.0)
        return eqx.tree_at(lambda s: s.C, self, 2.0 * _f64(zeta) * self.omega_ref * self.M)

    def with_damping(self, c) -> "System":
        """Copy with C = c · I (N m s/rad), c >= 0."""
        check_range("damping c", c, lo=0.0, unit="N m s/rad")
        return eqx.tree_at(lambda s: s.C, self, _f64(c) * jnp.eye(self.n_dof))

    def force(self, q: Float[Array, "... n"], q_dot: Float[Array, "... n"]) -> Float[Array, "... n"]:
        """Nonlinear force f(q, q̇) on any number of leading sample axes."""
        fn = self.nonlinearity
        lead = q.shape[:-1]
        qf = q.reshape(-1, q.shape[-1])
        vf = q_dot.reshape(-1, q.shape[-1])
        out = jax.vmap(lambda a, b: jnp.asarray(fn(a, b)).reshape(a.shape))(qf, vf)
        return out.reshape(*lead, q.shape[-1])


def _zero_force(q, q_dot):
    return jnp.zeros_like(q)


def paper_system(*, zeta=None, c=None, clutch: Clutch | None = None, T_D=None, **excitation) -> System:
    """The clutch-damper system of the paper: I_f = 0.138 kg m², c_f = 1.59 N m s/rad (ζ = 0.0499),
    Table 1 clutch, Table 2 excitation (T_m = 168.9 Nm, T_p1 = 251.5 Nm, φ_p1 = −1.93 rad),
    T_D = T_m, ω_ref = ω_n = √(k_C4 / I_f) = 115.41 rad/s.

    Arguments (keyword):
        zeta: damping ratio (sets c = 2 ζ I_f ω_n); or
        c: viscous damping in N m s/rad (default 1.59). Give at most one of the two.
        clutch: a `Clutch` (default `paper_clutch()`).
        T_D: drag torque in Nm (default T_m).
        **excitation: overrides of `Excitation` fields (T_m, T_p, phi_p).
    """
    if zeta is not None and c is not None:
        raise ValueError("give either zeta or c (damping), not both")
    if zeta is not None:
        check_range("zeta", zeta, lo=0.0)  # before any array is built (no JIT work for bad input)
    if c is not None:
        check_range("damping c", c, lo=0.0, unit="N m s/rad")
    clutch = paper_clutch() if clutch is None else clutch
    omega_n = float(np.sqrt(1838.0 / PAPER_I_F))
    ex = dict(T_m=TABLE2_T_M, T_p=(TABLE2_T_P1,), phi_p=(TABLE2_PHI_P1,))
    ex.update(excitation)
    if T_D is None:
        T_D = ex["T_m"]
    exc = Excitation(T_D=T_D, load=(1.0,), **ex)
    c_val = PAPER_C_F if c is None else c  # a given c was checked above
    sys = System(M=[[PAPER_I_F]], C=[[c_val]], K=[[0.0]], nonlinearity=clutch, excitation=exc, omega_ref=omega_n)
    if zeta is not None:
        sys = sys.with_zeta(zeta)
    return sys


def fingerprint(system: System) -> str:
    """A short hash of a concrete `System` (its pytree structure and every array leaf, in
    float64; function leaves by their objects): equal for equal systems within a process,
    different where any value, function or the structure differs. Used for the stored
    monodromy of a `Branch` and for a study folder's configuration hash: a system of array
    leaves only (the paper's, a system file's) hashes the same in every process; one with a
    function leaf (a plain-function nonlinearity) only within its process, so another process
    finds its study folder holding "another configuration" and refuses to resume it."""
    import hashlib

    h = hashlib.sha256(str(jax.tree_util.tree_structure(system)).encode())
    for a in jax.tree_util.tree_leaves(system):
        if eqx.is_array_like(a):
            h.update(np.ascontiguousarray(np.asarray(a), np.float64).tobytes())
        else:  # a function leaf (a user nonlinearity): by its object
            h.update(repr(a).encode())
    return h.hexdigest()[:16]


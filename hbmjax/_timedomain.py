r"""Time-domain truth (docs/model.md §8): integration of M q̈ + C q̇ + K q + f(q, q̇) = b (T_E(t) − T_D),
Poincaré sections, bifurcation diagrams and the largest Lyapunov exponent.

Integrator: diffrax `Dopri8` with a PID step-size controller. The σ_C = 1e3 stage transitions
limit accuracy, not stability: explicit high order handled them where implicit Kvaerno5 was
~150x slower (shared/notes/jax_practice.md); `tests/test_timedomain.py` checks the Poincaré samples
against SciPy DOP853. Time is normalised to τ = ω t (forcing period 2π) so one compiled
integrator serves every frequency.

Per forcing period T after the transient: the Poincaré sample (q(kT), q̇(kT)) and the RMS of q
over [kT, (k+1)T] from `samples_per_period` equidistant samples. The period of the steady state
is the smallest p in 1..16 with |q((k+p)T) − q(kT)| < tol over the kept periods (0 if
none). Largest Lyapunov exponent: the variational equation integrated with the state,
renormalised every forcing period (Benettin), in 1/s.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _programs as programs
from ._system import System

PERIODS = tuple(range(1, 17))  # every period to 16: the subharmonic orbits above resonance are of period 2, 3 and 6


def _rhs(tau, y, args):
    system, w = args
    n = system.n_dof
    q, v = y[:n], y[n:]  # v = dq/dτ
    qd = v * w
    ex = system.excitation
    i = jnp.arange(1, ex.T_p.shape[0] + 1)
    T_E = ex.T_m - ex.T_D + jnp.sum(ex.T_p * jnp.cos(i * tau + ex.phi_p))
    f = jnp.asarray(system.nonlinearity(q, qd)).reshape(n)
    rhs = ex.load * T_E + (ex.load - ex.drag_load) * ex.T_D  # b (T_E − T_D) + (b − d) T_D = b T_E − d T_D
    acc = jnp.linalg.solve(system.M, rhs - system.C @ qd - system.K @ q - f)
    return jnp.concatenate([v, acc / w**2])


def _solve(rhs, y0, tau0, taus, args, rtol, atol, max_steps):
    import diffrax  # here, not at import: `import hbmjax` 0.4 s faster for every command that integrates nothing

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs), diffrax.Dopri8(), tau0, taus[-1], None, y0, args=args,
        saveat=diffrax.SaveAt(ts=taus), stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol, dtmin=None),
        max_steps=max_steps, throw=False,
    )
    return sol.ys, sol.result == diffrax.RESULTS.successful


def _state_in(y0, w):
    """Physical (q, q̇) -> (q, dq/dτ)."""
    n = y0.shape[0] // 2
    return jnp.concatenate([y0[:n], y0[n:] / w])


def _state_out(y, w):
    n = y.shape[-1] // 2
    return jnp.concatenate([y[..., :n], y[..., n:] * w], axis=-1)


def simulate_one(system: System, wbar, y0, *, transient: int, keep: int, samples_per_period: int = 64, rtol=1e-10, atol=1e-12,
                 max_steps: int = 400_000):
    """Integrate `transient + keep` forcing periods from the physical state y0 = (q, q̇) (2n,).

    Returns dict: poincare (keep, 2n) physical states at t = kT after the transient, rms (keep, n)
    per-period RMS of q, rms_ac (keep, n) per-period RMS of q about its mean (the standard
    deviation over the period's samples), y_end (2n,) the state at the end, ok (bool)."""
    w = wbar * system.omega_ref
    n = system.n_dof
    args = (system, w)
    tp = 2 * jnp.pi
    ya, ok1 = _solve(_rhs, _state_in(y0, w), 0.0, jnp.asarray([tp * transient]), args, rtol, atol, max_steps)
    S = samples_per_period
    taus = tp * transient + tp * jnp.arange(1, keep * S + 1) / S
    ys, ok2 = _solve(_rhs, ya[0], tp * transient, taus, args, rtol, atol, max_steps)
    ys = jnp.concatenate([ya, ys], axis=0)  # (keep*S + 1, 2n), starting at the first kept kT
    q = ys[:-1, :n].reshape(keep, S, n)
    rms = jnp.sqrt(jnp.mean(q**2, axis=1))
    rms_ac = jnp.std(q, axis=1)
    poincare = _state_out(ys[::S][:keep], w)
    return dict(poincare=poincare, rms=rms, rms_ac=rms_ac, y_end=_state_out(ys[-1], w), ok=ok1 & ok2)


def period_of(poincare_q, tol=1e-6):
    """Smallest p in 1..16 with |q_{k+p} − q_k| < tol·max(1, |q|) over the samples; 0 if none."""
    P = np.asarray(poincare_q)
    scale = max(1.0, float(np.max(np.abs(P))))
    for p in PERIODS:
        if len(P) > p and np.max(np.abs(P[p:] - P[:-p])) < tol * scale:
            return p
    return 0


def lyapunov_exponent(rhs, y0, args, *, t_renorm, n_renorm, t0=0.0, discard=None, rtol=1e-10, atol=1e-12, max_steps: int = 100_000):
    """Largest Lyapunov exponent of dy/dt = rhs(t, y, args) (any ODE) from y0: the variational
    equation integrated with the state, the tangent renormalised every t_renorm (Benettin).
    The first `discard` renormalisations (default n_renorm // 5) are dropped: until the tangent
    has aligned with the most expanding direction, non-normal transient growth dominates (a
    stable period-1 orbit of the clutch gave +6.2 1/s over 10 periods, -1.9 over 30).
    Returns (λ_max in 1/time unit, ok)."""
    discard = n_renorm // 5 if discard is None else discard
    m = y0.shape[0]

    def var(t, z, a):
        f, jv = jax.jvp(lambda yy: rhs(t, yy, a), (z[:m],), (z[m:],))
        return jnp.concatenate([f, jv])

    def step(carry, k):
        y, d = carry
        ta = t0 + k * t_renorm
        z, ok = _solve(var, jnp.concatenate([y, d]), ta, jnp.asarray([ta + t_renorm]), args, rtol, atol, max_steps)
        z = z[0]
        nd = jnp.linalg.norm(z[m:])
        return (z[:m], z[m:] / nd), (jnp.log(nd), ok)

    d0 = jnp.ones(m) / jnp.sqrt(m)
    _, (logs, ok) = jax.lax.scan(step, (y0, d0), jnp.arange(n_renorm, dtype=jnp.float64))
    return jnp.sum(logs[discard:]) / ((n_renorm - discard) * t_renorm), jnp.all(ok)


def lyapunov_one(system: System, wbar, y0, *, periods: int, rtol=1e-10, atol=1e-12, max_steps: int = 100_000):
    """Largest Lyapunov exponent (1/s) of the forced system over `periods` forcing periods from
    the physical state y0, renormalised once per period."""
    w = wbar * system.omega_ref
    lam, ok = lyapunov_exponent(_rhs, _state_in(y0, w), (system, w), t_renorm=2 * jnp.pi, n_renorm=periods, rtol=rtol, atol=atol,
                                max_steps=max_steps)
    return lam * w, ok  # per unit τ -> per second


_sim = programs.jit(simulate_one)
@programs.jit
def _sim_grid(system, wbars, y0s, **kw):
    return jax.vmap(lambda w, y: simulate_one(system, w, y, **kw))(wbars, y0s)



_lyap = programs.jit(lyapunov_one)
@programs.jit
def _lyap_grid(system, wbars, y0s, **kw):
    return jax.vmap(lambda w, y: lyapunov_one(system, w, y, **kw))(wbars, y0s)


def bifurcation_diagram(system: System, wbars, *, mode: str = "sweep", transient: int = 200, keep: int = 50, samples_per_period: int = 64,
                        initial_states=None, lyapunov_periods: int = 100, rtol: float = 1e-10, atol: float = 1e-12, progress=None) -> dict:
    """Time-domain bifurcation diagram over the normalised frequencies `wbars` (F,).

    mode "sweep": the paper's up-sweep, frequencies in the given order, each started from the end
    state of the previous one (the first from `initial_states[0]` or rest). mode "grid": every
    frequency from every initial state (`initial_states`, shape (S, 2n); default rest and two
    offsets), vmapped, to find coexisting attractors.

    Returns dict: wbar (F·S,), state (F·S,) index of the initial state, poincare (F·S, keep, 2n),
    rms (F·S, keep) per-period RMS of q_0, period (F·S,) int (0: none of 1..16 found),
    lyapunov (F·S,) 1/s (NaN if lyapunov_periods = 0), ok (F·S,) bool.
    """
    from ._validate import as_float_array, check_choice, check_int

    check_choice("mode", mode, ("sweep", "grid"))
    W = as_float_array("wbars", wbars, ndim=1)
    if np.any(W <= 0):
        raise ValueError(f"wbars must be in (0, inf), got min {W.min()}")
    transient = check_int("periods (transient)", transient, lo=0)
    keep = check_int("keep", keep, lo=2)
    n = system.n_dof
    if initial_states is None:
        initial_states = np.zeros((1, 2 * n)) if mode == "sweep" else np.array([np.zeros(2 * n), np.r_[0.3, np.zeros(2 * n - 1)], np.r_[-0.1, np.zeros(n - 1), 5.0, np.zeros(n - 1)]])
    Y0 = as_float_array("initial_states", initial_states, ndim=2)
    say = progress or (lambda m: None)
    kw = dict(transient=transient, keep=keep, samples_per_period=samples_per_period, rtol=rtol, atol=atol)
    f64 = lambda v: jnp.asarray(v, jnp.float64)
    res = dict(wbar=[], state=[], poincare=[], rms=[], lyapunov=[], ok=[])
    if mode == "sweep":
        y = f64(Y0[0])
        for i, w in enumerate(W):
            r = _sim(system, f64(w), y, **kw)
            lam = _lyap(system, f64(w), r["y_end"], periods=lyapunov_periods, rtol=rtol, atol=atol)[0] if lyapunov_periods else jnp.nan
            y = r["y_end"]
            res["wbar"].append(w)
            res["state"].append(0)
            res["poincare"].append(np.asarray(r["poincare"]))
            res["rms"].append(np.asarray(r["rms"])[:, 0])
            res["lyapunov"].append(float(lam))
            res["ok"].append(bool(r["ok"]))
            if (i + 1) % max(1, len(W) // 10) == 0:
                say(f"time domain: {i + 1}/{len(W)} frequencies")
    else:
        WW = np.repeat(W, len(Y0))
        SS = np.tile(np.arange(len(Y0)), len(W))
        YY = np.tile(Y0, (len(W), 1))
        r = _sim_grid(system, f64(WW), f64(YY), **kw)
        lam = _lyap_grid(system, f64(WW), r["y_end"], periods=lyapunov_periods, rtol=rtol, atol=atol)[0] if lyapunov_periods else jnp.full(len(WW), jnp.nan)
        res = dict(wbar=list(WW), state=list(SS), poincare=list(np.asarray(r["poincare"])), rms=list(np.asarray(r["rms"])[..., 0]),
                   lyapunov=list(np.asarray(lam)), ok=list(np.asarray(r["ok"])))
        say(f"time domain: {len(WW)} runs (grid)")
    out = {k: np.asarray(v) for k, v in res.items()}
    out["period"] = np.asarray([period_of(P[:, 0]) for P in out["poincare"]])
    return out


def simulate_many(system: System, wbars, y0s, *, transient: int, keep: int, samples_per_period: int = 64, rtol=1e-10, atol=1e-12):
    """`simulate_one` of every (ω̄_i, y0_i), wbars (B,), y0s (B, 2n), in one vmapped program
    (each lane its own adaptive steps); the dict's arrays gain a leading axis B."""
    return _sim_grid(system, jnp.asarray(wbars, jnp.float64), jnp.asarray(y0s, jnp.float64), transient=transient, keep=keep,
                     samples_per_period=samples_per_period, rtol=rtol, atol=atol)


def lyapunov_many(system: System, wbars, y0s, *, periods: int, rtol=1e-10, atol=1e-12):
    """`lyapunov_one` of every (ω̄_i, y0_i) in one vmapped program: (λ_max (B,) 1/s, ok (B,))."""
    return _lyap_grid(system, jnp.asarray(wbars, jnp.float64), jnp.asarray(y0s, jnp.float64), periods=periods, rtol=rtol, atol=atol)


def orbit_samples(system: System, wbar, y0, *, periods: int, samples_per_period: int, rtol=1e-10, atol=1e-12, max_steps: int = 400_000):
    """q at `samples_per_period` equidistant samples of each of `periods` forcing periods from the
    physical state y0 (2n,) at t = 0 (forcing phase 0): shape (periods·S, n), the first sample y0's q."""
    w = wbar * system.omega_ref
    n = system.n_dof
    S = samples_per_period
    taus = 2 * jnp.pi * jnp.arange(1, periods * S) / S
    ys, ok = _solve(_rhs, _state_in(y0, w), 0.0, taus, (system, w), rtol, atol, max_steps)
    return jnp.concatenate([y0[None, :n], ys[:, :n]], axis=0), ok


@programs.jit
def _orbit_grid(system, wbars, y0s, *, periods, samples_per_period, rtol, atol):
    return jax.vmap(lambda w, y: orbit_samples(system, w, y, periods=periods, samples_per_period=samples_per_period, rtol=rtol,
                                               atol=atol))(wbars, y0s)


def orbit_samples_many(system: System, wbars, y0s, *, periods: int, samples_per_period: int, rtol=1e-10, atol=1e-12):
    """`orbit_samples` of every (ω̄_i, y0_i), vmapped: (q (B, periods·S, n), ok (B,))."""
    return _orbit_grid(system, jnp.asarray(wbars, jnp.float64), jnp.asarray(y0s, jnp.float64), periods=periods,
                       samples_per_period=samples_per_period, rtol=rtol, atol=atol)


def trajectory(system: System, wbar, y0, *, periods: int, samples_per_period: int = 256, rtol: float = 1e-10, atol: float = 1e-12):
    """A time series from the physical state y0 = (q, q̇) (2n,) at t = 0 (forcing phase 0), over
    `periods` forcing periods: dict(t (periods·S,) s, q (periods·S, n) rad, ok bool)."""
    from ._validate import as_float_array, check_int, check_range

    check_range("wbar", wbar, lo=0.0, lo_open=True)
    periods = check_int("periods", periods, lo=1)
    S = check_int("samples_per_period", samples_per_period, lo=2)
    y = as_float_array("y0", y0, shape=(2 * system.n_dof,))
    q, ok = orbit_samples_many(system, np.asarray([float(wbar)]), y[None], periods=periods, samples_per_period=S, rtol=rtol, atol=atol)
    T = 2 * np.pi / (float(wbar) * float(system.omega_ref))
    return dict(t=np.arange(periods * S) * T / S, q=np.asarray(q)[0], ok=bool(np.asarray(ok)[0]))

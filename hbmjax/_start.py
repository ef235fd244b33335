r"""The first point of a branch: how a continuation reaches it when Newton from the guess fails.

Every continuation (`continuation`, `batch_continuation`, the studies' ζ guesses, the curves and
maps, every command) starts the same way. At λ_start the loop's first step runs Newton from the
guess (zero by default) at the requested discretisation. Where that fails, `reach_start` tries,
in this order, each from the unforced solution or the last level's point:

1. *Continuation in the forcing level* at the requested discretisation: T_m, T_p, T_D scaled by
   s ∈ [0, 1] from the unforced solution θ_c = 0 (exact when f(0, 0) = 0), pseudo-arclength, so
   that folds in s are passed.
2. *Continuation in the discretisation*: Newton (or, if that fails, the forcing continuation) at a
   coarse discretisation (K ≤ 10 harmonics, N_t ≤ 1024 samples), then N_t raised to the requested
   value, then K, each Newton started from the last level's coefficients prolonged with zero
   harmonics, first with `solve`'s step limit, then with short steps (`REFINE_STEPS`); a level
   that still fails is bisected (at most `MAX_BISECTIONS` times). Few harmonics and samples
   smooth the clutch's σ_C = 1e3 transitions, so Newton converges from farther away; each finer
   level is then a correction from nearby.

What was tried is returned as text for the branch's message, with the frequency and the
discretisation, so that a start that still fails says what to change.
"""

from __future__ import annotations

from typing import Callable

import jax.numpy as jnp
import numpy as np

from ._corrector import solve
from ._residual import HarmonicBalance
from ._stability import embed
from ._system import System

COARSE_HARMONICS = 10  # the coarse level of the discretisation continuation (K, N_t): where the
COARSE_SAMPLES = 1024  # 2-DOF preloaded system of tests/test_start.py starts and the defaults did not
MAX_BISECTIONS = 3  # a failing refinement step is halved at most this many times


def ladder(hb: HarmonicBalance) -> list[HarmonicBalance]:
    """The discretisations from the coarse level to `hb` (inclusive): first N_t raised to hb's
    at the coarse K (Newton from the last level converges in a few iterations: only the aliasing
    changes), then K raised to hb's; [] where `hb` is no finer than the coarse level."""
    K0, N0 = min(hb.K, COARSE_HARMONICS), min(hb.N_t, COARSE_SAMPLES)
    out = [(K0, N0), (K0, hb.N_t), (hb.K, hb.N_t)]
    out = [lv for i, lv in enumerate(out) if i == 0 or lv != out[i - 1]]
    if len(out) == 1:
        return []
    return [HarmonicBalance(harmonics=K, samples=N, eta=hb.eta) for K, N in out]


# Newton's step limits (rad, iterations) tried in turn at each refinement level: the first is
# `solve`'s default; where new harmonics of a rough response are added, full steps overshoot
# into another basin and a short step with more iterations reaches the solution.
REFINE_STEPS = ((0.2, 50), (0.005, 1000))


def _refine(system, wbar, levels, guess, tol, tried):
    """Newton through `levels` from `guess` (on levels[0]); a failing step is bisected."""
    hb_prev, g = levels[0], guess
    queue = list(levels[1:])
    bisections = 0
    while queue:
        hb = queue[0]
        g0 = np.asarray(embed(jnp.asarray(g), hb_prev.K, hb.K, system.n_dof))  # the new harmonics zero
        for max_step, max_iter in REFINE_STEPS:
            sol = solve(system, wbar, hb=hb, guess=g0, tol=tol, max_step=max_step, max_iter=max_iter)
            if bool(sol.converged):
                break
        if bool(sol.converged):
            hb_prev, g = hb, np.asarray(sol.theta_c)
            queue.pop(0)
            continue
        K_mid, N_mid = (hb_prev.K + hb.K) // 2, (hb_prev.N_t + hb.N_t) // 2
        if bisections >= MAX_BISECTIONS or (K_mid, N_mid) in ((hb_prev.K, hb_prev.N_t), (hb.K, hb.N_t)):
            tried.append(f"refinement to K = {hb.K}, N_t = {hb.N_t} failed (from K = {hb_prev.K}, N_t = {hb_prev.N_t})")
            return None
        bisections += 1
        queue.insert(0, HarmonicBalance(harmonics=K_mid, samples=max(N_mid, 2 * K_mid + 1), eta=hb.eta))
    return g


def reach_start(system: System, wbar: float, *, hb: HarmonicBalance, tol: float,
                homotopy: Callable) -> tuple[np.ndarray | None, list[str]]:
    """θ_c at ω̄ = `wbar` of `system` (the system at λ_start) by the fallbacks of the module
    docstring, after Newton from zero failed. `homotopy(system, wbar, hb)` is the forcing-level
    continuation (θ_c or None). Returns (θ_c of shape (n(2K+1),) or None, what was tried)."""
    tried = ["Newton from zero"]
    g = homotopy(system, wbar, hb)
    tried.append(f"continuation in the forcing level at K = {hb.K}, N_t = {hb.N_t}")
    if g is not None:
        return g, tried
    levels = ladder(hb)
    if not levels:
        return None, tried
    c = levels[0]
    sol = solve(system, wbar, hb=c, tol=tol)
    g = np.asarray(sol.theta_c) if bool(sol.converged) else homotopy(system, wbar, c)
    if g is None:
        tried.append(f"Newton and the forcing continuation at the coarse K = {c.K}, N_t = {c.N_t}")
        return None, tried
    steps = ", ".join(f"({h.K}, {h.N_t})" for h in levels)
    tried.append(f"continuation in the discretisation (K, N_t) = {steps}")
    return _refine(system, wbar, levels, g, tol, tried), tried


def failure_message(where: str, hb: HarmonicBalance, tried: list[str]) -> str:
    """The message of a start that failed: `where` (e.g. "wbar = 0.3"), at which discretisation,
    what was tried, what to change."""
    return (f"the initial point did not converge at {where} (K = {hb.K}, N_t = {hb.N_t}, eta = {hb.eta}); tried: "
            + "; ".join(tried) + ". Try a start farther from a resonance (another --wmin, or --direction down from "
            "--wmax), more damping, a smaller forcing, or give a guess from a converged run")

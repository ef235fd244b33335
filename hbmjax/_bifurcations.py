r"""Bifurcation points along a branch: the paper's angle test (Eqs. 25–27, Table 3) and the
Floquet classification (docs/model.md §6).

A bifurcation point (BP) is where the stability flag (from the monodromy) changes between two
stored points: STU (stable → unstable along the sweep) or UTS. Each is located between the two
stored points by re-solving there (`_locate.locate_on_segment`) with the test function of the
multiplier that crosses the unit circle:

    fold (saddle-node)   real μ → +1 and the tangent's ω̄ component changes sign: g = t_ω
    branch point         real μ → +1 without a fold:                          g = det(Φ − I)
    period doubling      real μ → −1:                                        g = det(Φ + I)
    Neimark–Sacker       complex pair through |μ| = 1:                       g = log max|μ|

Paper's test: φ = arccos(⟨u_ω, Δs⟩ / ‖Δs‖), u_ω = ±e_ω (up/down-sweep), Δφ = |π/2 − |φ||,
ε_φ = π/180; Table 3: STU & Δφ < ε_φ → saddle-node, STU & Δφ > ε_φ → "other" (period-doubling
cascade / quasi-periodic / chaotic), UTS & Δφ < ε_φ → saddle-node, UTS & Δφ > ε_φ → stable.
Δφ is reported from the secant bracketing the BP (the paper's way, step-size dependent) and
from the unit tangent at the located point.

Classification uses the orbit's minimal period: on an η = 2 branch whose orbit is T-periodic
(odd harmonics of ω/2 vanish), μ = +1 without a fold is the period doubling of that orbit.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from . import _programs as programs
from ._continuation import Branch
from ._locate import fold_test, locate_on_segment
from ._stability import Stability, default_intervals, monodromy, stability
from ._system import System

EPS_PHI = np.pi / 180.0


@programs.jit
def _mono_det_program(y, system, hb, n_intervals, sign):
    Phi, _, _ = monodromy(y[:-1], y[-1], system, hb, n_intervals)
    return jnp.linalg.det(Phi - sign * jnp.eye(Phi.shape[0])), Phi


def _mono_det(y, system, hb, n_intervals, sign: float):
    """(det(Φ − sign·I), Φ) at y = [θ_c; ω̄]. sign is traced (one program for +1, −1 and 0;
    static it made three, 1.0 s of compile in a cold `hbmjax sweep`)."""
    return _mono_det_program(y, system, hb, n_intervals, np.asarray(sign, np.float64))


def angle_index(step, u_sign):
    """(φ, Δφ) of Eqs. (26)–(27) for a vector `step` in y = [θ_c; ω̄] and u_ω = u_sign e_ω."""
    step = np.asarray(step, float)
    cosphi = u_sign * step[-1] / np.linalg.norm(step)
    phi = float(np.arccos(np.clip(cosphi, -1.0, 1.0)))
    return phi, abs(np.pi / 2 - abs(phi))


def paper_type(transition: str, dphi: float) -> str:
    """Table 3 of the paper."""
    if dphi < EPS_PHI:
        return "saddle-node"
    return "other" if transition == "STU" else "stable"


def is_T_periodic(theta_c, K: int, n: int, eta: int, rtol=1e-8) -> bool:
    """True if an η-basis orbit only uses harmonics that are multiples of η (minimal period T)."""
    if eta == 1:
        return True
    c = np.asarray(theta_c).reshape(2 * K + 1, n)
    k = np.concatenate([[0], np.repeat(np.arange(1, K + 1), 2)])
    off = k % eta != 0
    return float(np.linalg.norm(c[off])) <= rtol * max(float(np.linalg.norm(c)), 1e-300)


def bifurcation_points(system: System, branch: Branch, stab: Stability | None = None, *, n_intervals: int | None = None,
                       locate: bool = True) -> list[dict]:
    """Detect, locate and classify the bifurcation points of a frequency-continuation branch.

    Arguments:
        system, branch: as continued (η from branch.hb).
        stab: `stability(system, branch)` if already computed.
        n_intervals: Magnus intervals of the monodromy used in the test functions.
        locate: re-solve each BP between its stored points (default True).

    Returns one dict per BP: index (left stored point), wbar, rms, transition (STU/UTS),
    delta_phi (secant), delta_phi_tangent (at the located point), type_paper (Table 3 from the
    secant), type_paper_tangent (Table 3 from the tangent), type_floquet,
    located (bool), test_value (g at the located point), multipliers (at the located point),
    y (located point), tangent.
    """
    b = branch.trim()
    if int(b.n_points) < 2:
        return []
    hb = b.hb
    n = b.n_dof
    stab = stability(system, b) if stab is None else stab
    n_intervals = default_intervals(hb) if n_intervals is None else n_intervals
    stable = np.asarray(stab.stable)
    mus = np.asarray(stab.multipliers)
    Y = np.asarray(b.y)
    Tw = np.asarray(b.tangent)[:, -1]
    u_sign = 1.0 if (Y[-1, -1] - Y[0, -1]) >= 0 else -1.0
    out = []
    for i in np.nonzero(stable[1:] != stable[:-1])[0]:
        i = int(i)
        transition = "STU" if stable[i] else "UTS"
        _, dphi = angle_index(Y[i + 1] - Y[i], u_sign)
        j = i + 1 if stable[i] else i
        mu = mus[j]
        crit = mu[np.argmax(np.abs(mu))]
        n_out = int(np.sum(np.abs(mu) > 1.0))
        complex_pair = abs(crit.imag) > 1e-6 * abs(crit) and n_out >= 2
        # a fold: the tangent's ω̄-component changes sign on this segment, or on a neighbouring one
        # that has no stability change of its own (at a coarse discretisation the monodromy's
        # μ = +1 and the singular Jacobian of the harmonic balance lie a little apart, 3e-5 in ω̄
        # at K = 10, N_t = 512, so the two changes can fall on adjacent segments)
        seg = i if np.sign(Tw[i]) != np.sign(Tw[i + 1]) else None
        for k in (i - 1, i + 1):
            if seg is None and 0 <= k < len(Tw) - 1 and np.sign(Tw[k]) != np.sign(Tw[k + 1]) and stable[k] == stable[k + 1]:
                seg = k
        fold = seg is not None
        if complex_pair:
            kind = "neimark-sacker"
            test = lambda y, t: float(jnp.log(jnp.max(jnp.abs(jnp.linalg.eigvals(_mono_det(y, system, hb, n_intervals, 0.0)[1])))))
        elif crit.real > 0:
            if fold:
                kind, test = "saddle-node", fold_test
            else:
                kind = "branch-point"
                test = lambda y, t: float(_mono_det(jnp.asarray(y), system, hb, n_intervals, 1.0)[0])
        else:
            kind = "period-doubling"
            test = lambda y, t: float(_mono_det(jnp.asarray(y), system, hb, n_intervals, -1.0)[0])
        if kind != "saddle-node":
            seg = i
        rec = dict(index=seg, transition=transition, delta_phi=dphi, type_paper=paper_type(transition, dphi), located=False)
        if locate:
            r = locate_on_segment(system, b, seg, test)
            y, t = r["y"], r["tangent"]
            rec.update(located=bool(r["converged"]), test_value=float(r["g"]), y=y, tangent=t)
        else:
            w = 0.5
            y = Y[seg] * (1 - w) + Y[seg + 1] * w
            t = np.asarray(b.tangent)[seg]
            rec.update(y=y, tangent=t, test_value=np.nan)
        _, rec["delta_phi_tangent"] = angle_index(t, u_sign)
        rec["type_paper_tangent"] = paper_type(transition, rec["delta_phi_tangent"])
        Phi = _mono_det(jnp.asarray(y), system, hb, n_intervals, 0.0)[1]
        rec["multipliers"] = np.asarray(jnp.linalg.eigvals(Phi))
        if kind == "branch-point" and hb.eta > 1 and is_T_periodic(y[:-1], hb.K, n, hb.eta):
            kind = "period-doubling"  # μ = +1 of the ηT map is μ = −1 of the T-periodic orbit
        rec["type_floquet"] = kind
        rec["wbar"] = float(y[-1])
        rec["rms"] = float(hb.rms(np.asarray(y[:-1], float), n)[0])
        out.append(rec)
    return out

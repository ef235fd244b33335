r"""Every periodic family over a frequency range, not only the branch a continuation starts on.

`explore(system, (wbar_lo, wbar_hi))` searches by two independent routes and reports their union:

* **Time domain.** At a grid of ω̄ (spacing `grid`), `starts` initial states — rest, and a scrambled
  Sobol set (`scipy.stats.qmc`) in a box about the period-1 orbit: its mean ± 2√2 × its alternating
  RMS in q, and ω times that in q̇, per DOF — are integrated in one vmapped diffrax program for
  `transient` forcing periods, then `keep` more. Each end is classified by its Poincaré samples:
  period p ≤ `max_period` where q(kT) repeats after p periods to 1e-6 (`period_of`); otherwise the
  run goes on for another `transient` periods and is classified again; still none: period 0
  (quasi-periodic, chaotic, or not settled), told apart by its largest Lyapunov exponent. Each
  distinct periodic attractor is sampled over its p periods and its harmonic-balance orbit at
  η = p solved from that FFT; the fraction of starts reaching it is its basin share at that ω̄.
* **Frequency domain.** At every `newton_every`-th grid frequency and each η = 1 … `max_period`,
  deflated Newton (`_deflation`: Farrell, Birkisson & Funke 2015) from `guesses` random guesses
  (the forcing harmonic and the subharmonics of ω/η with random amplitudes and phases), in
  `rounds` rounds. The known solutions at that (ω̄, η) — every time shift by a forcing period of
  each, and every lower-period orbit written at η — are deflated, so Newton cannot return to them;
  this finds the unstable orbits a time integration never settles on.

Each new solution is continued in ω̄ both ways with the project's one continuation (detection
over p forcing periods included) until the family leaves the range, closes on itself or on a time
shift of itself (an isola or a loop: `closed`), or degenerates into an orbit of period p/q at a
period doubling (`ends` says which). A solution at η = p whose harmonics are all multiples of
p/d is of period d, is rewritten at η = d and treated there. Kinds: `main` (the period-1 branch
continued from wbar_lo), `period-doubling-born` (an η = p family ending on an orbit of period
p/2), `isola` (closed), `other`.

Discretisation: η = 1 uses `hb` (default `HarmonicBalance()`); η = p uses p·K harmonics and
p·N_t samples, the same resolution per forcing period.
"""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import qmc

from . import _harmonics as hm
from . import _programs as programs
from ._batch import set_zeta
from ._bifurcations import bifurcation_points
from ._continuation import LEFT_RANGE, REACHED_END, continuation
from ._corrector import solve
from ._deflation import deflated_newton, distinct
from ._io import save_figure, write_csv, write_json
from ._residual import HarmonicBalance
from ._stability import default_intervals, monodromy, monodromy_verdict
from ._start import REFINE_STEPS
from ._switching import doubled_point
from ._system import System
from ._timedomain import lyapunov_many, orbit_samples_many, period_of, simulate_many
from ._validate import as_float_array, check_int, check_range

MAX_SEGMENTS = 8  # continuation runs per direction of one family (each fold that leaves the range on its start side adds one)
PERIOD_TOL = 1e-6  # Poincaré samples repeating to this (relative to max(1, |q|)): period p
SAME_ORBIT = 1e-6  # solutions the same to this (relative, ∞-norm of θ_c): one
DEGENERATE = 1e-6  # energy fraction of the harmonics that are not multiples of p/d below this: of period d
SEARCH_HARMONICS = 10  # deflated Newton searches with these per forcing period (and refines each root at the family's
SEARCH_SAMPLES = 1024  # discretisation): the paper system's roots at 1.2 the same to 1e-4 in RMS, eta = 6 8x faster
SEARCH_ITERATIONS = 60  # deflated Newton iterations per guess (converging guesses took 3-42 at eta 1-6)
ATTRACTOR_MATCH = 1e-4  # rad: an attractor lies on a family when its Poincaré points are this close
KEEP = 14  # forcing periods kept after the transient: a period p <= 6 is seen repeating at least twice
LANES = 64  # time-domain runs per vmapped call: lanes step together until the slowest is done, so runs of nearby
# frequencies (similar step counts) share a call; calls are padded to a power of two from 8 to LANES lanes


class Family(eqx.Module):
    """One family of periodic solutions, continued in ω̄.

    Fields (P points, N = n(2K+1), n DOF):
        family_id: int. eta: period in forcing periods (η of the harmonic balance).
        kind: "main", "period-doubling-born", "isola" or "other".
        wbar: (P,) ω̄. theta_c: (P, N) rad. rms, max_abs: (P,) of DOF 1, rad.
        stable: (P,) bool (monodromy over η forcing periods). mu_max_abs: (P,) max |μ|.
        closed: the continuation returned to its first point or a time shift of it (its last
            point is then that Newton solution). closure: ∞-distance in θ_c (rad) of that last
            point from the nearest time shift of the first (NaN unless closed).
        ends: (2,) how each end was reached: "range", "closed", "period p/q" (degenerated into an
            orbit of period p/q), or the continuation's message.
        bifurcations: list of the located bifurcation points along it (dicts as
            `bifurcation_points` returns, `index` into the family's points).
        hb: the `HarmonicBalance` of the family.
    """

    family_id: int = eqx.field(static=True)
    eta: int = eqx.field(static=True)
    kind: str = eqx.field(static=True)
    wbar: np.ndarray
    theta_c: np.ndarray
    rms: np.ndarray
    max_abs: np.ndarray
    stable: np.ndarray
    mu_max_abs: np.ndarray
    closed: bool = eqx.field(static=True)
    closure: float = eqx.field(static=True)
    ends: tuple = eqx.field(static=True)
    hb: HarmonicBalance = eqx.field(static=True)
    bifurcations: list = eqx.field(default_factory=list)


    def stable_ranges(self) -> list[tuple[float, float]]:
        """The ω̄ intervals (lo, hi) over which the family has a stable orbit (consecutive stable
        points; the sheets of a fold merged), sorted."""
        st = np.asarray(self.stable, bool)
        iv = [tuple(sorted((float(self.wbar[i]), float(self.wbar[i + 1])))) for i in range(len(st) - 1) if st[i] and st[i + 1]]
        out: list[list[float]] = []
        for lo, hi in sorted(iv):
            if out and lo <= out[-1][1]:
                out[-1][1] = max(out[-1][1], hi)
            else:
                out.append([lo, hi])
        return [(lo, hi) for lo, hi in out]

    def solutions(self, system: System, wbar: float, tol: float = 1e-10) -> list:
        """θ_c (N,) of every point of the family at ω̄ (Newton from each crossing of ω̄ between stored points)."""
        y = np.concatenate([self.theta_c, self.wbar[:, None]], axis=1)
        out = [_solve_at(system, self.hb, float(wbar), g, tol) for g in _crossings(y, float(wbar))]
        return [x for x in out if x is not None]


class Exploration(eqx.Module):
    """What `explore` found.

    Fields:
        families: tuple of `Family`.
        attractors: dict of (A,) arrays, one row per time-domain start: wbar, start_id, period
            (0: none up to max_period), rms (rad, DOF 1, over the attractor's period), lyapunov
            (1/s), family_id (−1: on no reported family); and state (A, 2n), the physical state
            (q, q̇) at the run's end, a time t = kT (forcing phase 0), not written to attractors.csv.
        basins: dict of arrays, one row per (ω̄, family) reached: wbar, family_id, share.
        effort: dict: the search's settings and counts (frequencies, starts, guesses, solutions
            found by each route) and the seconds spent in each route.
    """

    families: tuple
    attractors: dict
    basins: dict
    effort: dict

    def columns(self) -> dict:
        """The tables written by `write`: {"families", "attractors", "basins", "bifurcations"}, each {column: (rows,) array}."""
        fam = {k: [] for k in ("family_id", "eta", "kind", "wbar", "rms", "max_abs", "stable", "mu_max_abs")}
        bif = {k: [] for k in ("family_id", "eta", "wbar", "rms", "type", "transition", "located")}
        for f in self.families:
            m = len(f.wbar)
            fam["family_id"] += [f.family_id] * m
            fam["eta"] += [f.eta] * m
            fam["kind"] += [f.kind] * m
            for k in ("wbar", "rms", "max_abs", "stable", "mu_max_abs"):
                fam[k] += list(getattr(f, k))
            for b in f.bifurcations:
                bif["family_id"].append(f.family_id)
                bif["eta"].append(f.eta)
                bif["wbar"].append(b["wbar"])
                bif["rms"].append(b["rms"])
                bif["type"].append(b["type_floquet"])
                bif["transition"].append(b["transition"])
                bif["located"].append(b["located"])
        conv = lambda d: {k: np.asarray(v) for k, v in d.items()}
        att = {k: v for k, v in self.attractors.items() if k != "state"}
        return dict(families=conv(fam), attractors=att, basins=dict(self.basins), bifurcations=conv(bif))

    def write(self, out) -> None:
        """families.csv, attractors.csv, basins.csv, bifurcations.csv, all.png and effort.json in folder `out`
        (each file written whole: a temporary file, then a rename)."""
        out = Path(out)
        for name, cols in self.columns().items():
            write_csv(out / f"{name}.csv", cols)
        write_json(out / "effort.json", {k: (float(v) if isinstance(v, float) else v) for k, v in self.effort.items()})
        save_figure(plot_exploration(self), out / "all.png")

    def family(self, family_id: int) -> Family:
        return next(f for f in self.families if f.family_id == family_id)

    def coexisting(self, wbar: float, rms: float | None = None) -> list[int]:
        """Periods of the stable solutions at ω̄ on every family (sorted, with repeats), leaving
        out the one nearest `rms` (DOF 1, rad) where within 2 % of it (the point asked about,
        between stored points): every other stable response a run could settle on there."""
        out = []
        for f in self.families:
            for i in range(len(f.wbar) - 1):
                a, b = f.wbar[i], f.wbar[i + 1]
                last = i == len(f.wbar) - 2
                inside = (a <= wbar < b) or (b < wbar <= a) or (last and wbar == b)  # each stored point counted once
                if not (inside and f.stable[i] and f.stable[i + 1]):
                    continue
                s = (wbar - a) / (b - a)
                r = (1 - s) * f.rms[i] + s * f.rms[i + 1]
                out.append((f.eta, r))
        if rms is not None and out:  # the crossing nearest the point itself (2 %: interpolation between stored points)
            j = int(np.argmin([abs(r - rms) for _, r in out]))
            if abs(out[j][1] - rms) <= 0.02 * abs(rms):
                out.pop(j)
        return sorted(e for e, _ in out)


def family_discretisation(hb: HarmonicBalance, eta: int) -> HarmonicBalance:
    """The discretisation of an η = p family: p·K harmonics, p·N_t samples (hb's resolution per forcing period)."""
    return hb if eta == 1 else HarmonicBalance(harmonics=hb.K * eta, samples=hb.N_t * eta, eta=eta)


def shifted(theta_c, K: int, n: int, eta: int, k: int = 1):
    """θ_c of the same orbit started k forcing periods later: θ(t + kT) (harmonic j of ω/η turns by 2πjk/η)."""
    c = np.asarray(theta_c, float).reshape(2 * K + 1, n).copy()
    j = np.arange(1, K + 1)[:, None]
    phi = 2 * np.pi * j * k / eta
    a, b = c[1::2].copy(), c[2::2].copy()
    c[1::2] = a * np.cos(phi) + b * np.sin(phi)
    c[2::2] = -a * np.sin(phi) + b * np.cos(phi)
    return c.reshape(-1)


def shifts(theta_c, hb: HarmonicBalance, n: int) -> list[np.ndarray]:
    """The η time shifts of θ_c (itself first)."""
    return [shifted(theta_c, hb.K, n, hb.eta, k) for k in range(hb.eta)]


def rewrite(theta_c, hb_from: HarmonicBalance, hb_to: HarmonicBalance, n: int):
    """An orbit of hb_from's η written in hb_to's basis, where hb_to.eta is a multiple of
    hb_from.eta (harmonic j of ω/η₁ becomes j·η₂/η₁ of ω/η₂) or a divisor of it (only harmonics
    that are multiples of η₁/η₂ kept); harmonics beyond hb_to.K dropped, missing ones zero."""
    c1 = np.asarray(theta_c, float).reshape(2 * hb_from.K + 1, n)
    c2 = np.zeros((2 * hb_to.K + 1, n))
    c2[0] = c1[0]
    for j in range(1, hb_from.K + 1):
        num = j * hb_to.eta
        if num % hb_from.eta:
            continue
        m = num // hb_from.eta
        if m <= hb_to.K:
            c2[2 * m - 1], c2[2 * m] = c1[2 * j - 1], c1[2 * j]
    return c2.reshape(-1)


def true_period(theta_c, hb: HarmonicBalance, n: int) -> int:
    """The smallest d dividing η such that every harmonic with energy above DEGENERATE (relative)
    is a multiple of η/d: the orbit's period in forcing periods."""
    c = np.asarray(theta_c, float).reshape(2 * hb.K + 1, n)
    k = hm.harmonic_numbers(hb.K)
    e = np.sum(c**2, axis=1)
    total = float(np.sum(e[1:])) or 1e-300
    for d in range(1, hb.eta + 1):
        if hb.eta % d == 0 and float(np.sum(e[1:][k[1:] % (hb.eta // d) != 0])) <= DEGENERATE * total:
            return d
    return hb.eta


def poincare_points(theta_c, hb: HarmonicBalance, system: System, wbar):
    """(q, q̇) at t = kT, k = 0 … η−1, of an HBM orbit: shape (η, 2n)."""
    n = system.n_dof
    c = np.asarray(theta_c, float).reshape(2 * hb.K + 1, n)
    k = np.arange(1, hb.K + 1)[:, None]
    wb = wbar * float(system.omega_ref) / hb.eta
    out = []
    for m in range(hb.eta):
        ph = 2 * np.pi * k * m / hb.eta
        q = c[0] + np.sum(c[1::2] * np.cos(ph) + c[2::2] * np.sin(ph), axis=0)
        qd = np.sum(wb * k * (-c[1::2] * np.sin(ph) + c[2::2] * np.cos(ph)), axis=0)
        out.append(np.concatenate([q, qd]))
    return np.asarray(out)


@programs.jit
def _deflated_batch(system, hb, wbar, guesses, roots, active, tol, max_iter, max_step):
    def fj(y):
        F, J, _ = hb.jacobian(y, wbar, system)
        return F, J

    return jax.vmap(lambda g: deflated_newton(fj, g, roots, active, tol=tol, max_iter=max_iter, max_step=max_step))(guesses)


def _solve_at(system, hb, wbar, guess, tol):
    """Newton at ω̄ from guess with the start's step limits in turn (`REFINE_STEPS`: solve's, then
    short steps); θ_c or None."""
    for step, iters in REFINE_STEPS:
        s = solve(system, wbar, hb=hb, guess=guess, tol=tol, max_iter=iters, max_step=step)
        if bool(s.converged):
            return np.asarray(s.theta_c)
    return None


def _follow_direction(system, hb, w0, theta0, lo, hi, direction, tol, max_points, ds_max):
    """Points (P, N+1) and monodromies (P, 2n, 2n) of a family from (w0, θ0) in one direction,
    through as many continuation runs as folds that leave the range on their start side."""
    Y, PHI, BP, msg = [], [], [], "range"
    w, g, tan = w0, theta0, None
    dirn = direction
    for _ in range(MAX_SEGMENTS):
        a, b = (w, hi) if dirn == "up" else (lo, w)
        if not a < b:
            break
        br = continuation(system, a, b, hb=hb, direction=dirn, guess=g, tangent=tan, tol=tol, max_points=max_points, ds_max=ds_max)
        t = br.trim()
        if int(t.n_points) == 0:
            msg = br.message
            break
        y, phi = np.asarray(t.y), np.asarray(t.monodromy)
        start = 1 if Y else 0
        offset = len(Y) - start
        BP.extend(dict(b, index=b["index"] + offset) for b in _segment_bifurcations(system, br, phi))
        Y.extend(y[start:])
        PHI.extend(phi[start:])
        status = int(br.status)
        if status == REACHED_END:
            msg = "range"
            break
        if status != LEFT_RANGE:
            msg = br.message
            break
        # turned back past the start of this run: continue from its last point the other way
        w, g, tan = float(y[-1, -1]), y[-1, :-1], np.asarray(t.tangent)[-1]
        dirn = "down" if dirn == "up" else "up"
        if not lo < w < hi:
            msg = "range"
            break
    return np.asarray(Y), np.asarray(PHI), BP, msg


def _segment_bifurcations(system, branch, phi):
    """The located bifurcation points of one continuation run, from its stored monodromies."""
    if len(phi) < 2 or not np.all(np.isfinite(phi)):
        return []
    mus = [np.asarray(monodromy_verdict(jnp.asarray(p))["multipliers"]) for p in phi]
    stab = SimpleNamespace(stable=np.asarray([np.max(np.abs(m)) <= 1.0 + 1e-9 for m in mus]), multipliers=np.asarray(mus))
    return bifurcation_points(system, branch, stab)


def _passes_lower_period(a, b, hb: HarmonicBalance, n: int) -> int:
    """d < η where the step from θ_c a to b passes through an orbit of period d: the part of the
    harmonics that are not multiples of η/d is small (under 30 % of the alternating part) and
    reverses between them (cos < −0.5). Past a period doubling the continuation crosses onto a
    time shift of the same family there (for η = 2 the odd harmonics change sign). η if none."""
    k = hm.harmonic_numbers(hb.K)
    ca, cb = np.asarray(a).reshape(2 * hb.K + 1, n), np.asarray(b).reshape(2 * hb.K + 1, n)
    for d in range(hb.eta - 1, 0, -1):
        if hb.eta % d:
            continue
        off = (k % (hb.eta // d) != 0)
        oa, ob = ca[off].ravel(), cb[off].ravel()
        na, nb = np.linalg.norm(oa), np.linalg.norm(ob)
        small = max(na / max(np.linalg.norm(ca[1:]), 1e-300), nb / max(np.linalg.norm(cb[1:]), 1e-300)) < 0.3
        if small and na > 0 and nb > 0 and float(oa @ ob) < -0.5 * na * nb:
            return d
    return hb.eta


def _cut(system, Y, PHI, hb, n, tol):
    """Cut a one-directional path at its return to a time shift of its first point (closed) or at
    the first orbit of lower period (degenerate). Returns (Y, PHI, end, closure): end "closed",
    "period d" or None; closure the ∞-distance in θ_c between Newton at the first point's ω̄ from
    the returning point and the nearest time shift of the first point (NaN unless closed). A
    return is tried (by that Newton) where the path comes within two of its own last steps of a
    shift of its first point, after it has been farther than eight, heading the way it left that
    shift; it counts where Newton lands on the shift to 1e-8 (relative to max(1, |θ_c|)), and that solution ends the path."""
    if len(Y) < 3:
        return Y, PHI, None, np.nan
    y0 = Y[0]
    copies = [np.concatenate([s, [y0[-1]]]) for s in shifts(y0[:-1], hb, n)]
    leave = [np.concatenate([s, [Y[1, -1]]]) - c for s, c in zip(shifts(Y[1, :-1], hb, n), copies)]  # how the path left each copy
    far = False
    for i in range(1, len(Y)):
        if hb.eta > 1:
            d = true_period(Y[i, :-1], hb, n)
            if d == hb.eta:
                d = _passes_lower_period(Y[i - 1, :-1], Y[i, :-1], hb, n)
            if d < hb.eta:
                return Y[: i + 1], PHI[: i + 1], f"period {d}", np.nan
        step = float(np.max(np.abs(Y[i] - Y[i - 1])))
        dists = [float(np.max(np.abs(Y[i] - c))) for c in copies]
        k = int(np.argmin(dists))
        if dists[k] > 8 * step:
            far = True
        # a return: near a copy, heading the way the path left it (not a sheet passing near it the other way)
        if far and dists[k] <= 2 * step and float((Y[i] - Y[i - 1]) @ leave[k]) > 0:
            x = _solve_at(system, hb, float(y0[-1]), Y[i, :-1], tol)
            if x is None:
                continue
            err = min(float(np.max(np.abs(x - c[:-1]))) for c in copies)
            if err <= 1e-8 * max(1.0, float(np.max(np.abs(x)))):
                phi = np.asarray(monodromy(jnp.asarray(x), jnp.asarray(float(y0[-1])), system, hb, default_intervals(hb))[0])
                return (np.vstack([Y[: i + 1], np.concatenate([x, [y0[-1]]])]), np.concatenate([PHI[: i + 1], phi[None]]), "closed",
                        err)
    return Y, PHI, None, np.nan


def follow_family(system: System, hb: HarmonicBalance, wbar0: float, theta0, wbar_range, *, tol: float = 1e-10,
                  max_points: int = 400, ds_max: float = 0.05):
    """Continue the family through (ω̄₀, θ₀) both ways within wbar_range. Returns dict: y (P, N+1)
    ordered along the family, monodromy (P, 2n, 2n), closed (bool), ends (2,) (see `Family`)."""
    lo, hi = wbar_range
    n = system.n_dof
    up, pu, bu, mu = _follow_direction(system, hb, wbar0, theta0, lo, hi, "up", tol, max_points, ds_max)
    up, pu, cu, eu = _cut(system, up, pu, hb, n, tol) if len(up) else (up, pu, None, np.nan)
    bu = [b for b in bu if b["index"] + 1 < len(up)]
    if cu == "closed":
        return dict(y=up, monodromy=pu, closed=True, ends=("closed", "closed"), bifurcations=bu, closure=eu)
    dn, pd_, bd, md = _follow_direction(system, hb, wbar0, theta0, lo, hi, "down", tol, max_points, ds_max)
    dn, pd_, cd, ed = _cut(system, dn, pd_, hb, n, tol) if len(dn) else (dn, pd_, None, np.nan)
    bd = [b for b in bd if b["index"] + 1 < len(dn)]
    if cd == "closed":
        m = len(dn)
        return dict(y=dn[::-1], monodromy=pd_[::-1], closed=True, ends=("closed", "closed"),
                    bifurcations=[dict(b, index=m - 2 - b["index"]) for b in bd], closure=ed)
    m = len(dn) - 1 if len(dn) else 0  # the down part reversed, its first point (the start) dropped
    parts_y = [a for a in (dn[::-1][:-1] if len(dn) else dn, up) if len(a)]
    parts_p = [a for a in (pd_[::-1][:-1] if len(pd_) else pd_, pu) if len(a)]
    bps = [dict(b, index=m - 1 - b["index"]) for b in bd] + [dict(b, index=b["index"] + m) for b in bu]
    if not parts_y:
        return dict(y=np.zeros((0, hb.n_unknowns(system) + 1)), monodromy=np.zeros((0, 2 * n, 2 * n)), closed=False,
                    ends=(md, mu), bifurcations=[], closure=np.nan)
    return dict(y=np.concatenate(parts_y), monodromy=np.concatenate(parts_p), closed=False, ends=(cd or md, cu or mu),
                bifurcations=sorted(bps, key=lambda b: b["index"]), closure=np.nan)


FAMILY_SEEDS = 6  # points of a family from which `family_at_zeta` tries to reach another damping ratio
ZETA_STEP = 0.002  # first step of the continuation in zeta from a family's point (the paper's zeta is 0.0499)


def family_seeds(family: Family, count: int = FAMILY_SEEDS) -> np.ndarray:
    """Up to `count` points [θ_c; ω̄] (count, N+1) spread along the family, its stable points first."""
    y = np.concatenate([family.theta_c, family.wbar[:, None]], axis=1)
    st = np.asarray(family.stable, bool)
    order = [i for i in range(len(y)) if st[i]] + [i for i in range(len(y)) if not st[i]]
    pick = [order[int(j)] for j in np.unique(np.linspace(0, len(order) - 1, min(count, len(order))).round().astype(int))] if order else []
    return y[pick]


def family_at_zeta(system: System, seeds, hb: HarmonicBalance, eta: int, zeta: float, wbar_range, *, tol: float = 1e-10,
                   max_points: int = 400) -> dict:
    """The family through `seeds` (points [θ_c; ω̄] (S, N+1) of one family of period η at
    system's damping ratio ζ₀) at another damping ratio ζ, continued over wbar_range.

    From each seed in turn: the project's continuation in ζ at the seed's ω̄, from ζ₀ to ζ (its
    first crossing of ζ along the path, then Newton), until one seed reaches ζ with an orbit of
    period η; that orbit's family is then followed in ω̄ both ways (`follow_family`). Returns
    `follow_family`'s dict, with y of 0 rows where no seed reaches ζ (the family has vanished or
    moved out of the seeds' reach: an isola shrinks to a point as the damping grows).
    """
    seeds = np.asarray(seeds, np.float64)
    z0 = float(system.zeta)
    target = system.with_zeta(zeta)
    n = system.n_dof
    for y in seeds:
        w, x = float(y[-1]), y[:-1]
        if abs(zeta - z0) > 1e-14:
            br = continuation(system, min(z0, zeta), max(z0, zeta), hb=hb, direction="up" if zeta > z0 else "down",
                              parameter=set_zeta, parameter_name="zeta", wbar=w, guess=x, ds=ZETA_STEP, ds_max=5 * ZETA_STEP,
                              max_points=max_points, tol=tol, detect=False).trim()
            if int(br.n_points) == 0:
                continue
            cross = _crossings(np.asarray(br.y), float(zeta))
            if not cross:
                continue
            x = _solve_at(target, hb, w, cross[0], tol)
            if x is None:
                continue
        if true_period(x, hb, n) != eta:
            continue
        f = follow_family(target, hb, w, x, wbar_range, tol=tol, max_points=max_points)
        if len(f["y"]):
            return f
    N = hb.n_unknowns(system)
    return dict(y=np.zeros((0, N + 1)), monodromy=np.zeros((0, 2 * n, 2 * n)), closed=False, ends=("not reached", "not reached"),
                bifurcations=[], closure=np.nan)


def _crossings(y, wbar):
    """Points of a path y (P, N+1) interpolated at λ = ω̄: a list of θ_c (N,)."""
    lam = y[:, -1]
    out = []
    for i in range(len(lam) - 1):
        a, b = lam[i] - wbar, lam[i + 1] - wbar
        if a == 0:
            out.append(y[i, :-1])
        elif a * b < 0:
            s = a / (a - b)
            out.append((1 - s) * y[i, :-1] + s * y[i + 1, :-1])
    if len(lam) and lam[-1] == wbar:
        out.append(y[-1, :-1])
    return out


def _on_family(system, fam_y, hb, wbar, theta, tol):
    """θ at ω̄ is on the family path fam_y (same orbit up to a time shift)."""
    n = system.n_dof
    for g in _crossings(fam_y, wbar):
        x = _solve_at(system, hb, wbar, g, tol)
        if x is None:
            continue
        if not distinct([theta], shifts(x, hb, n), rtol=SAME_ORBIT):
            return True
    return False


def _box(main_y, hb, n, wbar, omega):
    """(centre (2n,), half-width (2n,)) of the start box at ω̄ from the period-1 family."""
    i = int(np.argmin(np.abs(main_y[:, -1] - wbar)))
    c = main_y[i, :-1].reshape(2 * hb.K + 1, n)
    ac = np.sqrt(np.sum(c[1:] ** 2, axis=0) / 2.0)
    amp = 2 * np.sqrt(2.0) * np.maximum(ac, 1e-3)
    return np.concatenate([c[0], np.zeros(n)]), np.concatenate([amp, amp * omega])


def _grid(lo, hi, spacing):
    m = max(1, int(round((hi - lo) / spacing)))
    return np.linspace(lo, hi, m + 1)


def explore(system: System, wbar_range, *, max_period: int = 6, hb: HarmonicBalance | None = None, grid: float = 0.05,
            starts: int = 16, transient: int = 200, lyapunov_periods: int = 40, newton_every: int = 2, guesses: int = 8,
            rounds: int = 2, seed: int = 0, tol: float = 1e-10, max_points: int = 400, progress: Callable | None = None,
            ) -> Exploration:
    """Find the periodic solution families of period 1 … max_period over ω̄ in wbar_range, stable
    and unstable, by time-domain multistart and deflated Newton (see the module docstring).

    Arguments:
        system: the `System`. wbar_range: (ω̄_lo, ω̄_hi), 0 < lo < hi.
        max_period: largest period searched, in forcing periods (1 … 16).
        hb: discretisation of the period-1 orbits (default `HarmonicBalance()`); η = p uses p·K, p·N_t.
        grid: spacing of the time-domain frequencies in ω̄. starts: initial states per frequency (≥ 1; the
            first is rest). transient: forcing periods integrated before classifying.
        lyapunov_periods: periods of the Lyapunov exponent of each end state (0: not computed).
        newton_every: the frequency route runs at every newton_every-th time-domain frequency.
        guesses, rounds: deflated Newton guesses per (ω̄, η) and round (0 guesses: route off).
        seed: of the Sobol scramble and the random guesses. tol: Newton tolerance (scaled residual, rad).
        max_points: points per continuation run of a family. progress: a callable taking one line of text.

    Returns an `Exploration`: its families (the main branch first), the time-domain attractors
    and basin shares, and `effort` (the settings, the runs of each route and their seconds).
    A family is found where one of its orbits attracts at least one start at a grid frequency,
    or deflated Newton reaches it from its guesses; the defaults are those of the effort study
    in `benchmarks/explore.py` (`benchmarks/results/explore.json`).
    """
    hb = HarmonicBalance() if hb is None else hb
    r = as_float_array("wbar_range", wbar_range, shape=(2,))
    lo, hi = float(r[0]), float(r[1])
    check_range("wbar_min", lo, lo=0.0, lo_open=True)
    if not lo < hi:
        raise ValueError(f"need 0 < wbar_min < wbar_max, got wbar_min = {lo}, wbar_max = {hi}")
    max_period = check_int("max_period", max_period, lo=1, hi=16)
    check_range("grid", grid, lo=0.0, lo_open=True)
    starts = check_int("starts", starts, lo=1)
    transient = check_int("transient", transient, lo=1)
    lyapunov_periods = check_int("lyapunov_periods", lyapunov_periods, lo=0)
    newton_every = check_int("newton_every", newton_every, lo=1)
    guesses = check_int("guesses", guesses, lo=0)
    rounds = check_int("rounds", rounds, lo=1)
    max_points = check_int("max_points", max_points, lo=2)
    say = progress or (lambda m: None)
    n = system.n_dof
    omega_ref = float(system.omega_ref)
    hbs = {p: family_discretisation(hb, p) for p in range(1, max_period + 1)}
    coarse = {p: family_discretisation(HarmonicBalance(harmonics=min(hb.K, SEARCH_HARMONICS), samples=min(hb.N_t, SEARCH_SAMPLES)), p)
              for p in hbs}
    effort = dict(max_period=max_period, grid=grid, starts=starts, transient=transient, newton_every=newton_every, guesses=guesses,
                  rounds=rounds)
    t0 = time.perf_counter()

    # the period-1 family from wbar_lo: the main branch, and the scale of the start boxes
    main = continuation(system, lo, hi, hb=hb, tol=tol)
    mt = main.trim()
    paths: list[dict] = []
    if int(mt.n_points):
        paths.append(dict(eta=1, kind="main", y=np.asarray(mt.y), monodromy=np.asarray(mt.monodromy), closed=False,
                          ends=("range", "range" if int(main.status) == REACHED_END else main.message),
                          bifurcations=_segment_bifurcations(system, main, np.asarray(mt.monodromy))))
    main_y = np.asarray(mt.y) if int(mt.n_points) else np.zeros((1, hb.n_unknowns(system) + 1))
    t_main = time.perf_counter() - t0

    # time domain
    t1 = time.perf_counter()
    W = _grid(lo, hi, grid)
    sob = qmc.Sobol(2 * n, scramble=True, seed=seed).random_base2(max(0, int(np.ceil(np.log2(max(starts - 1, 1))))))  # a power of two, then cut
    Y0 = []
    for w in W:
        c, h = _box(main_y, hb, n, w, w * omega_ref)
        Y0.append(np.vstack([np.zeros((1, 2 * n)), c + (2 * sob[: starts - 1] - 1) * h])[:starts])
    Y0 = np.concatenate(Y0)
    WW = np.repeat(W, starts)
    SS = np.tile(np.arange(starts), len(W))
    keep = max(KEEP, 2 * max_period + 2)  # one compiled integration for every max_period <= 6
    say(f"explore: time domain, {len(WW)} runs ({len(W)} frequencies x {starts} starts)")
    res = _chunked(lambda i: simulate_many(system, WW[i], Y0[i], transient=transient, keep=keep, samples_per_period=16), len(WW))
    P = np.array(res["poincare"])
    yend = np.array(res["y_end"])
    period = np.asarray([min_period(P[i][:, :n], max_period) for i in range(len(WW))])
    again = np.nonzero(period == 0)[0]
    if len(again):
        r2 = _chunked(lambda i: simulate_many(system, WW[again][i], yend[again][i], transient=transient, keep=keep,
                                              samples_per_period=16), len(again))
        P2 = np.asarray(r2["poincare"])
        for j, i in enumerate(again):
            P[i], yend[i] = P2[j], np.asarray(r2["y_end"])[j]
            period[i] = min_period(P2[j][:, :n], max_period)
    lyap = np.full(len(WW), np.nan)
    if lyapunov_periods:
        lyap = _chunked(lambda i: dict(lam=lyapunov_many(system, WW[i], yend[i], periods=lyapunov_periods)[0]), len(WW))["lam"]
    # distinct attractors per frequency, and each one's HBM orbit
    att_key = np.full(len(WW), -1)
    reps: list[tuple] = []  # (wbar, period, poincare (p, 2n), first run index)
    for i in range(len(WW)):
        p = int(period[i])
        if p == 0:
            continue
        pts = P[i][:p]
        for k, (w, pp, q, _) in enumerate(reps):
            if w == WW[i] and pp == p and _same_set(q, pts):
                att_key[i] = k
                break
        else:
            att_key[i] = len(reps)
            reps.append((WW[i], p, pts, i))
    per_rms = np.asarray(res["rms"])[:, :, 0]  # (runs, keep): per forcing period, DOF 1
    rms_att = np.sqrt(np.mean(per_rms**2, axis=1))  # over the kept periods (the runs without a period keep this)
    candidates: list[tuple] = []  # (wbar, eta, theta_c, source)
    if reps:
        S = 256
        rw, ry = np.asarray([r[0] for r in reps]), np.asarray([r[2][0] for r in reps])
        q = _chunked(lambda i: dict(q=orbit_samples_many(system, rw[i], ry[i], periods=max_period, samples_per_period=S)[0]),
                     len(reps))["q"]
        for k, (w, p, pts, _) in enumerate(reps):
            qs = q[k, : p * S]
            rms_att[att_key == k] = float(np.sqrt(np.mean(qs[:, 0] ** 2)))
            hbp = hbs[p]
            g = np.asarray(hm.from_time(jnp.asarray(qs), hbp.K)).reshape(-1)
            x = _solve_at(system, hbp, float(w), g, tol)
            if x is not None and _same_set(poincare_points(x, hbp, system, w)[:, :n], pts[:, :n], ATTRACTOR_MATCH, absolute=True):
                candidates.append((float(w), p, x, "time"))
    t_time = time.perf_counter() - t1
    effort.update(time_domain_runs=int(len(WW)), time_domain_attractors=len(reps))

    # frequency domain: deflated Newton
    t2 = time.perf_counter()
    rng = np.random.default_rng(seed)
    n_newton = 0
    if guesses:
        Wn = W[::newton_every]
        say(f"explore: deflated Newton at {len(Wn)} frequencies, eta 1..{max_period}, {guesses} guesses x {rounds} rounds")
        for w in Wn:
            n_newton += _newton_route(system, float(w), hb, hbs, coarse, main_y, candidates, guesses, rounds, rng, tol)
    t_newton = time.perf_counter() - t2
    effort.update(newton_runs=n_newton, candidates_time=sum(c[3] == "time" for c in candidates),
                  candidates_newton=sum(c[3] == "newton" for c in candidates))

    # families
    t3 = time.perf_counter()
    def add(w, p, x, how):
        hbp = hbs[p]
        if any(pa["eta"] == p and _on_family(system, pa["y"], hbp, w, x, tol) for pa in paths):
            return
        say(f"explore: continuing a new period-{p} family from wbar {w:.4g} ({how})")
        f = follow_family(system, hbp, w, x, (lo, hi), tol=tol, max_points=max_points)
        if len(f["y"]) == 0:
            return
        pd_born = p % 2 == 0 and (how == "switch" or any(e == f"period {p // 2}" for e in f["ends"]))
        kind = "isola" if f["closed"] else ("period-doubling-born" if pd_born else "other")
        paths.append(dict(eta=p, kind=kind, **f))

    for (w, p, x, how) in sorted(candidates, key=lambda c: (c[1], c[0])):
        add(w, p, x, how)
    # every located period doubling of a family of period p <= max_period / 2 starts the family of
    # period 2p there (branch switching): the cascades are found whether or not a grid frequency
    # lands in their (often narrow) basins
    done = 0
    n_switch = 0
    while done < len(paths):
        pa = paths[done]
        done += 1
        p = pa["eta"]
        if 2 * p > max_period:
            continue
        for y_pd in _period_doubling_points(pa):
            if not lo < y_pd[-1] < hi:
                continue
            first = _switch_at_period_doubling(system, y_pd, hbs[p], hbs[2 * p], tol)
            n_switch += 1
            if first is not None and lo <= first[0] <= hi:
                candidates.append((first[0], 2 * p, first[1], "switch"))
                add(first[0], 2 * p, first[1], "switch")
    effort.update(period_doubling_switches=n_switch)
    families = []
    for i, pa in enumerate(paths):
        hbp = hbs[pa["eta"]]
        y = pa["y"]
        mus = [np.asarray(monodromy_verdict(jnp.asarray(ph))["multipliers"]) for ph in pa["monodromy"]]
        mu_max = np.asarray([float(np.max(np.abs(m))) for m in mus])
        X = y[:, :-1]
        families.append(Family(family_id=i, eta=pa["eta"], kind=pa["kind"], wbar=y[:, -1], theta_c=X,
                               rms=np.asarray(hbp.rms(jnp.asarray(X), n))[:, 0], max_abs=np.asarray(hbp.max_abs(jnp.asarray(X), n))[:, 0],
                               stable=mu_max <= 1.0 + 1e-9, mu_max_abs=mu_max, closed=bool(pa["closed"]), closure=float(pa.get("closure", np.nan)), ends=tuple(pa["ends"]), hb=hbp,
                               bifurcations=list(pa.get("bifurcations", []))))
    t_fam = time.perf_counter() - t3

    # which family each attractor lies on, and the basin shares
    fam_of_key = {}
    for k, (w, p, pts, _) in enumerate(reps):
        fam_of_key[k] = -1
        for f in families:
            if f.eta != p:
                continue
            for x in f.solutions(system, float(w), tol):
                if _same_set(poincare_points(x, f.hb, system, w)[:, :n], pts[:, :n], ATTRACTOR_MATCH, absolute=True):
                    fam_of_key[k] = f.family_id
                    break
            if fam_of_key[k] >= 0:
                break
    fam_id = np.asarray([fam_of_key.get(int(k), -1) if k >= 0 else -1 for k in att_key])
    attractors = dict(wbar=WW, start_id=SS, period=period, rms=rms_att, lyapunov=lyap, family_id=fam_id, state=yend)
    bw, bf, bs = [], [], []
    for w in W:
        sel = WW == w
        ids, counts = np.unique(fam_id[sel], return_counts=True)
        for fid, c in zip(ids, counts):
            bw.append(w)
            bf.append(int(fid))
            bs.append(c / sel.sum())
    basins = dict(wbar=np.asarray(bw), family_id=np.asarray(bf, int), share=np.asarray(bs))
    effort.update(seconds_main=t_main, seconds_time_domain=t_time, seconds_newton=t_newton, seconds_families=t_fam,
                  seconds=time.perf_counter() - t0, families=len(families))
    return Exploration(families=tuple(families), attractors=attractors, basins=basins, effort=effort)


def _period_doubling_points(path: dict) -> list:
    """Where a multiplier of a family's path crosses −1: its located period doublings (changes of
    stability), and, where the path is unstable on both sides already (another multiplier outside
    the unit circle), the sign changes of det(Φ + I) between stored points, taken at the secant's
    point where the linear interpolation of det(Φ + I) vanishes. Points y = [θ_c; ω̄]."""
    out = [np.asarray(b["y"]) for b in path.get("bifurcations", []) if b["type_floquet"] == "period-doubling" and b["located"]]
    Y, PHI = path["y"], path["monodromy"]
    if len(Y) < 2 or not np.all(np.isfinite(PHI)):
        return out
    I = np.eye(PHI.shape[-1])
    g = np.asarray([np.linalg.det(ph + I) for ph in PHI])
    located = {int(b["index"]) for b in path.get("bifurcations", []) if b["type_floquet"] == "period-doubling" and b["located"]}
    for i in np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0)[0]:
        if int(i) in located:
            continue
        s = g[i] / (g[i] - g[i + 1])
        out.append((1 - s) * Y[i] + s * Y[i + 1])
    return out


SWITCH_STEPS = (0.02, 0.005, 0.001, 0.0002)  # rad along the null vector, tried in turn: a narrow window's bubble is small


def _switch_at_period_doubling(system, y_pd, hb_p, hb_2p, tol):
    """The first point (ω̄, θ_c) of the period-2p family born at a period doubling y_pd = [θ_c; ω̄]
    of a period-p family: the orbit written at η = 2p, where J is singular along the harmonics
    that are odd multiples of ω/2p; a step δ (rad, `SWITCH_STEPS` in turn) along that null
    vector, ω̄ free. None if Newton fails at every δ (or returns to the period-p orbit)."""
    n = system.n_dof
    x2 = rewrite(np.asarray(y_pd[:-1]), hb_p, hb_2p, n)
    for delta in SWITCH_STEPS:
        z, _, ok = doubled_point(system, hb_2p, x2, float(y_pd[-1]), delta, tol)
        if ok and true_period(z[:-1], hb_2p, n) == hb_2p.eta:
            return float(z[-1]), z[:-1]
    return None


def _newton_route(system, w, hb, hbs, coarse, main_y, candidates, guesses, rounds, rng, tol) -> int:
    """Deflated Newton at ω̄ = w for each η: the search on the coarse discretisation, each new root
    refined at the family's; the candidates found are appended (w, η, θ_c, "newton"). Returns
    the number of Newton runs."""
    n = system.n_dof
    runs = 0
    known = {p: [x for (cw, q, x, _) in candidates if cw == w and q == p] for p in hbs}  # fine solutions at w
    for p in hbs:
        hbc = coarse[p]
        # what deflation must exclude, on the coarse level: every known orbit of period d | p, with its time shifts
        roots = []
        for d in hbs:
            if p % d:
                continue
            for x in known[d]:
                e = _solve_at(system, hbc, w, rewrite(x, hbs[d], hbc, n), tol)
                if e is not None:
                    roots.extend(shifts(e, hbc, n))
        for _ in range(rounds):
            G = np.stack([_random_guess(rng, main_y, hb, hbc, n, w) for _ in range(guesses)])
            R = np.asarray(roots) if roots else np.zeros((1, G.shape[1]))
            act = np.arange(len(R)) < len(roots)
            ys, _, _, ok = _deflated_batch(system, hbc, jnp.asarray(w), jnp.asarray(G), jnp.asarray(R), jnp.asarray(act),
                                           jnp.asarray(tol), jnp.asarray(SEARCH_ITERATIONS), jnp.asarray(0.1))
            runs += guesses
            found = [np.asarray(y) for y, o in zip(np.asarray(ys), np.asarray(ok)) if o]
            for y in distinct(found, roots, rtol=SAME_ORBIT, copies=lambda v: shifts(v, hbc, n)):
                roots.extend(shifts(y, hbc, n))
                d = true_period(y, hbc, n)
                x = _solve_at(system, hbs[d], w, rewrite(y, hbc, hbs[d], n), tol)  # refined at the family's discretisation
                if x is None or not distinct([x], [s for k in known[d] for s in shifts(k, hbs[d], n)], rtol=SAME_ORBIT):
                    continue
                known[d].append(x)
                candidates.append((w, d, x, "newton"))
    return runs


def _chunked(f, m: int) -> dict:
    """f(index array) -> dict of arrays with leading axis len(index), over 0..m-1 in calls of LANES."""
    parts = []
    width = min(LANES, max(8, 1 << (max(m, 1) - 1).bit_length()))  # a power of two: few shapes, each compiled once and cached
    for a in range(0, m, width):
        idx = np.arange(a, min(a + width, m))
        out = f(np.concatenate([idx, np.full(width - len(idx), idx[-1])]))
        parts.append({k: np.asarray(v)[: len(idx)] for k, v in out.items()})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def min_period(poincare_q, max_period: int) -> int:
    """Period (1 … max_period) of Poincaré samples (k, n), 0 if none."""
    p = period_of(poincare_q, tol=PERIOD_TOL)
    return p if 0 < p <= max_period else 0


def _same_set(a, b, tol=1e-5, absolute=False):
    """Two sets of Poincaré points (p, m) equal as sets, to tol (absolute) or tol·max(1, |·|)."""
    if len(a) != len(b):
        return False
    s = tol if absolute else tol * max(1.0, float(np.max(np.abs(a))))
    return all(min(float(np.max(np.abs(x - y))) for y in b) <= s for x in a)


def _random_guess(rng, main_y, hb, hbp, n, wbar):
    """A guess at η = p: the period-1 orbit's mean, its forcing harmonic scaled by U(0, 2), and each
    subharmonic j = 1 … p−1 of ω/p with amplitude U(0, 2)·(the period-1 amplitude) and a random phase."""
    i = int(np.argmin(np.abs(main_y[:, -1] - wbar)))
    c1 = main_y[i, :-1].reshape(2 * hb.K + 1, n)
    x = rewrite(c1.reshape(-1), hb, hbp, n).reshape(2 * hbp.K + 1, n)
    amp = np.sqrt(np.sum(c1[1:] ** 2, axis=0))
    p = hbp.eta
    x[1:] *= rng.uniform(0.0, 2.0)
    for j in range(1, min(hbp.K, 2 * p) + 1):
        if j % p == 0:
            continue
        r = rng.uniform(0.0, 2.0) * amp
        ph = rng.uniform(0, 2 * np.pi)
        x[2 * j - 1] += r * np.cos(ph)
        x[2 * j] += r * np.sin(ph)
    return x.reshape(-1)



PERIOD_COLOURS = ("C0", "C3", "C2", "C1", "C4", "C5", "C6", "C7", "C8", "C9", "k", "C0", "C3", "C2", "C1", "C4")


def plot_exploration(ex: Exploration, *, title: str | None = None):
    """Every family on the RMS–ω̄ diagram coloured by period (stable solid, unstable dashed), the
    time-domain attractors as markers, and the basin shares in a panel below. Returns the Figure."""
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(2, 1, figsize=(8, 7), sharex=True, gridspec_kw=dict(height_ratios=(3, 1.3)))
    seen = set()
    for f in ex.families:
        col = PERIOD_COLOURS[(f.eta - 1) % len(PERIOD_COLOURS)]
        st = np.asarray(f.stable, bool)
        for i in range(len(f.wbar) - 1):
            both = st[i] and st[i + 1]
            lab = None
            if (f.eta, both) not in seen:
                seen.add((f.eta, both))
                lab = f"period {f.eta}, {'stable' if both else 'unstable'}"
            ax.plot(f.wbar[i: i + 2], f.rms[i: i + 2], color=col, ls="-" if both else "--", lw=1.6 if both else 1.0, label=lab)
    a = ex.attractors
    for p in sorted(set(int(v) for v in a["period"])):
        sel = a["period"] == p
        if p == 0:
            continue
        ax.plot(a["wbar"][sel], a["rms"][sel], "o", ms=5, mfc="none", color=PERIOD_COLOURS[(p - 1) % len(PERIOD_COLOURS)],
                label=f"time domain, period {p}")
    none = a["period"] == 0
    if np.any(none):
        ax.plot(a["wbar"][none], a["rms"][none], "x", color="k", ms=5, label="time domain: no period (quasi-periodic or chaotic)")
    ax.set_ylabel("RMS of θ (rad)")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    ax.set_title(title or "Every periodic family found", fontsize=10)
    b = ex.basins
    W = np.unique(b["wbar"])
    width = 0.8 * (np.min(np.diff(W)) if len(W) > 1 else 0.05)
    bottom = np.zeros(len(W))
    eta_of = {f.family_id: f.eta for f in ex.families}
    for fid in sorted(set(int(v) for v in b["family_id"])):
        share = np.asarray([float(np.sum(b["share"][(b["wbar"] == w) & (b["family_id"] == fid)])) for w in W])
        col = "0.6" if fid < 0 else PERIOD_COLOURS[(eta_of[fid] - 1) % len(PERIOD_COLOURS)]
        lab = "none (no period found)" if fid < 0 else f"family {fid} (period {eta_of[fid]})"
        bx.bar(W, share, width=width, bottom=bottom, color=col, alpha=0.7 if fid >= 0 else 0.4, label=lab, edgecolor="w", lw=0.3)
        bottom += share
    bx.set_ylabel("basin share")
    bx.set_xlabel("ω̄ = ω/ω_ref")
    bx.set_ylim(0, 1)
    bx.legend(fontsize=6, ncol=3, loc="upper left")
    fig.tight_layout()
    return fig

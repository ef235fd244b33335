"""The analysis of a branch: stability (Hill + monodromy), bifurcation points, backbone and
resonance regimes, and the CSV files `hbmjax sweep` writes. `hbmjax sweep` and `hbmjax paper`
call `analyse`; so can a script or a notebook.
"""

from __future__ import annotations

import time
from pathlib import Path

import equinox as eqx
import numpy as np

from . import _harmonics as hm
from ._backbone import backbone, resonance_regimes
from ._bifurcations import bifurcation_points
from ._clutch import Clutch
from ._network import ClutchNetwork
from ._stability import Stability, default_hill_harmonics, stability


class Analysis(eqx.Module):
    """Everything `analyse` computes for one branch.

    Fields:
        branch: the trimmed `Branch` (P stored points).
        stability: `Stability` of every stored point (leading axis P).
        bifurcations: tuple of dicts, one per located bifurcation point (keys wbar, rms,
            transition, delta_phi, delta_phi_tangent, type_paper, type_floquet, ...).
        backbone: dict(wbar, rms, converged, ...) of the conservative system (docs/model.md §7).
        regimes: dict(regime (P,), wbar_1, wbar_2) of Eqs. (22)–(24).
        columns: the branch.csv columns, each shape (P,): wbar, rms, max_abs (DOF 1, rad),
            rms_2.., max_abs_2.. (other DOFs), converged, residual_norm, iterations, stable,
            stable_hill, agree, mu1_re, mu1_im, mu2_re, mu2_im, E_d, E_max, E_d_phys, E_max_phys, regime.
        warnings: tuple of warning texts (e.g. travel beyond the last tabulated angle).
    """

    branch: object
    stability: Stability
    bifurcations: tuple
    backbone: dict
    regimes: dict
    columns: dict
    warnings: tuple = eqx.field(static=True)

    def write(self, out) -> list:
        """Write branch.csv, bifurcations.csv and backbone.csv into folder `out` (atomically,
        each file whole); returns their paths."""
        from ._io import write_csv

        out = Path(out)
        ok = self.backbone["converged"]
        files = [out / "branch.csv", out / "bifurcations.csv", out / "backbone.csv"]
        write_csv(files[0], self.columns)
        write_csv(files[1], bifurcation_columns(self.bifurcations))
        write_csv(files[2], dict(wbar=self.backbone["wbar"][ok], rms=self.backbone["rms"][ok]))
        return files


def travel_warning(branch, system) -> str | None:
    """Warning text if the branch swings beyond the last tabulated transition angles (docs/model.md §3)
    of a clutch (the relative angle of a `ClutchNetwork` clutch), else None."""
    nl = system.nonlinearity
    if isinstance(nl, Clutch):
        pairs = [(nl, 0, -1)]
    elif isinstance(nl, ClutchNetwork):
        pairs = [(c, i, j) for c, (i, j) in zip(nl.clutches, nl.between)]
    else:
        return None
    b = branch.trim()
    if int(b.n_points) == 0:
        return None
    n = system.n_dof
    x = np.asarray(b.theta_c).reshape(int(b.n_points), -1, n)  # harmonic-major coefficients (P, 2K+1, n)
    for c, i, j in pairs:
        rel = x[:, :, i] - (x[:, :, j] if j >= 0 else 0.0)
        m = np.asarray(b.hb.max_abs(rel, 1))[:, 0]
        limit = float(max(np.asarray(c.phi_p)[-1], np.asarray(c.phi_n)[-1]))
        k = int(np.argmax(m))
        if m[k] > limit:
            who = "theta" if j == -1 else f"theta_{i + 1} - theta_{j + 1}"
            return (
                f"warning: the branch reaches max|{who}| = {m[k]:.3f} rad at wbar = {float(b.wbar[k]):.4f}, beyond the last "
                f"tabulated transition angle {limit:.2f} rad (the model has no stop there; results extrapolate stage {c.n_stages})"
            )
    return None


def branch_columns(branch, system=None) -> dict:
    """The frequency-response columns of a branch, each shape (P,): wbar, rms and max_abs of
    DOF 1 (rad), then rms_2, max_abs_2, ... for DOF 2..n; for n > 1 DOFs also rms_ac, rms_ac_2,
    ... (RMS about the mean: the alternating part, which the mean wind-up of a driveline would
    hide in rms) and, given the `system` with a `ClutchNetwork`, twist_ac_1, ... (the alternating
    RMS of the relative angle across each clutch, rad); then converged, residual_norm, iterations."""
    b = branch.trim()
    rms, mx = np.asarray(b.rms()), np.asarray(b.max_abs())
    cols = dict(wbar=np.asarray(b.wbar), rms=rms[:, 0], max_abs=mx[:, 0])
    for d in range(1, rms.shape[1]):
        cols[f"rms_{d + 1}"] = rms[:, d]
    for d in range(1, mx.shape[1]):
        cols[f"max_abs_{d + 1}"] = mx[:, d]
    n = rms.shape[1]
    if n > 1:
        ac = np.asarray(b.rms_ac())
        for d in range(n):
            cols["rms_ac" if d == 0 else f"rms_ac_{d + 1}"] = ac[:, d]
        links = system.nonlinearity.between if system is not None and isinstance(system.nonlinearity, ClutchNetwork) else ()
        c = np.asarray(b.theta_c).reshape(-1, hm.n_coefficients(b.hb.K), n)
        for k, (i, j) in enumerate(links):
            rel = c[..., i] - (c[..., j] if j >= 0 else 0.0)
            cols[f"twist_ac_{k + 1}"] = hm.rms_ac(rel[..., None])[:, 0]
    cols.update(converged=np.asarray(b.converged), residual_norm=np.asarray(b.residual_norm), iterations=np.asarray(b.iterations))
    return cols


def bifurcation_columns(bps) -> dict:
    """bifurcations.csv columns of a list of located bifurcation points (one row each)."""
    keys = ("wbar", "rms", "transition", "delta_phi", "delta_phi_tangent", "type_paper", "type_floquet")
    return {k: np.asarray([b[k] for b in bps], dtype=object if k in ("transition", "type_paper", "type_floquet") else float) for k in keys}


def analyse(system, branch, *, K_hill: int | None = None, backbone_points: int = 48, progress=None) -> Analysis:
    """Stability (Hill + monodromy), bifurcation points, backbone and regimes of a branch.

    Arguments:
        system: the `System` the branch was continued for.
        branch: a `Branch` of frequency continuation (ω̄ is its parameter).
        K_hill: harmonics of Hill's matrix (default 2K).
        backbone_points: amplitudes of the backbone above 0.05 rad (plus 6 below).
        progress: optional callable(str) for timing messages.
    Returns an `Analysis` (its `write(out)` writes the CSV files of `hbmjax sweep`).
    """
    say = progress or (lambda m: None)
    b = branch.trim()
    t0 = time.perf_counter()
    st = stability(system, b, K_hill=K_hill)
    say(f"stability of {int(b.n_points)} points (Hill K_Hill={K_hill or default_hill_harmonics(b.hb, system.n_dof)}, monodromy) "
        f"in {time.perf_counter() - t0:.1f} s")
    t0 = time.perf_counter()
    bps = bifurcation_points(system, b, st)
    say(f"{len(bps)} bifurcation points located in {time.perf_counter() - t0:.1f} s")
    cols = branch_columns(b, system)
    mu = np.asarray(st.multipliers)
    cols.update(
        stable=np.asarray(st.stable), stable_hill=np.asarray(st.stable_hill), agree=np.asarray(st.agree),
        mu1_re=mu[:, 0].real, mu1_im=mu[:, 0].imag, mu2_re=mu[:, 1].real, mu2_im=mu[:, 1].imag,
        E_d=np.asarray(st.E_d), E_max=np.asarray(st.E_max), E_d_phys=np.asarray(st.E_d_phys), E_max_phys=np.asarray(st.E_max_phys),
    )
    t0 = time.perf_counter()
    amax = max(float(np.max(cols["max_abs"])), 0.06)
    A = np.concatenate([np.geomspace(0.01, 0.045, 6), np.linspace(0.05, 1.05 * amax, backbone_points)])
    bb = backbone(system, A, hb=b.hb)
    reg = resonance_regimes(cols["wbar"], cols["rms"], bb["wbar"], bb["rms"], float(system.zeta))
    cols["regime"] = reg["regime"]
    say(f"backbone ({int(bb['converged'].sum())} points) and regimes in {time.perf_counter() - t0:.1f} s: "
        f"wbar_1 = {reg['wbar_1']:.4f}, wbar_2 = {reg['wbar_2']:.4f}")
    w = travel_warning(b, system)
    warnings = tuple(x for x in (w, *regime_warnings(bb, reg, (float(cols["wbar"].min()), float(cols["wbar"].max())))) if x)
    return Analysis(branch=b, stability=st, bifurcations=tuple(bps), backbone=bb, regimes=reg, columns=cols, warnings=warnings)


def regime_warnings(bb: dict, reg: dict, wbar_range: tuple[float, float]) -> list[str]:
    """Why the regimes of a branch are missing, if they are: the backbone that stopped short
    (how far it got, how far it was asked to go) and a crossing ω̄_1 or ω̄_2 that the branch's
    range does not contain. [] where both crossings were found."""
    out = []
    conv = np.asarray(bb["converged"])
    A = np.asarray(bb["amplitude"])
    if not conv.all():
        k = int(conv.sum())
        last = f"A = {A[k - 1]:.3g} rad, wbar = {bb['wbar'][k - 1]:.4g}" if k else "its first amplitude"
        out.append(f"warning: the backbone stopped after {k} of {A.size} amplitudes (last converged: {last}; "
                   f"asked up to A = {A[-1]:.3g} rad): the conservative system has no periodic orbit continued from "
                   "there at this discretisation")
    missing = [name for name in ("wbar_1", "wbar_2") if not np.isfinite(reg[name])]
    if missing:
        out.append(f"warning: regimes not classified ('none'): the branch over wbar {wbar_range[0]:.4g}..{wbar_range[1]:.4g} "
                   f"does not cross the backbone shifted by -zeta / +zeta ({', '.join(missing)} not found)"
                   + ("; the backbone stopped short (above)" if not conv.all() else "; widen the frequency range"))
    return out

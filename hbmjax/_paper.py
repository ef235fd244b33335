"""`hbmjax paper`: the paper's figures (docs/model.md §9) with the data behind each, and a report.

Each stage prints progress; each figure is `figNNx.png` with `figNNx.csv` beside it.
Figures 11 and 13 overlay the HBM branch on time-domain up-sweep bifurcation diagrams.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ._analysis import analyse, bifurcation_columns, travel_warning
from ._clutch import paper_clutch
from ._continuation import continuation
from ._explore import explore
from ._io import save_figure, write_csv, write_json, write_text
from ._plots import plot_diagram, plot_response, plot_torque, plt, torque_profiles
from ._residual import HarmonicBalance
from ._stability import monodromy_verdict, stability
from ._system import paper_system
from ._timedomain import bifurcation_diagram

ZETAS = (0.03, 0.05, 0.1)


def paper_config(quick: bool) -> dict:
    """Discretisation and ranges (full run, or --quick for CI)."""
    if quick:
        return dict(K=12, N_t=1024, K_hill=24, K_hill_low=12, wmin=0.2, wmax=2.5, ds_max=0.05, backbone_points=24,
                    td_n=10, td_transient=100, td_keep=16, td_lyap=30, fig11=(0.262, 0.35), fig13=(0.96, 1.05),
                    explore=dict(wbar=(1.16, 1.24), K=10, N_t=512, grid=0.04, starts=16, guesses=0, max_period=3))
    return dict(K=25, N_t=4096, K_hill=50, K_hill_low=25, wmin=0.2, wmax=2.5, ds_max=0.02, backbone_points=60,
                td_n=24, td_transient=150, td_keep=40, td_lyap=60, fig11=(0.26, 0.36), fig13=(0.95, 1.06),
                explore=dict(wbar=(0.2, 2.5), K=25, N_t=4096, grid=0.05, starts=16, guesses=8, max_period=6))


def _bp_markers(ax, bps):
    sn = [b for b in bps if b["type_paper"] == "saddle-node"]
    ot = [b for b in bps if b["type_paper"] != "saddle-node"]
    ax.plot([b["wbar"] for b in sn], [b["rms"] for b in sn], "s", mfc="none", mec="r", ms=8, mew=1.3, label="saddle-node point", zorder=5)
    ax.plot([b["wbar"] for b in ot], [b["rms"] for b in ot], "o", mfc="none", mec="g", ms=8, mew=1.3, label="other bifurcation point", zorder=5)


def _bp_figure(cols, bps, title, xlim=None, show_unstable=True):
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ax.plot(cols["wbar"], cols["rms"], "k-", lw=0.9, label="HBM solutions")
    if show_unstable:
        u = ~np.asarray(cols["stable"], bool)
        ax.plot(cols["wbar"][u], cols["rms"][u], "+", color="b", ms=5, label="unstable")
    _bp_markers(ax, bps)
    _zoom(ax, cols, xlim)
    ax.set_xlabel(r"$\bar\omega = \omega/\omega_n$")
    ax.set_ylabel(r"RMS of $\theta$ (rad)")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _zoom(ax, cols, xlim):
    if xlim is None:
        return
    ax.set_xlim(*xlim)
    m = (cols["wbar"] >= xlim[0]) & (cols["wbar"] <= xlim[1])
    if np.any(m):
        lo, hi = float(np.min(cols["rms"][m])), float(np.max(cols["rms"][m]))
        pad = 0.08 * max(hi - lo, 1e-3)
        ax.set_ylim(lo - pad, hi + pad)


def _indicator_figure(cols, key_a, key_b, label, title, xlim=None, unit=""):
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    ax.plot(cols["wbar"], cols[key_a], "k.-", ms=3, lw=0.7, label=f"{label}, K_Hill = {cols['_K_hill']}")
    ax.plot(cols["wbar"], cols[key_b], ".--", color="0.5", ms=3, lw=0.7, label=f"{label}, K_Hill = {cols['_K_hill_low']}")
    if xlim:
        ax.set_xlim(*xlim)
    ax.set_xlabel(r"$\bar\omega = \omega/\omega_n$")
    ax.set_ylabel(label + unit)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _windows(wbar, stable):
    """Contiguous unstable index runs [(i0, i1), ...] (inclusive)."""
    out, i = [], 0
    u = ~np.asarray(stable, bool)
    while i < len(u):
        if u[i]:
            j = i
            while j + 1 < len(u) and u[j + 1]:
                j += 1
            out.append((i, j))
            i = j + 1
        else:
            i += 1
    return out


def run_paper(out: Path, *, quick: bool = False, progress=print, system=None, system_file: dict | None = None) -> int:
    """Every figure of the paper and report.md into folder `out`; returns 0.

    Arguments:
        quick: coarser grids (CI). progress: callable(str) for progress lines.
        system: a 1-DOF `System` with a `Clutch` nonlinearity (default: the paper system);
            system_file: its file record {path, sha256, content} for config.json and the report.
    """
    from ._clutch import Clutch

    t_start = time.perf_counter()
    cfg = paper_config(quick)
    if system is not None and (system.n_dof != 1 or not isinstance(system.nonlinearity, Clutch)):
        raise ValueError(f"hbmjax paper --system: the paper's figures are for a 1-DOF clutch system; this one has {system.n_dof} DOF "
                         f"and a {type(system.nonlinearity).__name__} nonlinearity (use hbmjax sweep / timedomain for it)")
    if system is None:
        what = ("Paper system: Tables 1-2, I_f = 0.138 kg m^2, c_f = 1.59 N m s/rad (zeta = 0.0499), T_D = T_m, no preload "
                "(not published; docs/model.md §1).")
    else:
        what = (f"System file {system_file['path']} (sha256 {system_file['sha256'][:16]}), zeta = {float(system.zeta):.4f}: "
                "the paper's pipeline run on it." if system_file else "A user system: the paper's pipeline run on it.")
    rep = ["# hbmjax paper: Yoon & Kim (2022) reproduced", ""]
    rep += [
        f"Mode: {'--quick' if quick else 'full'}. {what}",
        "",
        "## Configuration",
        "",
        "| figures | eta | K | N_t | K_Hill (E_d, E_max at a second K) | range of wbar |",
        "|---|---|---|---|---|---|",
        f"| 4, 7-10, 12 | 1 | {cfg['K']} | {cfg['N_t']} | {cfg['K_hill']} ({cfg['K_hill_low']}) | {cfg['wmin']}-{cfg['wmax']} |",
        f"| 5a (zeta = 0.03, 0.1) | 1 | {cfg['K']} | {cfg['N_t']} | - | {cfg['wmin']}-{cfg['wmax']} |",
        "",
        "Stability flag: monodromy matrix (4th-order Magnus, 4 N_t intervals); Hill's method (the paper's) "
        "gives `stable_hill`; bifurcation types from the multipliers. All sweeps are up-sweeps.",
        "",
    ]
    # Fig. 2
    progress("fig02: clutch torque profiles")
    data = torque_profiles(paper_clutch() if system is None else system.nonlinearity)
    for panel, keys in dict(a=("theta", "T_C_loading", "T_C_unloading"), b=("theta", "T_S"), c=("theta", "T_H_loading", "T_H_unloading"),
                            d=("theta", "T_SPr")).items():
        write_csv(out / f"fig02{panel}.csv", {k: data[k] for k in keys})
        save_figure(plot_torque(data, panel), out / f"fig02{panel}.png")

    # the zeta = 0.05 branch and its analysis
    hb = HarmonicBalance(harmonics=cfg["K"], samples=cfg["N_t"], eta=1)
    system = paper_system() if system is None else system
    progress(f"fig04: up-sweep continuation, K={hb.K}, N_t={hb.N_t}")
    t0 = time.perf_counter()
    br = continuation(system, cfg["wmin"], cfg["wmax"], hb=hb, ds_max=cfg["ds_max"]).trim()
    progress(f"  {int(br.n_points)} points, {br.message} ({time.perf_counter() - t0:.1f} s)")
    res = analyse(system, br, K_hill=cfg["K_hill"], backbone_points=cfg["backbone_points"], progress=lambda m: progress("  " + m))
    cols, bps, bb, reg = res.columns, list(res.bifurcations), res.backbone, res.regimes
    low = stability(system, br, K_hill=cfg["K_hill_low"])
    cols["E_d_lowK"], cols["E_max_lowK"] = np.asarray(low.E_d), np.asarray(low.E_max)
    for b in bps:
        b["regime"] = "super-harmonic" if b["wbar"] < reg["wbar_1"] else ("primary" if b["wbar"] <= reg["wbar_2"] else "sub-harmonic")
    w1, w2 = reg["wbar_1"], reg["wbar_2"]
    # the sub-harmonic area starts a little above wbar_2, so the tail of the primary resonance
    # just above it does not set the vertical scale of the zooms
    sup, sub = (cfg["wmin"], w1), (w2 + 0.02, cfg["wmax"])

    write_csv(out / "fig04a.csv", cols)
    save_figure(plot_response(cols["wbar"], cols["rms"], stable=cols["stable"], title="Fig. 4a: RMS response, up-sweep"), out / "fig04a.png")
    for p, rng, name in (("b", sup, "super-harmonic"), ("c", sub, "sub-harmonic")):
        m = (cols["wbar"] >= rng[0]) & (cols["wbar"] <= rng[1])
        write_csv(out / f"fig04{p}.csv", {k: v[m] for k, v in cols.items()})
        fig = plot_response(cols["wbar"], cols["rms"], stable=cols["stable"], title=f"Fig. 4{p}: {name} response area")
        _zoom(fig.axes[0], cols, rng)
        save_figure(fig, out / f"fig04{p}.png")

    # Fig. 5: damping ratios with backbones, and regimes
    progress("fig05: zeta = 0.03, 0.05, 0.1 with backbones")
    fig, ax = plt.subplots(figsize=(6.5, 4.4))
    f5 = dict(curve=[], wbar=[], rms=[])
    ok = bb["converged"]
    for z in ZETAS:
        if abs(z - 0.05) < 1e-12:
            w, r = cols["wbar"], cols["rms"]
        else:
            b2 = continuation(system.with_zeta(z), cfg["wmin"], cfg["wmax"], hb=hb, ds_max=cfg["ds_max"]).trim()
            w, r = np.asarray(b2.wbar), np.asarray(b2.rms())[:, 0]
        ax.plot(w, r, "-", lw=1.0, label=f"HBM, zeta = {z}")
        f5["curve"] += [f"zeta={z}"] * len(w)
        f5["wbar"] += list(w)
        f5["rms"] += list(r)
    zeta = float(system.zeta)
    for lab, shift, sty in (("B", 0.0, "k-"), ("B1 = B - zeta", -zeta, "k--"), ("B2 = B + zeta", zeta, "k:")):
        ax.plot(bb["wbar"][ok] + shift, bb["rms"][ok], sty, lw=1.2, label=lab)
        f5["curve"] += [lab] * int(ok.sum())
        f5["wbar"] += list(bb["wbar"][ok] + shift)
        f5["rms"] += list(bb["rms"][ok])
    ax.set_xlim(cfg["wmin"], cfg["wmax"])
    ax.set_xlabel(r"$\bar\omega$")
    ax.set_ylabel(r"RMS of $\theta$ (rad)")
    ax.set_title("Fig. 5a: damping ratios and backbone curves", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "fig05a.png")
    write_csv(out / "fig05a.csv", {k: np.asarray(v, dtype=object if k == "curve" else float) for k, v in f5.items()})
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    colors = {"super-harmonic": "tab:blue", "primary": "tab:red", "sub-harmonic": "tab:green"}
    for lab, num in (("super-harmonic", "(2)"), ("primary", "(1)"), ("sub-harmonic", "(3)")):
        m = cols["regime"] == lab
        ax.plot(cols["wbar"][m], cols["rms"][m], ".", color=colors[lab], ms=3, label=f"{num} {lab}")
    ax.plot(bb["wbar"][ok] - zeta, bb["rms"][ok], "k--", lw=0.9, label=r"$B_{\bar\omega 1}$")
    ax.plot(bb["wbar"][ok] + zeta, bb["rms"][ok], "k:", lw=0.9, label=r"$B_{\bar\omega 2}$")
    for (wv, name), yf, ha in (((w1, r"$\bar\omega_1$"), 0.55, "right"), ((w2, r"$\bar\omega_2$"), 0.45, "left")):
        ax.axvline(wv, color="0.4", lw=0.8)
        ax.text(wv, ax.get_ylim()[1] * yf, f" {name} = {wv:.3f} ", fontsize=8, va="top", ha=ha)
    ax.set_xlim(cfg["wmin"], cfg["wmax"])
    ax.set_xlabel(r"$\bar\omega$")
    ax.set_ylabel(r"RMS of $\theta$ (rad)")
    ax.set_title("Fig. 5b: resonance regimes (zeta = 0.05)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    save_figure(fig, out / "fig05b.png")
    write_csv(out / "fig05b.csv", dict(wbar=cols["wbar"], rms=cols["rms"], regime=cols["regime"]))

    # Figs. 7-8: bifurcation points
    progress("fig07/08: bifurcation points")
    bcols = bifurcation_columns(bps)
    bcols["regime"] = np.asarray([b["regime"] for b in bps], dtype=object)
    write_csv(out / "bifurcations.csv", bcols)
    write_csv(out / "fig07a.csv", bcols)
    save_figure(_bp_figure(cols, bps, "Fig. 7a: bifurcation points", show_unstable=False), out / "fig07a.png")
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    for key, mk, lab in (("delta_phi", "o", "secant (paper)"), ("delta_phi_tangent", "x", "tangent at located BP")):
        v = np.degrees(np.maximum(np.asarray(bcols[key], float), 1e-12))
        ax.semilogy(bcols["wbar"], v, mk, mfc="none", label=lab)
    ax.axhline(1.0, color="r", lw=0.8, ls="--", label=r"$\varepsilon_\varphi$ = 1°")
    ax.set_xlabel(r"$\bar\omega$ of the bifurcation point")
    ax.set_ylabel(r"$\Delta\varphi = |90° - |\varphi||$ (deg)")
    ax.set_title("Fig. 7b: angle index of the bifurcation points", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / "fig07b.png")
    write_csv(out / "fig07b.csv", {k: bcols[k] for k in ("wbar", "delta_phi", "delta_phi_tangent", "type_paper")})
    for p, lab, rng in (("a", "primary", (w1, w2)), ("b", "super-harmonic", sup), ("c", "sub-harmonic", sub)):
        lo, hi = rng
        pad = 0.1 * (hi - lo)
        # every point the panel draws is marked and listed, also one of the next regime inside the
        # padding (the primary resonance's jump-down fold lies just past wbar_2)
        inside = lambda w: lo - pad <= w <= hi + pad
        sel = [b for b in bps if inside(b["wbar"])]
        save_figure(_bp_figure(cols, sel, f"Fig. 8{p}: bifurcation points, {lab} regime", xlim=(lo - pad, hi + pad)), out / f"fig08{p}.png")
        m = np.asarray([inside(w) for w in bcols["wbar"]], bool)
        write_csv(out / f"fig08{p}.csv", {k: np.asarray(v)[m] for k, v in bcols.items()})

    # Figs. 9, 10, 12: eigenvalue indicators
    progress("fig09/10/12: E_d and E_max")
    cols["_K_hill"], cols["_K_hill_low"] = cfg["K_hill"], cfg["K_hill_low"]
    ecols = dict(wbar=cols["wbar"], E_d=cols["E_d"], E_max=cols["E_max"], E_d_lowK=cols["E_d_lowK"], E_max_lowK=cols["E_max_lowK"],
                 E_d_phys=cols["E_d_phys"], E_max_phys=cols["E_max_phys"], stable=cols["stable"])
    save_figure(_indicator_figure(cols, "E_d", "E_d_lowK", r"$E_d$", "Fig. 9a: E_d over the whole Hill spectrum"), out / "fig09a.png")
    save_figure(_indicator_figure(cols, "E_max", "E_max_lowK", r"$E_{max}$", "Fig. 9b: E_max", unit=" (1/s)"), out / "fig09b.png")
    write_csv(out / "fig09a.csv", ecols)
    write_csv(out / "fig09b.csv", ecols)
    for num, rng, name in (("10", sup, "super-harmonic"), ("12", sub, "sub-harmonic")):
        m = (cols["wbar"] >= rng[0]) & (cols["wbar"] <= rng[1])
        sel = [b for b in bps if b["regime"] == name]
        save_figure(_bp_figure(cols, sel, f"Fig. {num}a: bifurcation points, {name} area", xlim=rng), out / f"fig{num}a.png")
        save_figure(_indicator_figure(cols, "E_d", "E_d_lowK", r"$E_d$", f"Fig. {num}b: E_d, {name} area", xlim=rng), out / f"fig{num}b.png")
        save_figure(_indicator_figure(cols, "E_max", "E_max_lowK", r"$E_{max}$", f"Fig. {num}c: E_max, {name} area", xlim=rng, unit=" (1/s)"), out / f"fig{num}c.png")
        sub_cols = {k: v[m] for k, v in ecols.items()}
        sub_cols["rms"] = cols["rms"][m]
        for p in "abc":
            write_csv(out / f"fig{num}{p}.csv", sub_cols)
    del cols["_K_hill"], cols["_K_hill_low"]
    write_csv(out / "branch.csv", cols)

    # Figs. 11, 13: time-domain up-sweeps against the HBM branch
    td = {}
    for num, rng, name in (("11", cfg["fig11"], "super-harmonic"), ("13", cfg["fig13"], "sub-harmonic")):
        progress(f"fig{num}: time-domain up-sweep, wbar {rng[0]}..{rng[1]}, {cfg['td_n']} frequencies")
        t0 = time.perf_counter()
        d = bifurcation_diagram(system, np.linspace(*rng, cfg["td_n"]), mode="sweep", transient=cfg["td_transient"], keep=cfg["td_keep"],
                                lyapunov_periods=cfg["td_lyap"], progress=lambda m: progress("  " + m))
        progress(f"  {time.perf_counter() - t0:.1f} s")
        td[num] = d
        k = d["rms"].shape[1]
        write_csv(out / f"fig{num}.csv", dict(wbar=np.repeat(d["wbar"], k), k=np.tile(np.arange(k), len(d["wbar"])),
                                              theta=d["poincare"][:, :, 0].ravel(), thetadot=d["poincare"][:, :, 1].ravel(), rms_period=d["rms"].ravel(),
                                              period=np.repeat(d["period"], k), lyapunov=np.repeat(d["lyapunov"], k)))
        hw, hr, hs = _dense_branch(system, br, hb, rng)
        save_figure(plot_diagram(d, hw, hr, hs, xlim=rng,
                                 title=f"Fig. {num}: HBM and time-domain bifurcation diagram, {name} area"), out / f"fig{num}.png")
    td_all = {k: np.concatenate([td["11"][k], td["13"][k]]) for k in ("wbar", "period", "lyapunov")}

    # report
    w = travel_warning(br, system)
    i_pk = int(np.argmax(cols["rms"]))
    rep += ["## Frequency response (Fig. 4)", "",
            f"- {int(br.n_points)} continuation points; branch status: {br.message}.",
            f"- Peak RMS {cols['rms'][i_pk]:.4f} rad at wbar = {cols['wbar'][i_pk]:.4f}; max|theta| = {cols['max_abs'].max():.3f} rad.",
            f"- Resonance regimes (Eqs. 22-24, zeta = {zeta:.4f}): wbar_1 = {w1:.4f}, wbar_2 = {w2:.4f}.",
            f"- Hill (K_Hill = {cfg['K_hill']}) and monodromy disagree on the stability of {int(np.sum(~cols['agree']))} of {len(cols['agree'])} points."]
    if w:
        rep += [f"- {w}"]
    rep += ["", "## Bifurcation points (Figs. 7-8; `bifurcations.csv`)", "",
            "| wbar | RMS (rad) | transition | delta_phi (deg, secant) | delta_phi (deg, tangent) | paper type (Table 3) | Floquet type | regime |",
            "|---|---|---|---|---|---|---|---|"]
    for b in bps:
        rep.append(f"| {b['wbar']:.5f} | {b['rms']:.5f} | {b['transition']} | {np.degrees(b['delta_phi']):.3g} | "
                   f"{np.degrees(b['delta_phi_tangent']):.3g} | {b['type_paper']} | {b['type_floquet']} | {b['regime']} |")
    rep += ["", "## Unstable windows and eigenvalue indicators (Figs. 9, 10, 12)", "",
            f"E_d, E_max over the whole Hill spectrum at K_Hill = {cfg['K_hill']} and, in brackets, {cfg['K_hill_low']}; "
            "E_d_phys over the 2 physical exponents. One unstable exponent puts all its ~2K+1 Hill copies at Re > 0, so "
            "E_d over the whole spectrum is about 1/2 - O(1/K) wherever a point is unstable (docs/model.md §5).", "",
            "| window (wbar) | points | regime | E_d range | E_max range (1/s) | E_d_phys | time domain |", "|---|---|---|---|---|---|---|"]
    for i0, i1 in _windows(cols["wbar"], cols["stable"]):
        sl = slice(i0, i1 + 1)
        regs = ", ".join(sorted(set(cols["regime"][sl])))
        # the window lies between the stable neighbours of its first and last unstable points
        lo_w, hi_w = sorted((cols["wbar"][max(i0 - 1, 0)], cols["wbar"][min(i1 + 1, len(cols["wbar"]) - 1)]))
        m = (td_all["wbar"] >= lo_w) & (td_all["wbar"] <= hi_w)
        if np.any(m):
            per = ", ".join(str(int(v)) if v else "none<=16" for v in sorted(set(td_all["period"][m])))
            tds = f"periods {per}; max Lyapunov {np.nanmax(td_all['lyapunov'][m]):.2f} 1/s ({int(m.sum())} freq.)"
        else:
            tds = "outside the diagram ranges"
        rep.append(
            f"| {min(cols['wbar'][i0], cols['wbar'][i1]):.4f}-{max(cols['wbar'][i0], cols['wbar'][i1]):.4f} | {i1 - i0 + 1} | {regs} | {cols['E_d'][sl].min():.3f}-{cols['E_d'][sl].max():.3f} "
            f"({cols['E_d_lowK'][sl].min():.3f}-{cols['E_d_lowK'][sl].max():.3f}) | {cols['E_max'][sl].min():.3g}-{cols['E_max'][sl].max():.3g} "
            f"({cols['E_max_lowK'][sl].min():.3g}-{cols['E_max_lowK'][sl].max():.3g}) | {cols['E_d_phys'][sl].max():.2f} | {tds} |")
    folds = [b for b in bps if b["type_floquet"] == "saddle-node"]
    n_sec = sum(b["type_paper"] == "saddle-node" for b in folds)
    n_tan = sum(b["type_paper_tangent"] == "saddle-node" for b in folds)
    n_pd = sum(b["type_floquet"] == "period-doubling" for b in bps)
    n_pd_other = sum(b["type_floquet"] == "period-doubling" and b["type_paper"] != "saddle-node" for b in bps)
    rep += ["", "## Comparison with the paper", "",
            f"- {len(folds)} of {len(bps)} BPs are folds (Floquet: real multiplier through +1 where the tangent's wbar component "
            f"vanishes); the paper's angle test (Table 3, Delta phi < 1 deg) calls {n_tan} of them saddle-node from the tangent at "
            f"the located point, but only {n_sec} from the secant between stored points (the paper's way): the secant's angle "
            "depends on the continuation step, so the paper's test misses folds unless the step is small there.",
            f"- The other {n_pd} BPs are period doublings (multiplier through -1, located with |1 + mu| < 1e-6); Table 3 puts "
            f"{n_pd_other} of them in 'other' (STU) or 'stable' (UTS), as the paper does for its non-saddle-node BPs.",
            "- No Neimark-Sacker point: det(Phi) < 1 for this dissipative 1-DOF model (docs/model.md §6), confirmed at every point.",
            "- The paper's E_d thresholds (0.45 between its regimes (B) and (D)) sit inside the truncation effect: over the whole "
            "spectrum E_d of an unstable point is close to 1/2 at any K, and changes with K_Hill (compare the two K above).",
            f"- Time domain (Figs. 11, 13; Dopri8 up-sweeps, end state carried over, period 0 = none of 1..16): "
            f"periods found {sorted(set(int(v) for v in td_all['period']))}; positive Lyapunov exponents (chaos) at "
            f"{', '.join(f'{w:.3f}' for w in td_all['wbar'][td_all['lyapunov'] > 0.05]) or 'no frequency'} "
            "(wbar). The paper reports period-doubling cascades and chaos in its regimes (B) and (D); compare the windows above.", ""]
    rep += _families_section(system, cfg["explore"], out, progress)
    write_json(out / "config.json", dict(command="paper", quick=quick, config=cfg, **({"system_file": system_file} if system_file else {})))
    rep += [f"Total run time: {time.perf_counter() - t_start:.1f} s.", ""]
    write_text(out / "report.md", "\n".join(rep))
    progress(f"wrote {out} ({time.perf_counter() - t_start:.1f} s)")
    return 0


def _dense_branch(system, br, hb, rng):
    """The HBM branch over a figure's window rng with a hundredth of its width as the largest
    step (the sweep's stored points lie up to ds_max apart: 4 in the window 0.984-1.041 of the
    quick run), from the sweep's orbit where it enters the window; (wbar, rms, stable) by the
    monodromy the detection stores."""
    lo, hi = rng
    w = np.asarray(br.wbar)
    i = int(np.argmax(w >= lo)) if np.any(w >= lo) else 0
    ds_max = (hi - lo) / 100
    b = continuation(system, lo, hi, hb=hb, guess=np.asarray(br.theta_c)[i], ds=ds_max, ds_max=ds_max, ds_min=min(1e-5, ds_max / 10)).trim()
    stable = np.asarray([bool(monodromy_verdict(jnp.asarray(p))["stable"]) for p in np.asarray(b.monodromy)], bool)
    return np.asarray(b.wbar), np.asarray(b.rms())[:, 0], stable


def _families_section(system, ecfg: dict, out: Path, progress) -> list[str]:
    """Report lines on every periodic family `explore` finds (tables and all.png in out/explore/)."""
    lo, hi = ecfg["wbar"]
    progress(f"explore: every periodic family over wbar {lo}..{hi}")
    ex = explore(system, (lo, hi), hb=HarmonicBalance(harmonics=ecfg["K"], samples=ecfg["N_t"]), grid=ecfg["grid"],
                 starts=ecfg["starts"], guesses=ecfg["guesses"], max_period=ecfg["max_period"], progress=progress)
    (out / "explore").mkdir(exist_ok=True)
    ex.write(out / "explore")
    b = ex.basins
    rep = ["## Periodic families the paper does not show (`explore/`)", "",
           f"`hbmjax explore` over wbar {lo}-{hi}, periods 1-{ecfg['max_period']}: time-domain multistart ({ecfg['starts']} initial states every {ecfg['grid']} in wbar) "
           + (f"and deflated Newton ({ecfg['guesses']} guesses per period, two rounds)" if ecfg["guesses"] else "(deflated Newton off)")
           + f"; {ex.effort['seconds']:.0f} s. The paper follows the period-1 branch and what its period doublings start; every "
           "family below other than the main branch is one it does not show. Basin share: the fraction of the initial states at a "
           "frequency that settle on the family (its largest over the frequencies).", "",
           "| family | period | kind | wbar range | stable in wbar | RMS range (rad) | largest basin share |", "|---|---|---|---|---|---|---|"]
    for f in ex.families:
        rs = ", ".join(f"{a:.4f}-{c:.4f}" for a, c in f.stable_ranges()) or "nowhere"
        share = b["share"][b["family_id"] == f.family_id]
        rep.append(f"| {f.family_id} | {f.eta} | {f.kind} | {f.wbar.min():.4f}-{f.wbar.max():.4f} | "
                   f"{rs} | {f.rms.min():.4f}-{f.rms.max():.4f} | "
                   f"{(f'{share.max():.2f}' if len(share) else '0 (unstable, or not reached)')} |")
    none = float(np.mean(ex.attractors["period"] == 0)) if len(ex.attractors["period"]) else 0.0
    rep += ["", f"{none:.0%} of the time-domain runs settled on no period up to {ecfg['max_period']} (quasi-periodic, chaotic or slow).", ""]
    return rep

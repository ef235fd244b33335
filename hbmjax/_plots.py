"""Figures in the style of the paper's (keys as in its captions). Matplotlib, Agg backend."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ._clutch import Clutch  # noqa: E402


def torque_profiles(clutch: Clutch, *, theta_min=-0.25, theta_max=0.45, n=2001, omega_loop=20.0):
    """Data of Fig. 2: angle grid (rad) and T_C (loading/unloading), T_S, T_H (±θ̇), T_SPr (Nm).

    The hysteresis branches are evaluated at θ̇ = ±omega_loop rad/s (|σ_H θ̇| = 2 at the paper's
    σ_H = 0.1, so tanh ≈ ±0.96: the loop at near-saturated friction)."""
    th = np.linspace(theta_min, theta_max, n)
    thj = np.asarray(th)
    v = float(omega_loop)
    th1 = thj - float(clutch.phi_pr)
    return dict(
        theta=th,
        T_C_loading=np.asarray(clutch(thj, v + 0 * thj)),
        T_C_unloading=np.asarray(clutch(thj, -v + 0 * thj)),
        T_S=np.asarray(clutch.T_S(th1)),
        T_H_loading=np.asarray(clutch.T_H(th1, v + 0 * thj)),
        T_H_unloading=np.asarray(clutch.T_H(th1, -v + 0 * thj)),
        T_SPr=np.asarray(clutch.T_SPr(th1)),
    )


def _finish(ax, xlabel, ylabel, title=None, legend=True):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(fontsize=8, loc="best")


def plot_torque(data: dict, panel: str):
    """One panel of Fig. 2: 'a' total T_C with hysteresis loop, 'b' T_S, 'c' T_H, 'd' T_SPr."""
    fig, ax = plt.subplots(figsize=(5.5, 4))
    th = data["theta"]
    if panel == "a":
        ax.plot(th, data["T_C_loading"], "k-", lw=1.2, label=r"$T_C$, $\dot\theta>0$")
        ax.plot(th, data["T_C_unloading"], "r--", lw=1.2, label=r"$T_C$, $\dot\theta<0$")
        _finish(ax, r"$\theta$ (rad)", r"$T_C$ (Nm)", "(a) clutch torque with hysteresis")
    elif panel == "b":
        ax.plot(th, data["T_S"], "k-", lw=1.2, label=r"$T_S$")
        _finish(ax, r"$\theta$ (rad)", r"$T_S$ (Nm)", "(b) multistage spring torque, Eqs. (1)-(3)")
    elif panel == "c":
        ax.plot(th, data["T_H_loading"], "k-", lw=1.2, label=r"$T_H$, $\dot\theta>0$")
        ax.plot(th, data["T_H_unloading"], "r--", lw=1.2, label=r"$T_H$, $\dot\theta<0$")
        _finish(ax, r"$\theta$ (rad)", r"$T_H$ (Nm)", "(c) hysteresis torque, Eqs. (4)-(6)")
    elif panel == "d":
        ax.plot(th, data["T_SPr"], "k-", lw=1.2, label=r"$T_{SPr}$")
        flat = np.allclose(data["T_SPr"], data["T_SPr"][0])
        _finish(ax, r"$\theta$ (rad)", r"$T_{SPr}$ (Nm)", "(d) preload torque, Eq. (7)" + (" (T_Pr1 = T_Pr2 = 0: not published)" if flat else ""))
    else:
        raise ValueError(f"panel must be one of 'a', 'b', 'c', 'd', got {panel!r}")
    fig.tight_layout()
    return fig


def plot_response(wbar, rms, *, stable=None, title=None, xlim=None, ylim=None):
    """RMS frequency response (Fig. 4 key: red open circle stable, blue plus unstable).
    Without stability information the branch is drawn as a black line."""
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    wbar, rms = np.asarray(wbar), np.asarray(rms)
    if stable is None:
        ax.plot(wbar, rms, "k-", lw=1.0, label="HBM solution")
    else:
        stable = np.asarray(stable, bool)
        ax.plot(wbar, rms, "-", color="0.75", lw=0.6, zorder=1)
        ax.plot(wbar[stable], rms[stable], "o", mfc="none", mec="r", ms=4, lw=0.8, label="stable")
        ax.plot(wbar[~stable], rms[~stable], "+", color="b", ms=5, label="unstable")
    if xlim:
        ax.set_xlim(*xlim)
    if ylim:
        ax.set_ylim(*ylim)
    _finish(ax, r"$\bar\omega = \omega/\omega_n$", r"RMS of $\theta$ (rad)", title)
    fig.tight_layout()
    return fig


def plot_response_ndof(cols: dict, *, title=None):
    """The frequency response of an n-DOF driveline from `branch_columns`: top, the alternating
    RMS (about the mean) of each DOF; bottom, that of the twist across each clutch (rad).
    Stable solid, unstable points marked with a plus (where `stable` is given)."""
    ac = [k for k in cols if k.startswith("rms_ac")]  # DOF order, as `branch_columns` writes them
    tw = [k for k in cols if k.startswith("twist_ac_")]
    fig, axes = plt.subplots(2 if tw else 1, 1, figsize=(6.5, 6.4 if tw else 4.2), sharex=True, squeeze=False)
    w = np.asarray(cols["wbar"])
    unstable = ~np.asarray(cols["stable"], bool) if "stable" in cols else np.zeros(len(w), bool)
    for ax, keys, label in ((axes[0, 0], ac, "DOF"), (axes[-1, 0], tw, "clutch")):
        for i, k in enumerate(keys):
            y = np.asarray(cols[k], float)
            ax.plot(w, y, "-", color=f"C{i}", lw=1.0, label=f"{label} {i + 1}")
            if unstable.any():
                ax.plot(w[unstable], y[unstable], "+", color=f"C{i}", ms=5, label="unstable" if i == 0 else None)
        if ax is axes[0, 0]:
            _finish(ax, "" if tw else r"$\bar\omega = \omega/\omega_{ref}$", "RMS of q about its mean (rad)", title)
    if tw:
        _finish(axes[-1, 0], r"$\bar\omega = \omega/\omega_{ref}$", "RMS twist about its mean (rad)")
    fig.tight_layout()
    return fig


def plot_diagram(d: dict, wbar_hbm, rms_hbm, stable_hbm, *, title=None, xlim=None):
    """Figs. 11/13 key: black line HBM stable, red plus HBM unstable, blue filled circles the
    time-domain per-period RMS of every kept period."""
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    w = np.repeat(d["wbar"], d["rms"].shape[1])
    ax.plot(w, d["rms"].ravel(), "o", color="b", ms=2.0, label="time domain (per-period RMS)", zorder=3)
    wbar_hbm, rms_hbm, stable_hbm = np.asarray(wbar_hbm), np.asarray(rms_hbm), np.asarray(stable_hbm, bool)
    ys = np.where(stable_hbm, rms_hbm, np.nan)
    ax.plot(wbar_hbm, ys, "k-", lw=1.2, label="HBM, stable")
    ax.plot(wbar_hbm[~stable_hbm], rms_hbm[~stable_hbm], "+", color="r", ms=5, label="HBM, unstable")
    if xlim:
        ax.set_xlim(*xlim)
        m = (wbar_hbm >= xlim[0]) & (wbar_hbm <= xlim[1])
        vals = np.concatenate([d["rms"].ravel(), rms_hbm[m]])
        lo, hi = float(np.nanmin(vals)), float(np.nanmax(vals))
        pad = 0.08 * max(hi - lo, 1e-3)
        ax.set_ylim(lo - pad, hi + pad)
    _finish(ax, r"$\bar\omega = \omega/\omega_n$", r"RMS of $\theta$ (rad)", title)
    fig.tight_layout()
    return fig

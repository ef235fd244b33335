"""`hbmjax paper`: the paper's figures (SPEC §9) with the data behind each, and a report.

Each stage prints progress; each figure is `figNNx.png` with `figNNx.csv` beside it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ._cli import branch_columns, travel_warning
from ._clutch import paper_clutch
from ._continuation import continuation
from ._io import save_figure, write_csv, write_json, write_text
from ._plots import plot_response, plot_torque, torque_profiles
from ._residual import HarmonicBalance
from ._system import paper_system


def paper_config(quick: bool) -> dict:
    """Discretisation and ranges of each figure (full run, or --quick for CI)."""
    if quick:
        return dict(K=15, N_t=1024, wmin=0.2, wmax=2.5, ds_max=0.05)
    return dict(K=20, N_t=2048, wmin=0.2, wmax=2.5, ds_max=0.02)


def run_paper(out: Path, *, quick: bool = False, progress=print) -> int:
    t_start = time.perf_counter()
    cfg = paper_config(quick)
    report = ["# hbmjax paper: Yoon & Kim (2022) reproduced", ""]
    report += [
        f"Mode: {'--quick' if quick else 'full'}. Paper system (Tables 1-2, I_f = 0.138 kg m^2, c_f = 1.59 N m s/rad, "
        "zeta = 0.0499, T_D = T_m, no preload).",
        "",
        "## Configuration",
        "",
        "| figure | eta | K | N_t | range of wbar |",
        "|---|---|---|---|---|",
        f"| 4a-c | 1 | {cfg['K']} | {cfg['N_t']} | {cfg['wmin']}-{cfg['wmax']} |",
        "",
    ]

    # Fig. 2: torque profiles.
    progress("fig02: clutch torque profiles")
    data = torque_profiles(paper_clutch())
    for panel, cols in dict(
        a=("theta", "T_C_loading", "T_C_unloading"),
        b=("theta", "T_S"),
        c=("theta", "T_H_loading", "T_H_unloading"),
        d=("theta", "T_SPr"),
    ).items():
        write_csv(out / f"fig02{panel}.csv", {k: data[k] for k in cols})
        save_figure(plot_torque(data, panel), out / f"fig02{panel}.png")

    # Fig. 4: the up-sweep.
    progress(f"fig04: up-sweep continuation, K={cfg['K']}, N_t={cfg['N_t']}")
    system = paper_system()
    hb = HarmonicBalance(harmonics=cfg["K"], samples=cfg["N_t"], eta=1)
    t0 = time.perf_counter()
    br = continuation(system, cfg["wmin"], cfg["wmax"], hb=hb, ds_max=cfg["ds_max"])
    progress(f"  {int(br.n_points)} points, {br.message} ({time.perf_counter() - t0:.1f} s)")
    cols = branch_columns(br)
    write_csv(out / "fig04a.csv", cols)
    save_figure(plot_response(cols["wbar"], cols["rms"], title="Fig. 4a: RMS frequency response, up-sweep"), out / "fig04a.png")
    w = travel_warning(br, system)
    report += ["## Frequency response (Fig. 4)", ""]
    report += [f"- {int(br.n_points)} continuation points; branch status: {br.message}."]
    i_pk = int(np.argmax(cols["rms"]))
    report += [f"- Peak RMS {cols['rms'][i_pk]:.4f} rad at wbar = {cols['wbar'][i_pk]:.4f}; max|theta| = {cols['max_abs'].max():.3f} rad."]
    if w:
        report += [f"- {w}"]
    report += [""]
    write_json(out / "config.json", dict(command="paper", quick=quick, config=cfg))
    report += [f"Total run time: {time.perf_counter() - t_start:.1f} s.", ""]
    write_text(out / "report.md", "\n".join(report))
    progress(f"wrote {out} ({time.perf_counter() - t_start:.1f} s)")
    return 0

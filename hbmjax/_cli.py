"""Command line: `hbmjax sweep`, `explore`, `timedomain`, `batch`, `fit`, `paper`, `map`, `template`; `--system FILE` for any system file.

Bad arguments exit with status 2 and one line on stderr (no traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

try:
    __version__ = version("hbmjax")
except PackageNotFoundError:  # a source tree that was not installed
    __version__ = "unknown"

# Defaults chosen from benchmarks/results/convergence.md (see README, "Choosing K and N_t").
DEFAULT_HARMONICS = 25
DEFAULT_SAMPLES = 4096


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise _UsageError(f"{self.prog}: error: {message}")


def _progress(msg: str) -> None:
    print(f"[hbmjax] {msg}", file=sys.stderr, flush=True)


def _prepare_out(out: str, force: bool) -> Path:
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {out!r} exists and is not a directory")
    if path.exists() and any(path.iterdir()) and not force:
        raise ValueError(f"--out {out!r} already holds files; pass --force to overwrite them, or choose a new folder")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _add_system_arg(p):
    p.add_argument("--system", default=None, metavar="FILE",
                   help="system file (TOML, schema 1; `hbmjax template` writes one); default: the paper system")


def _add_model_args(p):
    _add_system_arg(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--zeta", type=float, help="damping ratio zeta >= 0 (c = 2 zeta I_f omega_n)")
    g.add_argument("--damping", type=float, help="viscous damping c >= 0 in N m s/rad (default 1.59)")
    p.add_argument("--eta", type=int, default=1, help="sub-harmonic index eta >= 1 (default 1)")
    p.add_argument("--harmonics", type=int, default=DEFAULT_HARMONICS, help=f"K, harmonics of omega/eta (default {DEFAULT_HARMONICS})")
    p.add_argument("--samples", type=int, default=DEFAULT_SAMPLES, help=f"N_t, AFT samples per period (default {DEFAULT_SAMPLES})")


def _system_from_args(a):
    """The system of --system FILE (default: the paper system), with --zeta / --damping applied."""
    from ._system import paper_system

    path = getattr(a, "system", None)
    zeta, damping = getattr(a, "zeta", None), getattr(a, "damping", None)
    if path is None:
        if zeta is not None:
            return paper_system(zeta=zeta)
        if damping is not None:
            return paper_system(c=damping)
        return paper_system()
    from ._sysfile import load_system

    system = load_system(path)
    if zeta is not None:
        system = system.with_zeta(zeta)
    if damping is not None:
        system = system.with_damping(damping)
    return system


def _system_record(a) -> dict:
    """params.json entry of --system: {path, sha256, content}, or {} for the paper system."""
    from ._sysfile import file_record

    path = getattr(a, "system", None)
    return dict(system_file=file_record(path)) if path else {}


from ._analysis import analyse  # noqa: E402  (the library layer)


def cmd_sweep(a) -> int:
    from ._continuation import continuation
    from ._io import save_figure, write_json
    from ._plots import plot_response, plot_response_ndof
    from ._residual import HarmonicBalance

    _check_discretisation(a)
    system = _system_from_args(a)
    hb = HarmonicBalance(harmonics=a.harmonics, samples=a.samples, eta=a.eta)
    if not 0 < a.wmin < a.wmax:
        raise ValueError(f"need 0 < --wmin < --wmax, got --wmin {a.wmin}, --wmax {a.wmax}")
    out = _prepare_out(a.out, a.force)
    _progress(f"continuation {a.direction}-sweep wbar {a.wmin}..{a.wmax}, K={hb.K}, N_t={hb.N_t}, eta={hb.eta}")
    t0 = time.perf_counter()
    br = continuation(system, a.wmin, a.wmax, hb=hb, direction=a.direction, max_points=a.max_points, detect=not a.no_detect)
    n = int(br.n_points)
    _progress(f"{n} points in {time.perf_counter() - t0:.1f} s (incl. compilation): {br.message}")
    _need_branch(br, "--wmin" if a.direction == "up" else "--wmax")
    res = analyse(system, br, K_hill=a.hill_harmonics, progress=_progress)
    for w in res.warnings:
        print(w, file=sys.stderr)
    cols = res.columns
    if a.explore:
        from ._explore import explore

        if hb.eta != 1:
            raise ValueError(f"--explore searches every period itself; use it with --eta 1, got --eta {hb.eta}")
        ex = explore(system, (a.wmin, a.wmax), hb=hb, progress=_progress, **_explore_settings(a))
        cols["coexisting"] = np.asarray([";".join(str(p) for p in ex.coexisting(float(w), float(r)))
                                         for w, r in zip(cols["wbar"], cols["rms"])], dtype=object)
        (out / "explore").mkdir(exist_ok=True)
        ex.write(out / "explore")
        for line in _summarise_families(ex):
            print(line)
        others = sorted({p for c in cols["coexisting"] for p in str(c).split(";") if p})
        if others:
            print(f"other stable responses coexist with this branch (periods {', '.join(others)}): see the 'coexisting' column "
                  f"of branch.csv and {out / 'explore' / 'all.png'}", file=sys.stderr)
    res.write(out)
    title = f"RMS frequency response, {a.direction}-sweep (eta={hb.eta}, K={hb.K})"
    if system.n_dof > 1:  # a driveline: the alternating part of each DOF and the twist of each clutch
        fig = plot_response_ndof(cols, title=title)
    else:
        fig = plot_response(cols["wbar"], cols["rms"], stable=cols["stable"], title=title)
    save_figure(fig, out / "branch.png")
    write_json(
        out / "params.json",
        dict(
            command="sweep", wbar_min=a.wmin, wbar_max=a.wmax, direction=a.direction, eta=hb.eta, harmonics=hb.K,
            samples=hb.N_t, zeta=float(system.zeta), damping=float(system.C[0, 0]), system=_describe(system),
            status=int(br.status), message=br.message, n_points=n, **_system_record(a),
        ),
    )
    _progress(f"wrote {out / 'branch.csv'}, bifurcations.csv, backbone.csv, branch.png, params.json")
    if a.strict and int(br.status) != 0:
        print(f"hbmjax sweep: branch did not reach the end: {br.message}", file=sys.stderr)
        return 1
    return 0


DEFAULT_GRID = 0.05  # explore's default spacing in wbar (benchmarks/explore.py: the effort study)

# The allowed values of every numeric option, by its dest: (kind, lo, hi), closed bounds; a float
# option must also be finite. Checked for every command before it computes anything
# (`_check_options`); the commands check what depends on several options (--samples >= 2K + 2,
# --wmin < --wmax, --grid within the range). The upper bounds keep a typo from allocating for
# minutes before failing.
OPTION_LIMITS = dict(
    harmonics=(int, 1, 1000), samples=(int, 4, 2**20), eta=(int, 1, 64), hill_harmonics=(int, 1, 2000),
    max_points=(int, 2, 100_000), max_period=(int, 1, 16), starts=(int, 1, 4096), guesses=(int, 0, 1024),
    grid=(float, 1e-6, 100.0), wmin=(float, 1e-6, 100.0), wmax=(float, 1e-6, 100.0), n=(int, 1, 10_000),
    periods=(int, 0, 1_000_000), keep=(int, 2, 100_000), lyapunov_periods=(int, 0, 1_000_000), chunk=(int, 1, 1024),
    workers=(int, 1, 256), family=(int, 1, 16), threads=(int, 1, 2), max_iter=(int, 1, 100_000), zeta=(float, 0.0, 10.0),
    damping=(float, 0.0, 1e9),
)
FIT_STARTS = (1, 256)  # fit --starts (explore's --starts has OPTION_LIMITS["starts"])


def _check_options(a) -> None:
    """Every numeric option the command has, against `OPTION_LIMITS`, named as typed."""
    from ._validate import check_int

    for dest, (kind, lo, hi) in OPTION_LIMITS.items():
        v = getattr(a, dest, None)
        if v is None or isinstance(v, str):  # absent, or not a number here (batch's --zeta is a list, parsed by the command)
            continue
        if dest == "starts" and a.cmd == "fit":
            lo, hi = FIT_STARTS
        name = "--" + dest.replace("_", "-")
        if kind is int:
            check_int(name, v, lo=lo, hi=hi)
        elif not (np.isfinite(v) and lo <= v <= hi):
            raise ValueError(f"{name} = {v!r} is out of range; allowed [{lo:g}, {hi:g}]")


def _check_discretisation(a) -> None:
    """--harmonics, --samples (and --eta where the command has it), named as typed."""
    from ._validate import check_int

    check_int("--harmonics", a.harmonics, lo=1)
    check_int("--samples", a.samples, lo=2 * a.harmonics + 2)
    if hasattr(a, "eta"):
        check_int("--eta", a.eta, lo=1)


def _need_branch(br, start_option: str) -> None:
    """CommandFailed unless the branch has at least two points (nothing to analyse or draw otherwise)."""
    n = int(br.n_points)
    if n == 0:
        raise CommandFailed(br.message)
    if n == 1:
        raise CommandFailed(f"the branch has only its first point ({br.message}); try another {start_option} "
                            "or a coarser discretisation (--harmonics, --samples)")


def _overlay_steps(wmin: float, wmax: float) -> dict:
    """Step limits of the time-domain overlay's HBM branch: at most a hundredth of the range, the
    smallest step and the detection's resolution below it, so that no derived value is refused."""
    ds_max = min(0.1, (wmax - wmin) / 100)
    return dict(ds_max=ds_max, ds_min=min(1e-5, ds_max / 10), ds=min(0.02, ds_max))


def _describe(system) -> dict:
    """All parameters of a system as plain lists (for params.json)."""
    import equinox as eqx
    import jax

    leaves = jax.tree_util.tree_leaves_with_path(eqx.filter(system, eqx.is_array))
    return {jax.tree_util.keystr(k): np.asarray(v).tolist() for k, v in leaves}


def _explore_settings(a) -> dict:
    """explore's options from --max-period, --grid, --starts, --guesses, checked as typed."""
    from ._validate import check_int, check_range

    check_int("--max-period", a.max_period, lo=1, hi=16)
    check_int("--starts", a.starts, lo=1)
    check_int("--guesses", a.guesses, lo=0)
    if a.grid is None:  # not typed: the default spacing, or a narrower range's half width (three frequencies)
        a.grid = min(DEFAULT_GRID, (a.wmax - a.wmin) / 2)
    check_range("--grid", a.grid, lo=0.0, lo_open=True)
    if a.grid > a.wmax - a.wmin:
        raise ValueError(f"--grid {a.grid} is wider than the range --wmin {a.wmin} .. --wmax {a.wmax}; allowed (0, {a.wmax - a.wmin:g}]")
    return dict(max_period=a.max_period, grid=a.grid, starts=a.starts, guesses=a.guesses)


def _summarise_families(ex) -> list[str]:
    lines = []
    for f in ex.families:
        rs = f.stable_ranges()
        stable = ("stable in " + ", ".join(f"{a:.4g}..{b:.4g}" for a, b in rs)) if rs else "unstable throughout"
        lines.append(f"family {f.family_id}: period {f.eta}, {f.kind}, wbar {f.wbar.min():.4g}..{f.wbar.max():.4g}, {stable}, "
                     f"RMS {f.rms.min():.4g}..{f.rms.max():.4g} rad")
    return lines


def cmd_explore(a) -> int:
    from ._explore import explore
    from ._io import write_json
    from ._residual import HarmonicBalance

    _check_discretisation(a)
    if not 0 < a.wmin < a.wmax:
        raise ValueError(f"need 0 < --wmin < --wmax, got --wmin {a.wmin}, --wmax {a.wmax}")
    settings = _explore_settings(a)
    system = _system_from_args(a)
    hb = HarmonicBalance(harmonics=a.harmonics, samples=a.samples)
    out = _prepare_out(a.out, a.force)
    _progress(f"explore wbar {a.wmin}..{a.wmax}: periods 1..{a.max_period}, grid {a.grid}, {a.starts} starts, {a.guesses} Newton guesses")
    ex = explore(system, (a.wmin, a.wmax), hb=hb, progress=_progress, **settings)
    if not ex.families:
        raise CommandFailed(f"no periodic family found in wbar {a.wmin}..{a.wmax} (the period-1 branch did not start either); "
                            "try a narrower range or --system with a smaller forcing")
    ex.write(out)
    write_json(out / "params.json", dict(command="explore", wbar_min=a.wmin, wbar_max=a.wmax, harmonics=hb.K, samples=hb.N_t,
                                         zeta=float(system.zeta), system=_describe(system), **settings, **_system_record(a)))
    for line in _summarise_families(ex):
        print(line)
    e = ex.effort
    _progress(f"{len(ex.families)} families in {e['seconds']:.0f} s (time domain {e['seconds_time_domain']:.0f} s, "
              f"Newton {e['seconds_newton']:.0f} s, continuation {e['seconds_families']:.0f} s)")
    _progress(f"wrote {out / 'families.csv'}, attractors.csv, basins.csv, bifurcations.csv, all.png, effort.json, params.json")
    return 0


def cmd_timedomain(a) -> int:
    from ._continuation import continuation
    from ._io import save_figure, write_csv, write_json
    from ._plots import plot_diagram
    from ._residual import HarmonicBalance
    from ._stability import stability
    from ._timedomain import bifurcation_diagram
    from ._validate import check_int

    if not 0 < a.wmin < a.wmax:
        raise ValueError(f"need 0 < --wmin < --wmax, got --wmin {a.wmin}, --wmax {a.wmax}")
    n = check_int("--n", a.n, lo=1)
    check_int("--periods", a.periods, lo=0)
    check_int("--keep", a.keep, lo=2)
    check_int("--lyapunov-periods", a.lyapunov_periods, lo=0)
    _check_discretisation(a)
    hb = HarmonicBalance(harmonics=a.harmonics, samples=a.samples)  # checked before any integration
    system = _system_from_args(a)
    out = _prepare_out(a.out, a.force)
    W = np.linspace(a.wmin, a.wmax, n)
    _progress(f"time domain ({a.mode}) at {n} frequencies, {a.periods} transient + {a.keep} kept periods")
    t0 = time.perf_counter()
    d = bifurcation_diagram(system, W, mode=a.mode, transient=a.periods, keep=a.keep, lyapunov_periods=a.lyapunov_periods, progress=_progress)
    _progress(f"done in {time.perf_counter() - t0:.1f} s")
    m, k = d["poincare"].shape[:2]
    write_csv(out / "poincare.csv", dict(
        wbar=np.repeat(d["wbar"], k), state=np.repeat(d["state"], k), k=np.tile(np.arange(k), m),
        theta=d["poincare"][:, :, 0].ravel(), thetadot=d["poincare"][:, :, system.n_dof].ravel(), rms_period=d["rms"].ravel()))
    write_csv(out / "summary.csv", dict(wbar=d["wbar"], state=d["state"], period=d["period"], lyapunov=d["lyapunov"], ok=d["ok"]))
    _progress("HBM branch for the overlay")
    br = continuation(system, a.wmin, a.wmax, hb=hb, **_overlay_steps(a.wmin, a.wmax)).trim()
    _need_branch(br, "--wmin")
    st = stability(system, br, K_hill=hb.K)
    fig = plot_diagram(d, np.asarray(br.wbar), np.asarray(br.rms())[:, 0], np.asarray(st.stable), xlim=(a.wmin, a.wmax),
                       title=f"HBM vs time-domain bifurcation diagram ({a.mode}, zeta = {float(system.zeta):.3f})")
    save_figure(fig, out / "diagram.png")
    write_json(out / "params.json", dict(command="timedomain", mode=a.mode, wbar_min=a.wmin, wbar_max=a.wmax, n=n, periods=a.periods,
                                         keep=a.keep, lyapunov_periods=a.lyapunov_periods, system=_describe(system),
                                         **_system_record(a)))
    _progress(f"wrote {out / 'poincare.csv'}, summary.csv, diagram.png, params.json")
    return 0


def parse_values(name: str, text: str) -> np.ndarray:
    """'start:stop:count' (inclusive linspace) or a comma list -> float array; ValueError naming `name`."""
    try:
        if ":" in text:
            lo, hi, cnt = text.split(":")
            cnt = int(cnt)
            if cnt < 1:
                raise ValueError
            v = np.linspace(float(lo), float(hi), cnt)
        else:
            v = np.array([float(x) for x in text.split(",") if x.strip()])
    except ValueError:
        raise ValueError(f"{name}: expected start:stop:count (count >= 1) or a comma-separated list, got {text!r}") from None
    if v.size == 0 or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: expected finite values, got {text!r}")
    return v


def cmd_batch(a) -> int:
    from ._validate import check_int

    zeta = parse_values("--zeta", a.zeta)
    if np.any(zeta <= 0) or np.any(zeta >= 10):
        raise ValueError(f"--zeta: every damping ratio must lie in (0, 10), got {a.zeta!r}")
    _check_discretisation(a)
    if a.chunk is not None:
        check_int("--chunk", a.chunk, lo=1)
    if a.scheduler is not None and a.workers is not None:
        raise ValueError("give --workers N (a local cluster) or --scheduler ADDRESS (an existing one), not both")
    workers = None
    if a.scheduler is None:
        workers = check_int("--workers", a.workers if a.workers is not None else (os.cpu_count() or 1), lo=1, hi=256)
    if a.family is not None:
        check_int("--family", a.family, lo=1, hi=16)
        if not 0 < a.wmin < a.wmax:
            raise ValueError(f"need 0 < --wmin < --wmax, got --wmin {a.wmin}, --wmax {a.wmax}")
    out = Path(a.out)
    if not (out / "manifest.json").exists() and not (out / "explore" / "effort.json").exists():
        out = _prepare_out(a.out, a.force)
    from ._io import save_figure, write_csv
    from ._residual import HarmonicBalance
    from ._study import batch_study, default_chunk, plot_family, summary

    system = _system_from_args(argparse.Namespace(system=a.system, zeta=None, damping=None))
    hb = HarmonicBalance(harmonics=a.harmonics, samples=a.samples)
    from ._dask import connect, local_client

    t0 = time.perf_counter()
    if a.scheduler is not None:
        client = connect(a.scheduler)
        where = f"the Dask cluster at {a.scheduler} ({len(client.scheduler_info()['workers'])} workers)"
    else:
        client = local_client(workers)
        where = f"{workers} local worker process(es)"
    _progress(f"batch: {len(zeta)} damping ratios, K = {hb.K}, N_t = {hb.N_t}, chunks of {a.chunk or default_chunk(len(zeta))}, on {where} "
              f"(ready in {time.perf_counter() - t0:.1f} s)")
    studies = [(out, None)]
    try:
        if a.family is not None:
            from ._explore import explore

            _progress(f"explore at zeta = {float(system.zeta):.4g} for the period-{a.family} families over wbar {a.wmin}..{a.wmax}")
            ex = explore(system, (a.wmin, a.wmax), hb=hb, max_period=a.family, progress=_progress)
            ex.write(out / "explore")
            fams = [f for f in ex.families if f.eta == a.family and f.kind != "main"]
            if not fams:
                raise CommandFailed(f"no period-{a.family} family found at zeta = {float(system.zeta):.4g} over wbar "
                                    f"{a.wmin}..{a.wmax} (found periods {sorted({f.eta for f in ex.families})}); "
                                    "try another --family or range; the search is in " + str(out / "explore"))
            studies = [(out / f"family_{f.family_id}", f) for f in fams]
            _progress(f"{len(fams)} period-{a.family} famil{'y' if len(fams) == 1 else 'ies'}: "
                      + ", ".join(f"{f.family_id} ({f.kind}, wbar {f.wbar.min():.4g}..{f.wbar.max():.4g})" for f in fams))
        for where_to, fam in studies:
            ds = batch_study(system, zeta, where_to, hb=hb, start=a.wmin, stop=a.wmax, chunk=a.chunk, stability=not a.no_stability,
                             hill=not a.no_hill, K_hill=a.hill_harmonics, progress=True, detect=not a.no_detect,
                             system_file=_system_record(a).get("system_file"), client=client, family=fam)
            write_csv(where_to / "summary.csv", summary(ds))
            import matplotlib.pyplot as plt

            ax = plot_family(ds)
            if fam is not None:
                ax.set_title(f"Period-{fam.eta} family {fam.family_id} ({fam.kind}) over zeta (dotted: unstable)")
            save_figure(ax.figure, where_to / "family.png")
            plt.close(ax.figure)
            _progress(f"wrote {where_to / 'batch.nc'}, summary.csv, family.png")
    except RuntimeError as e:
        print(f"hbmjax batch: {e}", file=sys.stderr)
        return 1
    finally:
        cluster = getattr(client, "cluster", None)
        client.close()
        if cluster is not None and a.scheduler is None:
            cluster.close()
    _progress(f"done in {time.perf_counter() - t0:.1f} s")
    return 0


def _is_number(x) -> bool:
    try:
        float(x)
        return True
    except ValueError:
        return False


def cmd_fit(a) -> int:
    from ._fit import fit
    from ._io import read_csv, save_figure, write_csv, write_json
    from ._residual import HarmonicBalance
    from ._validate import check_int

    _check_discretisation(a)
    check_int("--max-iter", a.max_iter, lo=1)
    if a.starts is not None:
        check_int("--starts", a.starts, lo=1)
    cols = read_csv(a.data)
    if "wbar" not in cols or ("rms" in cols) == ("rms_ac" in cols):
        raise ValueError(f"{a.data}: needs columns wbar and one of rms, rms_ac [,weight][,T_m,T_D,T_p1,...]; has {sorted(cols)}")
    for k, v in cols.items():
        if v.dtype == object:  # read_csv keeps a column that is not all numbers as text
            bad = next(i for i, x in enumerate(v) if not _is_number(x))
            raise ValueError(f"{a.data}: line {bad + 2}, column {k!r}: {v[bad]!r} is not a number")
    data = {k: np.asarray(v, float) for k, v in cols.items()}
    names = tuple(p.strip() for p in a.params.split(",") if p.strip())
    system = _system_from_args(argparse.Namespace(system=a.system, zeta=a.zeta, damping=None))
    from ._fit import _condition_groups, _condition_names, _measure, _param, _with_condition

    for n in names:
        try:
            _param(n, system)
        except ValueError as e:  # the library names its argument; the user typed --params
            raise ValueError(str(e).replace("params_to_fit:", "--params:", 1)) from None
    out = _prepare_out(a.out, a.force)
    hb = HarmonicBalance(harmonics=a.harmonics, samples=a.samples)
    _progress(f"fit {', '.join(names)} to {len(data['wbar'])} points ({a.optimizer})")
    t0 = time.perf_counter()
    r = fit(system, data, names, hb=hb, optimizer=a.optimizer, max_iter=a.max_iter, starts=a.starts)
    _progress(f"{r.stop_reason}; loss {r.loss_history[-1]:.3e} after {r.n_iter} iterations, best of {len(r.start_losses)} "
              f"start(s) ({time.perf_counter() - t0:.1f} s)")
    for w in r.warnings:
        print(w, file=sys.stderr)
    write_json(out / "fit.json", dict(command="fit", data=str(a.data), params=r.params, initial=dict(zip(names, map(float, r.initial))),
                                      std_error=dict(zip(names, map(float, r.std_error))), loss=float(r.loss_history[-1]),
                                      n_iter=r.n_iter, stop_reason=r.stop_reason, converged=r.converged, K=hb.K, N_t=hb.N_t,
                                      start_losses=[float(v) for v in r.start_losses], warnings=list(r.warnings),
                                      optimizer=a.optimizer, n_data=int(len(data["wbar"])), **_system_record(a)))
    hist = dict(iteration=np.arange(len(r.loss_history)), loss=r.loss_history)
    hist.update({n: r.param_history[:, i] for i, n in enumerate(names)})
    write_csv(out / "loss_history.csv", hist)
    import matplotlib.pyplot as plt

    from ._continuation import continuation

    ac = "rms_ac" in data
    q = data["rms_ac" if ac else "rms"]
    lo, hi = float(data["wbar"].min()) * 0.9, float(data["wbar"].max()) * 1.1
    groups = _condition_groups({k: data[k] for k in _condition_names(data, system)}, len(q))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for j, (cond, sel) in enumerate(groups):  # one curve pair per operating condition
        tag = ", ".join(f"{k} = {v:g}" for k, v in cond.items())
        for s, lab, st in ((system, "initial", "--"), (r.system, "fitted", "-")):
            b = continuation(_with_condition(s, cond), lo, hi, hb=hb, detect=False).trim()
            ax.plot(np.asarray(b.wbar), np.asarray(_measure(b.theta_c, s.n_dof, ac)), st, color=f"C{j}",
                    label=f"{lab} {tag}".strip() if j < 6 else None)
        ax.plot(data["wbar"][sel], q[sel], ".", color=f"C{j}", mec="k", label="data" if j == 0 else None)
    ax.set_xlabel("ω̄")
    ax.set_ylabel("RMS θ without mean (rad)" if ac else "RMS θ (rad)")
    ax.legend(fontsize=7)
    save_figure(fig, out / "fit.png")
    plt.close(fig)
    _progress(f"wrote {out / 'fit.json'}, loss_history.csv, fit.png")
    return 0 if r.converged else 1


def cmd_template(a) -> int:
    from ._sysfile import save_system

    if a.driveline:
        from ._examples import DRIVELINE_NOTE, driveline_4dof

        system, note = driveline_4dof(), DRIVELINE_NOTE
    else:
        from ._system import paper_system

        system, note = paper_system(), "Yoon & Kim, Sci. Rep. 12 (2022): Tables 1-2, I_f = 0.138 kg m^2, c_f = 1.59 N m s/rad, T_D = T_m"
    path = Path(a.out)
    if path.exists() and not a.force:
        raise ValueError(f"--out {a.out!r} exists; pass --force to overwrite it")
    if path.is_dir():
        raise ValueError(f"--out {a.out!r} is a directory; give a file name such as system.toml")
    save_system(system, path, description=note)
    _progress(f"wrote {path}")
    return 0


def cmd_map(a) -> int:
    from ._curves import parameter_names, parameter_setter, regime_map
    from ._io import write_json
    from ._residual import HarmonicBalance

    system = _system_from_args(a)
    _check_discretisation(a)
    if a.param not in parameter_names(system):
        raise ValueError(f"--param: unknown parameter {a.param!r}; valid names: {', '.join(parameter_names(system))}")
    parameter_setter(a.param, system)
    rng = parse_values("--range", a.range.replace(":", ",") if a.range.count(":") == 1 else a.range)
    if rng.size != 2 or not rng[0] < rng[1]:
        raise ValueError(f"--range: expected LO:HI with LO < HI, got {a.range!r}")
    if a.param == "zeta" and not (rng[0] > 0 and rng[1] < 10):
        raise ValueError(f"--range: damping ratios must lie in (0, 10), got {a.range!r}")
    if not 0 < a.wmin < a.wmax:
        raise ValueError(f"need 0 < --wmin < --wmax, got --wmin {a.wmin}, --wmax {a.wmax}")
    if a.threads not in (1, 2):
        raise ValueError(f"--threads: 1 or 2, got {a.threads}")
    seeds = parse_values("--seeds", a.seeds) if a.seeds else np.zeros(0)
    bad = [float(v) for v in seeds if not rng[0] < v <= rng[1]]
    if bad:
        raise ValueError(f"--seeds: each value must lie in ({rng[0]:g}, {rng[1]:g}], got {bad}")
    if a.family is not None:
        from ._validate import check_int

        check_int("--family", a.family, lo=1, hi=16)
        if len(seeds):
            raise ValueError("--seeds: not with --family (the curves start from the families found at LO)")
    out = _prepare_out(a.out, a.force)
    hb = HarmonicBalance(harmonics=a.harmonics, samples=a.samples)
    t0 = time.perf_counter()
    fams = None
    if a.family is not None:
        from ._explore import explore

        setter, _ = parameter_setter(a.param, system)
        s_lo = setter(system, np.float64(rng[0]))
        _progress(f"explore at {a.param} = {rng[0]:g} for the period-{a.family} families over wbar {a.wmin}..{a.wmax}")
        ex = explore(s_lo, (a.wmin, a.wmax), hb=hb, max_period=a.family, progress=_progress)
        fams = [f for f in ex.families if f.eta == a.family and f.kind != "main"]
        if not fams:
            raise CommandFailed(f"no period-{a.family} family found at {a.param} = {rng[0]:g} over wbar {a.wmin}..{a.wmax} "
                                f"(found periods {sorted({f.eta for f in ex.families})}); try another --family or range")
    _progress(f"map in ({a.param}, wbar): {a.param} {rng[0]:g}..{rng[1]:g}, wbar {a.wmin}..{a.wmax}, K={hb.K}, N_t={hb.N_t}")
    rm = regime_map(system, a.param, (rng[0], rng[1]), hb=hb, wbar_range=(a.wmin, a.wmax), progress=_progress, threads=a.threads,
                    seeds=tuple(float(v) for v in seeds), family=fams)
    overlay = None
    if a.overlay:
        from ._io import read_csv

        ov = read_csv(a.overlay)
        if not {"wbar", "p", "type"} <= set(ov):
            raise ValueError(f"{a.overlay}: --overlay needs columns wbar, p, type; has {sorted(ov)}")
        overlay = (ov["wbar"], ov["p"], ov["type"])
    rm.write(out, overlay=overlay)
    write_json(out / "params.json", dict(command="map", param=a.param, range=[float(rng[0]), float(rng[1])], wbar_min=a.wmin,
                                         wbar_max=a.wmax, harmonics=hb.K, samples=hb.N_t, seeds=[float(v) for v in seeds],
                                         system=_describe(system),
                                         n_curves=len(rm.curves), codim2=rm.codim2(), skipped=list(rm.skipped),
                                         seconds=time.perf_counter() - t0, **_system_record(a)))
    _progress(f"{len(rm.curves)} curves, {len(rm.codim2())} codim-2 points in {time.perf_counter() - t0:.1f} s; "
              f"wrote {out / 'curves.csv'}, codim2.csv, map.png, params.json")
    return 0


def cmd_paper(a) -> int:
    from ._paper import run_paper

    out = _prepare_out(a.out, a.force)
    system = None if a.system is None else _system_from_args(a)
    return run_paper(out, quick=a.quick, progress=_progress, system=system, system_file=_system_record(a).get("system_file"))


def _add_explore_args(p):
    p.add_argument("--max-period", type=int, default=6, dest="max_period", help="largest period searched, in forcing periods (1..16, default 6)")
    p.add_argument("--grid", type=float, default=None,
                   help=f"spacing in wbar of the time-domain starts (default {DEFAULT_GRID}, or half the range where it is narrower)")
    p.add_argument("--starts", type=int, default=16, help="initial states per frequency (default 16; the first is rest)")
    p.add_argument("--guesses", type=int, default=8, help="deflated Newton guesses per frequency, period and round (default 8; 0: time domain only)")


def build_parser():
    p = _Parser(prog="hbmjax", description="Harmonic balance for the Yoon & Kim (2022) clutch damper and your own drivelines (--system FILE)")
    p.add_argument("--version", action="store_true", help="print the version and exit")
    sub = p.add_subparsers(dest="cmd", parser_class=_Parser)
    s = sub.add_parser("sweep", help="continue the frequency response (the paper system, or --system FILE) with stability and bifurcations")
    _add_model_args(s)
    s.add_argument("--wmin", type=float, default=0.2, help="lowest normalised frequency (default 0.2)")
    s.add_argument("--wmax", type=float, default=2.5, help="highest normalised frequency (default 2.5)")
    s.add_argument("--direction", choices=("up", "down"), default="up")
    s.add_argument("--max-points", type=int, default=2000, dest="max_points")
    s.add_argument("--hill-harmonics", type=int, default=None, dest="hill_harmonics", help="K_Hill for Hill's method (default 2K for one DOF, K for more)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--force", action="store_true", help="overwrite files in an existing --out folder")
    s.add_argument("--strict", action="store_true", help="exit 1 if the branch stops before --wmax")
    s.add_argument("--no-detect", action="store_true", dest="no_detect",
                   help="plain continuation: no monodromy test functions in the step control (may step over narrow windows)")
    s.add_argument("--explore", action="store_true",
                   help="also search every periodic family over the range (as `hbmjax explore`, into OUT/explore/) and add the "
                        "column 'coexisting' (periods of the other stable responses at each wbar) to branch.csv")
    _add_explore_args(s)
    s.set_defaults(func=cmd_sweep)
    e = sub.add_parser("explore", help="every periodic family (period 1..P, stable and unstable) over a range: time-domain multistart and deflated Newton")
    _add_system_arg(e)
    ge = e.add_mutually_exclusive_group()
    ge.add_argument("--zeta", type=float, help="damping ratio zeta >= 0")
    ge.add_argument("--damping", type=float, help="viscous damping c >= 0 in N m s/rad")
    e.add_argument("--wmin", type=float, default=1.0, help="lowest normalised frequency (default 1.0)")
    e.add_argument("--wmax", type=float, default=1.6, help="highest normalised frequency (default 1.6)")
    _add_explore_args(e)
    e.add_argument("--harmonics", type=int, default=DEFAULT_HARMONICS, help=f"K of the period-1 orbits; period p uses p K (default {DEFAULT_HARMONICS})")
    e.add_argument("--samples", type=int, default=DEFAULT_SAMPLES, help=f"N_t of the period-1 orbits; period p uses p N_t (default {DEFAULT_SAMPLES})")
    e.add_argument("--out", required=True, help="output folder")
    e.add_argument("--force", action="store_true", help="overwrite files in an existing --out folder")
    e.set_defaults(func=cmd_explore)
    t = sub.add_parser("timedomain", help="time-domain bifurcation diagram with the HBM branch overlaid")
    _add_system_arg(t)
    g = t.add_mutually_exclusive_group()
    g.add_argument("--zeta", type=float, help="damping ratio zeta >= 0")
    g.add_argument("--damping", type=float, help="viscous damping c >= 0 in N m s/rad")
    t.add_argument("--wmin", type=float, required=True)
    t.add_argument("--wmax", type=float, required=True)
    t.add_argument("--n", type=int, required=True, help="number of frequencies")
    t.add_argument("--periods", type=int, default=200, help="transient forcing periods (default 200)")
    t.add_argument("--keep", type=int, default=50, help="kept periods per frequency (default 50)")
    t.add_argument("--lyapunov-periods", type=int, default=100, dest="lyapunov_periods", help="periods for the Lyapunov exponent (0: skip)")
    t.add_argument("--mode", choices=("sweep", "grid"), default="sweep")
    t.add_argument("--harmonics", type=int, default=20, help="K of the overlaid HBM branch")
    t.add_argument("--samples", type=int, default=2048, help="N_t of the overlaid HBM branch")
    t.add_argument("--out", required=True)
    t.add_argument("--force", action="store_true")
    t.set_defaults(func=cmd_timedomain)
    b = sub.add_parser("batch", help="damping-ratio study on Dask workers (every core, or a cluster), chunked and resumable")
    _add_system_arg(b)
    b.add_argument("--zeta", required=True, help="damping ratios: start:stop:count or a comma list")
    b.add_argument("--wmin", type=float, default=0.2)
    b.add_argument("--wmax", type=float, default=2.5)
    b.add_argument("--harmonics", type=int, default=DEFAULT_HARMONICS)
    b.add_argument("--samples", type=int, default=DEFAULT_SAMPLES)
    b.add_argument("--hill-harmonics", type=int, default=None, dest="hill_harmonics", help="K_Hill (default 2K for one DOF, K for more)")
    b.add_argument("--no-stability", action="store_true", dest="no_stability", help="skip Hill/monodromy stability")
    b.add_argument("--no-detect", action="store_true", dest="no_detect", help="plain continuation (no bifurcation detection)")
    b.add_argument("--chunk", type=int, default=None, help="damping ratios per chunk (one task; default clip(ceil(B/8), 2, 16))")
    b.add_argument("--no-hill", action="store_true", dest="no_hill", help="monodromy-only stability (stable, multipliers; no E_d, E_max)")
    b.add_argument("--workers", type=int, default=None, help="local Dask worker processes (default: the number of cores)")
    b.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing Dask cluster (tcp://HOST:PORT) instead of local workers")
    b.add_argument("--family", type=int, default=None, metavar="P",
                   help="follow the period-P families that `explore` finds at the system's zeta over --wmin..--wmax "
                        "instead of the main branch (one study each, in OUT/family_ID/; the search in OUT/explore/)")
    b.add_argument("--out", required=True, help="output folder (an unfinished run there is resumed)")
    b.add_argument("--force", action="store_true")
    b.set_defaults(func=cmd_batch)
    f = sub.add_parser("fit", help="fit clutch parameters to measured responses (CSV wbar, rms or rms_ac [,weight] [,T_m,T_D,T_p1 per datum])")
    f.add_argument("data", help="CSV with columns wbar and rms or rms_ac, optional weight and per-datum T_m, T_D, T_p1, ...")
    _add_system_arg(f)
    f.add_argument("--params", required=True, help="comma list, e.g. k3,k4,H3,H4 (k_C3, k_C4, H_3, H_4)")
    f.add_argument("--zeta", type=float, default=None, help="damping ratio of the starting model (default c = 1.59)")
    f.add_argument("--harmonics", type=int, default=12)
    f.add_argument("--samples", type=int, default=1024)
    f.add_argument("--optimizer", choices=("lm", "lbfgs", "adam"), default="lm")
    f.add_argument("--max-iter", type=int, default=100, dest="max_iter")
    f.add_argument("--starts", type=int, default=None,
                   help="starts of the fit (default: 1, and 8 more within +-15 %% where the data cross a jump of the model)")
    f.add_argument("--out", required=True)
    f.add_argument("--force", action="store_true")
    f.set_defaults(func=cmd_fit)
    q = sub.add_parser("paper", help="reproduce the paper's figures and a report")
    _add_system_arg(q)
    q.add_argument("--out", default="paper_out", help="output folder (default paper_out)")
    q.add_argument("--quick", action="store_true", help="coarser grids (CI)")
    q.add_argument("--force", action="store_true", help="overwrite files in an existing --out folder")
    q.set_defaults(func=cmd_paper)
    mp = sub.add_parser("map", help="two-parameter regime map: fold and period-doubling curves in (wbar, p), codim-2 points")
    _add_system_arg(mp)
    mp.add_argument("--param", required=True, help="the parameter p: zeta, c, I_f, T_m, T_p1.., k1.., H1.., phip1.., phin1.., sigma_C, ...")
    mp.add_argument("--range", required=True, help="LO:HI, the range of p (curves start from the branch at LO)")
    mp.add_argument("--wmin", type=float, default=0.2)
    mp.add_argument("--wmax", type=float, default=2.5)
    mp.add_argument("--harmonics", type=int, default=DEFAULT_HARMONICS)
    mp.add_argument("--samples", type=int, default=DEFAULT_SAMPLES)
    mp.add_argument("--overlay", default=None, help="CSV with columns wbar, p, type (e.g. located points of a study) drawn on map.png")
    mp.add_argument("--threads", type=int, default=2, help="2: curves on two threads, their programs compiled beside the branch; 1: in order (same result)")
    mp.add_argument("--seeds", default=None, help="comma-separated values of p inside the range: their branches seed curves not yet found (born inside the range)")
    mp.add_argument("--family", type=int, default=None, metavar="P",
                    help="follow the folds and period doublings of the period-P families that `explore` finds at LO over "
                         "--wmin..--wmax (P = 1 with the main branch's other families), instead of the period-1 branch's")
    mp.add_argument("--out", required=True)
    mp.add_argument("--force", action="store_true")
    mp.set_defaults(func=cmd_map)
    m = sub.add_parser("template", help="write the paper system (or --driveline: a 4-DOF driveline) as a system file")
    m.add_argument("--out", required=True, help="file to write, e.g. system.toml")
    m.add_argument("--driveline", action="store_true", help="the 4-DOF driveline example instead of the paper system")
    m.add_argument("--force", action="store_true", help="overwrite an existing file")
    m.set_defaults(func=cmd_template)
    return p


class CommandFailed(Exception):
    """A computation that did not succeed (exit status 1): the message says what and what to try."""


def _from_hbmjax(err: BaseException) -> bool:
    """Whether `err` was raised by hbmjax's own code (a checked input), not inside a library it calls."""
    tb = err.__traceback__
    last = None
    while tb is not None:
        last = tb.tb_frame.f_code.co_filename
        tb = tb.tb_next
    return last is not None and Path(last).resolve().is_relative_to(Path(__file__).resolve().parent)


def _internal_error(cmd: str, err: BaseException) -> int:
    """An error hbmjax did not anticipate: one line for the user, the traceback in a log file."""
    import tempfile
    import traceback

    try:
        fd, log = tempfile.mkstemp(prefix="hbmjax-error-", suffix=".log")
        with os.fdopen(fd, "w") as f:
            f.write(f"hbmjax {cmd}: {' '.join(sys.argv)}\n")
            traceback.print_exception(err, file=f)
        where = f"; the details for a bug report are in {log}"
    except OSError:
        where = ""
    print(f"hbmjax {cmd}: the computation failed unexpectedly ({err}){where}", file=sys.stderr)
    return 1


def _on_interrupt(cmd: str) -> None:
    """SIGINT: stop within 2 s. A long compiled call returns to Python only at its end, so a
    watchdog ends the process 1.5 s after the first Ctrl-C; every file is written whole by
    rename (`_io`), so what is on disk then is complete, and a study resumes from its chunks."""
    import signal
    import threading

    def handler(signum, frame):
        threading.Timer(1.5, _stop_now, (cmd,)).start()
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, handler)


def _interrupted(cmd: str) -> str:
    return (f"hbmjax {cmd}: interrupted; files already in --out are complete"
            + ("; run the same command again to compute only the missing chunks" if cmd == "batch" else ""))


def _stop_now(cmd: str) -> None:
    """End the process at once after Ctrl-C: say what was kept, kill the local Dask workers'
    nannies, and skip the interpreter's cleanup (the finalizers of a closed Dask client print
    tracebacks, and every result file is already whole)."""
    import multiprocessing

    print(f"\n{_interrupted(cmd)}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    for child in multiprocessing.active_children():
        child.kill()
    os._exit(130)


def main(argv=None) -> int:
    from ._xla import configure_process

    # before the first computation: LAPACK single-threaded (2x faster Hill eigenvalues;
    # OPENBLAS_NUM_THREADS=N overrides) and XLA's faster CPU compile (XLA_FLAGS overrides)
    configure_process()
    p = build_parser()
    cmd = "command"
    try:
        a = p.parse_args(argv)
        if getattr(a, "version", False):
            print(f"hbmjax {__version__}")
            return 0
        if a.cmd is None:
            p.print_help()
            return 2
        cmd = a.cmd
        if argv is None:
            _on_interrupt(cmd)
        from ._cache import enable_compilation_cache

        enable_compilation_cache()  # compile once per machine, not per call (HBMJAX_CACHE_DIR=off disables)
        _check_options(a)
        return a.func(a)
    except _UsageError as err:
        print(str(err), file=sys.stderr)
        return 2
    except ValueError as err:  # a checked input names itself; any other ValueError is hbmjax's failure
        if not _from_hbmjax(err):
            return _internal_error(cmd, err)
        print(f"hbmjax: error: {err}" if not str(err).startswith("hbmjax") else str(err), file=sys.stderr)
        return 2
    except CommandFailed as err:
        print(f"hbmjax {cmd}: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if argv is None:  # the command line: stop here, without the interpreter's cleanup
            _stop_now(cmd)
        print(f"\n{_interrupted(cmd)}", file=sys.stderr)
        return 130
    except OSError as err:
        what = f"{err.filename}: {err.strerror}" if err.filename else str(err)
        print(f"hbmjax {cmd}: cannot read or write {what}", file=sys.stderr)
        return 1
    except Exception as err:  # noqa: BLE001  (no exception text reaches a command-line user)
        return _internal_error(cmd, err)
    finally:
        if argv is None:  # the command line (not `main([...])` in a longer-lived process, as the tests call it)
            _skip_exit_collection()


def _skip_exit_collection() -> None:
    """Move every object to the garbage collector's permanent generation once the command is
    done: the interpreter's shutdown then frees them by reference counting alone, without the
    full cyclic collections over JAX's and MLIR's large heap that took ~45 % of its exit (perf). A
    warm `hbmjax sweep` 0.10–0.42 s faster, median 0.25 s, in four alternating pairs (2-core Xeon).
    Nothing is left unwritten: every result file is already closed (written whole)."""
    import gc

    gc.freeze()


if __name__ == "__main__":
    sys.exit(main())

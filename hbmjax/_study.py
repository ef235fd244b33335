"""Damping-ratio studies: batched branches as a labelled `xarray.Dataset`, run in chunks that
are written to disk as they finish, so a killed run resumes from the finished chunks.

On disk (DIR):
    manifest.json           the configuration (a run with another configuration is refused)
    chunks/chunk_0000.nc    one NetCDF4 file per finished chunk (written whole or not at all)
    batch.nc                all chunks along `zeta`
    summary.csv             per ζ: peak RMS, its ω̄, bifurcation points by type, unstable windows
    family.png              the family of response curves (Fig. 5a style)
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from pathlib import Path
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._batch import batch_continuation, batch_stability, zeta_guesses
from ._continuation import STATUS_MESSAGES, Branch
from ._explore import family_at_zeta, family_seeds
from ._residual import HarmonicBalance
from ._system import System, fingerprint
from ._validate import as_float_array, check_int

ENGINE = "netcdf4"


def to_dataset(branches: Branch, stab: dict | None, zeta, attrs: dict | None = None, dim: str = "zeta"):
    """A labelled `xarray.Dataset` of a batch of branches.

    Dims: `dim` (B; "zeta" for damping studies, "case" for other batches), point (P = longest
    branch), dof (n), coefficient (n(2K+1)), multiplier (2n). Padding rows have valid = False
    and NaN in every float variable.
    """
    import xarray as xr

    hb, n = branches.hb, branches.n_dof
    npts = np.asarray(branches.n_points)
    P = max(int(npts.max()), 1)
    valid = np.arange(P)[None, :] < npts[:, None]
    Y = np.asarray(branches.y)[:, :P]
    X = Y[..., :-1]
    fl = lambda a: np.where(valid.reshape(valid.shape + (1,) * (a.ndim - 2)), a, np.nan)
    rms = np.asarray(hb.rms(jnp.asarray(X), n))
    mx = np.asarray(hb.max_abs(jnp.asarray(X), n))
    k = np.concatenate([[0], np.repeat(np.arange(1, hb.K + 1), 2)])
    part = np.array(["cos"] + ["cos", "sin"] * hb.K)
    data = dict(
        wbar=(("zeta", "point"), fl(np.asarray(branches.wbar)[:, :P]), {"units": "1", "long_name": "omega/omega_ref"}),
        theta_c=(("zeta", "point", "coefficient"), fl(X), {"units": "rad", "long_name": "harmonic coefficients of theta (docs/model.md §3 order)"}),
        rms=(("zeta", "point", "dof"), fl(rms), {"units": "rad", "long_name": "RMS of theta over the response period"}),
        max_abs=(("zeta", "point", "dof"), fl(mx), {"units": "rad", "long_name": "max_t |theta|"}),
        tangent_wbar=(("zeta", "point"), fl(np.asarray(branches.tangent)[:, :P, -1]), {"units": "1", "long_name": "wbar component of the unit tangent"}),
        residual_norm=(("zeta", "point"), fl(np.asarray(branches.residual_norm)[:, :P]), {"units": "rad"}),
        valid=(("zeta", "point"), valid, {"long_name": "stored point (False on padding)"}),
        n_points=(("zeta",), npts, {"units": "1"}),
        status=(("zeta",), np.asarray(branches.status), {"flag_meanings": json.dumps(STATUS_MESSAGES)}),
        n_rejected=(("zeta",), np.asarray(branches.n_rejected), {"units": "1"}),
    )
    if stab is not None:
        for key, unit in (("E_d", "1"), ("E_max", "1/s"), ("E_d_phys", "1"), ("E_max_phys", "1/s")):
            if key in stab:  # not with hill=False
                data[key] = (("zeta", "point"), fl(stab[key][:, :P]), {"units": unit})
        data["stable"] = (("zeta", "point"), stab["stable"][:, :P] & valid, {"long_name": "monodromy: max|mu| <= 1"})
        if "stable_hill" in stab:
            data["stable_hill"] = (("zeta", "point"), stab["stable_hill"][:, :P] & valid, {})
        mu = stab["multipliers"][:, :P]
        data["multiplier_re"] = (("zeta", "point", "multiplier"), fl(mu.real), {"units": "1"})
        data["multiplier_im"] = (("zeta", "point", "multiplier"), fl(mu.imag), {"units": "1"})
    coords = {dim: (dim, np.asarray(zeta, np.float64), {"units": "1", "long_name": "damping ratio" if dim == "zeta" else "batch member"})}
    coords.update(
                  point=np.arange(P), dof=np.arange(n),
                  harmonic=("coefficient", np.tile(k, n) if n == 1 else np.repeat(k, n), {"units": "1"}),
                  part=("coefficient", np.tile(part, n) if n == 1 else np.repeat(part, n)))
    data = {k: (tuple(dim if d == "zeta" else d for d in v[0]),) + v[1:] for k, v in data.items()}
    base = dict(K=hb.K, N_t=hb.N_t, eta=hb.eta)
    base.update(attrs or {})
    return xr.Dataset(data, coords=coords, attrs={k: (json.dumps(v) if not isinstance(v, (int, float, str)) else v) for k, v in base.items()})


def batch_sweep(system: System | None = None, zeta=None, *, systems: System | None = None, hb: HarmonicBalance | None = None,
                start: float = 0.2, stop: float = 2.5, direction: str = "up", stability: bool = True, hill: bool = True,
                K_hill: int | None = None, guess=None, max_points: int = 2000, tol: float = 1e-10, detect: bool = True):
    """All branches of a batch in one compiled call, then the stability of all their points;
    returns an `xarray.Dataset` (in memory; `batch_study` adds chunking, resume and files).

    Either `system` with damping ratios `zeta` (B,) (dim "zeta"; initial guesses from one
    continuation in ζ), or `systems`, any batched `System` (leading axis B on every leaf, e.g.
    stiffness, hysteresis or forcing sets from `jax.vmap` or `stack_systems`; dim "case").
    `detect=False`: the plain continuation (no bifurcation detection in the step control).
    `hill=False`: monodromy-only stability (stable, multipliers; no E_d, E_max, stable_hill).
    """
    hb = HarmonicBalance() if hb is None else hb
    w0 = start if direction == "up" else stop
    if (systems is None) == (zeta is None):
        raise ValueError("batch_sweep: give either system and zeta, or systems (a batched System)")
    if systems is None:
        z = as_float_array("zeta", zeta, ndim=1)
        if len(z) == 0 or np.any(z <= 0) or np.any(z >= 10):
            raise ValueError(f"zeta: need a non-empty list of damping ratios in (0, 10), got {z}")
        systems = jax.vmap(system.with_zeta)(jnp.asarray(z))
        guess = zeta_guesses(system, z, w0, hb=hb, tol=tol) if guess is None else guess
        coord, dim = z, "zeta"
    else:
        from ._batch import batch_size

        coord, dim = np.arange(batch_size(systems), dtype=float), "case"
    br = batch_continuation(systems, start, stop, hb=hb, direction=direction, guess=guess, max_points=max_points, tol=tol, detect=detect)
    st = batch_stability(systems, br, K_hill=K_hill, hill=hill) if stability else None
    return to_dataset(br, st, coord, dim=dim)


def _atomic_netcdf(ds, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    from ._io import temporary_beside

    fd, tmp = temporary_beside(path)
    os.close(fd)
    try:
        ds.to_netcdf(tmp, engine=ENGINE)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def load_dataset(path):
    """Load a dataset written by `batch_study` / `save_dataset` (NetCDF4; no pickle)."""
    import xarray as xr

    path = Path(path)
    try:
        return xr.load_dataset(path, engine=ENGINE)
    except Exception as e:  # truncated or foreign file
        raise ValueError(f"{path}: not a readable hbmjax NetCDF file ({type(e).__name__}: {e})") from None


def save_dataset(ds, path) -> None:
    """Write a dataset to NetCDF4 atomically (whole or not at all)."""
    _atomic_netcdf(ds, Path(path))


def _concat(parts):
    import xarray as xr

    P = max(p.sizes["point"] for p in parts)
    fill = {}
    for name, v in parts[0].data_vars.items():
        fill[name] = False if v.dtype == bool else (np.nan if v.dtype.kind == "f" else -1)
    padded = [p.reindex(point=np.arange(P), fill_value=fill) for p in parts]
    return xr.concat(padded, dim="zeta", data_vars="minimal", coords="minimal", compat="override", combine_attrs="override")


def batch_study(
    system: System,
    zeta,
    out: str | os.PathLike | None = None,
    *,
    hb: HarmonicBalance | None = None,
    start: float = 0.2,
    stop: float = 2.5,
    direction: str = "up",
    chunk: int | None = None,
    stability: bool = True,
    hill: bool = True,
    K_hill: int | None = None,
    max_points: int = 2000,
    tol: float = 1e-10,
    progress: bool = True,
    on_chunk: Callable[[int], None] | None = None,
    detect: bool = True,
    system_file: dict | None = None,
    client=None,
    lost_timeout: float = 60.0,
    family=None,
):
    """Continue the branch of every damping ratio ζ (and its stability) and return an `xarray.Dataset`.

    Arguments:
        system: the base `System`; each member is `system.with_zeta(ζ)`.
        zeta: damping ratios, shape (B,), each in (0, 10).
        out: a folder: each chunk is written to out/chunks/ when done and a restarted run
            computes only the missing chunks (the configuration must be the same).
        chunk: ζ per chunk (one compiled batched call each, one task on a Dask worker; the last
            chunk is padded so that every chunk has the same shape and nothing recompiles).
            Default `default_chunk(B)` = clip(⌈B/8⌉, 2, 16): at least 4 chunks from 8 ζ on, so the
            work spreads over workers, never 1 ζ alone (its initial guess needs a ζ continuation).
        stability: also compute the stability of every point (`batch_stability`).
        hill: Hill's eigenvalues too (E_d, E_max, stable_hill; the default); False: monodromy only.
        on_chunk: called with the chunk index after each chunk is finished (and written).
        detect: bifurcation detection in the continuation's step control (`continuation`).
        system_file: optional record {path, sha256, content} of the system file the base system
            came from, written into the manifest (the system's parameters are in its hash anyway).
        client: a `distributed.Client`: every missing chunk runs as a task on its workers
            (`hbmjax._dask.local_client(n)` starts n local worker processes); each chunk is written
            as it arrives. A worker lost while it holds a chunk loses nothing: the scheduler
            runs the chunk again elsewhere. None: the chunks run one after another in this process.
        lost_timeout: with a client, seconds without any worker after which the study stops
            with an error (finished chunks stay on disk; run it again to compute the rest).
        family: a `Family` (from `explore`, at the damping ratio of `system`): each member follows
            that family instead of the main branch: from its points by a continuation in ζ, then
            in ω̄ both ways over [start, stop] (`family_at_zeta`), with the monodromy over η
            forcing periods; `hb` is then the family's own (`family.hb`). Members where no point
            of the family reaches ζ have n_points = 0 and status 1 ("family not reached").
            The Dataset has the variables of the main-branch study (no Hill quantities) and
            `closed` (zeta,): the family closed on itself there (an isola).
    """
    hb = HarmonicBalance() if hb is None else hb
    z = as_float_array("zeta", zeta, ndim=1)
    if len(z) == 0 or np.any(z <= 0) or np.any(z >= 10):
        raise ValueError(f"zeta: need a non-empty list of damping ratios in (0, 10), got {z}")
    chunk = default_chunk(len(z)) if chunk is None else check_int("chunk", chunk, lo=1)
    chunk = min(chunk, len(z))
    seeds = None
    if family is not None:
        hb = family.hb
        seeds = family_seeds(family)
        max_points = min(max_points, FAMILY_MAX_POINTS)
    cfg = dict(zeta=[float(v) for v in z], K=hb.K, N_t=hb.N_t, eta=hb.eta, start=float(start), stop=float(stop),
               direction=direction, chunk=chunk, stability=bool(stability), K_hill=K_hill, max_points=max_points, tol=tol,
               detect=bool(detect), system=fingerprint(system))
    if not hill:
        cfg["hill"] = False  # (absent when True: folders of earlier versions keep their hash)
    if family is not None:
        cfg["family"] = dict(eta=int(family.eta), seeds=hashlib.sha256(np.ascontiguousarray(seeds).tobytes()).hexdigest()[:16])
    digest = hashlib.sha256(json.dumps(cfg, sort_keys=True).encode()).hexdigest()[:16]
    out = None if out is None else Path(out)
    if out is not None:
        from ._io import read_json, write_json

        man = out / "manifest.json"
        if man.exists():
            old = read_json(man)
            if old.get("config_hash") != digest:
                raise ValueError(f"{out}: holds a batch with another configuration (config_hash {old.get('config_hash')} "
                                 f"!= {digest}); use another folder")
        else:
            write_json(man, dict(config_hash=digest, config=cfg, **({"system_file": system_file} if system_file else {})))
    w0 = start if direction == "up" else stop
    n_chunks = -(-len(z) // chunk)
    args = (chunk, hb, start, stop, direction, stability, hill, K_hill, max_points, tol, w0, detect)
    run = _run_chunk
    if family is not None:
        args, run = (chunk, seeds, hb, int(family.eta), start, stop, tol, max_points), _run_family_chunk
    parts = {}
    for c in range(n_chunks):
        zc = z[c * chunk:(c + 1) * chunk]
        path = None if out is None else out / "chunks" / f"chunk_{c:04d}.nc"
        if path is not None and path.exists():
            try:
                ds = load_dataset(path)
                if ds.attrs.get("config_hash") == digest and np.array_equal(ds["zeta"].values, zc):
                    parts[c] = ds
            except ValueError:
                pass  # unreadable: recompute it
    todo = [c for c in range(n_chunks) if c not in parts]
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_chunks, initial=n_chunks - len(todo), desc="zeta chunks", unit="chunk")

    def finished(c, ds):
        ds.attrs["config_hash"] = digest
        if out is not None:
            _atomic_netcdf(ds, out / "chunks" / f"chunk_{c:04d}.nc")
        parts[c] = ds
        if bar is not None:
            bar.update(1)
        if on_chunk is not None:
            on_chunk(c)

    try:
        if client is None:
            for c in todo:
                finished(c, run(system, z[c * chunk:(c + 1) * chunk], *args))
        elif todo:
            from ._dask import run_chunks

            run_chunks(client, run, system, {c: z[c * chunk:(c + 1) * chunk] for c in todo}, args, finished,
                       key=f"hbmjax-chunk-{digest}", lost_timeout=lost_timeout)
    finally:
        if bar is not None:
            bar.close()
    parts = [parts[c] for c in range(n_chunks)]
    full = _concat(parts)
    full.attrs.update(start=float(start), stop=float(stop), direction=direction, config_hash=digest)
    if out is not None:
        _atomic_netcdf(full, out / "batch.nc")
    return full


def default_chunk(n_zeta: int) -> int:
    """ζ per chunk when not given: clip(⌈B/8⌉, 2, 16) (depends on B only, so resuming with
    another number of workers finds the same chunks)."""
    return int(min(16, max(2, -(-int(n_zeta) // 8))))


# One chunk at a time per process. jaxlib's CPU LU kernel splits a batch of factorisations over
# the XLA thread pool and blocks until they are done; two such kernels running at once (two
# threads of one Dask worker computing chunks) can block every pool thread and wait forever
# (measured here: jax 0.10.2, a worker with 2 threads hangs on every study). Workers with several
# threads therefore compute their chunks one after the other.
_CHUNK_LOCK = threading.Lock()


def _run_chunk(system, zc, chunk, hb, start, stop, direction, stability, hill, K_hill, max_points, tol, w0, detect):
    """One chunk of a study (in this process, or as a Dask task): the Dataset of ζ values zc.
    Chunks in one process run one at a time (`_CHUNK_LOCK`)."""
    zp = np.concatenate([zc, np.full(chunk - len(zc), zc[-1])])  # same shape for every chunk
    with _CHUNK_LOCK:
        systems = jax.vmap(system.with_zeta)(jnp.asarray(zp))
        guess = zeta_guesses(system, zp, w0, hb=hb, tol=tol)
        br = batch_continuation(systems, start, stop, hb=hb, direction=direction, guess=guess, max_points=max_points, tol=tol,
                                detect=detect)
        st = batch_stability(systems, br, K_hill=K_hill, hill=hill) if stability else None
        ds = to_dataset(br, st, zp)
    return ds.isel(zeta=slice(0, len(zc)))


FAMILY_MAX_POINTS = 400  # points per continuation run of a family member (explore's default)
FAMILY_STATUS = {0: "the family was followed over the range (or closed on itself)", 1: "family not reached at this zeta"}


def _run_family_chunk(system, zc, chunk, seeds, hb, eta, start, stop, tol, max_points):
    """One chunk of a family study: each ζ of zc follows the family through `seeds` (`family_at_zeta`)."""
    zp = np.concatenate([zc, np.full(chunk - len(zc), zc[-1])])
    with _CHUNK_LOCK:
        rows = [family_at_zeta(system, seeds, hb, eta, float(v), (start, stop), tol=tol, max_points=max_points) for v in zc]
    ds = family_dataset(rows + rows[-1:] * (chunk - len(zc)), zp, hb, system.n_dof)
    return ds.isel(zeta=slice(0, len(zc)))


def family_dataset(rows, zeta, hb: HarmonicBalance, n: int):
    """A labelled `xarray.Dataset` of one family at each ζ: rows are `follow_family` dicts (y (P_j, N+1),
    monodromy (P_j, 2n, 2n), closed); the variables of `to_dataset` without the Hill quantities
    (tangent_wbar from the secant along the family), plus closed (zeta,)."""
    import xarray as xr

    P = max([len(r["y"]) for r in rows] + [1])
    B, N = len(rows), n * (2 * hb.K + 1)
    Y = np.full((B, P, N + 1), np.nan)
    mu = np.full((B, P, 2 * n), np.nan, complex)
    tw = np.full((B, P), np.nan)
    npts = np.zeros(B, np.int64)
    for j, r in enumerate(rows):
        m = len(r["y"])
        npts[j] = m
        if not m:
            continue
        Y[j, :m] = r["y"]
        mu[j, :m] = [np.linalg.eigvals(np.asarray(ph)) for ph in r["monodromy"]]
        d = np.diff(r["y"][:, -1])
        tw[j, :m] = np.concatenate([d, d[-1:]]) if m > 1 else 0.0
    nb = max([len(r["bifurcations"]) for r in rows] + [1])
    bw, bt = np.full((B, nb), np.nan), np.full((B, nb), "", dtype=object)
    for j, r in enumerate(rows):
        for i, b in enumerate(r["bifurcations"]):
            bw[j, i], bt[j, i] = b["wbar"], b["type_floquet"] + ("" if b["located"] else " (not located)")
    valid = np.arange(P)[None, :] < npts[:, None]
    X = np.where(valid[..., None], Y[..., :-1], 0.0)
    rms = np.where(valid[..., None], np.asarray(hb.rms(jnp.asarray(X), n)), np.nan)
    mx = np.where(valid[..., None], np.asarray(hb.max_abs(jnp.asarray(X), n)), np.nan)
    stable = valid & (np.max(np.abs(np.nan_to_num(mu, nan=np.inf)), axis=2) <= 1.0 + 1e-9)
    k = np.concatenate([[0], np.repeat(np.arange(1, hb.K + 1), 2)])
    part = np.array(["cos"] + ["cos", "sin"] * hb.K)
    data = dict(
        wbar=(("zeta", "point"), Y[..., -1], {"units": "1", "long_name": "omega/omega_ref"}),
        theta_c=(("zeta", "point", "coefficient"), Y[..., :-1], {"units": "rad", "long_name": "harmonic coefficients of theta (docs/model.md §3 order)"}),
        rms=(("zeta", "point", "dof"), rms, {"units": "rad", "long_name": "RMS of theta over the response period"}),
        max_abs=(("zeta", "point", "dof"), mx, {"units": "rad", "long_name": "max_t |theta|"}),
        tangent_wbar=(("zeta", "point"), tw, {"units": "1", "long_name": "wbar step to the next point along the family"}),
        valid=(("zeta", "point"), valid, {"long_name": "stored point (False on padding)"}),
        n_points=(("zeta",), npts, {"units": "1"}),
        status=(("zeta",), (npts == 0).astype(np.int32), {"flag_meanings": json.dumps(FAMILY_STATUS)}),
        closed=(("zeta",), np.asarray([bool(r["closed"]) for r in rows]), {"long_name": "the family closed on itself (an isola)"}),
        stable=(("zeta", "point"), stable, {"long_name": "monodromy over eta forcing periods: max|mu| <= 1"}),
        multiplier_re=(("zeta", "point", "multiplier"), mu.real, {"units": "1"}),
        multiplier_im=(("zeta", "point", "multiplier"), mu.imag, {"units": "1"}),
        bifurcation_wbar=(("zeta", "bifurcation"), bw, {"units": "1", "long_name": "omega/omega_ref of each located bifurcation"}),
        bifurcation_type=(("zeta", "bifurcation"), bt.astype(str), {"long_name": "type (Floquet multipliers); '' on padding"}),
    )
    coords = dict(zeta=("zeta", np.asarray(zeta, np.float64), {"units": "1", "long_name": "damping ratio"}), point=np.arange(P),
                  dof=np.arange(n), harmonic=("coefficient", np.tile(k, n) if n == 1 else np.repeat(k, n), {"units": "1"}),
                  part=("coefficient", np.tile(part, n) if n == 1 else np.repeat(part, n)))
    return xr.Dataset(data, coords=coords, attrs=dict(K=hb.K, N_t=hb.N_t, eta=hb.eta, family_eta=hb.eta))


def family_summary(ds) -> dict:
    """Per-ζ summary of a family study (`batch_study(..., family=)`): zeta, n_points, status,
    closed, wbar_min, wbar_max, peak_rms (rad, DOF 0), wbar_peak, stable_ranges ("a-b;c-d" in ω̄,
    the stored stable stretches, sheets merged), the located bifurcations counted by type
    (n_saddle_node, n_period_doubling, n_neimark_sacker, n_branch_point) and listed
    (bifurcations: "type@wbar;…" along the family)."""
    keys = ("zeta", "n_points", "status", "closed", "wbar_min", "wbar_max", "peak_rms", "wbar_peak", "stable_ranges",
            "n_saddle_node", "n_period_doubling", "n_neimark_sacker", "n_branch_point", "bifurcations")
    cols = {k: [] for k in keys}
    for j in range(ds.sizes["zeta"]):
        n = int(ds["n_points"][j])
        w, r = ds["wbar"].values[j, :n], ds["rms"].values[j, :n, 0]
        st = ds["stable"].values[j, :n].astype(bool)
        i = int(np.nanargmax(r)) if n else 0
        iv = sorted(tuple(sorted((float(w[k]), float(w[k + 1])))) for k in range(n - 1) if st[k] and st[k + 1])
        merged: list[list[float]] = []
        for lo, hi in iv:
            if merged and lo <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], hi)
            else:
                merged.append([lo, hi])
        types = [str(t) for t in ds["bifurcation_type"].values[j] if str(t)]
        bws = ds["bifurcation_wbar"].values[j][: len(types)]
        cols["zeta"].append(float(ds["zeta"][j]))
        cols["n_points"].append(n)
        cols["status"].append(int(ds["status"][j]))
        cols["closed"].append(bool(ds["closed"][j]))
        cols["wbar_min"].append(float(w.min()) if n else np.nan)
        cols["wbar_max"].append(float(w.max()) if n else np.nan)
        cols["peak_rms"].append(float(r[i]) if n else np.nan)
        cols["wbar_peak"].append(float(w[i]) if n else np.nan)
        cols["stable_ranges"].append(";".join(f"{lo:.4f}-{hi:.4f}" for lo, hi in merged))
        for key, name in (("saddle_node", "saddle-node"), ("period_doubling", "period-doubling"), ("neimark_sacker", "neimark-sacker"),
                          ("branch_point", "branch-point")):
            cols[f"n_{key}"].append(sum(t.split(" ")[0] == name for t in types))
        cols["bifurcations"].append(";".join(f"{t}@{v:.5f}" for t, v in zip(types, bws)))
    return cols


def summary(ds) -> dict:
    """Per-ζ summary columns: zeta, peak_rms (rad, DOF 0), wbar_peak, n_points, status, BP counts by
    type (from stability changes between stored points: a fold where the tangent's ω̄ component
    changes sign is a saddle-node; otherwise the critical multiplier's sign/complexity decides),
    and unstable_windows ("a-b;c-d" in ω̄, each end where max|μ| − 1 changes sign, interpolated
    linearly between the bracketing stored points; `bifurcation_points` locates them exactly).
    A family study's Dataset gets `family_summary` instead."""
    if "bifurcation_type" in ds:
        return family_summary(ds)
    cols = {k: [] for k in ("zeta", "peak_rms", "wbar_peak", "n_points", "status", "n_saddle_node", "n_period_doubling",
                            "n_neimark_sacker", "n_branch_point", "unstable_windows")}
    for j in range(ds.sizes["zeta"]):
        n = int(ds["n_points"][j])
        w = ds["wbar"].values[j, :n]
        r = ds["rms"].values[j, :n, 0]
        i = int(np.nanargmax(r)) if n else 0
        cols["zeta"].append(float(ds["zeta"][j]))
        cols["peak_rms"].append(float(r[i]) if n else np.nan)
        cols["wbar_peak"].append(float(w[i]) if n else np.nan)
        cols["n_points"].append(n)
        cols["status"].append(int(ds["status"][j]))
        counts = dict(saddle_node=0, period_doubling=0, neimark_sacker=0, branch_point=0)
        windows = []
        if "stable" in ds and n >= 2:
            s = ds["stable"].values[j, :n].astype(bool)
            tw = ds["tangent_wbar"].values[j, :n]
            mu = ds["multiplier_re"].values[j, :n] + 1j * ds["multiplier_im"].values[j, :n]
            for a in np.nonzero(s[1:] != s[:-1])[0]:
                u = a + 1 if s[a] else a
                crit = mu[u][np.argmax(np.abs(mu[u]))]
                if np.sign(tw[a]) != np.sign(tw[a + 1]) and crit.real > 0:
                    counts["saddle_node"] += 1
                elif abs(crit.imag) > 1e-6 * abs(crit):
                    counts["neimark_sacker"] += 1
                elif crit.real < 0:
                    counts["period_doubling"] += 1
                else:
                    counts["branch_point"] += 1
            # window ends: where max|μ| − 1 crosses zero, interpolated linearly between the two
            # stored points that bracket each stability change (a stored point at either end of
            # the branch ends a window there)
            g = np.max(np.abs(mu), axis=1) - 1.0

            def cross(a):
                t = g[a] / (g[a] - g[a + 1]) if np.isfinite(g[a] - g[a + 1]) and g[a] != g[a + 1] else 0.5
                return w[a] + min(max(t, 0.0), 1.0) * (w[a + 1] - w[a])

            k = 0
            while k < n:
                if not s[k]:
                    e = k
                    while e + 1 < n and not s[e + 1]:
                        e += 1
                    lo = cross(k - 1) if k > 0 else w[k]
                    hi = cross(e) if e + 1 < n else w[e]
                    windows.append(f"{lo:.4f}-{hi:.4f}")
                    k = e + 1
                else:
                    k += 1
        for key, v in counts.items():
            cols[f"n_{key}"].append(v)
        cols["unstable_windows"].append(";".join(windows))
    return cols


def plot_family(ds, ax=None):
    """RMS of DOF 0 vs ω̄ for every ζ (Fig. 5a style); unstable points dotted."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(7, 4.5))
    cmap = plt.get_cmap("viridis")
    z = ds["zeta"].values
    span = max(float(z.max() - z.min()), 1e-12)
    for j in range(ds.sizes["zeta"]):
        n = int(ds["n_points"][j])
        w, r = ds["wbar"].values[j, :n], ds["rms"].values[j, :n, 0]
        col = cmap((z[j] - z.min()) / span)
        if "stable" in ds:
            s = ds["stable"].values[j, :n].astype(bool)
            ax.plot(w, np.where(s, r, np.nan), color=col, lw=1.0)
            ax.plot(w, np.where(~s, r, np.nan), color=col, lw=0.8, ls=":")
        else:
            ax.plot(w, r, color=col, lw=1.0)
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(z.min(), z.max()))
    ax.figure.colorbar(sm, ax=ax, label="ζ")
    ax.set_xlabel("ω̄")
    ax.set_ylabel("RMS θ (rad)")
    ax.set_title("Response family over ζ (dotted: unstable)")
    return ax

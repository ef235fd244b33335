r"""Many branches in one compiled call: the work-queue loop (`_loop.run_queue`) over a batch of
systems.

A plain `vmap` of a single-branch loop runs lock-step: every branch takes as many steps as the
longest (on the paper branch 48 to 228 steps between ζ = 0.2 and 0.03), so the batch costs
max(steps)·B instead of Σ steps; the queue's L lanes each take the next job when their branch
ends (see `_loop`).

Across cores and machines, a study runs its chunks as tasks on Dask workers (`_dask`,
`batch_study(client=...)`, `hbmjax batch --workers N | --scheduler ADDRESS`); each worker runs
this in-process code on one chunk.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import _programs as programs
from ._continuation import Branch, branch_from_buffers, check_step_control, default_resolution, forcing_fallback, step_control
from ._loop import member, run_queue_jit
from ._residual import HarmonicBalance, _set_frequency
from ._stability import default_intervals
from ._start import failure_message, reach_start
from ._step import INITIAL_FAILED
from ._system import System, fingerprint
from ._validate import as_float_array, check_choice, check_int, check_range


def stack_systems(systems: list[System]) -> System:
    """Stack equal-structure `System`s into one batched `System` (leading axis B on every leaf)."""
    if len(systems) == 0:
        raise ValueError("stack_systems needs at least one system")
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *systems)


def batch_size(systems: System) -> int:
    """B, the leading axis of a batched `System`."""
    return int(jax.tree_util.tree_leaves(systems)[0].shape[0])


def batch_continuation(
    systems: System,
    start: float = 0.2,
    stop: float = 2.5,
    *,
    hb: HarmonicBalance | None = None,
    direction: str = "up",
    guess=None,
    ds: float = 0.02,
    ds_min: float = 1e-5,
    ds_max: float = 0.1,
    max_points: int = 2000,
    max_steps: int | None = None,
    tol: float = 1e-10,
    max_iter: int = 12,
    max_turn: float = 0.5,
    lanes: int | None = None,
    detect: bool = True,
    resolution: float | None = None,
) -> Branch:
    """Frequency continuation of every system of a batch in one compiled call.

    Arguments:
        systems: a batched `System`: every leaf has a leading axis B (e.g. from
            `jax.vmap(system.with_zeta)(zetas)` or `stack_systems`). Changing values never recompiles.
        start, stop, direction, ds, ds_min, ds_max, max_points, max_steps, tol, max_iter, max_turn,
            detect, resolution: as `continuation` (the same step function and loop, so each branch is
            the one `continuation` gives).
        guess: θ_c at the first point of each branch, shape (B, n(2K+1)) or (n(2K+1),) (default zeros).
        lanes: branches advanced together (default min(B, 4) on CPU, where batched LAPACK calls
            loop so more lanes only add lock-step idling; all B on GPU).

    Returns a batched `Branch` (leading axis B on every array; `branch.select(i)` is branch i).
    """
    hb = HarmonicBalance() if hb is None else hb
    check_choice("direction", direction, ("up", "down"))
    start = float(as_float_array("start", start, ndim=0))
    stop = float(as_float_array("stop", stop, ndim=0))
    check_range("wbar_min", min(start, stop), lo=0.0, lo_open=True)
    if not start < stop:
        raise ValueError(f"need 0 < wbar_min < wbar_max, got wbar_min = {start}, wbar_max = {stop}")
    resolution = default_resolution(resolution, ds_max)
    max_points, max_steps, max_iter = check_step_control(ds, ds_min, ds_max, tol, max_turn, max_points, max_steps, max_iter,
                                                         resolution)
    detect = bool(detect)
    B = batch_size(systems)
    if lanes is None:
        lanes = B if jax.default_backend() != "cpu" else min(B, 4)
    lanes = check_int("lanes", lanes, lo=1, hi=B)
    N = hb.n_unknowns(systems)
    if guess is None:
        G = np.zeros((B, N))
    else:
        G = np.asarray(guess, np.float64)
        G = np.broadcast_to(G, (B, N)) if G.shape == (N,) else G
        if G.shape != (B, N) or not np.all(np.isfinite(G)):
            raise ValueError(f"guess: need finite shape ({B}, {N}) or ({N},), got {np.shape(guess)}")
    lo, hi = start, stop
    lam_start, lam_end, dirn = (lo, hi, 1.0) if direction == "up" else (hi, lo, -1.0)
    ctl = jax.tree_util.tree_map(np.asarray, step_control(lam_start, lam_end, 0.0, dirn, ds, ds_min, ds_max, tol, max_iter,
                                                          max_turn, max_steps, resolution))
    O = np.zeros((B, N + 1))
    O[:, -1] = dirn  # first tangent along ±e_λ
    n_int = default_intervals(hb)
    static = (hb, _set_frequency, max_points, lanes, detect, n_int)
    run = lambda G: jax.tree_util.tree_map(np.asarray, run_queue_jit(systems, jnp.asarray(G), jnp.asarray(O),
                                                                     jax.tree_util.tree_map(jnp.asarray, ctl), *static))
    out = run(G)
    failed = np.flatnonzero(out["status_out"] == INITIAL_FAILED) if guess is None else []
    notes = []
    if len(failed):  # the fallbacks of `_start` for each member whose first point failed, then the batch again
        G = G.copy()
        for j in failed:
            g, tried = reach_start(member(systems, int(j)), lam_start, hb=hb, tol=tol, homotopy=forcing_fallback(tol))
            if g is None:
                notes.append(f"member {int(j)}: " + failure_message(f"wbar = {lam_start:.6g}", hb, tried))
            else:
                G[j] = g
        if len(notes) < len(failed):
            out = run(G)
    return branch_from_buffers(out, hb, "wbar", systems.n_dof, n_intervals=n_int, system_key=fingerprint(systems) if detect else "",
                               note="; ".join(notes))


def set_zeta(system, zeta):
    """system with damping ratio zeta (the parameter setter of a continuation in zeta)."""
    return system.with_zeta(zeta)


def zeta_guesses(system: System, zetas, wbar: float, *, hb: HarmonicBalance | None = None, tol: float = 1e-10):
    """Initial guesses θ_c (B, n(2K+1)) at ω̄ = `wbar` for damping ratios `zetas`, from one
    continuation in ζ that starts at the largest ζ.

    Newton from θ_c = 0 is not reliable at light damping (at ω̄ = 0.2, K = 25 it fails for
    ζ ≲ 0.03 even with a line search): the response there is far from zero. The ζ-branch
    starts where it does converge and walks down; each guess is the linear interpolation between
    the stored points that bracket ζ_j, which the first Newton solve of the batch then polishes.
    """
    from ._continuation import continuation

    hb = HarmonicBalance() if hb is None else hb
    z = np.asarray(zetas, np.float64)
    lo, hi = float(z.min()), float(z.max())
    if hi - lo < 1e-12:
        return np.zeros((len(z), hb.n_unknowns(system)))
    # where Newton from zero fails at the largest ζ (at ω̄ = 0.2, K = 25 it sits at the edge of
    # convergence near ζ = 0.043: XLA's two CPU emitters' rounding decided it), `continuation`
    # reaches its first point by continuation in the forcing level
    br = continuation(system, lo, hi, hb=hb, direction="down", parameter=set_zeta, parameter_name="zeta", wbar=wbar,
                      ds=0.01, ds_max=0.05, max_points=4000, tol=tol).trim()
    Z, X = np.asarray(br.lam), np.asarray(br.theta_c)
    if int(br.status) != 0:
        raise RuntimeError(f"zeta_guesses: the continuation in zeta at wbar = {wbar} stopped ({br.message}); "
                           "give `guess` explicitly")
    order = np.argsort(Z)
    Z, X = Z[order], X[order]
    return np.stack([np.array([np.interp(zj, Z, X[:, c]) for c in range(X.shape[1])]) for zj in z])


@programs.jit
def _points_stability(systems, sid, X, W, mono, hb, K_hill, N_hill, n_intervals, hill):
    """Stability of points (θ_c X[i] at ω̄ W[i] of system sid[i]), vmapped; mono: None, or each
    point's (Φ, ⟨tr M⁻¹(C + D)⟩) as the continuation's detection stored them, used instead of
    computing the monodromy."""
    from ._stability import hill_inputs, monodromy, monodromy_verdict, stability_from

    def one(j, x, w, m):
        s = jax.tree_util.tree_map(lambda a: a[j], systems)
        Phi, trace_mean = monodromy(x, w, s, hb, n_intervals)[:2] if m is None else m
        if not hill:
            return monodromy_verdict(Phi)
        B, wb = hill_inputs(x, w, s, hb, K_hill=K_hill, N_hill=N_hill)
        st = stability_from(jnp.linalg.eigvals(B), wb, Phi, trace_mean, s.n_dof)
        return dict(stable=st.stable, multipliers=st.multipliers, stable_hill=st.stable_hill, E_d=st.E_d, E_max=st.E_max,
                    E_d_phys=st.E_d_phys, E_max_phys=st.E_max_phys)

    out = jax.vmap(one)(sid, X, W, mono)
    mu = out.pop("multipliers")
    return dict(out, mu_re=mu.real, mu_im=mu.imag)


HILL_KEYS = ("stable_hill", "E_d", "E_max", "E_d_phys", "E_max_phys")


def batch_stability(systems: System, branches: Branch, *, K_hill: int | None = None, N_hill: int | None = None,
                    n_intervals: int | None = None, hill: bool = True, piece: int = 16) -> dict:
    """Monodromy (and Hill) stability of every stored point of every branch of a batch.

    The valid points of all branches are gathered into one flat list (no work on padding) and
    evaluated by one vmapped program in pieces of `piece` points (`_stability._in_pieces`: the
    last piece padded), so memory stays bounded whatever the number of branches and nothing
    recompiles. 16 points (as `stability`): a 32-ζ `hbmjax batch` at K = 25, N_t = 4096
    peaked at 1.74 GB (client and 2 workers) against 2.22 GB with pieces of 64 (each worker
    ~0.24 GB less), in 60 s against 63 s. Branches from `batch_continuation` with detection
    (the default) carry each point's monodromy; for the same `systems` and n_intervals it is used,
    not computed again (as in `stability`).

    Arguments:
        hill: also Hill's eigenvalues (E_d, E_max, stable_hill); False: monodromy only.
        K_hill, N_hill, n_intervals: as `stability`.
    Returns a dict of NumPy arrays of shape (B, P) (padding: NaN, or False for the flags):
    stable, multipliers (B, P, 2n) complex (monodromy Floquet multipliers, sorted by modulus),
    and with hill=True stable_hill, E_d, E_max, E_d_phys, E_max_phys.
    """
    from ._stability import _in_pieces, default_hill_harmonics, default_intervals, stored_monodromy

    hb = branches.hb
    K_hill = default_hill_harmonics(hb, systems.n_dof) if K_hill is None else check_int("K_hill", K_hill, lo=hb.K)
    N_hill = max(4 * hb.N_t, 4 * K_hill) if N_hill is None else check_int("N_hill", N_hill, lo=2 * K_hill + 1)
    n_intervals = default_intervals(hb) if n_intervals is None else check_int("n_intervals", n_intervals, lo=16)
    piece = check_int("piece", piece, lo=1)
    hill = bool(hill)
    npts = np.asarray(branches.n_points)
    B, P = np.asarray(branches.wbar).shape
    sid = np.concatenate([np.full(n, j, np.int32) for j, n in enumerate(npts)] + [np.zeros(0, np.int32)])
    pid = np.concatenate([np.arange(n) for n in npts] + [np.zeros(0, int)])
    m2 = 2 * systems.n_dof
    out = dict(stable=np.zeros((B, P), bool), multipliers=np.full((B, P, m2), np.nan + 0j))
    if hill:
        out.update({k: np.full((B, P), np.nan) for k in ("E_d", "E_max", "E_d_phys", "E_max_phys")})
        out["stable_hill"] = np.zeros((B, P), bool)
    M = len(sid)
    if M == 0:
        return out
    Y = np.asarray(branches.y)
    X, W = Y[sid, pid, :-1], np.asarray(branches.wbar)[sid, pid]
    mono = stored_monodromy(systems, branches, n_intervals)  # the detection's monodromy at each point, if it stands
    mono = () if mono is None else (mono[0][sid, pid], mono[1][sid, pid])
    r = _in_pieces(lambda j, x, w, *m: _points_stability(systems, j, x, w, m or None, hb, K_hill, N_hill, n_intervals, hill),
                   *(jnp.asarray(a) for a in (sid, X, W) + mono), piece=piece)
    r = {k: np.asarray(v) for k, v in r.items()}
    for k in ("stable",) + (HILL_KEYS if hill else ()):
        out[k][sid, pid] = r[k]
    out["multipliers"][sid, pid] = r["mu_re"] + 1j * r["mu_im"]
    return out

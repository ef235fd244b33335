r"""Many branches in one compiled call: a work queue of continuation jobs, sharded over devices.

A plain `vmap` of the single-branch loop runs lock-step: every branch takes as many steps as
the longest (on the paper branch 48 to 228 steps between ζ = 0.2 and 0.03) and the batch costs
max(steps)·B instead of Σ steps. Here L lanes share one `lax.while_loop`; each lane continues one
job (one system of the batch) and, when its branch ends, takes the next job from the queue. The
loop therefore costs ≈ Σ steps / L iterations of L lanes, and only the tail of the queue idles.

A lane's first step is the initial solve written as the same bordered Newton as every other step
(row e_λ fixes λ = λ_start), so one body serves both and vmap evaluates nothing twice.

Scale-out uses JAX's own machinery: `shard_map` over a 1-D mesh of all devices (`jax.devices()`,
which spans every process after `jax.distributed.initialize`); each device runs the queue on its
share of the jobs. Jobs are dealt round-robin, so devices get similar mixes of long and short
branches.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from ._continuation import check_step_control
from ._continuation import INITIAL_FAILED, LEFT_RANGE, MAX_POINTS, MAX_STEPS, REACHED_END, STEP_TOO_SMALL, Branch, bordered_solve
from ._residual import HarmonicBalance, _set_frequency
from ._system import System
from ._validate import as_float_array, check_choice, check_int, check_range


def _queue(systems, guesses, scal, *, hb, setter, max_points, lanes):
    """Continue every job of `systems` (leading axis J) with `lanes` lanes. Returns buffers (J, ...)."""
    lam_start, lam_end, wbar_fixed, dirn, ds0, ds_min, ds_max, tol, max_iter, cos_turn, max_steps = scal
    J, N = guesses.shape
    L, P = lanes, max_points
    e_lam = jnp.zeros(N + 1).at[-1].set(1.0)

    def lane_solve(job, start, y, t, ds):
        s = jax.tree_util.tree_map(lambda a: a[jnp.minimum(job, J - 1)], systems)
        y_first = jnp.concatenate([guesses[jnp.minimum(job, J - 1)], lam_start[None]])
        row = jnp.where(start, e_lam, t)
        anchor = jnp.where(start, y_first, y + ds * t)
        z, r, its, res, tn = bordered_solve(
            hb, setter, s, wbar_fixed, row, anchor, anchor, tol=tol,
            max_iter=jnp.where(start, 4 * max_iter, max_iter), max_step=jnp.where(start, 0.2, jnp.inf),
        )
        return z, r, its, res, jnp.where(start, dirn * tn, tn)

    def cond(st):
        return jnp.any(st["active"])

    def body(st):
        job, start, y, t, ds, n = st["job"], st["start"], st["y"], st["t"], st["ds"], st["n"]
        z, r, its, res, tn = jax.vmap(lane_solve)(job, start, y, t, ds)
        finite = jnp.all(jnp.isfinite(tn), axis=1)
        turn_ok = (jnp.sum(tn * t, axis=1) >= cos_turn) | (ds <= ds_min * 1.000001)
        ok = st["active"] & (res == 0) & finite & (start | turn_ok)
        k = jnp.where(start, 0, n)
        jw = jnp.where(st["active"], job, J)  # idle lanes write to the spare row J
        sel = lambda new, buf: buf.at[jw, k].set(jnp.where(ok.reshape((-1,) + (1,) * (new.ndim - 1)), new, buf[jw, k]))
        Y = sel(z, st["Y"])
        T = sel(tn, st["T"])
        S = sel(jnp.where(start[:, None], 0.0, z - y), st["S"])
        R = sel(r, st["R"])
        IT = sel(its.astype(jnp.int32), st["IT"])
        C = st["C"].at[jw, k].set(st["C"][jw, k] | ok)
        n_new = k + ok.astype(jnp.int32)
        steps = st["steps"] + (~start).astype(jnp.int32)
        rej = st["rej"] + ((~start) & ~ok).astype(jnp.int32)
        grow = jnp.clip(jnp.sqrt(4.0 / jnp.maximum(its, 1)), 0.5, 2.0)
        ds_next = jnp.where(start, ds, jnp.where(ok, jnp.clip(ds * grow, ds_min, ds_max), ds * 0.5))
        lam = z[:, -1]
        span = jnp.abs(lam_end - lam_start)
        run = jnp.asarray(-1, jnp.int32)
        status = jnp.where(start, jnp.where(ok, run, INITIAL_FAILED), run)
        step = ~start
        status = jnp.where(step & ok & ((lam - lam_end) * dirn >= 0), REACHED_END, status)
        status = jnp.where(step & (status < 0) & ok & ((lam - lam_start) * dirn < -0.05 * span), LEFT_RANGE, status)
        status = jnp.where(step & (status < 0) & (ds_next < ds_min * 0.999999), STEP_TOO_SMALL, status)
        status = jnp.where((status < 0) & (n_new >= P), MAX_POINTS, status)
        status = jnp.where(step & (status < 0) & (steps >= max_steps), MAX_STEPS, status)
        fin = st["active"] & (status >= 0)
        jf = jnp.where(fin, job, J)
        n_out = st["n_out"].at[jf].set(jnp.where(fin, n_new, st["n_out"][jf]))
        rej_out = st["rej_out"].at[jf].set(jnp.where(fin, rej, st["rej_out"][jf]))
        status_out = st["status_out"].at[jf].set(jnp.where(fin, status, st["status_out"][jf]))
        # refill finished lanes from the queue, in lane order
        new_job = st["next"] + jnp.cumsum(fin.astype(jnp.int32)) - 1
        take = fin & (new_job < J)
        job = jnp.where(take, new_job, jnp.where(fin, J, job)).astype(jnp.int32)
        active = jnp.where(fin, take, st["active"])
        return dict(
            job=job, start=take, active=active,
            y=jnp.where(ok[:, None], z, y), t=jnp.where(ok[:, None], tn, t),
            ds=jnp.where(take, ds0, jnp.maximum(ds_next, ds_min * 0.5)),
            n=jnp.where(take, 0, n_new), steps=jnp.where(take, 0, steps), rej=jnp.where(take, 0, rej),
            next=(st["next"] + jnp.sum(fin)).astype(jnp.int32),
            Y=Y, T=T, S=S, R=R, IT=IT, C=C, n_out=n_out, rej_out=rej_out, status_out=status_out,
        )

    lane_job = jnp.arange(L, dtype=jnp.int32)
    st = dict(
        job=lane_job, start=jnp.ones(L, bool), active=lane_job < J,
        y=jnp.zeros((L, N + 1)), t=jnp.zeros((L, N + 1)), ds=jnp.full((L,), ds0),
        n=jnp.zeros(L, jnp.int32), steps=jnp.zeros(L, jnp.int32), rej=jnp.zeros(L, jnp.int32),
        next=jnp.asarray(L, jnp.int32),
        Y=jnp.zeros((J + 1, P, N + 1)), T=jnp.zeros((J + 1, P, N + 1)), S=jnp.zeros((J + 1, P, N + 1)),
        R=jnp.full((J + 1, P), jnp.nan), IT=jnp.zeros((J + 1, P), jnp.int32), C=jnp.zeros((J + 1, P), bool),
        n_out=jnp.zeros(J + 1, jnp.int32), rej_out=jnp.zeros(J + 1, jnp.int32),
        status_out=jnp.full(J + 1, INITIAL_FAILED, jnp.int32),
    )
    st = jax.lax.while_loop(cond, body, st)
    out = {k: st[k][:J] for k in ("Y", "T", "S", "R", "IT", "C", "n_out", "rej_out", "status_out")}
    wb = jax.vmap(lambda s, Yj: jax.vmap(lambda lam: setter(s, lam, wbar_fixed)[0])(Yj[:, -1]))(systems, out["Y"])
    out["wbar"] = wb
    return out


@eqx.filter_jit
def _queue_jit(systems, guesses, scal, hb, setter, max_points, lanes):
    return _queue(systems, guesses, scal, hb=hb, setter=setter, max_points=max_points, lanes=lanes)


@functools.lru_cache(maxsize=None)
def _mesh(n_devices):
    devs = np.asarray(jax.devices()[:n_devices])
    return jax.sharding.Mesh(devs, ("batch",), axis_types=(jax.sharding.AxisType.Auto,))


_SHARDED = {}


def _queue_sharded(mesh, hb, setter, max_points, lanes):
    key = (mesh, hb, setter, max_points, lanes)  # _mesh is cached, so equal meshes share the compiled program
    if key not in _SHARDED:
        spec = PartitionSpec("batch")
        f = jax.shard_map(
            lambda s, g, c: _queue(s, g, c, hb=hb, setter=setter, max_points=max_points, lanes=lanes),
            mesh=mesh, in_specs=(spec, spec, PartitionSpec()), out_specs=spec, check_vma=False,
        )
        _SHARDED[key] = jax.jit(f)
    return _SHARDED[key]


def _deal(B, n_dev):
    """Round-robin deal of B jobs over n_dev devices, padded to per_dev·n_dev: job order[r] sits
    at row r of the device-major concatenation; inv undoes it."""
    per_dev = -(-B // n_dev)
    Bp = per_dev * n_dev
    order = np.concatenate([np.arange(d, Bp, n_dev) for d in range(n_dev)])
    inv = np.empty(Bp, int)
    inv[order] = np.arange(Bp)
    return per_dev, order, inv


def _global(x, sharding):
    """A global array from the full host value (every process holds all of it)."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def _to_host(tree):
    if jax.process_count() == 1:
        return jax.tree_util.tree_map(np.asarray, tree)
    from jax.experimental import multihost_utils

    return jax.tree_util.tree_map(np.asarray, multihost_utils.process_allgather(tree, tiled=True))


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
    devices: int | None = None,
) -> Branch:
    """Frequency continuation of every system of a batch in one compiled call.

    Arguments:
        systems: a batched `System`: every leaf has a leading axis B (e.g. from
            `jax.vmap(system.with_zeta)(zetas)` or `stack_systems`). Changing values never recompiles.
        start, stop, direction, ds, ds_min, ds_max, max_points, max_steps, tol, max_iter, max_turn:
            as `continuation` (the same step control, so each branch is the one `continuation` gives).
        guess: θ_c at the first point of each branch, shape (B, n(2K+1)) or (n(2K+1),) (default zeros).
        lanes: branches advanced together per device (default min(B per device, 4) on CPU, where
            batched LAPACK calls loop so more lanes only add lock-step idling; all on GPU).
        devices: number of devices to shard the batch over (default: 1; `len(jax.devices())` spans
            all processes after `jax.distributed.initialize`).

    Returns a batched `Branch` (leading axis B on every array; `branch.select(i)` is branch i).
    """
    hb = HarmonicBalance() if hb is None else hb
    check_choice("direction", direction, ("up", "down"))
    start = float(as_float_array("start", start, ndim=0))
    stop = float(as_float_array("stop", stop, ndim=0))
    check_range("wbar_min", min(start, stop), lo=0.0, lo_open=True)
    if not start < stop:
        raise ValueError(f"need 0 < wbar_min < wbar_max, got wbar_min = {start}, wbar_max = {stop}")
    max_points, max_steps, max_iter = check_step_control(ds, ds_min, ds_max, tol, max_turn, max_points, max_steps, max_iter)
    B = batch_size(systems)
    n_dev = 1 if devices is None else check_int("devices", devices, lo=1, hi=len(jax.devices()))
    per_dev = -(-B // n_dev)
    if lanes is None:
        lanes = per_dev if jax.default_backend() != "cpu" else min(per_dev, 4)
    lanes = check_int("lanes", lanes, lo=1, hi=per_dev)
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
    f64 = lambda v: np.asarray(v, np.float64)
    scal = (f64(lam_start), f64(lam_end), f64(0.0), f64(dirn), f64(min(ds, ds_max)), f64(ds_min), f64(ds_max), f64(tol),
            np.asarray(max_iter), f64(np.cos(max_turn)), np.asarray(max_steps))
    if n_dev == 1 and jax.process_count() == 1:
        out = _queue_jit(systems, jnp.asarray(G), tuple(jnp.asarray(v) for v in scal), hb, _set_frequency, max_points, lanes)
        out = jax.tree_util.tree_map(np.asarray, out)
    elif jax.process_count() == 1:
        # Local devices: one program per device, dispatched asynchronously (they run
        # concurrently). The shard_map program hung on 2 host devices for 64 ζ at K = 25
        # (0 % CPU, jax 0.10.2), as the sharded stability program did.
        _, order, inv = _deal(B, n_dev)
        devs = jax.devices()[:n_dev]
        parts = []
        for d in range(n_dev):
            src = np.minimum(order[d * per_dev:(d + 1) * per_dev], B - 1)
            put = lambda a, d=d, src=src: jax.device_put(np.asarray(a)[src], devs[d])
            sc = tuple(jax.device_put(np.asarray(v), devs[d]) for v in scal)
            parts.append(_queue_jit(jax.tree_util.tree_map(put, systems), put(G), sc, hb, _set_frequency, max_points, lanes))
        out = {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in parts[0]}
        out = {k: v[inv][:B] for k, v in out.items()}
    else:
        # round-robin deal: job i goes to device i % D; pad with copies of the last job
        _, order, inv = _deal(B, n_dev)
        src = np.minimum(order, B - 1)
        mesh = _mesh(n_dev)
        sh = NamedSharding(mesh, PartitionSpec("batch"))
        rep = NamedSharding(mesh, PartitionSpec())
        host_sys = jax.tree_util.tree_map(lambda a: np.asarray(a)[src], systems)
        gsys = jax.tree_util.tree_map(lambda a: _global(a, sh), host_sys)
        gG = _global(G[src], sh)
        gscal = tuple(_global(v, rep) for v in scal)
        out = _to_host(_queue_sharded(mesh, hb, _set_frequency, max_points, lanes)(gsys, gG, gscal))
        out = {k: v[inv][:B] for k, v in out.items()}
    return Branch(
        y=jnp.asarray(out["Y"]), wbar=jnp.asarray(out["wbar"]), tangent=jnp.asarray(out["T"]), step=jnp.asarray(out["S"]),
        residual_norm=jnp.asarray(out["R"]), iterations=jnp.asarray(out["IT"]), converged=jnp.asarray(out["C"]),
        n_points=jnp.asarray(out["n_out"]), n_rejected=jnp.asarray(out["rej_out"]), status=jnp.asarray(out["status_out"]),
        hb=hb, parameter="wbar", n_dof=systems.n_dof,
    )


def _set_zeta(system, zeta):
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
    br = continuation(system, lo, hi, hb=hb, direction="down", parameter=_set_zeta, parameter_name="zeta", wbar=wbar,
                      ds=0.01, ds_max=0.05, max_points=4000, tol=tol).trim()
    Z, X = np.asarray(br.lam), np.asarray(br.theta_c)
    if int(br.status) != 0:
        raise RuntimeError(f"zeta_guesses: the continuation in zeta at wbar = {wbar} stopped ({br.message}); "
                           "give `guess` explicitly")
    order = np.argsort(Z)
    Z, X = Z[order], X[order]
    return np.stack([np.array([np.interp(zj, Z, X[:, c]) for c in range(X.shape[1])]) for zj in z])


@eqx.filter_jit
def _points_stability(systems, sid, X, W, hb, K_hill, N_hill, n_intervals):
    from ._stability import point_stability

    def one(j, x, w):
        s = jax.tree_util.tree_map(lambda a: a[j], systems)
        return point_stability(x, w, s, hb, K_hill=K_hill, N_hill=N_hill, n_intervals=n_intervals)

    st = jax.vmap(one)(sid, X, W)
    mu = st.multipliers
    return dict(stable=st.stable, stable_hill=st.stable_hill, E_d=st.E_d, E_max=st.E_max, E_d_phys=st.E_d_phys,
                E_max_phys=st.E_max_phys, mu_re=mu.real, mu_im=mu.imag)


def batch_stability(systems: System, branches: Branch, *, K_hill: int | None = None, N_hill: int | None = None,
                    n_intervals: int | None = None, devices: int | None = None) -> dict:
    """Hill and monodromy stability of every stored point of every branch of a batch.

    The valid points of all branches are gathered into one flat list (no work on padding) and
    evaluated in one vmapped call, split over `devices` devices with `shard_map`.

    Returns a dict of NumPy arrays of shape (B, P) (padding: NaN, or False for the flags):
    stable, stable_hill, E_d, E_max, E_d_phys, E_max_phys, and multipliers (B, P, 2n) complex
    (monodromy Floquet multipliers, sorted by modulus).
    """
    from ._stability import default_hill_harmonics, default_intervals

    hb = branches.hb
    K_hill = default_hill_harmonics(hb) if K_hill is None else check_int("K_hill", K_hill, lo=hb.K)
    N_hill = max(4 * hb.N_t, 4 * K_hill) if N_hill is None else check_int("N_hill", N_hill, lo=2 * K_hill + 1)
    n_intervals = default_intervals(hb) if n_intervals is None else check_int("n_intervals", n_intervals, lo=16)
    n_dev = 1 if devices is None else check_int("devices", devices, lo=1, hi=len(jax.devices()))
    npts = np.asarray(branches.n_points)
    B, P = np.asarray(branches.wbar).shape
    sid = np.concatenate([np.full(n, j, np.int32) for j, n in enumerate(npts)] + [np.zeros(0, np.int32)])
    pid = np.concatenate([np.arange(n) for n in npts] + [np.zeros(0, int)])
    m2 = 2 * systems.n_dof
    out = {k: np.full((B, P), np.nan) for k in ("E_d", "E_max", "E_d_phys", "E_max_phys")}
    out.update(stable=np.zeros((B, P), bool), stable_hill=np.zeros((B, P), bool),
               multipliers=np.full((B, P, m2), np.nan + 0j))
    M = len(sid)
    if M == 0:
        return out
    Y = np.asarray(branches.y)
    X, W = Y[sid, pid, :-1], np.asarray(branches.wbar)[sid, pid]
    # Points are split over devices by dispatching one program per device (asynchronously, so
    # they run concurrently), not by shard_map: a sharded program holding both the LAPACK eig
    # and the Magnus scan deadlocked on 2 host devices (jax 0.10.2), while each device running
    # its own copy does not. Across processes each process evaluates its own devices' parts.
    devs = jax.devices()[:n_dev]
    per = -(-M // n_dev)
    pad = np.minimum(np.arange(per * n_dev), M - 1)
    sid_p, X_p, W_p = sid[pad], X[pad], W[pad]
    mine = [d for d, dev in enumerate(devs) if dev.process_index == jax.process_index()]
    parts = []
    for d in mine:
        sl = slice(d * per, (d + 1) * per)
        put = lambda a: jax.device_put(np.asarray(a), devs[d])
        parts.append(_points_stability(jax.tree_util.tree_map(put, systems), put(sid_p[sl]), put(X_p[sl]), put(W_p[sl]),
                                       hb, K_hill, N_hill, n_intervals))
    local = {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in parts[0]}
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        local = {k: np.asarray(v).reshape((-1,) + v.shape[1:]) for k, v in multihost_utils.process_allgather(local, tiled=True).items()}
    r = {k: v[:M] for k, v in local.items()}
    for k in ("E_d", "E_max", "E_d_phys", "E_max_phys", "stable", "stable_hill"):
        out[k][sid, pid] = r[k]
    out["multipliers"][sid, pid] = r["mu_re"] + 1j * r["mu_im"]
    return out

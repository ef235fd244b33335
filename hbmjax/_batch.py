r"""Many branches in one compiled call: the work-queue loop (`_loop.run_queue`) over a batch of
systems, sharded over devices.

A plain `vmap` of a single-branch loop runs lock-step: every branch takes as many steps as the
longest (on the paper branch 48 to 228 steps between ζ = 0.2 and 0.03), so the batch costs
max(steps)·B instead of Σ steps; the queue's L lanes each take the next job when their branch
ends (see `_loop`).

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

from ._continuation import Branch, branch_from_buffers, check_step_control, step_control
from ._loop import run_queue, run_queue_jit
from ._stability import default_intervals
from ._residual import HarmonicBalance, _set_frequency
from ._system import System
from ._validate import as_float_array, check_choice, check_int, check_range


@functools.lru_cache(maxsize=None)
def _mesh(n_devices):
    devs = np.asarray(jax.devices()[:n_devices])
    return jax.sharding.Mesh(devs, ("batch",), axis_types=(jax.sharding.AxisType.Auto,))


_SHARDED = {}


def _queue_sharded(mesh, hb, setter, max_points, lanes, detect, n_intervals):
    key = (mesh, hb, setter, max_points, lanes, detect, n_intervals)  # _mesh is cached: equal meshes share the program
    if key not in _SHARDED:
        spec = PartitionSpec("batch")
        f = jax.shard_map(
            lambda s, g, o, c: run_queue(s, g, o, c, hb=hb, setter=setter, max_points=max_points, lanes=lanes, detect=detect,
                                         n_intervals=n_intervals),
            mesh=mesh, in_specs=(spec, spec, spec, PartitionSpec()), out_specs=spec, check_vma=False,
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
    detect: bool = True,
    resolution: float = 1e-3,
) -> Branch:
    """Frequency continuation of every system of a batch in one compiled call.

    Arguments:
        systems: a batched `System`: every leaf has a leading axis B (e.g. from
            `jax.vmap(system.with_zeta)(zetas)` or `stack_systems`). Changing values never recompiles.
        start, stop, direction, ds, ds_min, ds_max, max_points, max_steps, tol, max_iter, max_turn,
            detect, resolution: as `continuation` (the same step function and loop, so each branch is
            the one `continuation` gives).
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
    max_points, max_steps, max_iter = check_step_control(ds, ds_min, ds_max, tol, max_turn, max_points, max_steps, max_iter,
                                                         resolution)
    detect = bool(detect)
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
    ctl = jax.tree_util.tree_map(np.asarray, step_control(lam_start, lam_end, 0.0, dirn, ds, ds_min, ds_max, tol, max_iter,
                                                          max_turn, max_steps, resolution))
    O = np.zeros((B, N + 1))
    O[:, -1] = dirn  # first tangent along ±e_λ
    n_int = default_intervals(hb)
    static = (hb, _set_frequency, max_points, lanes, detect, n_int)
    if n_dev == 1 and jax.process_count() == 1:
        out = run_queue_jit(systems, jnp.asarray(G), jnp.asarray(O), jax.tree_util.tree_map(jnp.asarray, ctl), *static)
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
            sc = jax.tree_util.tree_map(lambda v, d=d: jax.device_put(v, devs[d]), ctl)
            parts.append(run_queue_jit(jax.tree_util.tree_map(put, systems), put(G), put(O), sc, *static))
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
        gctl = jax.tree_util.tree_map(lambda v: _global(v, rep), ctl)
        out = _to_host(_queue_sharded(mesh, *static)(gsys, _global(G[src], sh), _global(O[src], sh), gctl))
        out = {k: v[inv][:B] for k, v in out.items()}
    return branch_from_buffers(out, hb, "wbar", systems.n_dof)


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

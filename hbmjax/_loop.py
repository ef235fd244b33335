r"""The one continuation loop: a work queue of branches in one `lax.while_loop`.

Every continuation goes through `run_queue`: `continuation` (one job, one lane) and
`batch_continuation` (many jobs). L lanes share the loop; each lane continues one job (one system
of the batch) by `_step.step` and, when its branch ends, takes the next job from the queue. A
plain vmap of a single-branch loop runs lock-step (every branch takes as many steps as the
longest); the queue costs ≈ Σ steps / L iterations of L lanes, and only its tail idles.

A lane's first step is the solve of the initial point, written as the same bordered Newton as
every other step (row e_λ fixes λ = λ_start), so one body serves both and vmap evaluates nothing
twice.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _programs as programs
from ._step import INITIAL_FAILED, N_TESTS, LaneState, StepControl, branch_status, step

BUFFERS = ("Y", "T", "S", "R", "IT", "C")


def member(systems, j):
    """System j of a batched System (array leaves indexed; functions and other leaves shared)."""
    return jax.tree_util.tree_map(lambda a: a[j] if eqx.is_array(a) else a, systems)


def batched(system, B: int = 1):
    """A batched System of B copies of `system` (leading axis on every array leaf). A concrete
    leaf is broadcast in NumPy (an eager jnp operation is a program to lower and load in every
    process); a traced one (`batched` inside `jit` or `vmap`) by jnp."""
    def one(a):
        if isinstance(a, jax.core.Tracer):
            return jnp.broadcast_to(a, (B,) + jnp.shape(a))
        return jax.device_put(np.array(np.broadcast_to(np.asarray(a), (B,) + np.shape(a))))

    return jax.tree_util.tree_map(lambda a: one(a) if eqx.is_array_like(a) else a, system)


def run_queue(systems, guesses, orients, ctl: StepControl, *, hb, setter, max_points: int, lanes: int, detect: bool,
              n_intervals: int):
    """Continue every job of `systems` (a batched System, leading axis J) from θ_c = guesses[j]
    (J, N) at λ_start, the first tangent oriented along orients[j] (J, N+1). Returns a dict of
    buffers with leading axis J: Y, T, S (P, N+1), R, IT, C (P,), n_out, rej_out, status_out, lin_out, linrej_out, wbar (P,),
    and with `detect` PHI (P, 2n, 2n), TRM (P,): the monodromy and ⟨tr M⁻¹(C + D)⟩ at each stored point (NaN on padding)."""
    J, N = guesses.shape
    L, P = lanes, max_points
    m = 2 * systems.n_dof if detect else 1  # the monodromy's size (the curves' loops, without detection, pass other pytrees)

    def lane_step(job, start, lane):
        jc = jnp.minimum(job, J - 1)
        s = member(systems, jc)
        y_first = jnp.concatenate([guesses[jc], ctl.lam_start[None]])
        return step(s, lane, start, y_first, orients[jc], ctl, hb=hb, setter=setter, detect=detect, n_intervals=n_intervals)

    def cond(st):
        return jnp.any(st["active"])

    def body(st):
        job, start, lane, n = st["job"], st["start"], st["lane"], st["n"]
        if L == 1:  # one lane (`continuation`, the curves): the step itself, not a vmap of size 1, 7 %
            # faster (the paper branch, with or without detection: median ratio 0.93 over 12 alternating
            # calls in one process)
            ok, z, r, its, n_lin, new = jax.tree_util.tree_map(lambda a: a[None], lane_step(
                *jax.tree_util.tree_map(lambda a: a[0], (job, start, lane))))
        else:
            ok, z, r, its, n_lin, new = jax.vmap(lane_step)(job, start, lane)
        ok = ok & st["active"]
        k = jnp.where(start, 0, n)
        jw = jnp.where(st["active"], job, J)  # idle lanes write to the spare row J
        # `buf.at[k].set(where(ok, new, old))` keeps updates in place under vmap
        sel = lambda v, buf: buf.at[jw, k].set(jnp.where(ok.reshape((-1,) + (1,) * (v.ndim - 1)), v, buf[jw, k]))
        Y = sel(z, st["Y"])
        T = sel(new.t, st["T"])
        S = sel(jnp.where(start[:, None], 0.0, z - lane.y), st["S"])
        R = sel(r, st["R"])
        IT = sel(its.astype(jnp.int32), st["IT"])
        C = st["C"].at[jw, k].set(st["C"][jw, k] | ok)
        n_new = k + ok.astype(jnp.int32)
        steps = st["steps"] + (~start).astype(jnp.int32)
        rej = st["rej"] + ((~start) & ~ok).astype(jnp.int32)
        n_lin = n_lin.astype(jnp.int32)  # linearisations of the attempt (residual-only checks not counted)
        lin = st["lin"] + n_lin
        linrej = st["linrej"] + jnp.where(ok, 0, n_lin)
        status = jax.vmap(lambda s0, o, l, nn, sp, d: branch_status(s0, o, l, nn, sp, d, ctl, P))(
            start, ok, z[:, -1], n_new, steps, new.ds)
        fin = st["active"] & (status >= 0)
        jf = jnp.where(fin, job, J)
        n_out = st["n_out"].at[jf].set(jnp.where(fin, n_new, st["n_out"][jf]))
        rej_out = st["rej_out"].at[jf].set(jnp.where(fin, rej, st["rej_out"][jf]))
        lin_out = st["lin_out"].at[jf].set(jnp.where(fin, lin, st["lin_out"][jf]))
        linrej_out = st["linrej_out"].at[jf].set(jnp.where(fin, linrej, st["linrej_out"][jf]))
        status_out = st["status_out"].at[jf].set(jnp.where(fin, status, st["status_out"][jf]))
        # refill finished lanes from the queue, in lane order
        new_job = st["next"] + jnp.cumsum(fin.astype(jnp.int32)) - 1
        take = fin & (new_job < J)
        job = jnp.where(take, new_job, jnp.where(fin, J, job)).astype(jnp.int32)
        active = jnp.where(fin, take, st["active"])
        ds = jnp.where(take, ctl.ds0, jnp.maximum(new.ds, ctl.ds_min * 0.5))
        new = LaneState(y=new.y, t=new.t, t_prev=new.t_prev, ds=ds, G=new.G, G_prev=new.G_prev, h_prev=new.h_prev,
                        has_prev=new.has_prev & ~take, Phi=new.Phi, trace_mean=new.trace_mean)
        mono = {}
        if detect:  # the monodromy at each stored point, for `stability`
            mono = dict(PHI=sel(new.Phi, st["PHI"]), TRM=sel(new.trace_mean, st["TRM"]))
        return dict(
            job=job, start=take, active=active, lane=new,
            n=jnp.where(take, 0, n_new), steps=jnp.where(take, 0, steps), rej=jnp.where(take, 0, rej),
            lin=jnp.where(take, 0, lin), linrej=jnp.where(take, 0, linrej), lin_out=lin_out, linrej_out=linrej_out,
            next=(st["next"] + jnp.sum(fin)).astype(jnp.int32),
            Y=Y, T=T, S=S, R=R, IT=IT, C=C, n_out=n_out, rej_out=rej_out, status_out=status_out, **mono,
        )

    lane_job = jnp.arange(L, dtype=jnp.int32)
    lane0 = LaneState(y=jnp.zeros((L, N + 1)), t=jnp.zeros((L, N + 1)), t_prev=jnp.zeros((L, N + 1)), ds=jnp.full((L,), ctl.ds0),
                      G=jnp.ones((L, N_TESTS)), G_prev=jnp.ones((L, N_TESTS)), h_prev=jnp.ones(L), has_prev=jnp.zeros(L, bool),
                      Phi=jnp.zeros((L, m, m)), trace_mean=jnp.zeros(L))
    st = dict(
        job=lane_job, start=jnp.ones(L, bool), active=lane_job < J, lane=lane0,
        n=jnp.zeros(L, jnp.int32), steps=jnp.zeros(L, jnp.int32), rej=jnp.zeros(L, jnp.int32),
        lin=jnp.zeros(L, jnp.int32), linrej=jnp.zeros(L, jnp.int32),
        next=jnp.asarray(L, jnp.int32),
        Y=jnp.zeros((J + 1, P, N + 1)), T=jnp.zeros((J + 1, P, N + 1)), S=jnp.zeros((J + 1, P, N + 1)),
        R=jnp.full((J + 1, P), jnp.nan), IT=jnp.zeros((J + 1, P), jnp.int32), C=jnp.zeros((J + 1, P), bool),
        n_out=jnp.zeros(J + 1, jnp.int32), rej_out=jnp.zeros(J + 1, jnp.int32),
        lin_out=jnp.zeros(J + 1, jnp.int32), linrej_out=jnp.zeros(J + 1, jnp.int32),
        status_out=jnp.full(J + 1, INITIAL_FAILED, jnp.int32),
    )
    if detect:
        st.update(PHI=jnp.full((J + 1, P, m, m), jnp.nan), TRM=jnp.full((J + 1, P), jnp.nan))
    st = jax.lax.while_loop(cond, body, st)
    out = {k: st[k][:J] for k in BUFFERS + ("n_out", "rej_out", "status_out", "lin_out", "linrej_out") + (("PHI", "TRM") if detect else ())}
    out["wbar"] = jax.vmap(lambda j, Yj: jax.vmap(lambda lam: setter(member(systems, j), lam, ctl.wbar_fixed)[0])(Yj[:, -1]))(
        jnp.arange(J), out["Y"])
    return out


@programs.jit
def run_queue_jit(systems, guesses, orients, ctl, hb, setter, max_points, lanes, detect, n_intervals):
    """`run_queue` compiled (hb, setter, max_points, lanes, detect, n_intervals are static)."""
    return run_queue(systems, guesses, orients, ctl, hb=hb, setter=setter, max_points=max_points, lanes=lanes,
                     detect=detect, n_intervals=n_intervals)

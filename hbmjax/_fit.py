r"""Fitting clutch-stage parameters to a measured frequency response, and damper design by gradients.

Model value at each datum: the RMS of the HBM solution at ω̄_i (`_implicit.solution`, so the
gradient is exact and costs one transposed solve per datum). Which solution: the data may hold
points on both sides of a jump, where several solutions share ω̄_i; each datum starts from the
point of the current branch, at that ω̄, whose RMS is closest to the datum, and afterwards from
its own previous solution (warm start). The guesses are rebuilt from a new branch whenever a
solve fails.

Data may come from several operating conditions (mean input torque T_m, drag torque T_D,
alternating amplitudes T_pi, one value per datum): the model then solves each datum at its own
condition. Why: hysteresis H_i changes the RMS of a single frequency response by only a few
per cent of its own change (viscous damping dominates at the paper's c), so at 1 % noise one
response cannot pin H_3, H_4; responses at a mean torque inside a stage, with an alternating torque
small enough to stay there, see that stage's friction directly. The measured quantity is either
"rms" (√(a_0² + ½Σ(a_k² + b_k²)) of DOF 0) or "rms_ac" (the same without the mean a_0: what a
sensor that removes the mean deflection reads).

Loss: Σ w_i ((r_i^model − r_i)/r_i)² / Σ w_i (relative: measurement noise scales with the level).
Constraints by reparametrisation: positive parameters (stiffness, hysteresis, σ's, damping,
inertia, forcing amplitude) as exp(u); transition angles as cumulative gaps φ_i = φ_{i−1} + e^{u_i}
(positive and increasing).
"""

from __future__ import annotations

import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import _harmonics as hm
from . import _programs as programs
from ._implicit import peak, solution
from ._residual import HarmonicBalance
from ._system import System
from ._validate import as_float_array, check_int, check_range

PARAMETER_HELP = ("k1..kN (k_Ci, Nm/rad), H1..HN (Nm), phip1..phipN, phin1..phinN (rad), sigma_C (1/rad), sigma_H (s/rad), "
                  "T_pr1, T_pr2 (Nm), phi_pr (rad), c (N m s/rad), I_f (kg m^2), T_p1.. (Nm), T_m (Nm)")


CONDITION_HELP = "T_m, T_D (Nm) and T_p1..T_pN (Nm, N = the excitation's N_max): one value per datum"


def _condition_names(data: dict, system: System) -> tuple:
    """The per-datum operating-condition columns present in `data`, checked."""
    n_max = int(system.excitation.n_max)
    out = []
    for k in data:
        m = re.fullmatch(r"T_p(\d+)", k)
        if k in ("T_m", "T_D") or m:
            if m and not 1 <= int(m.group(1)) <= n_max:
                raise ValueError(f"data[{k!r}]: excitation harmonic out of range: index must be in 1..{n_max}")
            out.append(k)
    return tuple(sorted(out))


def _with_condition(system: System, cond: dict) -> System:
    """`system` at one operating condition {name: value} (names from `_condition_names`)."""
    for k, v in cond.items():
        v = jnp.asarray(v, jnp.float64)
        if k == "T_m":
            system = eqx.tree_at(lambda s: s.excitation.T_m, system, v)
        elif k == "T_D":
            system = eqx.tree_at(lambda s: s.excitation.T_D, system, v)
        else:
            i = int(k[3:]) - 1
            system = eqx.tree_at(lambda s: s.excitation.T_p, system, system.excitation.T_p.at[i].set(v))
    return system


def _measure(X, n_dof: int, ac: bool):
    """RMS (ac=False) or RMS without the mean (ac=True) of DOF 0, X shape (..., n(2K+1)) -> (...).
    NumPy in, NumPy out (no JAX dispatch: a trimmed branch has a new length every time, and each
    new shape would compile the eager ops again); JAX arrays and tracers use jax.numpy."""
    xp = hm._xp(X)
    c = X.reshape(*X.shape[:-1], -1, n_dof)[..., 0]
    alt = 0.5 * xp.sum(c[..., 1:] ** 2, axis=-1)
    return xp.sqrt(alt if ac else c[..., 0] ** 2 + alt)


def _param(name: str, system: System):
    """(get(system) -> value, set(system, value) -> system, kind) for a parameter name."""
    cl = system.nonlinearity
    m = re.fullmatch(r"(k|H|phip|phin|T_p)(\d+)", name)
    if m:
        field = {"k": "k_C", "H": "H", "phip": "phi_p", "phin": "phi_n", "T_p": "T_p"}[m.group(1)]
        i = int(m.group(2)) - 1
        if field == "T_p":
            n = system.excitation.n_max
            where = lambda s: s.excitation.T_p
        else:
            if not hasattr(cl, field):
                raise ValueError(f"params_to_fit: {name!r} needs a Clutch nonlinearity")
            n = int(np.shape(getattr(cl, field))[0])
            where = lambda s, f=field: getattr(s.nonlinearity, f)
        if not 0 <= i < n:
            raise ValueError(f"params_to_fit: {name!r} out of range: index must be in 1..{n}")
        kind = "angle" if field in ("phi_p", "phi_n") else "positive"
        return (lambda s: where(s)[i]), (lambda s, v: eqx.tree_at(where, s, where(s).at[i].set(v))), kind, (field, i)
    scalar = {"sigma_C": ("nl", "positive"), "sigma_H": ("nl", "positive"), "T_pr1": ("nl", "free"), "T_pr2": ("nl", "free"),
              "phi_pr": ("nl", "free"), "c": ("C", "positive"), "I_f": ("M", "positive"), "T_m": ("exc", "free")}
    if name not in scalar:
        raise ValueError(f"params_to_fit: unknown parameter {name!r}; allowed: {PARAMETER_HELP}")
    src, kind = scalar[name]
    if src == "nl":
        where = lambda s: getattr(s.nonlinearity, name)
        return where, (lambda s, v: eqx.tree_at(where, s, jnp.asarray(v, jnp.float64))), kind, (name, None)
    if src == "exc":
        where = lambda s: s.excitation.T_m
        return where, (lambda s, v: eqx.tree_at(where, s, jnp.asarray(v, jnp.float64))), kind, (name, None)
    attr = src
    return ((lambda s: getattr(s, attr)[0, 0]), (lambda s, v: eqx.tree_at(lambda t: getattr(t, attr), s, getattr(s, attr).at[0, 0].set(v))),
            kind, (name, None))


class _Params(eqx.Module):
    """Maps unconstrained u (P,) to a System. Angles of one field are gaps from the previous angle."""

    names: tuple = eqx.field(static=True)

    def values(self, u, system):
        out, specs = [], [_param(n, system) for n in self.names]
        vals = {}
        for (get, _, kind, key), ui, n in zip(specs, u, self.names):
            if kind == "positive":
                v = jnp.exp(ui)
            elif kind == "angle":
                field, i = key
                prev = 0.0 if i == 0 else vals.get((field, i - 1), getattr(system.nonlinearity, field)[i - 1])
                v = prev + jnp.exp(ui)
            else:
                v = ui
            vals[key] = v
            out.append(v)
        return jnp.stack(out)

    def system(self, u, system):
        v = self.values(u, system)
        for n, vi in zip(self.names, v):
            system = _param(n, system)[1](system, vi)
        return system

    def encode(self, system):
        u = []
        for n in self.names:
            get, _, kind, key = _param(n, system)
            v = float(get(system))
            if kind == "positive":
                u.append(np.log(v))
            elif kind == "angle":
                field, i = key
                prev = 0.0 if i == 0 else float(getattr(system.nonlinearity, field)[i - 1])
                u.append(np.log(v - prev))
            else:
                u.append(v)
        return jnp.asarray(u, jnp.float64)


class FitResult(eqx.Module):
    """Result of `fit`.

    Fields: system (fitted `System`); names; values (P,) fitted values; initial (P,);
    loss_history (n_iter+1,); param_history (n_iter+1, P); std_error (P,) standard errors of
    the values (units of each parameter) from the Gauss–Newton covariance s²(JᵀJ)⁻¹ at the fit,
    s² from the residuals (valid when the model fits and the noise is independent); n_iter;
    stop_reason (str); converged (bool: stopped on the gradient or loss-change test);
    warnings: tuple of str (the result depended on the start; see `fit`'s `starts`);
    start_losses: (S,) the final loss from each start tried (the given start first);
    relative_residuals: (M,) (model − datum)/datum at the fit."""

    system: System
    names: tuple = eqx.field(static=True)
    values: np.ndarray
    initial: np.ndarray
    loss_history: np.ndarray
    param_history: np.ndarray
    std_error: np.ndarray
    n_iter: int = eqx.field(static=True)
    stop_reason: str = eqx.field(static=True)
    converged: bool = eqx.field(static=True)
    warnings: tuple = eqx.field(static=True, default=())
    start_losses: np.ndarray | None = None
    relative_residuals: np.ndarray | None = None

    @property
    def params(self) -> dict:
        return {n: float(v) for n, v in zip(self.names, self.values)}


def branch_guesses(system: System, wbar, rms, *, hb: HarmonicBalance, start=None, stop=None, ac: bool = False, **kw):
    """θ_c guesses (M, N) for data (ω̄_i, r_i): on the branch continued over [start, stop], the
    point at ω̄_i (interpolated between stored points) whose RMS (without the mean if `ac`) is
    closest to r_i. None if no branch could be continued."""
    from ._continuation import continuation

    wbar, rms = np.asarray(wbar), np.asarray(rms)
    lo = max(0.05, float(wbar.min()) * 0.9) if start is None else start
    hi = float(wbar.max()) * 1.1 if stop is None else stop
    kw.setdefault("detect", False)  # guesses need the response curve, not its bifurcations
    b = continuation(system, lo, hi, hb=hb, **kw).trim()
    if int(b.n_points) < 2:
        return None
    W, X = np.asarray(b.wbar), np.asarray(b.theta_c)
    R = _measure(X, system.n_dof, ac)
    out = np.zeros((len(wbar), X.shape[1]))
    for i, (w, r) in enumerate(zip(wbar, rms)):
        seg = np.nonzero((W[:-1] - w) * (W[1:] - w) <= 0)[0]
        if len(seg) == 0:
            out[i] = X[np.argmin(np.abs(W - w))]
            continue
        best, bx = np.inf, None
        for j in seg:
            a = 0.0 if W[j + 1] == W[j] else (w - W[j]) / (W[j + 1] - W[j])
            rr = R[j] + a * (R[j + 1] - R[j])
            if abs(rr - r) < best:
                best, bx = abs(rr - r), X[j] + a * (X[j + 1] - X[j])
        out[i] = bx
    return out


def _model_rms(system, W, G, hb, C=None, ac=False):
    """Model RMS (M,) and solutions (M, N) of the data: datum i at ω̄ W_i, condition C[·][i]."""
    C = {} if C is None else C
    X = jax.vmap(lambda w, g, c: solution(_with_condition(system, c), w, g, hb=hb))(W, G, C)
    return _measure(X, system.n_dof, ac), X


def _condition_groups(C: dict, M: int):
    """(condition {name: value}, mask (M,)) for each distinct operating condition of the data;
    one group holding every datum, with an empty condition, when C is empty."""
    if not C:
        return [({}, np.ones(M, bool))]
    names = sorted(C)
    rows = np.stack([np.asarray(C[k]) for k in names], axis=1)
    return [(dict(zip(names, row)), np.all(rows == row, axis=1)) for row in np.unique(rows, axis=0)]


def _guesses(system, W, R, C, hb, ac, start, stop, ds_max=0.1):
    """`branch_guesses` per operating condition (one branch for each distinct row of C)."""
    W, R = np.asarray(W), np.asarray(R)
    out = None
    for cond, sel in _condition_groups(C, len(W)):
        g = branch_guesses(_with_condition(system, cond), W[sel], R[sel], hb=hb, start=start, stop=stop, ac=ac, ds_max=ds_max)
        if g is None:
            return None
        out = np.zeros((len(W), g.shape[1])) if out is None else out
        out[sel] = g
    return out


@programs.jit
def _loss_and_x(u, base, pmap, W, R, Wt, G, hb, C, ac):
    s = pmap.system(u, base)
    r, X = _model_rms(s, W, G, hb, C, ac)
    return jnp.sum(Wt * ((r - R) / R) ** 2) / jnp.sum(Wt), X


MULTISTART, SPREAD = 8, 0.15  # more starts where the data cross a jump of the fitted model, ± 15 %


def fit(
    system: System,
    data: dict,
    params_to_fit=("k3", "k4", "H3", "H4"),
    *,
    hb: HarmonicBalance | None = None,
    optimizer: str = "lm",
    max_iter: int = 100,
    learning_rate: float = 0.02,
    gtol: float = 1e-9,
    ftol: float = 1e-12,
    start: float | None = None,
    stop: float | None = None,
    f_scale: float | None = 0.05,
    starts: int | None = None,
    spread: float = SPREAD,
    seed: int = 0,
) -> FitResult:
    """Fit `params_to_fit` of `system` (the starting values) to a measured response, from one or
    several starts.

    Data on both sides of a jump make the loss multimodal: which solution each datum is matched
    to depends on the model it starts from, and a start 15 % off can end in a local minimum.
    `starts`: the number of starts, the given one first, the others quasi-random (scrambled
    Sobol, `seed`) within ± `spread` (relative, in the unconstrained variables) of it; the
    lowest loss is returned. None (default): one start, and `MULTISTART` (8) more where a datum's
    residual exceeds 2 f_scale (10 %: a datum matched to the other side of a jump) and the data's
    ω̄ range holds a fold of the fitted model. Where another start ends lower than the given one
    (loss below half of it), the result carries a warning saying so.

    Every other argument as `_fit_once`, whose docstring describes the model and the loss.
    Returns a `FitResult` (`start_losses` holds the loss reached from each start).
    """
    if starts is not None:
        starts = check_int("starts", starts, lo=1)
    check_range("spread", spread, lo=0.0, lo_open=True, hi=1.0)
    kw = dict(hb=hb, optimizer=optimizer, max_iter=max_iter, learning_rate=learning_rate, gtol=gtol, ftol=ftol, start=start,
              stop=stop, f_scale=f_scale)
    first = _fit_once(system, data, params_to_fit, **kw)
    if starts is None:  # more starts only where a datum is far off (> 2 f_scale) and the fitted model jumps
        off = first.relative_residuals is not None and np.nanmax(np.abs(first.relative_residuals)) > 2 * (f_scale or SPREAD / 3)
        starts = 1 + MULTISTART if off and _crosses_jump(first.system, data, hb, start, stop) else 1
    n = starts
    if n == 1:
        return _replace(first, start_losses=np.asarray([first.loss_history[-1]]))
    from scipy.stats import qmc

    pmap = _Params(first.names)
    u0 = np.asarray(pmap.encode(system))
    box = np.log1p(spread)
    deltas = qmc.Sobol(d=len(u0), scramble=True, seed=seed).random(n - 1) * 2 * box - box
    results = [first]
    for d in deltas:
        try:
            results.append(_fit_once(pmap.system(jnp.asarray(u0 + d), system), data, params_to_fit, **kw))
        except ValueError:  # no solution at that start: that start is not counted
            continue
    losses = np.asarray([r.loss_history[-1] for r in results])
    best = int(np.nanargmin(losses))
    out = results[best]
    warns = ()
    if best != 0 and losses[best] < 0.5 * losses[0]:
        warns = (f"warning: the fit depends on its start: from the given start it ended at loss {losses[0]:.3g} "
                 f"({_fmt_params(first)}), from start {best + 1} of {len(results)} at {losses[best]:.3g} ({_fmt_params(out)}); "
                 "the lowest is returned (data on both sides of a jump?)",)
    return _replace(out, start_losses=losses, initial=first.initial, warnings=warns)


def _replace(r: FitResult, **changes) -> FitResult:
    """`r` with some fields replaced (the others as they are)."""
    return FitResult(**{**{f: getattr(r, f) for f in r.__dataclass_fields__}, **changes})


def _fmt_params(r: FitResult) -> str:
    return ", ".join(f"{k} = {v:.6g}" for k, v in r.params.items())


def _crosses_jump(system, data, hb, start, stop) -> bool:
    """Whether the model's branch over the data's ω̄ range (± 10 %, or [start, stop]) has a fold."""
    from ._continuation import continuation

    W = np.asarray(data["wbar"], float)
    lo = float(W.min()) * 0.9 if start is None else float(start)
    hi = float(W.max()) * 1.1 if stop is None else float(stop)
    b = continuation(system, lo, hi, hb=HarmonicBalance() if hb is None else hb, detect=False).trim()
    tg = np.asarray(b.tangent)[:, -1]
    return bool(np.any(np.sign(tg[:-1]) * np.sign(tg[1:]) < 0))


def _fit_once(system: System, data: dict, params_to_fit, *, hb, optimizer, max_iter, learning_rate, gtol, ftol, start, stop,
              f_scale) -> FitResult:
    """One fit of `params_to_fit` of `system` (the starting values) to a measured response
    (`fit` gives every argument; its defaults are there).

    Arguments:
        data: {"wbar": (M,), "rms" or "rms_ac": (M,) rad, optional "weight": (M,) >= 0, optional
            per-datum operating conditions "T_m", "T_D", "T_p1", ... (M,) Nm}; any ω̄ range, may
            include points on both sides of a jump. "rms_ac" is the RMS of θ without its mean.
            With condition columns each datum is solved at its own condition (responses at
            several mean or alternating torques; one branch per distinct condition gives the
            starting guesses).
        params_to_fit: names, see `PARAMETER_HELP` (k3 is k_C3, phip2 is φ_p2, ...).
        optimizer: "lm" (Levenberg–Marquardt on the weighted residuals, Jacobian by forward-mode
            implicit differentiation: the least-squares method of choice, ~10 iterations),
            "lbfgs" (optax L-BFGS with zoom line search) or "adam" (optax, lr `learning_rate`),
            all on the unconstrained variables (log values / log gaps).
        max_iter: optimiser iterations. gtol: stop when ‖∂loss/∂u‖∞ < gtol. ftol: stop when the
            loss changes by less than ftol·loss over 3 iterations.
        start, stop: ω̄ range of the branch that provides the initial guesses (default: the data
            range ± 10 %).
        f_scale: "lm" only: Cauchy loss scale on the relative residuals (default 0.05): data the
            current model puts on the wrong side of a jump (residuals of tens of %) then pull
            less while the parameters are far off; residuals ≪ f_scale are plain least squares.
            None: plain least squares.
    Returns a `FitResult`.
    """
    import optax

    hb = HarmonicBalance() if hb is None else hb
    W = as_float_array("data['wbar']", data.get("wbar"), ndim=1)
    if ("rms" in data) == ("rms_ac" in data):
        raise ValueError("data: give exactly one of 'rms' (RMS of θ) and 'rms_ac' (RMS of θ without its mean)")
    ac = "rms_ac" in data
    qname = "rms_ac" if ac else "rms"
    R = as_float_array(f"data[{qname!r}]", data[qname], shape=W.shape)
    Wt = as_float_array("data['weight']", data.get("weight", np.ones_like(W)), shape=W.shape)
    if np.any(W <= 0) or np.any(R <= 0) or np.any(Wt < 0) or Wt.sum() <= 0:
        raise ValueError(f"data: need wbar > 0, {qname} > 0 and weights >= 0 with a positive sum")
    unknown = set(data) - {"wbar", "rms", "rms_ac", "weight"} - set(_condition_names(data, system))
    if unknown:
        raise ValueError(f"data: unknown columns {sorted(unknown)}; allowed: wbar, rms or rms_ac, weight, and conditions {CONDITION_HELP}")
    C = {k: as_float_array(f"data[{k!r}]", data[k], shape=W.shape) for k in _condition_names(data, system)}
    if isinstance(params_to_fit, str):
        params_to_fit = tuple(p.strip() for p in params_to_fit.split(",") if p.strip())
    names = tuple(params_to_fit)
    if len(names) == 0 or len(set(names)) != len(names):
        raise ValueError(f"params_to_fit: need distinct names, got {names}")
    for n in names:
        _param(n, system)
        if n in C:
            raise ValueError(f"params_to_fit: {n!r} is also a per-datum condition column of data; fit it or give it, not both")
    if optimizer not in ("lm", "lbfgs", "adam"):
        raise ValueError(f"optimizer must be 'lm', 'lbfgs' or 'adam', got {optimizer!r}")
    max_iter = check_int("max_iter", max_iter, lo=1)
    check_range("learning_rate", learning_rate, lo=0.0, lo_open=True)
    pmap = _Params(names)
    u = pmap.encode(system)
    u0 = u
    Wj, Rj, Wtj, Cj = jnp.asarray(W), jnp.asarray(R), jnp.asarray(Wt), {k: jnp.asarray(v) for k, v in C.items()}
    guesses = lambda s: _guesses(s, W, R, C, hb, ac, start, stop)
    lossx = lambda u, G: _loss_and_x(u, system, pmap, Wj, Rj, Wtj, G, hb, Cj, ac)
    resjac = lambda u, G: _res_jac(u, system, pmap, Wj, Rj, Wtj, G, hb, Cj, ac)
    # Starting guesses: interpolating a coarse branch can miss where Newton converges (steep
    # flanks, small fold pairs); re-take the data that fail from finer branches.
    G, solved = None, np.zeros(len(W), bool)
    for dsm in (0.1, 0.02, 0.004):
        Gt = _guesses(system, W, R, C, hb, ac, start, stop, ds_max=dsm)
        if Gt is None:
            continue
        G = jnp.asarray(Gt) if G is None else jnp.where(jnp.asarray(solved)[:, None], G, jnp.asarray(Gt))
        solved = np.all(np.isfinite(np.asarray(lossx(u, G)[1])), axis=1)
        if solved.all():
            break
    if G is None:
        raise ValueError("fit: no branch could be continued at the starting parameters")
    if not solved.all():
        raise ValueError(f"fit: at the starting parameters no solution was found for {int((~solved).sum())} data "
                         f"(wbar = {np.round(W[~solved], 4).tolist()[:10]}); start closer or remove them")

    loss = lambda u, G: lossx(u, G)[0]
    if optimizer == "lm":
        return _lm(system, pmap, u, Wt, G, guesses, resjac, max_iter, gtol, ftol, f_scale)
    opt = optax.lbfgs() if optimizer == "lbfgs" else optax.adam(learning_rate)

    @eqx.filter_jit
    def step(u, state, G):
        f = lambda v: loss(v, G)
        if optimizer == "lbfgs":
            value, grad = optax.value_and_grad_from_state(f)(u, state=state)
            upd, state = opt.update(grad, state, u, value=value, grad=grad, value_fn=f)
        else:
            value, grad = jax.value_and_grad(f)(u)
            upd, state = opt.update(grad, state, u)
        u_new = optax.apply_updates(u, upd)
        l_new, X = lossx(u_new, G)
        return u_new, state, value, grad, l_new, X

    state = opt.init(u)
    hist_l, hist_p = [float(loss(u, G))], [np.asarray(pmap.values(u, system))]
    reason, conv, it = f"max_iter = {max_iter} iterations reached", False, 0
    for it in range(1, max_iter + 1):
        u_new, state_new, value, grad, l_new, X = step(u, state, G)
        if not np.isfinite(float(l_new)):
            # a solve failed at the new parameters: rebuild the guesses there, or stop
            G_try = guesses(pmap.system(u_new, system))
            l_try = np.nan
            if G_try is not None:
                G_try = jnp.asarray(G_try)
                l_try, X = lossx(u_new, G_try)
            if not np.isfinite(float(l_try)):
                reason = "stopped: the model could not be solved at the next parameters (non-finite loss)"
                it -= 1
                break
            G, l_new = G_try, l_try
        u, state, G = u_new, state_new, X
        hist_l.append(float(l_new))
        hist_p.append(np.asarray(pmap.values(u, system)))
        if float(jnp.max(jnp.abs(grad))) < gtol:
            reason, conv = f"gradient norm below gtol = {gtol:g}", True
            break
        if len(hist_l) > 3 and abs(hist_l[-4] - hist_l[-1]) <= ftol * max(hist_l[-1], 1e-300):
            reason, conv = f"relative loss change below ftol = {ftol:g} over 3 iterations", True
            break
    return _result(system, pmap, u, u0, resjac, G, hist_l, hist_p, it, reason, conv, Wt=Wt)


def _result(system, pmap, u, u0, resjac, G, hist_l, hist_p, it, reason, conv, r_J=None, Wt=None):
    """FitResult, with standard errors from the Gauss–Newton covariance at the solution:
    cov(v) = s² (Jᵀ J)⁻¹ in the values v (chain rule through the reparametrisation), s² the
    weighted residual variance with M − P degrees of freedom. r_J: residuals and Jacobian at u
    when the optimiser has them (LM), else they are computed."""
    r, Jm = resjac(u, G)[:2] if r_J is None else r_J
    r, Jm = np.asarray(r), np.asarray(Jm)
    v = np.asarray(pmap.values(u, system))
    dv = np.asarray(jax.jacfwd(lambda uu: pmap.values(uu, system))(u))  # (P, P)
    M, P = Jm.shape
    with np.errstate(all="ignore"):
        s2 = float(r @ r) / max(M - P, 1) * M  # residuals carry sqrt(w_i / Σw): undo the 1/M mean
        cov_u = s2 * np.linalg.pinv(Jm.T @ Jm * M)
        std = np.sqrt(np.abs(np.diag(dv @ cov_u @ dv.T)))
    sw = np.sqrt(np.asarray(Wt) / np.sum(Wt)) if Wt is not None else None
    rel = r / np.where(sw > 0, sw, np.nan) if sw is not None and sw.shape == r.shape else None
    return FitResult(system=pmap.system(u, system), names=pmap.names, values=v, initial=np.asarray(pmap.values(u0, system)),
                     loss_history=np.asarray(hist_l), param_history=np.stack(hist_p), std_error=std, n_iter=it,
                     stop_reason=reason, converged=conv, relative_residuals=rel)


@programs.jit
def _res_jac(u, base, pmap, W, R, Wt, G, hb, C, ac):
    sw = jnp.sqrt(Wt / jnp.sum(Wt))

    def res(v):
        r, X = _model_rms(pmap.system(v, base), W, G, hb, C, ac)
        e = sw * (r - R) / R
        return e, (e, X)

    Jm, (r, X) = jax.jacfwd(res, has_aux=True)(u)  # one forward solve serves residual and Jacobian
    return r, Jm, X


def _lm(system, pmap, u, Wt, G, guesses, resjac, max_iter, gtol, ftol, f_scale):
    sw = np.sqrt(np.asarray(Wt) / np.sum(np.asarray(Wt)))
    c2 = np.inf if f_scale is None else f_scale**2
    reselect = 0.05 if f_scale is None else f_scale  # relative residual that triggers sheet re-selection

    def objective(r):
        r = np.asarray(r)
        if not np.isfinite(c2):
            return float(r @ r)
        e = r / np.maximum(sw, 1e-300)
        return float(np.sum(sw**2 * c2 * np.log1p(e**2 / c2)))

    def irls(r):  # Cauchy weights on the relative residuals (1 for plain least squares)
        if not np.isfinite(c2):
            return np.ones_like(np.asarray(r))
        e = np.asarray(r) / np.maximum(sw, 1e-300)
        return 1.0 / (1.0 + e**2 / c2)

    u0 = u
    r, Jm, X = resjac(u, G)
    if not np.all(np.isfinite(np.asarray(r))):
        raise ValueError("fit: the model could not be solved at the starting parameters for every datum")
    f = objective(r)
    mu = 1e-3
    hist_l, hist_p = [f], [np.asarray(pmap.values(u, system))]
    reason, conv, it = f"max_iter = {max_iter} iterations reached", False, 0
    G = X
    for it in range(1, max_iter + 1):
        om = irls(r)
        Jn = np.asarray(Jm)
        g = Jn.T @ (om * np.asarray(r))
        if np.max(np.abs(g)) < gtol:
            reason, conv, it = f"gradient norm below gtol = {gtol:g}", True, it - 1
            break
        A = Jn.T @ (om[:, None] * Jn)
        accepted = False
        for _ in range(12):
            step = np.linalg.solve(A + mu * np.diag(np.maximum(np.diag(A), 1e-12)), -g)
            step *= min(1.0, 0.3 / max(np.max(np.abs(step)), 1e-300))  # at most a factor e^0.3 per step
            u_try = u + jnp.asarray(step)
            r_t, J_t, X_t = resjac(u_try, G)
            if not np.all(np.isfinite(np.asarray(r_t))):
                Gb = guesses(pmap.system(u_try, system))
                if Gb is not None:
                    r_t, J_t, X_t = resjac(u_try, jnp.asarray(Gb))
            f_t = objective(r_t) if np.all(np.isfinite(np.asarray(r_t))) else np.inf
            if f_t < f:
                accepted = True
                break
            mu *= 4.0
        if not accepted:
            reason, conv, it = "no decrease along the damped Gauss-Newton step (minimum reached to round-off)", True, it - 1
            break
        mu = max(mu / 3.0, 1e-12)
        # Let data switch solution sheets: re-pick each datum's solution from a fresh branch at
        # the new parameters when that fits better than the warm-started one (near a jump the
        # sheet a datum started on may not be the one the fitted model puts it on). Only while
        # some datum is off by more than the Cauchy scale: a datum on the wrong sheet is, and
        # the branches (one per operating condition) cost more than the step itself.
        e_t = np.asarray(r_t) / np.maximum(sw, 1e-300)
        Gb = guesses(pmap.system(u_try, system)) if np.max(np.abs(e_t)) > reselect else None
        if Gb is not None:
            r_b, J_b, X_b = resjac(u_try, jnp.asarray(Gb))
            rb = np.asarray(r_b)
            if np.all(np.isfinite(rb)):
                better = np.abs(rb) < np.abs(np.asarray(r_t))
                if np.any(better):
                    Gm = jnp.where(jnp.asarray(better)[:, None], X_b, X_t)
                    r_t, J_t, X_t = resjac(u_try, Gm)
                    f_t = min(f_t, objective(r_t)) if np.all(np.isfinite(np.asarray(r_t))) else f_t
        small = abs(f - f_t) <= ftol * max(f_t, 1e-300)
        u, r, Jm, G, f = u_try, r_t, J_t, X_t, f_t
        hist_l.append(f)
        hist_p.append(np.asarray(pmap.values(u, system)))
        if small:
            reason, conv = f"relative loss change below ftol = {ftol:g}", True
            break
    return _result(system, pmap, u, u0, resjac, G, hist_l, hist_p, it, reason, conv, r_J=(r, Jm), Wt=Wt)


def _capacity(k, phi_p):
    """Elastic torque at the last transition angle: Σ k_i (φ_pi − φ_p(i−1)), Nm (Eq. 1 without smoothing)."""
    gaps = jnp.diff(jnp.concatenate([jnp.zeros(1), phi_p]))
    return jnp.sum(k * gaps)


def minimise_peak(system: System, wbar0, guess, *, hb: HarmonicBalance, free=(0, 1, 2), bounds=(0.7, 1.3), steps: int = 40,
                  learning_rate: float = 0.05):
    """Design example: minimise the peak RMS over the stage stiffnesses k_C[free] within
    `bounds` × their initial values, keeping the torque capacity Σ k_i Δφ_i fixed (the last stage
    takes up the difference). Adam on sigmoid-bounded variables; the peak is `peak` (Newton on
    ∂RMS/∂ω̄ = 0, differentiated by the implicit function theorem). Stops early (history shorter
    than steps + 1) at a step whose peak `peak` does not find (NaN: the smooth maximum became a
    fold, or Newton ran off in ω̄); the last accepted design is returned.

    Returns dict(system, history (steps+1, 2) [peak RMS rad, ω̄*], k (N,), guess (N_c,))."""
    import optax

    cl = system.nonlinearity
    k0 = jnp.asarray(cl.k_C)
    cap = _capacity(k0, cl.phi_p)
    gaps = jnp.diff(jnp.concatenate([jnp.zeros(1), cl.phi_p]))
    free = tuple(free)
    last = int(k0.shape[0]) - 1
    if last in free:
        raise ValueError(f"free: the last stage ({last}) keeps the capacity and cannot be free")
    lo, hi = bounds

    def design(v):
        f = lo + (hi - lo) * jax.nn.sigmoid(v)
        k = k0.at[jnp.asarray(free)].set(k0[jnp.asarray(free)] * f)
        k = k.at[last].set((cap - jnp.sum(k[:last] * gaps[:last])) / gaps[last])
        return eqx.tree_at(lambda s: s.nonlinearity.k_C, system, k)

    @eqx.filter_jit
    def value_grad(v, w, g):
        return jax.value_and_grad(lambda vv: peak(design(vv), w, g, hb=hb)[0])(v)

    @eqx.filter_jit
    def where(v, w, g):
        s = design(v)
        pw = peak(s, w, g, hb=hb)
        return pw, solution(s, pw[1], g, hb=hb)

    v = jnp.zeros(len(free))
    opt = optax.adam(learning_rate)
    st = opt.init(v)
    w, g = jnp.asarray(wbar0, jnp.float64), jnp.asarray(guess, jnp.float64)
    pw, g = where(v, w, g)
    hist = [np.asarray(pw)]
    for _ in range(steps):
        val, grad = value_grad(v, pw[1], g)
        upd, st = opt.update(grad, st, v)
        v_new = optax.apply_updates(v, upd)
        pw_new, g_new = where(v_new, pw[1], g)
        if not bool(jnp.all(jnp.isfinite(pw_new))):
            break
        v, pw, g = v_new, pw_new, g_new
        hist.append(np.asarray(pw))
    s = design(v)
    return dict(system=s, history=np.stack(hist), k=np.asarray(s.nonlinearity.k_C), guess=np.asarray(g))

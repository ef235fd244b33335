"""Regenerates the notebooks (outputs stripped): python notebooks/_make_notebooks.py (from the repo root)."""
import nbformat as nbf
from nbformat.v4 import new_notebook, new_markdown_cell as md, new_code_cell as code

SETUP = '''import os, time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # LAPACK single-threaded, as the CLI: 2x faster Hill eigenvalues (README)
from pathlib import Path
import numpy as np
import jax, jax.numpy as jnp
import matplotlib.pyplot as plt
import hbmjax as hj
hj.enable_compilation_cache()   # JAX persistent compile cache in the user cache folder (HBMJAX_CACHE_DIR moves it, =off disables)

SMALL = os.environ.get("HBMJAX_NOTEBOOK_SMALL") == "1"   # CI sets this: small configuration
OUT = Path(os.environ.get("HBMJAX_NOTEBOOK_OUT", "notebook_out")); OUT.mkdir(parents=True, exist_ok=True)
print("small configuration" if SMALL else "full configuration", "| jax", jax.__version__, jax.default_backend())'''

nb1 = new_notebook(cells=[
md("""# 01 · A tour of the paper (Yoon & Kim 2022)

The clutch torque (Fig. 2), the up-sweep frequency response with its stability (Fig. 4a),
bifurcation points, the eigenvalue indicators E_d / E_max, a time-domain bifurcation diagram,
and a damping-ratio slider that re-plots without recompiling.

Set `HBMJAX_NOTEBOOK_SMALL=1` for the quick configuration (K = 12, N_t = 1024, the same as
`hbmjax paper --quick`); unset, it runs the paper's K = 25, N_t = 4096."""),
code(SETUP),
md("## Fig. 2: clutch torque\nThe clutch is an equinox Module (a pytree): T_C(θ, θ̇) = T_S + T_H + T_SPr, Eqs. (1)–(8)."),
code('''clutch = hj.paper_clutch()
theta = jnp.linspace(-0.2, 0.45, 3000)
fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
ax[0].plot(theta, clutch.T_S(theta), "k"); ax[0].set(xlabel="θ (rad)", ylabel="T_S (Nm)", title="stiffness torque (Fig. 2b)")
for v, lab in ((1.0, "loading"), (-1.0, "unloading")):
    ax[1].plot(theta, clutch(theta, v * jnp.ones_like(theta)), label=lab)
ax[1].set(xlabel="θ (rad)", ylabel="T_C (Nm)", title="total clutch torque (Fig. 2a)"); ax[1].legend(); plt.tight_layout()'''),
md("## Fig. 4a: up-sweep with stability\n`continuation` runs the whole branch in one compiled loop; `stability` does Hill's method and the monodromy matrix for every point."),
code('''system = hj.paper_system()
cfg = dict(K=12, N_t=1024, ds_max=0.05) if SMALL else dict(K=25, N_t=4096, ds_max=0.02)   # = hbmjax paper [--quick]
hb = hj.HarmonicBalance(harmonics=cfg["K"], samples=cfg["N_t"])
t0 = time.perf_counter()
branch = hj.continuation(system, 0.2, 2.5, hb=hb, ds_max=cfg["ds_max"]).trim()
print(f"{int(branch.n_points)} points: {branch.message} ({time.perf_counter() - t0:.1f} s incl. compilation)")
stab = hj.stability(system, branch, K_hill=2 * hb.K)
wbar, rms, stable = np.asarray(branch.wbar), np.asarray(branch.rms())[:, 0], np.asarray(stab.stable)
hj.write_csv(OUT / "fig04a.csv", dict(wbar=wbar, rms=rms, stable=stable))   # compared with `hbmjax paper --quick` in the tests
fig, ax = plt.subplots(figsize=(7, 4))
ax.plot(wbar, rms, "k-", lw=0.8, label="HBM")
ax.plot(wbar[~stable], rms[~stable], "b+", ms=4, label="unstable")
ax.set(xlabel="ω̄ = ω/ω_ref", ylabel="RMS θ (rad)", title="Fig. 4a"); ax.legend();'''),
md("## Bifurcation points\nDetected where the stability changes, located by re-solving, classified by the paper's arc-length angle test (Table 3) and by the Floquet multipliers."),
code('''bps = hj.bifurcation_points(system, branch, stab)
print(f"{'wbar':>8} {'rms':>7}  transition  Table 3 (tangent)   Floquet")
for b in bps:
    print(f"{b['wbar']:8.4f} {b['rms']:7.4f}  {b['transition']:10}  {b['type_paper_tangent']:18}  {b['type_floquet']}")'''),
md("## E_d and E_max\nE_d: share of Hill eigenvalues with positive real part; E_max: the largest real part (1/s). Over the whole truncated spectrum E_d ≈ ½ − O(1/K) at any unstable point; over the physical exponents it is the fraction 0, ½ or 1."),
code('''fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
ax[0].plot(wbar, np.asarray(stab.E_d), ".", ms=3, label="E_d (all)"); ax[0].plot(wbar, np.asarray(stab.E_d_phys), ".", ms=3, label="E_d (physical)")
ax[1].plot(wbar, np.asarray(stab.E_max_phys), "r.", ms=3); ax[0].legend(); ax[0].set_ylabel("E_d"); ax[1].set(ylabel="E_max (1/s)", xlabel="ω̄");'''),
md("## Time-domain bifurcation diagram near the sub-harmonic window\nPoincaré samples (one per forcing period) from direct integration (diffrax Dopri8): one point per ω̄ where the orbit is period-1, more inside the period-doubling window."),
code('''W = np.linspace(0.96, 1.05, 6 if SMALL else 30)
d = hj.bifurcation_diagram(system, W, mode="grid", transient=60 if SMALL else 200, keep=16 if SMALL else 50, lyapunov_periods=0)
fig, ax = plt.subplots(figsize=(7, 3.5))
for i, w in enumerate(d["wbar"]):
    ax.plot(np.full(d["poincare"].shape[1], w), d["poincare"][i, :, 0], "k.", ms=2)
ax.set(xlabel="ω̄", ylabel="θ at t = kT (rad)"); print("periods found:", list(d["period"]))'''),
md("## A damping-ratio slider\nζ is a float leaf of the `System` pytree, so moving the slider re-runs the compiled continuation without recompiling (the second call below is fast)."),
code('''import ipywidgets as widgets

def show(zeta=0.05):
    t = time.perf_counter()
    b = hj.continuation(system.with_zeta(zeta), 0.2, 2.5, hb=hb, ds_max=cfg["ds_max"]).trim()
    dt = time.perf_counter() - t
    plt.figure(figsize=(6, 3)); plt.plot(np.asarray(b.wbar), np.asarray(b.rms())[:, 0], "k-", lw=0.8)
    plt.title(f"ζ = {zeta:.3f}: {int(b.n_points)} points in {dt:.2f} s"); plt.xlabel("ω̄"); plt.ylabel("RMS θ (rad)"); plt.show()

widgets.interact(show, zeta=widgets.FloatSlider(value=0.05, min=0.03, max=0.2, step=0.01));
show(0.08)   # a new value: no recompilation'''),
])

nb2 = new_notebook(cells=[
md("""# 02 · A damping-ratio study

Many ζ in chunks of one compiled, batched call each (a work queue of branches), stability of every point, results as a labelled `xarray.Dataset` written chunk by
chunk to NetCDF — a restarted run only computes the missing chunks. `batch_study(..., client=...)` runs the chunks on Dask workers (every core, or a cluster; `hbmjax batch --workers N`)."""),
code(SETUP),
code('''zeta = np.linspace(0.04, 0.2, 6 if SMALL else 32)
hb = hj.HarmonicBalance(harmonics=8, samples=512) if SMALL else hj.HarmonicBalance(harmonics=20, samples=2048)
t0 = time.perf_counter()
ds = hj.batch_study(hj.paper_system(), zeta, OUT / "zeta_study", hb=hb, chunk=3 if SMALL else 8, K_hill=hb.K, progress=False)
print(f"{len(zeta)} branches in {time.perf_counter() - t0:.1f} s")
ds'''),
md("Labelled selection: the peak RMS per ζ and where it sits."),
code('''peak = ds["rms"].sel(dof=0).max("point")
w_peak = ds["wbar"].isel(point=ds["rms"].sel(dof=0).fillna(-1).argmax("point"))
fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
hj.plot_family(ds, ax=ax[0])
ax[1].plot(ds["zeta"], peak, "o-"); ax[1].set(xlabel="ζ", ylabel="peak RMS θ (rad)", title="peak vs damping"); plt.tight_layout()
print(dict(zip(np.round(ds["zeta"].values, 3), np.round(w_peak.values, 3))))'''),
md("Per-ζ summary (the `hbmjax batch` summary.csv): bifurcation points by type and the unstable windows."),
code('''s = hj.study_summary(ds)
for i in range(len(s["zeta"])):
    print(f"ζ = {s['zeta'][i]:.3f}: peak {s['peak_rms'][i]:.3f} rad at ω̄ = {s['wbar_peak'][i]:.3f}; SN {s['n_saddle_node'][i]}, "
          f"PD {s['n_period_doubling'][i]}, NS {s['n_neimark_sacker'][i]}; unstable: {s['unstable_windows'][i] or '-'}")'''),
md("The dataset on disk loads back identically (NetCDF4, no pickle)."),
code('''again = hj.load_dataset(OUT / "zeta_study" / "batch.nc")
print("identical:", again.identical(ds))'''),
md("""## The continuous answer: a regime map in (ω̄, ζ)
The study above samples ζ. `hj.regime_map` follows every fold and period-doubling point of the branch at the range's start in two parameters (minimally augmented systems, pseudo-arclength, derivatives by autodiff), and locates where curves end: cusps (a jump disappears) and the ζ where a period-doubling window closes. The same from the shell: `hbmjax map --param zeta --range 0.02:0.12 --out map_out`."""),
code('''hbm = hj.HarmonicBalance(harmonics=10, samples=512) if SMALL else hj.HarmonicBalance(harmonics=25, samples=4096)
t0 = time.perf_counter()
rm = hj.regime_map(hj.paper_system(), "zeta", (0.05, 0.055) if SMALL else (0.02, 0.12), hb=hbm,
                   wbar_range=(0.95, 1.1) if SMALL else (0.2, 2.5))
print(f"{len(rm.curves)} curves in {time.perf_counter() - t0:.1f} s")
for c in rm.codim2():
    print(f"curve {c['curve_id']}: {c['type']} at ζ = {c['p']:.6f}, ω̄ = {c['wbar']:.5f}")
fig, ax = plt.subplots(1, 2, figsize=(12, 4.2))
hj.plot_family(ds, ax=ax[0])
hj.plot_regime_map(rm, ax=ax[1])
ax[1].set_xlim(ax[0].get_xlim()); plt.tight_layout()'''),
])

nb3 = new_notebook(cells=[
md("""# 03 · Fitting clutch stages, and a design optimisation

Gradients through the HBM solution come from the implicit function theorem, so fitting the
stage stiffnesses and hysteresis torques to a measured RMS response is a least-squares problem
with exact Jacobians. Here the "measurement" is synthetic: a perturbed clutch plus 1 % noise."""),
code(SETUP),
code('''hb = hj.HarmonicBalance(harmonics=10, samples=512) if SMALL else hj.HarmonicBalance(harmonics=12, samples=1024)   # small: tests/test_fit.py's (shared compiled programs)
truth = np.array([595.8 * 1.08, 1838.0 * 0.93, 19.6 * 1.1, 26.5 * 0.9])     # k_C3, k_C4, H_3, H_4
make = lambda v: hj.paper_system(clutch=hj.paper_clutch(k_C=(10.1, 61.8, v[0], v[1]), H=(0.98, 1.96, v[2], v[3])))
true = make(truth)
b = hj.continuation(true, 0.2, 2.0, hb=hb).trim()
st = hj.stability(true, b, K_hill=hb.K)
ok = np.asarray(st.stable) & (np.abs(np.asarray(b.tangent)[:, -1]) > 0.3)       # what a sweep rig would record
idx = np.nonzero(ok)[0][np.linspace(0, ok.sum() - 1, 50).astype(int)]
rng = np.random.default_rng(0)
data = dict(wbar=np.asarray(b.wbar)[idx], rms=np.asarray(b.rms())[idx, 0] * (1 + 0.01 * rng.standard_normal(50)))'''),
code('''start = make(truth * np.array([0.8, 1.2, 1.2, 0.8]))        # every parameter 20 % off
t0 = time.perf_counter()
res = hj.fit(start, data, ("k3", "k4", "H3", "H4"), hb=hb, max_iter=40)
print(f"{res.stop_reason} after {res.n_iter} iterations, {time.perf_counter() - t0:.1f} s")
for n, v, v0, t, se in zip(res.names, res.values, res.initial, truth, res.std_error):
    print(f"{n}: start {v0:8.2f}  fitted {v:8.2f} ± {se:6.2f}  true {t:8.2f}  ({100 * (v / t - 1):+.2f} %)")'''),
md("k_C3 and k_C4 come back within a percent; H_3 and H_4 move this RMS so little that 1 % noise leaves them uncertain by several percent, as the standard errors (`res.std_error`, Gauss–Newton covariance) say. To pin the friction, measure where it dominates: responses at a mean torque inside stage 3 or 4 with a small alternating torque, given to `fit` as per-datum `T_D`, `T_p1` columns with `rms_ac` (docs/guide.md, Gradients and fitting). With four such responses all four parameters come back within 2 % at 1 % noise (`tests/test_fit.py`)."),
code('''fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
for s, lab, ls in ((start, "initial", "--"), (res.system, "fitted", "-")):
    bb = hj.continuation(s, 0.2, 2.0, hb=hb).trim()
    ax[0].plot(np.asarray(bb.wbar), np.asarray(bb.rms())[:, 0], ls, label=lab)
ax[0].plot(data["wbar"], data["rms"], "k.", label="data"); ax[0].legend(); ax[0].set(xlabel="ω̄", ylabel="RMS θ (rad)")
ax[1].semilogy(res.loss_history, "o-"); ax[1].set(xlabel="iteration", ylabel="loss"); plt.tight_layout()'''),
md("## Design: lower the primary resonance peak\nOver k_C1..k_C3 within ±30 %, the last stage keeping the torque capacity Σ k_i Δφ_i. The peak and its derivative come from Newton on ∂RMS/∂ω̄ = 0 and the envelope theorem.\n\nThe peak must be a smooth maximum of RMS(ω̄) for that Newton to converge. With the paper's σ_C = 1e3 1/rad the stage transitions are 1 mrad wide, narrower than the time samples resolve, and RMS(ω̄) is rough at its maximum: `peak` then returns NaN instead of an unconverged value. The design below smooths the transitions (σ_C = 50 1/rad, 20 mrad)."),
code('''s0 = hj.paper_system(clutch=hj.paper_clutch(sigma_C=50.0))   # smooth stage transitions: a smooth peak
b0 = hj.continuation(s0, 0.5, 1.5, hb=hb).trim()
i = int(np.argmax(np.asarray(b0.rms())[:, 0]))
opt = hj.minimise_peak(s0, float(b0.wbar[i]), np.asarray(b0.theta_c)[i], hb=hb, steps=6 if SMALL else 40)
print("peak RMS:", opt["history"][0, 0], "->", opt["history"][-1, 0], "; k_C:", np.round(opt["k"], 1))
b1 = hj.continuation(opt["system"], 0.5, 1.5, hb=hb).trim()
plt.figure(figsize=(6, 3.5))
plt.plot(np.asarray(b0.wbar), np.asarray(b0.rms())[:, 0], label="before"); plt.plot(np.asarray(b1.wbar), np.asarray(b1.rms())[:, 0], label="after")
plt.legend(); plt.xlabel("ω̄"); plt.ylabel("RMS θ (rad)");'''),
md("Check the optimised design independently: integrate it in time at its peak frequency."),
code('''w = float(opt["history"][-1, 1])
sim = hj.simulate(opt["system"], w, jnp.zeros(2), transient=150 if SMALL else 400, keep=5)
print(f"time-domain RMS {float(np.asarray(sim['rms'])[-1, 0]):.5f} vs HBM {opt['history'][-1, 0]:.5f}")'''),
])

nb4 = new_notebook(cells=[
md("""# 04 · Your own nonlinearity

Write f(q, q̇) for one time sample as a plain JAX function (or an equinox Module when its
parameters should be differentiable). Continuation, stability and gradients need no
hand-written derivatives: the AFT Jacobian is autodiff of your function."""),
code(SETUP),
md("## Duffing: m x″ + c x′ + k x + k₃ x³ = F cos ωt\nAs a Module, k₃ is a leaf of the System pytree (differentiable)."),
code('''import equinox as eqx

class Cubic(eqx.Module):
    k3: jax.Array
    def __call__(self, q, q_dot):
        return self.k3 * q**3

duff = hj.System(M=1.0, C=0.05, K=1.0, nonlinearity=Cubic(jnp.asarray(0.5)), excitation=hj.Excitation(T_p=(0.1,)), omega_ref=1.0)
hb = hj.HarmonicBalance(harmonics=7, samples=128)
b = hj.continuation(duff, 0.5, 2.5, hb=hb).trim()
st = hj.stability(duff, b)
W, R, S = np.asarray(b.wbar), np.asarray(b.rms())[:, 0], np.asarray(st.stable)
print(len(hj.locate_folds(duff, b)), "folds; unstable points:", int((~S).sum()))'''),
md("Compare with the analytic first-harmonic backbone of the Duffing oscillator, ω(a) = ω₀ √(1 + ¾ k₃ a²/k) (a: amplitude; RMS = a/√2 to first order), and with hbmjax's multi-harmonic backbone of the conservative system."),
code('''a = np.linspace(0.05, 1.8, 60)
w_analytic = np.sqrt(1 + 0.75 * 0.5 * a**2)
bb = hj.backbone(duff, a, hb=hb)
fig, ax = plt.subplots(figsize=(7, 4))
ax.plot(W[S], R[S], "k.", ms=3, label="forced response (stable)"); ax.plot(W[~S], R[~S], "r.", ms=3, label="unstable")
ax.plot(w_analytic, a / np.sqrt(2), "g--", label="analytic backbone (1st harmonic)")
ax.plot(bb["wbar"], bb["rms"], "b-", lw=1, label="hbmjax backbone (K = 7)")
ax.set(xlabel="ω̄", ylabel="RMS x", xlim=(0.5, 2.5)); ax.legend();
print("max rel. difference of backbone frequency, amplitude <= 0.5:",
      float(np.max(np.abs(bb["wbar"][a <= 0.5] / w_analytic[a <= 0.5] - 1))))'''),
md("Gradients with respect to the user's parameter: d RMS / d k₃ at ω̄ = 1.2, by the implicit function theorem, checked against a finite difference."),
code('''x0 = hj.solve(duff, 1.2, hb=hb).theta_c
f = lambda k3: hj.rms_at(eqx.tree_at(lambda s: s.nonlinearity.k3, duff, k3), 1.2, x0, hb=hb)
g = jax.grad(f)(0.5)
fd = (f(0.5 + 1e-6) - f(0.5 - 1e-6)) / 2e-6
print(f"IFT gradient {float(g):.8f}, finite difference {float(fd):.8f}")'''),
md("## A clearance (backlash) with tanh smoothing, and a friction element\nPlain functions: nothing to register, nothing to differentiate by hand."),
code('''def clearance(q, q_dot, k=1.0, gap=0.2, s=200.0):
    # k (|q| - gap)+ sign(q), smoothed: softplus ramps on either side of the gap
    return k * (jax.nn.softplus(s * (q - gap)) - jax.nn.softplus(s * (-q - gap))) / s

def friction(q, q_dot, muN=0.02, eps=1e-2):
    return muN * jnp.tanh(q_dot / eps)

for name, fn in (("clearance", clearance), ("friction", friction)):
    sysn = hj.System(M=1.0, C=0.02, K=0.2, nonlinearity=fn, excitation=hj.Excitation(T_p=(0.05,)), omega_ref=1.0)
    bn = hj.continuation(sysn, 0.2, 2.0, hb=hj.HarmonicBalance(harmonics=9, samples=256), max_points=3000).trim()
    stn = hj.stability(sysn, bn)
    plt.plot(np.asarray(bn.wbar), np.asarray(bn.rms())[:, 0], label=f"{name}: {int(bn.n_points)} points, {int((~np.asarray(stn.stable)).sum())} unstable")
plt.xlabel("ω̄"); plt.ylabel("RMS q"); plt.legend();'''),
md("""## A 4-DOF driveline from a system file
Engine + flywheel, clutch hub + transmission input, transmission output, wheels + vehicle: `examples/driveline_4dof.toml` (written by `hbmjax template --driveline`). The clutch damper of Table 1 sits between DOF 1 and 2; the mean torque goes through it (T_m on the engine, T_D on the vehicle). The same file runs from the shell: `hbmjax sweep --system examples/driveline_4dof.toml --out run3`."""),
code('''drive = hj.load_system(Path("..") / "examples" / "driveline_4dof.toml")
print(drive.n_dof, "DOF; M =", np.diag(np.asarray(drive.M)), "kg m^2; omega_ref =", round(float(drive.omega_ref), 2), "rad/s")
hbd = hj.HarmonicBalance(harmonics=8, samples=256) if SMALL else hj.HarmonicBalance(harmonics=20, samples=2048)
bd = hj.continuation(drive, 0.3, 2.0, hb=hbd).trim()
std = hj.stability(drive, bd)
X = np.asarray(bd.theta_c).reshape(int(bd.n_points), -1, drive.n_dof)
twist = np.asarray(hbd.max_abs(X[:, :, 0] - X[:, :, 1], 1))[:, 0]     # clutch angle theta_1 - theta_2
ac = np.sqrt(0.5 * np.sum(X[:, 1:, :] ** 2, axis=1))                   # RMS without the mean, per DOF
fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
Wd, Sd = np.asarray(bd.wbar), np.asarray(std.stable)
for d in range(drive.n_dof):
    ax[0].semilogy(Wd, ac[:, d], label=f"DOF {d + 1}")
ax[0].plot(Wd[~Sd], ac[~Sd, 0], "r+", label="unstable"); ax[0].legend(); ax[0].set(xlabel="ω̄", ylabel="RMS without mean (rad)")
ax[1].plot(Wd, twist, "k-"); ax[1].axhline(0.30, ls="--", c="0.5", label="φ_p3 (stage 4 starts)"); ax[1].legend()
ax[1].set(xlabel="ω̄", ylabel="max |θ₁ − θ₂| (rad)"); plt.tight_layout()
print(int(bd.n_points), "points,", int((~Sd).sum()), "unstable;", bd.message)'''),
])

nb5 = new_notebook(cells=[
md("""# 05 · Hidden responses: every periodic family above the primary resonance

A continuation follows the branch it starts on. Above the paper system's primary resonance that branch is a small, stable
period-1 orbit, and it is not the only response: a run from rest settles on a **period-3** orbit with about twice its RMS,
other initial states on period-2 or period-6 orbits. `hj.explore` searches by two independent routes — a vmapped
time-domain multistart (basins of attraction) and deflated Newton at every period η ≤ 6 (which also finds the unstable
orbits) — and continues every new solution into a family with its stability and bifurcations."""),
code(SETUP),
code("""s = hj.paper_system()
if SMALL:   # CI: a narrow range, a coarse discretisation
    rng, kw = (1.18, 1.22), dict(hb=hj.HarmonicBalance(harmonics=10, samples=512), grid=0.02, starts=16, guesses=0, max_period=3,
                                 lyapunov_periods=0)
else:
    rng, kw = (1.0, 1.6), dict()   # the defaults: K = 25, N_t = 4096 per forcing period, grid 0.05, 16 starts, 8 guesses
t0 = time.perf_counter()
ex = hj.explore(s, rng, **kw)
print(f"{len(ex.families)} families in {time.perf_counter() - t0:.0f} s;", {k: round(v, 1) for k, v in ex.effort.items() if k.startswith('seconds')})
for f in ex.families:
    st = f.wbar[f.stable]
    stable = f"stable {st.min():.3f}-{st.max():.3f}" if len(st) else "unstable"
    print(f"family {f.family_id}: period {f.eta}, {f.kind:22s} wbar {f.wbar.min():.3f}-{f.wbar.max():.3f}, {stable}, "
          f"RMS {f.rms.min():.3f}-{f.rms.max():.3f} rad")"""),
md("""Every family on the RMS–ω̄ diagram (stable solid, unstable dashed), the time-domain attractors as circles, and below the
share of the initial states that settle on each family at each frequency (its basin share)."""),
code("""fig = hj.plot_exploration(ex)
fig.savefig(OUT / "families.png", dpi=110)"""),
md("""## Each attractor beside its harmonic-balance orbit

At one frequency, every family with a stable orbit there: the HBM orbit (over its p forcing periods) and a time series
integrated from the end state of a time-domain run that settled on it. They coincide: the HBM orbits are the attractors."""),
code("""w = 1.2
a = ex.attractors
fig, axes = plt.subplots(1, 3, figsize=(13, 3.4), sharey=True)
shown = 0
for f in ex.families:
    runs = np.nonzero(np.isclose(a["wbar"], w) & (a["family_id"] == f.family_id))[0]
    if not len(runs) or shown == 3:
        continue
    p = f.eta
    td = hj.trajectory(s, w, a["state"][runs[0]], periods=p)             # the time domain, from the run's end state
    x = min(f.solutions(s, w), key=lambda c: abs(float(f.hb.rms(c)[0]) - a["rms"][runs[0]]))
    t, q, _, _ = f.hb.time_series(x, w, s, n_samples=len(td["t"]))     # the HBM orbit over its p periods
    q = np.asarray(q)[:, 0]
    # the same orbit started a whole number of forcing periods later: the time shift that matches
    m = len(td["t"]) // p
    k = min(range(p), key=lambda k: np.max(np.abs(np.roll(q, -k * m) - td["q"][:, 0])))
    err = np.max(np.abs(np.roll(q, -k * m) - td["q"][:, 0]))
    ax = axes[shown]; shown += 1
    ax.plot(td["t"] * 1e3, td["q"][:, 0], "k-", lw=2.5, alpha=0.35, label="time domain")
    ax.plot(td["t"] * 1e3, np.roll(q, -k * m), "C3--", label=f"HBM, period {p}")
    ax.set(title=f"family {f.family_id}: period {p} at ω̄ = {w}", xlabel="t (ms)"); ax.legend(fontsize=8)
    share = np.sum(ex.basins["share"][np.isclose(ex.basins["wbar"], w) & (ex.basins["family_id"] == f.family_id)])
    print(f"family {f.family_id}: max |HBM - time domain| = {err:.1e} rad, basin share {share:.2f}")
    assert err < 1e-3
axes[0].set_ylabel("θ (rad)"); plt.tight_layout()"""),
md("""## What to take from it

- The period-1 response a sweep reports above resonance is one of several stable responses there; which one a
  driveline settles on depends on where it starts (the basin shares).
- The subharmonic orbits have up to about twice the RMS of the period-1 orbit: a design judged on the period-1 branch
  alone underestimates the response.
- `hbmjax explore --wmin A --wmax B --out DIR` writes the same tables (`families.csv`, `attractors.csv`, `basins.csv`,
  `bifurcations.csv`) and `all.png`; `hbmjax sweep --explore` adds the column `coexisting` to `branch.csv`."""),
])

for name, nb in (("01_paper_tour", nb1), ("02_damping_study", nb2), ("03_fitting", nb3), ("04_your_own_nonlinearity", nb4),
                 ("05_hidden_responses", nb5)):
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    for i, cell in enumerate(nb.cells):  # stable ids: regenerating does not churn the files
        cell["id"] = f"{name[:2]}-{i:02d}"
    nbf.write(nb, f"notebooks/{name}.ipynb")
print("ok")

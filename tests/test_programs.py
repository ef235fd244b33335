"""The store of traced programs (`hbmjax._programs`): a stored program returns what tracing the
function gives, a new process (a fresh wrapper) runs it without tracing, and anything the key
cannot pin down exactly is traced as `eqx.filter_jit` does and never stored."""

import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hbmjax as hj
from hbmjax import _programs, _switching

HB = hj.HarmonicBalance(harmonics=3, samples=32)


def _files(d):
    return sorted(f for f in os.listdir(d) if f.endswith(".program")) if os.path.isdir(d) else []


@pytest.fixture
def store(tmp_path, monkeypatch):
    d = tmp_path / "programs"
    monkeypatch.setenv("HBMJAX_PROGRAM_CACHE", str(d))
    return str(d)


def _args(system=None, wbar=0.7):
    s = system or hj.paper_system()
    x = jnp.asarray(np.linspace(0.01, 0.02, HB.n_unknowns(s)))
    return HB, x, jnp.asarray(wbar), s


def _plain(*args):
    return eqx.filter_jit(_switching._jacobian.fun)(*args)


def _same(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b) and len(la) == len(lb) > 0
    for u, v in zip(la, lb):
        np.testing.assert_array_equal(np.asarray(u), np.asarray(v))


def _untraceable(*a, **k):
    raise AssertionError("traced although its program was stored")


def test_stored_program_runs_in_a_new_process_without_tracing(store):
    args = _args()
    ref = _plain(*args)
    _same(_programs.jit(_switching._jacobian.fun)(*args), ref)
    assert len(_files(store)) == 1
    fresh = _programs.jit(_switching._jacobian.fun)  # what a new process holds: nothing in memory
    fresh.fun = _untraceable
    fresh.plain = _untraceable
    _same(fresh(*args), ref)
    # other values of the traced arrays: the same program, right results
    args2 = _args(wbar=1.3)
    _same(fresh(*args2), _plain(*args2))
    assert len(_files(store)) == 1


def test_key_tells_apart_statics_shapes_source_and_damaged_files(store, monkeypatch):
    w = _programs.jit(_switching._jacobian.fun)
    args = _args()
    w(*args)
    hb4 = hj.HarmonicBalance(harmonics=4, samples=32)  # a static argument
    s = args[3]
    x4 = jnp.zeros(hb4.n_unknowns(s))
    _same(w(hb4, x4, args[2], s), _plain(hb4, x4, args[2], s))
    assert len(_files(store)) == 2
    s2 = hj.paper_system(zeta=0.1)  # other array values in the system: no new program
    _same(w(HB, args[1], args[2], s2), _plain(HB, args[1], args[2], s2))
    assert len(_files(store)) == 2
    with monkeypatch.context() as m:
        m.setattr(_programs, "_source_hash", lambda: "edited")  # hbmjax's code changed
        _programs.jit(_switching._jacobian.fun)(*args)
    assert len(_files(store)) == 3
    for f in _files(store):  # damaged files: traced again, rewritten, right results
        with open(os.path.join(store, f), "r+b") as fh:
            fh.seek(40)
            fh.write(b"garbage" * 20)
    _same(_programs.jit(_switching._jacobian.fun)(*args), _plain(*args))


class _UserCubic(eqx.Module):
    k3: jax.Array

    def __call__(self, q, qd):
        return self.k3 * q**3


def test_what_the_key_cannot_pin_down_is_traced_and_not_stored(store):
    duff = hj.System(M=1.0, C=0.05, K=1.0, nonlinearity=_UserCubic(jnp.asarray(0.5)), excitation=hj.Excitation(T_p=(0.1,)), omega_ref=1.0)
    w = _programs.jit(_switching._jacobian.fun)
    args = _args(duff)
    _same(w(*args), _plain(*args))  # a nonlinearity defined outside hbmjax: its source is not in the key
    fn_sys = hj.System(M=1.0, C=0.05, K=1.0, nonlinearity=lambda q, qd: 0.5 * q**3, excitation=hj.Excitation(T_p=(0.1,)), omega_ref=1.0)
    args = _args(fn_sys)
    _same(w(*args), _plain(*args))  # a function
    assert _files(store) == []
    args = _args()
    inner = jax.jit(lambda x: w(HB, x, args[2], args[3])[0])(args[1])  # a tracer: inlined
    np.testing.assert_allclose(np.asarray(inner), np.asarray(_plain(*args)[0]), rtol=1e-14, atol=1e-14)
    assert _files(store) == []
    with pytest.raises(TypeError, match="module-level"):
        _programs.jit(lambda x: x)


def test_a_stored_program_fed_its_own_results_compiles_once(store):
    """A stored program's outputs are committed to their device, arrays from NumPy are not: the
    two mixed must not compile the program again (the fold locator did, 0.6 s cold)."""
    from hbmjax._bifurcations import _mono_det

    n = {"compiles": 0}

    def listen(event, duration, **kw):
        if event.endswith("backend_compile_duration"):
            n["compiles"] += 1

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        w = _programs.jit(_switching._jacobian.fun)
        hb, x, wbar, s = _args()
        F, J, _ = w(hb, x, wbar, s)  # from NumPy-made arrays: compiles
        x2 = jax.block_until_ready(x - 1e-3 * F)  # from the program's committed output (eager ops compile here)
        assert F.committed and not x.committed
        before = n["compiles"]
        out = w(hb, x2, wbar, s)
        assert n["compiles"] == before
        _same(out, _plain(hb, x2, wbar, s))
        y = jax.block_until_ready(jnp.concatenate([x, wbar[None]]))
        g_plus = float(_mono_det(y, s, HB, 16, 1.0)[0])
        after = n["compiles"]
        g = [float(_mono_det(y, s, HB, 16, sign)[0]) for sign in (-1.0, 0.0)]  # the test functions' sign is traced
        assert n["compiles"] == after
        assert len({g_plus, *g}) == 3
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)


def test_off_means_plain_jit(monkeypatch, tmp_path):
    monkeypatch.setenv("HBMJAX_PROGRAM_CACHE", "off")
    assert _programs.store_dir() is None
    args = _args()
    _same(_programs.jit(_switching._jacobian.fun)(*args), _plain(*args))


def test_prune_drops_least_recently_used_programs_and_stale_temporaries(tmp_path):
    d = str(tmp_path)
    for i, age in enumerate((300.0, 200.0, 100.0)):  # seconds since last use
        p = os.path.join(d, f"k{i}.program")
        with open(p, "wb") as f:
            f.write(b"x" * 1000)
        t = os.path.getmtime(p) - age
        os.utime(p, (t, t))
    tmp = os.path.join(d, ".k9.program.1.2.tmp")
    with open(tmp, "wb") as f:
        f.write(b"y")
    os.utime(tmp, (1.0, 1.0))
    assert _programs.prune(d, max_bytes=2000) == 2  # the stale temporary and the oldest program
    assert _files(d) == ["k1.program", "k2.program"] and not os.path.exists(tmp)
    assert _programs.prune(d, max_bytes=0) == 0  # pruned moments ago: not scanned again

"""Changing any float parameter must not recompile; K, N_t, eta and stage counts may."""

import jax

import hbmjax as hj

_count = {"n": 0}


def _listener(event, duration, **kw):
    if event == "/jax/compilation_cache/compile_requests_use_cache" or event.endswith("backend_compile_duration"):
        _count["n"] += 1


jax.monitoring.register_event_duration_secs_listener(_listener)


def compiles(fn):
    before = _count["n"]
    out = fn()
    jax.block_until_ready(out.y)
    return _count["n"] - before


def test_float_parameters_do_not_recompile():
    hb = hj.HarmonicBalance(harmonics=6, samples=64)
    base = hj.paper_system()
    run = lambda s, a=0.3, b=1.5, **kw: hj.continuation(s, a, b, hb=hb, max_points=300, **kw)
    first = compiles(lambda: run(base))
    assert first >= 1  # the counter does see compilations
    # Systems are built first: building one runs a few eager array ops, which JAX compiles
    # once per process; what must not recompile is the solver.
    systems = [
        base.with_zeta(0.08),
        base.with_zeta(0.03),
        hj.paper_system(T_p=(200.0,), phi_p=(0.5,), T_m=100.0),
        hj.paper_system(clutch=hj.paper_clutch(k_C=(12.0, 70.0, 600.0, 1900.0), H=(1, 2, 20, 30))),
        hj.paper_system(clutch=hj.paper_clutch(sigma_C=500.0, T_pr1=2.0, phi_pr=0.01)),
        hj.paper_system(c=0.5),
    ]
    variants = [lambda s=s: run(s) for s in systems] + [
        lambda: run(base, 0.4, 1.9),
        lambda: run(base, direction="down"),
        lambda: run(base, ds=0.01, ds_max=0.05, tol=1e-9),
    ]
    for v in variants:
        assert compiles(v) == 0
    # a structural change does compile
    assert compiles(lambda: hj.continuation(base, 0.3, 1.5, hb=hj.HarmonicBalance(harmonics=7, samples=64), max_points=300)) >= 1

"""Every numeric option of every subcommand at the edges of its allowed values (`OPTION_LIMITS`):
just outside them, NaN and infinity are refused with exit status 2 and one line naming the
option, before anything is compiled or written; the edges themselves are not refused for that
option. One fresh interpreter runs every case, with the commands' computations replaced by a
sentinel, so an accepted input shows as "reached" (and an input accepted by mistake cannot
start a computation of hours)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest

from hbmjax._cli import FIT_STARTS, OPTION_LIMITS, build_parser

BASE = dict(sweep=[], explore=[], timedomain=["--wmin", "0.3", "--wmax", "0.4", "--n", "2"], batch=["--zeta", "0.05"],
            fit=["DATA", "--params", "k3"], map=["--param", "zeta", "--range", "0.05:0.06"])

_DRIVER = r"""
import contextlib, io, json, sys
import jax
compiled = []
jax.monitoring.register_event_duration_secs_listener(lambda name, dur, **kw: compiled.append(name) if "backend_compile" in name else None)

class Reached(BaseException):
    pass

def sentinel(*a, **k):
    raise Reached()

import hbmjax._cli as cli
import hbmjax._continuation, hbmjax._curves, hbmjax._dask, hbmjax._explore, hbmjax._fit, hbmjax._paper, hbmjax._study, hbmjax._timedomain
for mod, names in ((hbmjax._continuation, ["continuation"]), (hbmjax._explore, ["explore"]), (hbmjax._timedomain, ["bifurcation_diagram"]),
                   (hbmjax._study, ["batch_study"]), (hbmjax._curves, ["regime_map"]), (hbmjax._fit, ["fit"]), (hbmjax._paper, ["run_paper"]),
                   (hbmjax._dask, ["local_client", "connect"])):
    for n in names:
        setattr(mod, n, sentinel)
        if hasattr(cli, n):
            setattr(cli, n, sentinel)
out = []
for args in json.loads(sys.argv[1]):
    err = io.StringIO()
    n0 = len(compiled)
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = cli.main(args)
        except SystemExit as e:
            rc = e.code
        except Reached:
            rc = "reached"
    out.append([rc, err.getvalue(), len(compiled) - n0])
print(json.dumps(out))
"""


def _cases():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    cases = []
    for cmd, base in BASE.items():
        for act in sub.choices[cmd]._actions:
            if act.type not in (int, float):
                continue
            opt, dest = act.option_strings[-1], act.dest
            kind, lo, hi = OPTION_LIMITS[dest]
            if cmd == "fit" and dest == "starts":
                lo, hi = FIT_STARTS
            b = list(base)
            if opt in b:
                i = b.index(opt)
                del b[i:i + 2]
            outside = [lo - 1, hi + 1] if kind is int else [lo - max(1e-3, abs(lo)) if lo > 0 else -1.0, hi * 2, "nan", "inf"]
            for v in outside:
                cases.append(([cmd, *b, opt, str(v)], opt, "refused"))
            # the edges that other options do not bound (--samples >= 2K + 2, --wmin < --wmax, --grid within the
            # range: checked in test_cli and test_explore)
            edges = dict(samples=(), wmin=(lo,), wmax=(hi,), grid=(lo,)).get(dest, (lo, hi))
            for v in edges:
                cases.append(([cmd, *b, opt, str(v)], opt, "edge"))
    return cases


CASES = _cases()


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    d = tmp_path_factory.mktemp("edges")
    data = d / "data.csv"
    data.write_text("wbar,rms\n0.5,0.1\n0.6,0.2\n")
    argvs = [[str(data) if x == "DATA" else x for x in c] + ["--out", str(d / f"o{i}")] for i, (c, _, _) in enumerate(CASES)]
    r = subprocess.run([sys.executable, "-c", _DRIVER, json.dumps(argvs)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1]), d


def test_every_numeric_option_has_limits():
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    dests = {act.dest for sp in sub.choices.values() for act in sp._actions if act.type in (int, float)}
    assert dests <= set(OPTION_LIMITS), dests - set(OPTION_LIMITS)
    assert len(CASES) > 150


def test_outside_the_limits_is_refused_naming_the_option_before_any_compilation(results):
    res, d = results
    bad = []
    for i, ((argv, opt, what), (rc, err, n_compiled)) in enumerate(zip(CASES, res)):
        if what != "refused":
            continue
        lines = [ln for ln in err.strip().splitlines() if ln.strip()]
        if not (rc == 2 and len(lines) == 1 and opt in lines[0] and n_compiled == 0 and "Traceback" not in err):
            bad.append((" ".join(argv), rc, n_compiled, err.strip()[:160]))
        if (d / f"o{i}").exists():  # nothing is written for a refused input
            bad.append((" ".join(argv), "wrote --out"))
    assert not bad, bad


def test_the_edges_themselves_are_not_refused(results):
    res, _ = results
    bad = [(" ".join(argv), rc, err.strip()[:160]) for (argv, opt, what), (rc, err, _) in zip(CASES, res)
           if what == "edge" and rc != "reached" and opt in err]
    assert not bad, bad

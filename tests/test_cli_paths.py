"""The command line off the tested path: narrow ranges, derived options, failures a user can cause.

Each case asserts the exit status (2 bad input, 1 a computation that did not succeed, 0 done),
that no traceback and no exception class name reaches the output, and which files exist."""

from __future__ import annotations

import re

import numpy as np
import pytest

import hbmjax._continuation as continuation_module
from hbmjax import _cli
from hbmjax._cli import main

EXC = re.compile(r"Traceback|\b[A-Z][A-Za-z]*(Error|Exception)\b")
TD = ["timedomain", "--n", "2", "--periods", "4", "--keep", "3", "--lyapunov-periods", "0", "--harmonics", "6", "--samples", "128"]


def _run(capsys, argv):
    rc = main(argv)
    cap = capsys.readouterr()
    text = cap.out + cap.err
    assert not EXC.search(text), text
    return rc, text


@pytest.mark.parametrize("width", [0.1, 0.01, 0.001])
def test_timedomain_any_width_overlays_its_branch(tmp_path, capsys, width):
    out = tmp_path / "t"
    rc, text = _run(capsys, TD + ["--wmin", "0.28", "--wmax", str(0.28 + width), "--out", str(out)])
    assert rc == 0, text
    assert {p.name for p in out.iterdir()} == {"poincare.csv", "summary.csv", "diagram.png", "params.json"}


def test_timedomain_checks_the_overlay_discretisation_before_integrating(tmp_path, capsys):
    out = tmp_path / "t"
    rc, text = _run(capsys, TD[:-4] + ["--harmonics", "20", "--samples", "30", "--wmin", "0.3", "--wmax", "0.4", "--out", str(out)])
    assert rc == 2 and "--samples" in text and "time domain" not in text
    assert not out.exists()


@pytest.mark.parametrize("argv, name", [
    (["sweep", "--harmonics", "0"], "--harmonics"),
    (["sweep", "--wmin", "0.5", "--wmax", "0.4"], "--wmin"),
    (["sweep", "--zeta", "-1"], "zeta"),
    (["batch", "--zeta", "0.1:0.05:0"], "--zeta"),
    (["batch", "--zeta", "0.05", "--family", "0"], "--family"),
    (["batch", "--zeta", "0.05", "--family", "3", "--wmin", "1.6", "--wmax", "1.1"], "--wmin"),
    (["map", "--param", "k9", "--range", "1:2"], "--param"),
    (["fit", "DATA", "--params", "k9"], "--params"),
])
def test_bad_input_exits_2_naming_the_option(tmp_path, capsys, argv, name):
    data = tmp_path / "data.csv"
    data.write_text("wbar,rms\n0.5,0.1\n0.6,0.2\n")
    argv = [str(data) if v == "DATA" else v for v in argv]
    rc, text = _run(capsys, argv + ["--out", str(tmp_path / "o")])
    assert rc == 2 and name in text
    assert not (tmp_path / "o").exists()


def test_version(capsys):
    rc, text = _run(capsys, ["--version"])
    assert rc == 0 and text.startswith("hbmjax ")


def test_an_output_folder_that_cannot_be_made_exits_1_naming_it(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc, text = _run(capsys, ["template", "--out", str(blocker / "sub" / "system.toml")])
    assert rc == 1 and str(blocker) in text


def test_a_start_that_fails_exits_1_with_its_message(tmp_path, capsys, monkeypatch):
    real = continuation_module.continuation

    def no_start(system, *args, **kw):  # the branch of a start that failed: zero points, its note
        b = real(system, *args, **kw)
        return type(b)(**{**{f: getattr(b, f) for f in b.__dataclass_fields__}, "n_points": np.int32(0), "status": np.int32(4),
                          "note": "the initial point did not converge at wbar = 0.3 (K = 6, N_t = 128, eta = 1); tried: x"})

    monkeypatch.setattr(continuation_module, "continuation", no_start)
    out = tmp_path / "s"
    rc, text = _run(capsys, ["sweep", "--harmonics", "6", "--samples", "128", "--wmin", "0.3", "--wmax", "0.32", "--out", str(out)])
    assert rc == 1 and "did not converge at wbar = 0.3" in text
    assert not (out / "branch.csv").exists()


def test_an_unanticipated_error_exits_1_with_a_log_not_a_traceback(tmp_path, capsys, monkeypatch):
    def broken(*a, **k):
        return np.max(np.zeros(0))  # NumPy's zero-size reduction error, as a user met it

    monkeypatch.setattr(_cli, "analyse", broken)
    rc, text = _run(capsys, ["sweep", "--harmonics", "6", "--samples", "128", "--wmin", "0.3", "--wmax", "0.32",
                             "--out", str(tmp_path / "s")])
    assert rc == 1 and "failed unexpectedly" in text
    log = re.search(r"in (\S+\.log)", text).group(1)
    assert "Traceback" in open(log).read()


def test_a_script_gets_single_threaded_lapack_without_setting_anything():
    """`import hbmjax` in a fresh process with no thread variable: the LAPACK JAX calls (SciPy's
    OpenBLAS) runs one thread, as on the command line, whether SciPy was imported before or not."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")}
    code = ("{first}import hbmjax, jax.numpy as jnp, numpy as np\n"
            "jnp.linalg.eigvals(jnp.asarray(np.random.rand(40, 40))).block_until_ready()\n"
            "from threadpoolctl import threadpool_info\n"
            "print([i['num_threads'] for i in threadpool_info() if 'scipy.libs' in i['filepath']])\n")
    for first in ("", "import scipy.linalg\n"):
        out = subprocess.run([sys.executable, "-c", code.format(first=first)], env=env, capture_output=True, text=True, check=True)
        assert out.stdout.strip() == "[1]", (first, out.stdout, out.stderr)


SMALL = ["--harmonics", "6", "--samples", "128"]
WIDTHS = [0.1, 0.01, 0.001]
# 0.30 lies inside the period-doubling window 0.268-0.344 of the paper system at K = 6, N_t = 128:
# each range below starts on an unstable orbit


@pytest.mark.parametrize("width", WIDTHS)
def test_sweep_from_inside_an_instability_window_at_any_width(tmp_path, capsys, width):
    from hbmjax._io import read_csv

    out = tmp_path / "s"
    rc, text = _run(capsys, ["sweep", *SMALL, "--wmin", "0.3", "--wmax", f"{0.3 + width:.6g}", "--out", str(out)])
    assert rc == 0, text
    assert {"branch.csv", "bifurcations.csv", "branch.png", "params.json"} <= {p.name for p in out.iterdir()}
    b = read_csv(out / "branch.csv")
    assert b["stable"][0] == 0 and len(b["wbar"]) >= 2
    assert b["wbar"][0] == pytest.approx(0.3) and 0.3 + width - 1e-9 <= b["wbar"][-1] <= 0.3 + 1.01 * width


@pytest.mark.parametrize("width", WIDTHS)
def test_map_over_any_width_of_the_parameter(tmp_path, capsys, width):
    out = tmp_path / "m"
    rc, text = _run(capsys, ["map", *SMALL, "--param", "zeta", "--range", f"0.05:{0.05 + width:.6g}", "--wmin", "0.95", "--wmax", "1.1",
                             "--threads", "1", "--out", str(out)])
    assert rc == 0, text
    assert {"curves.csv", "codim2.csv", "map.png", "params.json"} <= {p.name for p in out.iterdir()}


@pytest.fixture(scope="module")
def scheduler():
    from distributed import LocalCluster

    from hbmjax._dask import worker_env

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None, env=worker_env()) as lc:
        yield lc.scheduler_address


@pytest.mark.slow
@pytest.mark.parametrize("width", WIDTHS)
def test_batch_from_inside_an_instability_window_at_any_width(tmp_path, capsys, width, scheduler):
    out = tmp_path / "b"
    rc, text = _run(capsys, ["batch", *SMALL, "--zeta", "0.0499,0.05", "--wmin", "0.3", "--wmax", f"{0.3 + width:.6g}",
                             "--scheduler", scheduler, "--out", str(out)])
    assert rc == 0, text
    assert {"batch.nc", "summary.csv", "family.png", "manifest.json"} <= {p.name for p in out.iterdir()}


_STABILITY_TIMING = r"""
import json, time
import jax
import hbmjax as hj
s = hj.paper_system()
br = hj.continuation(s, 0.2, 2.5).trim()          # the default branch (K = 25, N_t = 4096)
jax.block_until_ready(hj.stability(s, br).E_d)    # compiled (or loaded) once
ts = []
for _ in range(3):
    t = time.perf_counter(); jax.block_until_ready(hj.stability(s, br).E_d); ts.append(time.perf_counter() - t)
print(json.dumps(min(ts)))
"""


@pytest.mark.slow
def test_stability_in_a_fresh_process_with_no_thread_variable_costs_what_it_costs_single_threaded():
    """`hj.stability` of the default branch in a fresh process that sets no thread variable against
    the same with OPENBLAS_NUM_THREADS=1 (what the README once told script users to set): at most
    1.2x (the fastest of 3 calls in each process, the processes one after the other)."""
    import json
    import os
    import subprocess
    import sys

    base = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")}
    t = {}
    for name, extra in (("none", {}), ("one", {"OPENBLAS_NUM_THREADS": "1"})):
        r = subprocess.run([sys.executable, "-c", _STABILITY_TIMING], env={**base, **extra}, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        t[name] = json.loads(r.stdout.strip().splitlines()[-1])
    assert t["none"] <= 1.2 * t["one"], t

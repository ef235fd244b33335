"""`hbmjax sweep`: files and columns, exit status 2 on bad arguments."""

import json
import subprocess
import sys

import numpy as np
import pytest

from hbmjax._cli import main
from hbmjax._io import read_csv


@pytest.mark.slow
def test_sweep_writes_branch_csv_png_and_params(tmp_path, capsys):
    out = tmp_path / "run with space é"
    rc = main(["sweep", "--zeta", "0.08", "--harmonics", "6", "--samples", "128", "--wmin", "0.3", "--wmax", "1.5", "--out", str(out),
               "--hill-harmonics", "8"])
    assert rc == 0
    cols = read_csv(out / "branch.csv")
    for c in ("wbar", "rms", "max_abs", "converged", "residual_norm", "iterations", "stable", "stable_hill", "agree", "mu1_re",
              "mu1_im", "mu2_re", "mu2_im", "E_d", "E_max", "E_d_phys", "E_max_phys", "regime"):
        assert c in cols and len(cols[c]) > 10
    # the stable flag is |mu| <= 1 of the monodromy multipliers written beside it
    mu_max = np.maximum(np.hypot(cols["mu1_re"], cols["mu1_im"]), np.hypot(cols["mu2_re"], cols["mu2_im"]))
    np.testing.assert_array_equal(cols["stable"] == 1, mu_max <= 1 + 1e-9)
    bif = read_csv(out / "bifurcations.csv")
    assert list(bif) == ["wbar", "rms", "transition", "delta_phi", "delta_phi_tangent", "type_paper", "type_floquet"]
    bb = read_csv(out / "backbone.csv")
    assert list(bb) == ["wbar", "rms"] and bb["wbar"][0] == pytest.approx(np.sqrt(10.1 / 1838), rel=1e-6)
    assert np.all(cols["converged"] == 1) and np.all(cols["residual_norm"] <= 1e-10)
    assert cols["wbar"][0] == pytest.approx(0.3) and cols["wbar"][-1] >= 1.5
    assert (out / "branch.png").stat().st_size > 10_000
    p = json.loads((out / "params.json").read_text())
    assert p["zeta"] == pytest.approx(0.08) and p["harmonics"] == 6 and p["schema_version"] == 1
    # an existing folder is not silently mixed
    assert main(["sweep", "--harmonics", "6", "--samples", "128", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err


BAD_ARGS = [
    (["sweep", "--zeta", "-0.1"], "zeta"),
    (["sweep", "--harmonics", "0"], "--harmonics"),
    (["sweep", "--harmonics", "20", "--samples", "30"], "--samples"),
    (["sweep", "--eta", "0"], "eta"),
    (["sweep", "--wmin", "2", "--wmax", "1"], "wmin"),
    (["sweep", "--direction", "left"], "direction"),
    (["sweep", "--zeta", "abc"], "zeta"),
    (["sweep", "--zeta", "0.1", "--damping", "1.0"], "damping"),
]

# Every bad argument list through the CLI's `main` in one fresh interpreter (one start-up, not
# eight): its exit status (main's return value or SystemExit code, which `python -m hbmjax._cli`
# passes to sys.exit; test_timedomain_bad_arguments_exit_2 runs the real entry point) and stderr.
_DRIVER = """
import contextlib, io, json, sys
from hbmjax._cli import main
out = []
for args in json.loads(sys.argv[1]):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            rc = main(args)
        except SystemExit as e:
            rc = e.code
    out.append([rc, err.getvalue()])
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    import json

    out = str(tmp_path_factory.mktemp("bad") / "o")
    r = subprocess.run([sys.executable, "-c", _DRIVER, json.dumps([a + ["--out", out] for a, _ in BAD_ARGS])], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("case", range(len(BAD_ARGS)), ids=[w.split()[0] for _, w in BAD_ARGS])
def test_bad_arguments_exit_2_with_one_line(bad_runs, case):
    rc, err = bad_runs[case]
    word = BAD_ARGS[case][1]
    assert rc == 2
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and word in lines[0] and "Traceback" not in err, err


@pytest.mark.slow
def test_timedomain_writes_poincare_summary_and_png(tmp_path):
    out = tmp_path / "td"
    rc = main(["timedomain", "--wmin", "1.5", "--wmax", "2.0", "--n", "3", "--periods", "60", "--keep", "5", "--lyapunov-periods", "20",
               "--harmonics", "8", "--samples", "256", "--out", str(out)])
    assert rc == 0
    p = read_csv(out / "poincare.csv")
    assert {"wbar", "k", "theta", "thetadot", "rms_period"} <= set(p) and len(p["wbar"]) == 15
    s = read_csv(out / "summary.csv")
    assert {"wbar", "period", "lyapunov"} <= set(s)
    # far above resonance the response is period 1 and attracting
    assert np.all(s["period"] == 1) and np.all(s["lyapunov"] < 0)
    assert (out / "diagram.png").stat().st_size > 10_000


def test_timedomain_bad_arguments_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "hbmjax._cli", "timedomain", "--wmin", "2", "--wmax", "1", "--n", "3", "--out", str(tmp_path / "o")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "wmin" in r.stderr and "Traceback" not in r.stderr

"""Robustness: property-based tests on random valid and invalid systems, honest failure of
continuations, safe result files, reproducible CSVs.

Hypothesis profiles: "ci" (default here: fixed seed, 10 examples) and "long"
(`HYPOTHESIS_PROFILE=long python -m pytest tests/test_robustness.py`, 200 examples).
"""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import hbmjax as hj
from hbmjax._cli import main
from hbmjax._io import read_csv, read_json, write_csv, write_json

settings.register_profile("ci", max_examples=10, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", max_examples=200, derandomize=False, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

HB = hj.HarmonicBalance(harmonics=5, samples=128)
TOL = 1e-10


@st.composite
def clutch_systems(draw):
    n = draw(st.integers(1, 6))
    k = np.sort(draw(st.lists(st.floats(5.0, 3000.0), min_size=n, max_size=n)))
    gaps_p = draw(st.lists(st.floats(0.01, 0.2), min_size=n, max_size=n))
    gaps_n = draw(st.lists(st.floats(0.01, 0.2), min_size=n, max_size=n))
    H = draw(st.lists(st.floats(0.0, 20.0), min_size=n, max_size=n))
    zeta = draw(st.floats(0.02, 0.3))
    Tp = draw(st.floats(1.0, 300.0))
    cl = hj.Clutch(k_C=k, H=H, phi_p=np.cumsum(gaps_p), phi_n=np.cumsum(gaps_n))
    return hj.paper_system(clutch=cl, zeta=zeta, T_p=(Tp,))


@given(clutch_systems())
def test_stored_points_are_converged_and_padding_is_not(system):
    br = hj.continuation(system, 0.5, 1.5, hb=HB, max_points=150, tol=TOL)
    n = int(br.n_points)
    assert int(br.status) in (0, 1, 2, 3, 4, 5)
    conv = np.asarray(br.converged)
    assert np.all(conv[:n]) and not np.any(conv[n:])
    res = np.asarray(br.residual_norm)
    assert np.all(np.isnan(res[n:]))  # padding is flagged, never zero-filled
    Y = np.asarray(br.y)[:n]
    assert np.all(np.isfinite(Y))
    residual = jax.jit(lambda y: HB.residual(y[:-1], y[-1], system))  # one program, not one per primitive
    for y in Y[:: max(1, n // 8)]:
        assert np.max(np.abs(np.asarray(residual(jnp.asarray(y))))) <= TOL
    if int(br.status) != 0:
        assert br.message.startswith("stopped")


FIELDS = {
    "k_C": lambda n: np.r_[-1.0, np.ones(n - 1)],
    "H": lambda n: np.r_[np.ones(n - 1), -0.5],
    "phi_p": lambda n: np.r_[0.3, 0.2, np.linspace(0.4, 0.6, n - 2)] if n > 2 else np.r_[0.3, 0.2],
    "phi_n": lambda n: -np.linspace(0.05, 0.3, n),
    "sigma_C": lambda n: 0.0,
    "sigma_H": lambda n: -1.0,
}


@given(st.sampled_from(sorted(FIELDS)), st.integers(2, 6))
def test_invalid_clutch_raises_naming_the_parameter(field, n):
    kw = dict(k_C=np.linspace(10, 100, n), H=np.ones(n), phi_p=np.linspace(0.05, 0.4, n), phi_n=np.linspace(0.04, 0.2, n))
    kw[field] = FIELDS[field](n)
    with pytest.raises(ValueError, match=field):
        hj.Clutch(**kw)


@given(st.sampled_from([np.nan, np.inf, -np.inf]), st.sampled_from(["k_C", "H", "phi_p", "phi_n"]))
def test_nonfinite_raises_naming_the_parameter(bad, field):
    kw = dict(k_C=[10.0, 100.0], H=[1.0, 2.0], phi_p=[0.05, 0.4], phi_n=[0.04, 0.2])
    kw[field] = [kw[field][0], bad]
    with pytest.raises(ValueError, match=field):
        hj.Clutch(**kw)


@pytest.mark.slow
def test_branch_that_cannot_finish_says_where_and_why(tmp_path, capsys):
    br = hj.continuation(hj.paper_system(), 0.3, 2.0, hb=HB, max_points=5)
    assert int(br.status) == 1 and int(br.n_points) == 5 and "max_points" in br.message
    assert float(br.wbar[4]) < 2.0
    out = tmp_path / "s"
    args = ["sweep", "--harmonics", "5", "--samples", "128", "--wmin", "0.3", "--wmax", "2.0", "--max-points", "5", "--hill-harmonics", "5", "--out"]
    assert main(args + [str(out)]) == 0
    assert main(args + [str(tmp_path / "s2"), "--strict"]) == 1
    assert "max_points" in capsys.readouterr().err


def test_result_files_atomic_and_tamper_evident(tmp_path):
    p = tmp_path / "dir with space é" / "a.csv"
    write_csv(p, dict(x=np.array([1.0, 2.5]), y=np.array([3, 4])))
    assert read_csv(p)["x"].tolist() == [1.0, 2.5]
    assert not [f for f in p.parent.iterdir() if f.name.startswith(".")]  # no temporary left behind
    p.write_text(p.read_text()[:-4] + ",9,9\n")  # a tampered row
    with pytest.raises(ValueError, match="line 3"):
        read_csv(p)
    j = tmp_path / "r.json"
    write_json(j, dict(a=1))
    assert read_json(j)["a"] == 1 and "numpy" in read_json(j)["versions"]
    j.write_text(j.read_text()[:20])
    with pytest.raises(ValueError, match="not a valid JSON"):
        read_json(j)
    j.write_text('{"schema_version": 99}')
    with pytest.raises(ValueError, match="schema_version"):
        read_json(j)
    b = tmp_path / "b.csv"
    b.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(ValueError, match="not a text CSV"):
        read_csv(b)


def test_result_files_get_the_mode_of_an_ordinary_file(tmp_path):
    """The temporary file behind an atomic write is made by mkstemp (mode 0600); the result
    must end up as readable as a file opened for writing in the same folder (0666 less the umask)."""
    import os

    ref = tmp_path / "plain.txt"
    with open(ref, "w") as f:
        f.write("x")
    p = tmp_path / "a.csv"
    write_csv(p, dict(x=np.array([1.0])))
    j = tmp_path / "r.json"
    write_json(j, dict(a=1))
    want = os.stat(ref).st_mode & 0o777
    assert os.stat(p).st_mode & 0o777 == want
    assert os.stat(j).st_mode & 0o777 == want


@pytest.mark.slow
def test_same_command_twice_gives_identical_csv(tmp_path):
    outs = []
    # the CLI's own persistent compilation cache (HBMJAX_CACHE_DIR): filled by the first run, read by
    # the second, which must write the same bytes
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["HBMJAX_CACHE_DIR"] = str(tmp_path / "cache")
    for i in range(2):
        o = tmp_path / f"r{i}"
        r = subprocess.run([sys.executable, "-m", "hbmjax._cli", "sweep", "--harmonics", "5", "--samples", "128", "--wmin", "0.5", "--wmax",
                            "1.2", "--hill-harmonics", "5", "--out", str(o)], capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr
        outs.append(o)
        assert len(list((tmp_path / "cache").iterdir())) > 0  # programs were cached
    for name in ("branch.csv", "bifurcations.csv", "backbone.csv"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    params = read_json(outs[0] / "params.json")
    assert {"hbmjax", "jax", "numpy"} <= set(params["versions"])
    assert params["system"][".nonlinearity.k_C"] == [10.1, 61.8, 595.8, 1838.0]

"""Every notebook runs top to bottom in its small configuration (HBMJAX_NOTEBOOK_SMALL=1, as CI
sets it); notebook 01's Fig. 4a data equals `hbmjax paper --quick`'s fig04a.csv."""

import os
import time
from pathlib import Path

import numpy as np
import pytest

from hbmjax._io import read_csv

NB = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(p.name for p in NB.glob("[0-9][0-9]_*.ipynb"))
TIMES = {}


def _execute(name, out):
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(NB / name, as_version=4)
    for c in nb.cells:
        if c.cell_type == "code":
            assert not c.get("outputs"), f"{name}: outputs must be stripped in git"
    env = dict(HBMJAX_NOTEBOOK_SMALL="1", HBMJAX_NOTEBOOK_OUT=str(out), MPLBACKEND="Agg")
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        t = time.perf_counter()
        NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(NB)}}).execute()
        TIMES[name] = time.perf_counter() - t
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return nb


@pytest.fixture(scope="session")
def executed(tmp_path_factory):
    """Each notebook executed once per session, into its own output folder (name -> folder)."""
    done = {}

    def run(name):
        if name not in done:
            out = tmp_path_factory.mktemp(name.split("_")[0])
            _execute(name, out)  # raises CellExecutionError if a cell fails
            done[name] = out
        return done[name]

    return run


def test_notebooks_found():
    assert NOTEBOOKS == ["01_paper_tour.ipynb", "02_damping_study.ipynb", "03_fitting.ipynb", "04_your_own_nonlinearity.ipynb",
                         "05_hidden_responses.ipynb"]


@pytest.mark.slow
@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xdist_group("paper")) if n.startswith("01") else n for n in NOTEBOOKS])
def test_notebook_runs(name, executed):  # 01 on the worker of `paper_quick` (fig. 4a); the others anywhere
    executed(name)
    print(f"{name}: {TIMES[name]:.1f} s")


@pytest.mark.slow
@pytest.mark.xdist_group("paper")
def test_notebook_fig4a_equals_paper_quick(executed, paper_quick):
    nb = read_csv(executed("01_paper_tour.ipynb") / "fig04a.csv")
    ref = read_csv(paper_quick / "fig04a.csv")
    assert len(nb["wbar"]) == len(ref["wbar"])
    np.testing.assert_allclose(nb["wbar"], ref["wbar"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(nb["rms"], ref["rms"], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(nb["stable"], ref["stable"])

"""Batched continuation and stability (issue 6): equal to single runs, resumable chunked
studies, any batched System; monodromy-only stability. (Across processes: tests/test_dask.py.)"""

import numpy as np
import pytest
from batch_case import ZETA, case

import hbmjax as hj
from hbmjax._batch import batch_continuation, batch_stability
from hbmjax._study import batch_study, load_dataset, summary


@pytest.fixture(scope="module")
def single_device():
    systems, guess, hb, kw = case()
    br = batch_continuation(systems, hb=hb, guess=guess, **kw)
    st = batch_stability(systems, br, K_hill=2 * hb.K)
    return systems, guess, hb, kw, br, st


@pytest.mark.slow
def test_batch_equals_single_runs(single_device):
    systems, guess, hb, kw, br, st = single_device
    base = hj.paper_system()
    lengths = []
    for j, z in enumerate(ZETA):
        one = hj.continuation(base.with_zeta(z), kw["start"], kw["stop"], hb=hb, guess=guess[j], max_points=kw["max_points"]).trim()
        b = br.select(j).trim()
        assert int(b.status) == int(one.status) == 0
        assert int(b.n_points) == int(one.n_points)  # same step schedule
        np.testing.assert_allclose(np.asarray(b.y), np.asarray(one.y), rtol=0, atol=1e-10)
        s1 = hj.stability(base.with_zeta(z), one, K_hill=2 * hb.K)
        n = int(one.n_points)
        assert np.array_equal(st["stable"][j, :n], np.asarray(s1.stable))
        np.testing.assert_allclose(st["E_d"][j, :n], np.asarray(s1.E_d), atol=1e-12)
        np.testing.assert_allclose(st["multipliers"][j, :n], np.asarray(s1.multipliers), atol=1e-8)
        assert np.all(np.isnan(st["E_d"][j, n:]))  # padding is NaN, not zeros
        lengths.append(n)
    assert max(lengths) > 2.5 * min(lengths)


@pytest.mark.slow
def test_monodromy_only_stability_equals_the_monodromy_part(single_device):
    """hill=False (`--no-hill`): the same stable flags and multipliers, in bounded pieces, no Hill keys."""
    systems, guess, hb, kw, br, st = single_device
    mono = batch_stability(systems, br, hill=False, piece=37)  # a piece size that splits branches
    assert set(mono) == {"stable", "multipliers"}
    np.testing.assert_array_equal(mono["stable"], st["stable"])
    np.testing.assert_allclose(mono["multipliers"], st["multipliers"], rtol=0, atol=1e-13)  # same Magnus product, another program


class _Stop(Exception):
    pass


@pytest.mark.slow
def test_resume_computes_only_missing_chunks(tmp_path):
    hb = hj.HarmonicBalance(harmonics=6, samples=256)
    z = np.linspace(0.08, 0.2, 6)
    kw = dict(hb=hb, chunk=2, K_hill=6, progress=False, max_points=300)
    full = batch_study(hj.paper_system(), z, tmp_path / "ref", **kw)

    done = []

    def interrupt(c):
        done.append(c)
        if c == 1:
            raise _Stop  # as if killed after the second chunk was written

    with pytest.raises(_Stop):
        batch_study(hj.paper_system(), z, tmp_path / "run", on_chunk=interrupt, **kw)
    assert sorted(p.name for p in (tmp_path / "run" / "chunks").iterdir()) == ["chunk_0000.nc", "chunk_0001.nc"]
    again = []
    ds = batch_study(hj.paper_system(), z, tmp_path / "run", on_chunk=again.append, **kw)
    assert again == [2]  # only the missing chunk was computed
    assert ds.identical(full)
    assert load_dataset(tmp_path / "run" / "batch.nc").identical(full)
    # the dataset's numbers are the single-branch numbers
    b = hj.continuation(hj.paper_system().with_zeta(z[4]), hb=hb, max_points=300).trim()
    n = int(ds["n_points"][4])
    assert n == int(b.n_points)
    np.testing.assert_allclose(ds["rms"].values[4, :n, 0], np.asarray(b.rms())[:, 0], atol=1e-10)
    s = summary(ds)
    assert s["peak_rms"][4] == pytest.approx(float(np.max(np.asarray(b.rms()))), abs=1e-10)
    # another configuration in the same folder is refused, naming the folder
    with pytest.raises(ValueError, match="another configuration"):
        batch_study(hj.paper_system(), z[:3], tmp_path / "run", **kw)


@pytest.mark.slow
def test_batch_cli(tmp_path):
    from hbmjax._cli import main

    out = tmp_path / "b"
    rc = main(["batch", "--zeta", "0.1:0.2:3", "--harmonics", "6", "--samples", "256", "--hill-harmonics", "6", "--chunk", "2",
               "--workers", "1", "--out", str(out)])
    assert rc == 0
    for name in ("batch.nc", "summary.csv", "family.png", "manifest.json"):
        assert (out / name).stat().st_size > 0
    cols = hj._io.read_csv(out / "summary.csv")
    np.testing.assert_allclose(cols["zeta"], [0.1, 0.15, 0.2])
    assert main(["batch", "--zeta", "0.1:0.2", "--out", str(tmp_path / "c")]) == 2
    assert main(["batch", "--zeta", "0,0.1", "--out", str(tmp_path / "c")]) == 2


@pytest.mark.slow
def test_batch_sweep_over_stiffness_sets():
    """Any batched parameter pytree: three clutch stiffness sets stacked; each member equals its single run."""
    hb = hj.HarmonicBalance(harmonics=6, samples=256)
    ks = [(10.1, 61.8, 595.8, 1838.0), (12.0, 70.0, 560.0, 1800.0), (9.0, 55.0, 640.0, 1900.0)]
    members = [hj.paper_system(clutch=hj.paper_clutch(k_C=k)) for k in ks]
    ds = hj.batch_sweep(systems=hj.stack_systems(members), hb=hb, K_hill=6, max_points=400)
    assert ds.sizes["case"] == 3 and "zeta" not in ds.dims
    for j, s in enumerate(members):
        b = hj.continuation(s, hb=hb, max_points=400).trim()
        n = int(ds["n_points"][j])
        assert n == int(b.n_points)
        np.testing.assert_allclose(ds["rms"].values[j, :n, 0], np.asarray(b.rms())[:, 0], atol=1e-10)
    with pytest.raises(ValueError, match="either"):
        hj.batch_sweep(hj.paper_system(), [0.1], systems=hj.stack_systems(members))

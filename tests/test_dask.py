"""Studies on Dask workers (issue 15): local clusters of 1 and 2 worker processes and an external
scheduler give the single-process dataset to 1e-12; a worker killed while it holds a chunk loses
nothing; a study whose workers all die stops with a clear message and its rerun computes only the
missing chunks; bad settings fail fast with exit status 2."""

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import hbmjax as hj
from hbmjax._cli import main
from hbmjax._study import batch_study, load_dataset

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("dask")]  # worker processes: one test module at a time

HB = hj.HarmonicBalance(harmonics=5, samples=128)
Z = np.linspace(0.08, 0.2, 6)
KW = dict(hb=HB, chunk=2, K_hill=5, progress=False)  # max_points: the CLI's 2000, so the CLI's workers load these programs


def _equal(a, b):
    assert a["zeta"].values.tolist() == b["zeta"].values.tolist()
    np.testing.assert_array_equal(a["n_points"].values, b["n_points"].values)
    for k in ("wbar", "rms", "theta_c", "E_d", "multiplier_re", "multiplier_im"):
        np.testing.assert_allclose(a[k].values, b[k].values, rtol=0, atol=1e-12, equal_nan=True, err_msg=k)
    np.testing.assert_array_equal(a["stable"].values, b["stable"].values)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return batch_study(hj.paper_system(), Z, tmp_path_factory.mktemp("ref") / "ref", **KW)


def test_local_clusters_equal_single_process(reference, tmp_path):
    from hbmjax._dask import local_client

    with local_client(1) as c1:
        _equal(batch_study(hj.paper_system(), Z, tmp_path / "one", client=c1, **KW), reference)
    # the CLI: 2 local worker processes
    out = tmp_path / "two"
    rc = main(["batch", "--zeta", ",".join(repr(float(v)) for v in Z), "--harmonics", "5", "--samples", "128", "--hill-harmonics", "5",
               "--chunk", "2", "--wmin", "0.2", "--wmax", "2.5", "--workers", "2", "--out", str(out)])
    assert rc == 0
    ds = load_dataset(out / "batch.nc")
    assert ds.sizes["zeta"] == len(Z) and ds.sizes["point"] == reference.sizes["point"]
    _equal(ds, reference)


def test_worker_with_two_threads_completes(reference, tmp_path):
    """A worker process with 2 threads (a user's `dask worker` default is one per core) takes two
    chunks at once; computed together, their batched LU kernels deadlocked XLA's CPU thread pool
    (every such study hung). Chunks in one process now run one after the other."""
    from distributed import Client, LocalCluster

    from hbmjax._dask import check_workers, worker_env

    result = {}
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None, env=worker_env()) as lc, \
            Client(lc) as c:
        with pytest.warns(UserWarning, match="--nthreads 1"):
            check_workers(c)
        t = threading.Thread(target=lambda: result.update(ds=batch_study(hj.paper_system(), Z, tmp_path / "t2", client=c, **KW)))
        t.start()
        t.join(timeout=240)
        assert not t.is_alive(), "the study on a 2-thread worker did not finish in 240 s"
    _equal(result["ds"], reference)


def test_worker_flags_do_not_repeat_the_clients(monkeypatch):
    """The compile-cache key hashes every XLA flag, repeats included: workers started from a
    process that already runs single-threaded XLA must get the same flags, not the same twice."""
    from hbmjax._dask import WORKER_XLA_FLAGS, worker_env

    monkeypatch.setenv("XLA_FLAGS", WORKER_XLA_FLAGS)
    assert worker_env()["XLA_FLAGS"].split() == WORKER_XLA_FLAGS.split()
    monkeypatch.setenv("XLA_FLAGS", "--xla_foo=1")
    assert worker_env()["XLA_FLAGS"].split() == ["--xla_foo=1", *WORKER_XLA_FLAGS.split()]


_CACHED_MAIN = """
import hbmjax  # imported before the cluster starts: a spawned worker re-imports this file first
from hbmjax._dask import local_client


def work():
    import jax, jax.numpy as jnp
    return float(jax.jit(lambda x: jnp.sin(x) ** 2 + 1.0)(0.5)), jax.config.jax_compilation_cache_dir


if __name__ == "__main__":
    with local_client(1) as c:
        print(repr(c.submit(work, pure=False).result()))
"""


def test_workers_of_an_hbmjax_main_write_the_compile_cache(tmp_path):
    """Local workers spawned by a program that imports hbmjax at its top (the CLI does) imported
    JAX before their environment named the cache folder: none of their programs was cached and a
    second `hbmjax batch` was as slow as the first. The worker's program must land in
    HBMJAX_CACHE_DIR."""
    script = tmp_path / "main.py"
    script.write_text(_CACHED_MAIN)
    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["HBMJAX_CACHE_DIR"] = str(cache)
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    value, folder = eval(out.stdout.strip().splitlines()[-1])
    assert value == np.sin(0.5) ** 2 + 1.0 and folder == str(cache)
    assert [f for f in os.listdir(cache) if f.endswith("-cache")], "the worker wrote no program to the cache"


def _spawn(args, env=None):
    return subprocess.Popen([sys.executable, "-m", *args], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


@pytest.fixture()
def cluster(tmp_path):
    """A scheduler and two workers (no nanny: a killed worker stays dead) as separate processes."""
    from hbmjax._dask import worker_env

    sf = tmp_path / "scheduler.json"
    procs = [_spawn(["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sf)])]
    env = dict(os.environ, **worker_env())

    def add_worker():
        procs.append(_spawn(["distributed.cli.dask_worker", "--scheduler-file", str(sf), "--nthreads", "1", "--no-nanny",
                             "--no-dashboard"], env=env))

    t0 = time.monotonic()
    while not sf.exists():
        assert time.monotonic() - t0 < 60, "scheduler did not start"
        time.sleep(0.2)
    import json

    address = json.loads(sf.read_text())["address"]
    add_worker()
    add_worker()
    yield address, add_worker
    for p in procs:
        p.kill()
        p.wait(timeout=30)


def _busy_worker(client, timeout=120):
    """Address of a worker that is computing a chunk right now."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        for w, keys in client.processing().items():
            if any("hbmjax-chunk" in str(k) for k in keys):
                return w
        time.sleep(0.05)
    raise AssertionError("no worker took a chunk")


def test_killed_worker_loses_nothing_and_all_dead_stops_cleanly(reference, cluster, tmp_path):
    from hbmjax._dask import connect

    address, add_worker = cluster
    client = connect(address, timeout=60)
    try:
        assert len(client.scheduler_info()["workers"]) == 2
        pids = client.run(os.getpid)
        result, error = {}, {}

        def study(folder, **kw):
            try:
                result[folder] = batch_study(hj.paper_system(), Z, tmp_path / folder, client=client, **KW, **kw)
            except Exception as e:  # noqa: BLE001 (reported below)
                error[folder] = e

        t = threading.Thread(target=study, args=("run",))
        t.start()
        victim = _busy_worker(client)
        os.kill(pids[victim], signal.SIGKILL)  # while it holds a chunk
        t.join(timeout=300)
        assert not t.is_alive() and not error, error
        assert len(client.scheduler_info()["workers"]) == 1  # the chunk was recomputed on the other worker
        _equal(result["run"], reference)

        # every worker dies: a clear error, the finished chunks stay, the rerun computes only the rest
        pids = client.run(os.getpid)
        done = []
        t = threading.Thread(target=study, args=("dead",), kwargs=dict(lost_timeout=3.0, on_chunk=done.append))
        t.start()
        t0 = time.monotonic()
        while not done and time.monotonic() - t0 < 120:
            time.sleep(0.05)
        for p in pids.values():
            os.kill(p, signal.SIGKILL)
        t.join(timeout=120)
        assert not t.is_alive()
        assert "every Dask worker is gone" in str(error.get("dead")), error
        saved = sorted(p.name for p in (tmp_path / "dead" / "chunks").iterdir() if p.suffix == ".nc")
        assert saved and len(saved) < 3
        add_worker()
        t0 = time.monotonic()
        while not client.scheduler_info()["workers"]:
            assert time.monotonic() - t0 < 60
            time.sleep(0.2)
        again = []
        ds = batch_study(hj.paper_system(), Z, tmp_path / "dead", client=client, on_chunk=again.append, **KW)
        assert sorted(again) == sorted(set(range(3)) - {int(s[6:10]) for s in saved})
        _equal(ds, reference)
    finally:
        client.close()


@pytest.mark.parametrize("args, needle", [
    (["--workers", "0"], "--workers"),
    (["--scheduler", "not an address"], "--scheduler"),
    (["--scheduler", "tcp://127.0.0.1:1"], "cannot reach"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "not both"),
])
def test_bad_cluster_settings_exit_2_within_seconds(args, needle, tmp_path, capsys):
    t0 = time.monotonic()
    rc = main(["batch", "--zeta", "0.1,0.2", "--harmonics", "5", "--samples", "128", *args, "--out", str(tmp_path / "o")])
    assert rc == 2
    assert needle in capsys.readouterr().err
    assert time.monotonic() - t0 < 20


def test_worker_without_hbmjax_is_refused():
    """A worker whose Python cannot import hbmjax: a clear ValueError naming --scheduler/--workers."""
    from distributed import Client, LocalCluster

    from hbmjax._dask import check_workers

    code = "import sys; sys.modules['hbmjax'] = None; sys.argv[0] = 'dask-worker'; from distributed.cli.dask_worker import main; main()"
    with LocalCluster(n_workers=0, processes=True, dashboard_address=None) as lc, Client(lc) as c:
        p = subprocess.Popen([sys.executable, "-c", code, lc.scheduler_address, "--nthreads", "1", "--no-nanny", "--no-dashboard"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            c.wait_for_workers(1, timeout=60)
            with pytest.raises(ValueError, match="cannot import hbmjax"):
                check_workers(c)
        finally:
            p.kill()
            p.wait(timeout=30)

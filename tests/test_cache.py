"""The user compile-cache folder stays under its size limit, least recently used programs first
(`_cache.prune`; JAX's own limit is off because it scans the folder on every write)."""

import os

from hbmjax._cache import prune


def _program(d, key, size, t_modified, t_accessed=None):
    p = d / f"{key}-cache"
    p.write_bytes(b"x" * size)
    (d / f"{key}-atime").write_bytes(b"\0" * 8)
    os.utime(p, (t_accessed if t_accessed is not None else t_modified, t_modified))
    return p


def test_prune_keeps_the_folder_under_its_limit_least_recently_used_first(tmp_path):
    d = tmp_path
    for i in range(6):  # written at times 1..6
        _program(d, f"p{i}", 1000, 1e9 + i)
    _program(d, "old_but_read", 1000, 1e9 - 100, t_accessed=1e9 + 100)  # written first, read last
    (d / "orphan-atime").write_bytes(b"\0" * 8)  # its program was evicted by another process
    assert prune(str(d), max_bytes=3500) == 4  # 7000 bytes -> 3000: the four least recently used go
    left = sorted(f.name for f in d.iterdir() if f.name.endswith("-cache"))
    assert left == ["old_but_read-cache", "p4-cache", "p5-cache"]
    assert sorted(f.name for f in d.iterdir() if f.name.endswith("-atime")) == ["old_but_read-atime", "p4-atime", "p5-atime"]
    # at most once an hour per folder: a second process does not scan it again
    _program(d, "p9", 5000, 1e9 + 9)
    assert prune(str(d), max_bytes=3500) == 0 and (d / "p9-cache").exists()
    assert prune(str(d), max_bytes=3500, every_s=0) == 3  # 8000 bytes; by last use: p4, p5, p9, old_but_read
    assert sorted(f.name for f in d.iterdir() if f.name.endswith("-cache")) == ["old_but_read-cache"]


def test_prune_of_a_missing_or_small_folder_deletes_nothing(tmp_path):
    assert prune(str(tmp_path / "absent")) == 0
    _program(tmp_path, "a", 10, 1e9)
    assert prune(str(tmp_path), max_bytes=10) == 0 and (tmp_path / "a-cache").exists()


def test_single_threaded_lapack_sets_one_thread_unless_the_user_chose(monkeypatch):
    """The CLI's LAPACK setting (hbmjax._threads): one OpenBLAS thread by default, and a thread
    count the user set through any variable OpenBLAS reads is left alone."""
    from hbmjax._threads import THREAD_VARS, single_threaded_lapack

    for v in THREAD_VARS:
        monkeypatch.delenv(v, raising=False)
    assert single_threaded_lapack() is True and os.environ["OPENBLAS_NUM_THREADS"] == "1"
    for v, n in (("OPENBLAS_NUM_THREADS", "4"), ("OMP_NUM_THREADS", "3"), ("GOTO_NUM_THREADS", "2")):
        for w in THREAD_VARS:
            monkeypatch.delenv(w, raising=False)
        monkeypatch.setenv(v, n)
        assert single_threaded_lapack() is False
        assert os.environ[v] == n and all(w == v or w not in os.environ for w in THREAD_VARS)


def test_cli_runs_lapack_single_threaded(tmp_path):
    """`hbmjax` as a user runs it: OpenBLAS in its process has one thread (read back from the
    library SciPy loaded), and a user's OPENBLAS_NUM_THREADS wins."""
    import subprocess
    import sys

    from hbmjax._threads import THREAD_VARS

    code = ("import sys; from hbmjax._cli import main; main(['template', '--out', sys.argv[1]]); "
            "import scipy.linalg, scipy.linalg.cython_lapack, ctypes, glob, os; "
            "lib = [p for p in glob.glob(os.path.join(os.path.dirname(scipy.__file__), '..', 'scipy.libs', '*openblas*'))]; "
            "h = ctypes.CDLL(lib[0]); "
            "f = [getattr(h, n) for n in ('scipy_openblas_get_num_threads', 'openblas_get_num_threads') if hasattr(h, n)]; "
            "print('threads', f[0]())")
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "a.toml")], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "1", out.stdout + out.stderr
    env["OPENBLAS_NUM_THREADS"] = "2"
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "b.toml")], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.split()[-1] == "2", out.stdout + out.stderr


def test_fast_cpu_compile_flag_respects_the_user_and_unknown_jaxlib(monkeypatch):
    """XLA's faster CPU compile (hbmjax._xla): added to XLA_FLAGS by default, never over a
    user's own xla_cpu_use_fusion_emitters (either value), never on a jaxlib outside the
    measured releases (XLA aborts on a flag it does not know)."""
    import jaxlib

    from hbmjax._xla import FAST_COMPILE_FLAG, fast_cpu_compile

    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
    assert fast_cpu_compile() is True  # first: XLA ignores every flag after a word without "--"
    assert os.environ["XLA_FLAGS"] == FAST_COMPILE_FLAG + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    assert fast_cpu_compile() is False  # already there: not repeated (the compile-cache key hashes the flags)
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=true")
    assert fast_cpu_compile() is False and os.environ["XLA_FLAGS"] == "--xla_cpu_use_fusion_emitters=true"
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setattr(jaxlib, "__version__", "0.99.0")
    assert fast_cpu_compile() is False and "XLA_FLAGS" not in os.environ


def test_cli_process_compiles_with_the_fast_flag(tmp_path):
    """`hbmjax` as a user runs it: after main() its XLA_FLAGS carry the flag, and XLA accepts it
    (a computation afterwards runs; XLA aborts the process on an unknown flag)."""
    import subprocess
    import sys

    from hbmjax._xla import FAST_COMPILE_FLAG

    code = ("import os, sys; from hbmjax._cli import main; main(['template', '--out', sys.argv[1]]); "
            "import jax.numpy as jnp; print(float(jnp.sum(jnp.tanh(jnp.arange(4.0))))); print('FLAGS', os.environ['XLA_FLAGS'])")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "a.toml")], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert abs(float(out.stdout.split()[-3]) - 2.7206765) < 1e-6 and out.stdout.split("FLAGS")[-1].split() == [FAST_COMPILE_FLAG]

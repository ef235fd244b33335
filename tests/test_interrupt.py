"""Ctrl-C during `hbmjax batch`: the process stops within 2 s with one line saying what was kept,
no traceback; the same command then computes only the chunks that were missing."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest


@pytest.mark.slow
def test_sigint_during_batch_stops_within_2_s_and_the_rerun_computes_only_the_missing_chunks(tmp_path):
    out = tmp_path / "b"
    cmd = [sys.executable, "-m", "hbmjax._cli", "batch", "--zeta", "0.06:0.16:8", "--chunk", "2", "--workers", "1",
           "--harmonics", "6", "--samples", "128", "--wmin", "0.3", "--wmax", "1.5", "--no-hill", "--out", str(out)]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    chunks = out / "chunks"
    t_end = time.monotonic() + 300
    while not (chunks.exists() and any(chunks.glob("chunk_*.nc"))):
        assert p.poll() is None and time.monotonic() < t_end, p.communicate()
        time.sleep(0.05)
    t0 = time.monotonic()
    os.killpg(p.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole foreground process group
    _, err = p.communicate(timeout=30)
    dt = time.monotonic() - t0
    assert dt <= 2.0, (dt, err)
    assert p.returncode != 0 and "interrupted" in err and "Traceback" not in err, err
    done = {f.name: f.stat().st_mtime_ns for f in chunks.glob("chunk_*.nc")}
    assert 1 <= len(done) < 4, done
    import xarray as xr

    for f in chunks.glob("chunk_*.nc"):  # each finished chunk whole (one being written is a hidden temporary)
        xr.open_dataset(f).load().close()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    after = {f.name: f.stat().st_mtime_ns for f in chunks.glob("chunk_*.nc")}
    assert len(after) == 4
    assert all(after[k] == v for k, v in done.items())  # the finished chunks were not computed again

"""Subprocess worker for tests/test_batch.py: a batch on 2 host devices or as one of 2 processes.

    python batch_worker.py devices OUT.npz            # 2 CPU devices in one process
    python batch_worker.py process PID PORT OUT.npz   # one of 2 processes (jax.distributed)
"""

import os
import sys

mode = sys.argv[1]
if mode == "devices":
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
import jax  # noqa: E402

if mode == "process":
    pid, port = int(sys.argv[2]), int(sys.argv[3])
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=f"localhost:{port}", num_processes=2, process_id=pid)
import numpy as np  # noqa: E402

import hbmjax  # noqa: E402,F401  (enables float64)
from hbmjax._batch import batch_continuation, batch_stability  # noqa: E402
from batch_case import case  # noqa: E402

systems, guess, hb, kw = case()
assert len(jax.devices()) == 2, jax.devices()
br = batch_continuation(systems, hb=hb, guess=guess, devices=2, **kw)
st = batch_stability(systems, br, K_hill=2 * hb.K, devices=2)
if jax.process_index() == 0:
    np.savez(sys.argv[-1], y=np.asarray(br.y), n=np.asarray(br.n_points), status=np.asarray(br.status),
             stable=st["stable"], E_d=st["E_d"], mu=st["multipliers"])
if mode == "process":
    jax.distributed.shutdown()

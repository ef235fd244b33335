"""Which diffrax solver for the clutch's stiff-looking stage transitions (σ_C = 1e3)?

    python -m benchmarks.solver_choice [--periods 50]

Integrates the paper system from rest over `periods` forcing periods at ω̄ = 0.6 and 1.0 with
Dopri8, Tsit5 (explicit) and Kvaerno5 (implicit), PID control at rtol 1e-10 / atol 1e-12, and
compares θ at the end with SciPy DOP853 at rtol 1e-12; prints the time (after compilation) and
the error. The project uses Dopri8 (`_timedomain.py`).
"""

import argparse
import math
import time

import diffrax
import jax
import jax.numpy as jnp
from scipy.integrate import solve_ivp

import hbmjax as hj
from benchmarks.timedomain import scalar_torque
from hbmjax._timedomain import _rhs


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--periods", type=int, default=50)
    a = p.parse_args(argv)
    s = hj.paper_system()
    for wbar in (0.6, 1.0):
        w = wbar * float(s.omega_ref)
        T = 2 * math.pi / w
        ref = solve_ivp(lambda t, z: [z[1], (251.5 * math.cos(w * t - 1.93) - 1.59 * z[1] - scalar_torque(z[0], z[1])) / 0.138],
                        (0, a.periods * T), [0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-13).y[0, -1]
        for name, solver in (("Dopri8", diffrax.Dopri8()), ("Tsit5", diffrax.Tsit5()), ("Kvaerno5", diffrax.Kvaerno5())):
            @jax.jit
            def run(y0):
                sol = diffrax.diffeqsolve(diffrax.ODETerm(_rhs), solver, 0.0, 2 * math.pi * a.periods, None, y0, args=(s, w),
                                          stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12), max_steps=2_000_000)
                return sol.ys[-1], sol.stats["num_steps"]

            run(jnp.zeros(2))[0].block_until_ready()
            t = time.perf_counter()
            y, steps = run(jnp.zeros(2))
            y.block_until_ready()
            dt = time.perf_counter() - t
            print(f"wbar={wbar}: {name:9s} {dt:7.2f} s, {int(steps):7d} steps, |theta - SciPy| = {abs(float(y[0]) - ref):.1e} rad")


if __name__ == "__main__":
    main()

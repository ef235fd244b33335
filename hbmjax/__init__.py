"""hbmjax: JAX-differentiable harmonic balance for nonlinear torsional vibration.

Harmonic balance with AFT, pseudo-arclength continuation, Hill stability and bifurcation
analysis for the multistage clutch damper of Yoon & Kim, Sci. Rep. 12 (2022), and for any
n-DOF system M q̈ + C q̇ + K q + f(q, q̇) = F(t) with a user-written pure-JAX f.
float64 is enabled on import.
"""

import jax

jax.config.update("jax_enable_x64", True)

from ._clutch import Clutch, paper_clutch  # noqa: E402
from ._continuation import Branch, continuation  # noqa: E402
from ._corrector import Solution, solve  # noqa: E402
from ._residual import HarmonicBalance  # noqa: E402
from ._system import Excitation, System, paper_system  # noqa: E402
from . import _harmonics as harmonics  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "Branch",
    "Clutch",
    "Excitation",
    "HarmonicBalance",
    "Solution",
    "System",
    "continuation",
    "harmonics",
    "paper_clutch",
    "paper_system",
    "solve",
]

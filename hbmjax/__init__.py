"""hbmjax: JAX-differentiable harmonic balance for nonlinear torsional vibration.

Harmonic balance with AFT, pseudo-arclength continuation, Hill stability and bifurcation
analysis for the multistage clutch damper of Yoon & Kim, Sci. Rep. 12 (2022), and for any
n-DOF system M q̈ + C q̇ + K q + f(q, q̇) = F(t) with a user-written pure-JAX f.
float64 is enabled on import.
"""

from ._threads import single_threaded_lapack_here

single_threaded_lapack_here()  # before the first LAPACK call: as fast in a script as on the command line

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from . import _harmonics as harmonics  # noqa: E402
from ._analysis import Analysis, analyse  # noqa: E402
from ._backbone import backbone, resonance_regimes  # noqa: E402
from ._batch import batch_continuation, batch_stability, stack_systems, zeta_guesses  # noqa: E402
from ._bifurcations import bifurcation_points  # noqa: E402
from ._cache import enable_compilation_cache  # noqa: E402
from ._clutch import Clutch, paper_clutch  # noqa: E402
from ._continuation import Branch, continuation  # noqa: E402
from ._corrector import Solution, solve  # noqa: E402
from ._curves import Curve, RegimeMap, regime_map  # noqa: E402
from ._curves import follow as follow_curve
from ._curves import plot_map as plot_regime_map
from ._dask import local_client, worker_env  # noqa: E402
from ._deflation import find_roots  # noqa: E402
from ._explore import Exploration, Family, explore, plot_exploration  # noqa: E402
from ._fit import FitResult, fit, minimise_peak  # noqa: E402
from ._implicit import floquet, fold_frequency, peak, rms_at, solution  # noqa: E402
from ._io import read_csv, write_csv  # noqa: E402
from ._locate import locate_folds  # noqa: E402
from ._network import ClutchNetwork  # noqa: E402
from ._residual import HarmonicBalance  # noqa: E402
from ._stability import Stability, stability  # noqa: E402
from ._study import batch_study, batch_sweep, load_dataset, plot_family, save_dataset, to_dataset  # noqa: E402
from ._study import summary as study_summary  # noqa: E402
from ._switching import period_doubled_branch  # noqa: E402
from ._sysfile import SystemFileError, load_system, save_system  # noqa: E402
from ._system import Excitation, System, paper_system  # noqa: E402
from ._timedomain import (  # noqa: E402
    bifurcation_diagram,
    lyapunov_exponent,
    trajectory,  # noqa: E402
)
from ._timedomain import simulate_one as simulate  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "Exploration",
    "Family",
    "explore",
    "find_roots",
    "plot_exploration",
    "Analysis",
    "Curve",
    "RegimeMap",
    "follow_curve",
    "plot_regime_map",
    "regime_map",
    "enable_compilation_cache",
    "ClutchNetwork",
    "SystemFileError",
    "analyse",
    "load_system",
    "save_system",
    "Branch",
    "plot_family",
    "read_csv",
    "simulate",
    "trajectory",
    "study_summary",
    "write_csv",
    "FitResult",
    "fit",
    "floquet",
    "fold_frequency",
    "minimise_peak",
    "peak",
    "rms_at",
    "solution",
    "batch_continuation",
    "batch_stability",
    "batch_study",
    "local_client",
    "worker_env",
    "batch_sweep",
    "load_dataset",
    "save_dataset",
    "stack_systems",
    "to_dataset",
    "zeta_guesses",
    "Stability",
    "backbone",
    "bifurcation_diagram",
    "bifurcation_points",
    "locate_folds",
    "lyapunov_exponent",
    "period_doubled_branch",
    "resonance_regimes",
    "stability",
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

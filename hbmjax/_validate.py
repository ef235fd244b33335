"""Input checks shared by every public entry point.

Checks run on concrete values before any tracing: a value that is a JAX tracer (the Module
was rebuilt inside `jit`/`vmap`/`grad`) is skipped, since it was checked when it was built.
Every message names the parameter, the value and the allowed range.
"""

from __future__ import annotations

import numbers

import jax
import numpy as np


def is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def f64_leaf(x):
    """A float64 JAX array leaf for a Module field (tracers pass through unchanged)."""
    import jax.numpy as jnp

    return x if is_traced(x) else jnp.asarray(x, dtype=jnp.float64)


def _show(x) -> str:
    a = np.asarray(x)
    if a.ndim == 0:
        return repr(a.item())
    return np.array2string(a, precision=6, separator=", ")


def as_float_array(name: str, x, *, ndim: int | None = None, shape=None) -> np.ndarray:
    """Concrete float64 array, finite, of the given rank/shape; `ValueError` otherwise."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a real number or array of numbers, got {x!r}") from err
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {a.shape}")
    if shape is not None and a.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (no NaN or inf), got {_show(a)}")
    return a


def check_range(name: str, x, *, lo=None, hi=None, lo_open=False, hi_open=False, unit="") -> None:
    """Raise `ValueError` unless every entry of `x` lies in the stated interval."""
    if is_traced(x):
        return
    a = as_float_array(name, x)
    bad = np.zeros(a.shape, bool)
    if lo is not None:
        bad |= (a <= lo) if lo_open else (a < lo)
    if hi is not None:
        bad |= (a >= hi) if hi_open else (a > hi)
    if np.any(bad):
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        lo_s = "-inf" if lo is None else repr(lo)
        hi_s = "inf" if hi is None else repr(hi)
        u = f" {unit}" if unit else ""
        raise ValueError(f"{name} = {_show(a)} is out of range; allowed {left}{lo_s}, {hi_s}{right}{u}")


def check_increasing(name: str, x) -> None:
    if is_traced(x):
        return
    a = as_float_array(name, x, ndim=1)
    if a.size > 1 and np.any(np.diff(a) <= 0):
        raise ValueError(f"{name} = {_show(a)} must be strictly increasing")


def check_int(name: str, x, *, lo: int, hi: int | None = None) -> int:
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise ValueError(f"{name} must be an integer >= {lo}, got {x!r}")
    x = int(x)
    if x < lo or (hi is not None and x > hi):
        rng = f"[{lo}, {hi}]" if hi is not None else f">= {lo}"
        raise ValueError(f"{name} = {x} is out of range; allowed {rng}")
    return x


def check_choice(name: str, x, choices) -> None:
    if x not in choices:
        raise ValueError(f"{name} = {x!r} is not allowed; choose one of {', '.join(map(repr, choices))}")

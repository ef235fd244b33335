"""Random clutch drivelines as system-file data: 1-3 DOF, 2-5 clutch stages, preload on or off,
1-3 forcing harmonics, forcing up to the level where the operating point leaves the stages.

`draw(rng_or_data)` takes a hypothesis `data` object (its draws) or a NumPy Generator.
"""

from __future__ import annotations

import numpy as np

from hbmjax._sysfile import system_from_dict


class _NumpyDraw:
    def __init__(self, rng):
        self.rng = rng

    def uniform(self, lo, hi):
        return float(self.rng.uniform(lo, hi))

    def integer(self, lo, hi):
        return int(self.rng.integers(lo, hi + 1))

    def boolean(self):
        return bool(self.rng.integers(0, 2))


class _HypothesisDraw:
    def __init__(self, data):
        from hypothesis import strategies as st

        self.data, self.st = data, st

    def uniform(self, lo, hi):
        return self.data.draw(self.st.floats(lo, hi, allow_nan=False, allow_infinity=False))

    def integer(self, lo, hi):
        return self.data.draw(self.st.integers(lo, hi))

    def boolean(self):
        return self.data.draw(self.st.booleans())


def draw(source) -> tuple[dict, float]:
    """(system-file data, start ω̄ in 0.2-1.5)."""
    d = _NumpyDraw(source) if isinstance(source, np.random.Generator) else _HypothesisDraw(source)
    n = d.integer(1, 3)
    stages = d.integer(2, 5)
    k = [d.uniform(5.0, 20.0)]
    for _ in range(stages - 1):
        k.append(k[-1] * d.uniform(2.0, 8.0))
    H = [d.uniform(0.3, 3.0) * (i + 1) ** 1.5 for i in range(stages)]
    pp = np.cumsum([d.uniform(0.03, 0.15) for _ in range(stages)]).tolist()
    pn = np.cumsum([d.uniform(0.02, 0.08) for _ in range(stages)]).tolist()
    clutch = dict(stiffness=k, hysteresis=H, phi_p=pp, phi_n=pn)
    if n > 1:
        clutch["between"] = [1, 2]
    if d.boolean():
        clutch["preload"] = dict(T_Pr1=d.uniform(1.0, 10.0), T_Pr2=-d.uniform(1.0, 10.0), phi_pr=0.0)
    I = [0.138] + [d.uniform(0.01, 0.2) for _ in range(n - 1)]
    shafts = []
    for i in range(2, n + 1):
        shafts.append(dict(between=[i, i + 1 if i < n else "ground"], k=d.uniform(500.0, 5000.0), c=d.uniform(0.1, 2.0)))
    # the torque at the last transition: the mean plus the forcing reach up to about it
    T_last = sum(k[i] * (pp[i] - (pp[i - 1] if i else 0.0)) for i in range(stages))
    level = d.uniform(0.1, 1.0)
    T_m = level * d.uniform(0.2, 0.6) * T_last
    n_h = d.integer(1, 3)
    T_p = [level * T_last * d.uniform(0.2, 1.0) / (i + 1) for i in range(n_h)]
    data = dict(
        schema=1,
        inertia=dict(I=I),
        clutch=[clutch],
        damping=dict(c=[d.uniform(0.8, 3.0)] + [d.uniform(0.0, 1.0) for _ in range(n - 1)]),
        excitation=dict(T_m=T_m, T_p=T_p, phi_p=[d.uniform(-3.0, 3.0) for _ in range(n_h)], dof=1, drag_dof=n),
    )
    if shafts:
        data["shaft"] = shafts
    if n == 1:
        data["damping"]["c"] = data["damping"]["c"][0]
    return data, d.uniform(0.2, 1.5)


def build(data):
    return system_from_dict(data, source="<random system>")

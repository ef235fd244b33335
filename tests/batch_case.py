"""The small batch used by test_batch.py and its subprocess worker (same inputs in every process)."""

import jax
import jax.numpy as jnp
import numpy as np

import hbmjax as hj
from hbmjax._batch import zeta_guesses

ZETA = np.array([0.035, 0.05, 0.07, 0.09, 0.12, 0.15, 0.18, 0.2])  # branch lengths differ ~4x


def case():
    hb = hj.HarmonicBalance(harmonics=8, samples=512)
    base = hj.paper_system()
    guess = zeta_guesses(base, ZETA, 0.2, hb=hb)
    systems = jax.vmap(base.with_zeta)(jnp.asarray(ZETA))
    return systems, guess, hb, dict(start=0.2, stop=2.5, max_points=600)

"""Test data shared by several test modules (``tests/`` is on ``sys.path`` under pytest)."""

from __future__ import annotations

import numpy as np

from afdmpc.diagnosis import Diagnosis
from afdmpc.solvers.problem import DiscriminationProblem


def concave_problem(n=4, seed=0, lo=-1.0, hi=2.0):
    """f(u) = 0.1||u||^2 - max_k (q_k(u)) pieces with minima at box vertices."""
    rng = np.random.default_rng(seed)
    terms = []
    for _ in range(3):
        B = rng.standard_normal((n, n))
        terms.append((B.T @ B, rng.standard_normal(n), rng.standard_normal()))
    width = hi - lo
    return DiscriminationProblem(Q_J=0.1 * np.eye(n), q_J=0.1 * rng.standard_normal(n), terms=terms,
                                 Q_c=2.0 * np.eye(n) / width, q_c=np.full(n, -(hi + lo) / width))


def diagnosis_record(p, declared=None, stat=None, threshold=5.0, misfit=0.0):
    """A :class:`Diagnosis` with probabilities ``p`` (and optionally a declaration, CUSUM statistics, a misfit)."""
    p = np.asarray(p, dtype=float)
    nan = np.full(p.shape, np.nan)
    return Diagnosis(sample=0, probabilities=p, declared=declared, declared_since=None, noise_sigma=0.01,
                     statistics=np.zeros(p.shape) if stat is None else np.asarray(stat, dtype=float),
                     threshold=threshold, prediction_errors=nan, scaled_errors=nan, updated=True,
                     misfit=misfit)

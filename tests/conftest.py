"""Test-wide set-up: single-threaded BLAS (the matrices are tiny; threads only add latency and,
on a loaded 2-core machine, stalls)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

from threadpoolctl import threadpool_limits  # noqa: E402

threadpool_limits(1)

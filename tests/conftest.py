"""Test-wide set-up: single-threaded BLAS (the matrices are tiny; threads only add latency and,
on a loaded 2-core machine, stalls)."""

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

from threadpoolctl import threadpool_limits  # noqa: E402

threadpool_limits(1)

# -- the compiled kernels, before the first test -----------------------------------------------
# After a fresh install numba's on-disk cache is empty, and compiling every kernel of a control
# step takes minutes, nearly all of it in the relaxation's interior-point method.  Done lazily,
# each test worker (pytest -n) would compile all of it at once, and the same work twice.  The
# main process therefore compiles the kernels once, in two processes side by side (the
# relaxation's; the randomisation's, the refinement's and the identification's), before any
# worker starts; the tests then load them from the cache.  A warm cache makes this a second or
# two.  AFDMPC_TEST_PRECOMPILE=0 skips it (each test then compiles what it needs).
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

_PRECOMPILE = (
    "from afdmpc.solvers.sdp_fast.warmup import warm_up; warm_up(step_kernels=False, fallback=False)",
    "from afdmpc.solvers.sdp_fast.warmup import warm_up_step_kernels; warm_up_step_kernels()\n"
    "from afdmpc.solvers.multistart import warm_up; warm_up()\n"
    "from afdmpc import identification_kernels as k; k.warm_up(); k.warm_up_search()",
)
_precompiled: list[str] = []


def pytest_configure(config):
    if hasattr(config, "workerinput") or os.environ.get("AFDMPC_TEST_PRECOMPILE", "1") == "0":
        return  # a worker of pytest -n (the main process has compiled), or switched off
    start = time.perf_counter()
    procs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
             for code in _PRECOMPILE]
    failed = [err.decode(errors="replace").strip().splitlines()[-1:] for p in procs
              for _, err in [p.communicate()] if p.returncode != 0]
    note = f"compiled kernels: {time.perf_counter() - start:.1f} s in {len(procs)} processes"
    if failed:  # the tests that need them compile them (and show the error)
        note += f"; failed: {failed}"
    _precompiled.append(note)


def pytest_report_header(config):
    return _precompiled[:1]

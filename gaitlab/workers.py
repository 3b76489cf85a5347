"""Set-up of worker processes that run gaitlab's numerical work side by side (experiments, the service)."""

from __future__ import annotations

import os
from typing import Any

_LIMITS: list[Any] = []


def single_threaded_worker() -> None:
    """Process-pool initializer: one BLAS / OpenMP thread per worker process, as dask's nanny sets for its
    workers. N workers with multi-threaded BLAS each oversubscribe N cores, and OpenBLAS threads spin while
    they wait (measured: 6 three-link runs took 30 s of run time on 2 workers against 24 s single-threaded;
    a 9-link service analysis used 1.4 s of worker CPU per request under 8 clients against 0.97 s alone)."""
    from threadpoolctl import threadpool_limits

    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"  # for BLAS libraries the worker loads later (scipy's own OpenBLAS)
    _LIMITS.append(threadpool_limits(limits=1))  # those already loaded; kept for the worker's life

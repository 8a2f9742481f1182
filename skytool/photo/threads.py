"""BLAS on one thread while an image is read and classified.

Their least squares are tall and thin (tens of thousands of rows, at most a few dozen columns). A
second OpenBLAS thread saves a fraction of a millisecond of wall time on each, and then spins, waiting
for more work, on the other core: on a 1024x1024 8-bit frame reading and classifying took 0.85 CPU-s
with two threads and 0.60 with one, in the same wall time (docs/results.md). Many images use both cores
by running one image per core (``classify`` with many images runs on Dask workers), each on one thread.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])


@functools.cache
def _controller() -> Any:
    # Created on first use, when numpy and scipy have loaded their BLAS (a controller sees only the
    # libraries loaded before it; building one costs milliseconds, limiting through it microseconds).
    import scipy.linalg  # noqa: F401  (scipy brings its own OpenBLAS)
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def one_blas_thread(fn: F) -> F:
    """Run ``fn`` with BLAS limited to one thread (restored after)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        with _controller().limit(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return cast(F, wrapper)

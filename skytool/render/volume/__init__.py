"""The volumetric path tracer for cloud media (compiled with numba; imported only when clouds are rendered).

numba is loaded here, before any kernel module, without scipy.linalg: when numba sets up its CPU
target it imports ``scipy.linalg.cython_blas`` only to learn whether compiled code may call BLAS
(``np.dot``, ``np.linalg``). These kernels call none, and that import costs 0.2 s of wall and about
0.3 CPU-s of every cloud render on the 2-core machine (``bench clouds`` prints the start-up). The
block holds only while numba's target is set up; scipy.linalg imports normally afterwards.
"""

import sys

_BLAS = "scipy.linalg.cython_blas"


def _load_numba() -> None:
    blocked = _BLAS not in sys.modules
    if blocked:
        sys.modules[_BLAS] = None  # type: ignore[assignment]  # "import" of it raises ImportError
    try:
        from numba.core.registry import cpu_target

        cpu_target.typing_context.refresh()
        cpu_target.target_context.refresh()
    finally:
        if blocked and sys.modules.get(_BLAS, 0) is None:
            del sys.modules[_BLAS]


_load_numba()

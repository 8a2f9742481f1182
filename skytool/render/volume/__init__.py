"""The volumetric path tracer for cloud media (compiled with numba; imported only when clouds are rendered)."""

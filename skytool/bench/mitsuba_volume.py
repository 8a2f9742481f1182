"""Mitsuba 3 as an independent peer for the cloud path tracer (tests and ``bench clouds``).

The same density grid (a flat box: Mitsuba's grids do not follow the Earth's curvature), the same
Henyey-Greenstein phase function and single-scattering albedo, the sun as a directional emitter and a
constant sky, rendered along the same rays with ``volpath``. skytool is not needed at run time for
this: Mitsuba is imported only here, by the tests and the benchmark.
"""

from __future__ import annotations

import functools
import subprocess
import sys
from typing import Any

import numpy as np

from skytool.clouds.volume import CloudVolume

#: What the LLVM probe runs in a child process: a sunsky lookup and a volpath render through a medium.
_LLVM_PROBE = """
import drjit as dr, mitsuba as mi
mi.set_variant("llvm_ad_rgb")
sky = mi.load_dict({"type": "sunsky", "sun_direction": mi.ScalarVector3f(0, 0.6, 0.8), "sun_scale": 0.0})
si = dr.zeros(mi.SurfaceInteraction3f, 4)
si.wi = mi.Vector3f(0, 0, -1)
dr.eval(sky.eval(si))
medium = {"type": "homogeneous", "sigma_t": 1.0, "albedo": 0.9, "phase": {"type": "hg", "g": 0.8}}
scene = mi.load_dict({"type": "scene", "integrator": {"type": "volpath"},
                      "box": {"type": "cube", "bsdf": {"type": "null"}, "interior": medium},
                      "sky": {"type": "constant"},
                      "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}}})
dr.eval(mi.render(scene, spp=1))
"""


@functools.cache
def llvm_variant_works() -> bool:
    """Whether Mitsuba's LLVM variants run here. They need libLLVM 19 (``make peer-setup``). With an
    older libLLVM on the library path they load and run simple kernels, then abort the whole process
    on others (LLVM 15: "LLVM ERROR: Cannot select: fminimum" in sunsky), which no exception catches.
    So they are tried once, in a child process."""
    try:
        done = subprocess.run([sys.executable, "-c", _LLVM_PROBE], capture_output=True, timeout=300, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def set_variant() -> str:
    """The fastest usable Mitsuba variant (llvm where :func:`llvm_variant_works`, else scalar); raises
    ImportError without Mitsuba."""
    import mitsuba as mi

    names = ("llvm_ad_rgb", "scalar_rgb") if llvm_variant_works() else ("scalar_rgb",)
    for name in names:
        try:
            mi.set_variant(name)
            np.array(mi.Float(1.0) + 1.0)
            return name
        except Exception:
            continue
    raise ImportError("no usable Mitsuba variant")


def scene(volume: CloudVolume, sun_dir: np.ndarray, irradiance: float, sky: float, max_depth: int = -1) -> Any:
    """A Mitsuba scene of the volume (its first type's HG phase and albedo), sun and constant sky."""
    import mitsuba as mi

    t = volume.types[0]
    if t.phase != "hg":
        raise ValueError("Mitsuba's peer scene supports Henyey-Greenstein media only")
    lo, hi = volume.bounds()
    size = hi - lo
    to_world = mi.ScalarTransform4f().translate([float(v) for v in lo]).scale([float(v) for v in size])
    data = mi.TensorXf(np.ascontiguousarray(volume.extinction[..., None], dtype=np.float32))
    interp = "trilinear" if volume.interpolation == "trilinear" else "nearest"
    medium = {
        "type": "heterogeneous",
        "sigma_t": {"type": "gridvolume", "data": data, "to_world": to_world, "filter_type": interp},
        "albedo": float(t.single_scattering_albedo),
        "scale": 1.0,
        "phase": {"type": "hg", "g": float(t.g)},
    }
    unit_cube = mi.ScalarTransform4f().translate([float(v) for v in lo + size / 2]).scale([float(v) for v in size / 2])
    return mi.load_dict(
        {
            "type": "scene",
            # no Russian roulette: in a white medium Mitsuba's roulette (survival 0.95 per bounce after 5)
            # multiplies the weights of long paths by 1/0.95 per bounce, heavy-tailed over the hundreds of
            # bounces of a thick cloud; paths end by escaping instead, as skytool's do
            "integrator": {"type": "volpath", "max_depth": max_depth, "rr_depth": 1 << 20},
            "box": {"type": "cube", "to_world": unit_cube, "bsdf": {"type": "null"}, "interior": medium},
            "sun": {
                "type": "directional",
                "direction": [float(-v) for v in sun_dir],
                "irradiance": {"type": "rgb", "value": float(irradiance)},
            },
            "sky": {"type": "constant", "radiance": {"type": "rgb", "value": float(sky)}},
        }
    )


def radiance(mscene: Any, origin: np.ndarray, dirs: np.ndarray, spp: int, seed: int = 0) -> np.ndarray:
    """Mean radiance (green channel) along each ray, ``spp`` paths per ray."""
    import drjit as dr
    import mitsuba as mi

    n = dirs.shape[0]
    reps = np.repeat(dirs.astype(np.float32), spp, axis=0)
    sampler = mi.load_dict({"type": "independent"})
    sampler.seed(seed, reps.shape[0])
    ray = mi.Ray3f(mi.Point3f(*[np.full(reps.shape[0], float(v), np.float32) for v in origin]), mi.Vector3f(*reps.T))
    integrator = mscene.integrator()
    spec, _, _ = integrator.sample(mscene, sampler, ray, None, True)
    values = np.array(spec)  # (3, N) on the vectorised variants
    dr.eval()
    green = values[1] if values.ndim == 2 else values
    return green.reshape(n, spp).mean(axis=1)

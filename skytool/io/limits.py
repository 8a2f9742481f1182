"""Documented upper limits on the work one command asks for, and the memory it will need.

Past a limit a command stops before any work with one line that names the option; ``--allow-large``
lifts the limits (not the memory check: what cannot be allocated is refused either way).
"""

from __future__ import annotations

import os

from skytool.errors import ParameterError, SkytoolError

#: Width of an envmap at most [px] (a 16384 x 8192 lat-long map is 1.5 GiB of float32 RGB).
MAX_WIDTH = 16384
#: Samples per pixel at most (clear-sky directions or cloud paths).
MAX_SPP = 4096
#: Voxels of a procedural cloud volume at most (0.8 GiB of float32 extinction).
MAX_VOXELS = 200_000_000
#: Training rows of a neural fit at most (sun states times views).
MAX_TRAINING_ROWS = 50_000_000


def check_limit(option: str, value: float, limit: float, what: str, allow_large: bool) -> None:
    """Refuse ``value`` above ``limit`` unless ``allow_large``."""
    if value > limit and not allow_large:
        raise ParameterError(
            option, f"{what} {value:,.0f} is above the limit of {limit:,.0f}; give --allow-large for more"
        )


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (MemAvailable on Linux), None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(need_bytes: float, what: str, option: str) -> None:
    """Refuse work that needs more memory than is available, before allocating any of it."""
    have = available_memory()
    if have is not None and need_bytes > have:
        gib = 1024.0**3
        raise SkytoolError(
            f"{what} needs about {need_bytes / gib:.1f} GiB of memory and {have / gib:.1f} GiB is available; "
            f"give a smaller {option}"
        )


#: Bytes per pixel of a render at its peak: float32 RGB out, float64 RGB and weights while supersampling,
#: directions and angles (measured as about 90 bytes; rounded up).
RENDER_BYTES_PER_PIXEL = 128


def check_render_size(width: int, height: int, spp: int, allow_large: bool) -> None:
    """An envmap's width and samples within the limits, and its memory available."""
    check_limit("width", width, MAX_WIDTH, "a width of", allow_large)
    check_limit("spp", spp, MAX_SPP, "samples per pixel", allow_large)
    check_memory(float(width) * height * RENDER_BYTES_PER_PIXEL, f"a {width}x{height} envmap", "--width")

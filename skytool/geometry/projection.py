"""What an image mapping provides: directions of pixel positions, the inverse, and solid angles.

Pixel coordinates are continuous: pixel (column c, row r) covers x in [c, c+1), y in [r, r+1), and its
centre is (c + 0.5, r + 0.5).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np


class Projection(Protocol):
    """An image mapping of directions in the world frame (ENU)."""

    @property
    def name(self) -> str: ...

    @property
    def width(self) -> int: ...

    @property
    def height(self) -> int: ...

    def angles(self, dx: float = 0.5, dy: float = 0.5) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Zenith angle and azimuth [rad] at offset (dx, dy) within every pixel, and a validity mask.

        The arrays broadcast to (H, W); a separable mapping may return (H, 1) and (1, W). The mask is
        None when every pixel is valid.
        """
        ...

    def pixel_of(self, theta: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Continuous pixel coordinates (x, y) of directions, and whether each lies in the image."""
        ...

    def solid_angles(self) -> np.ndarray:
        """Solid angle [sr] of every pixel, broadcastable to (H, W); 0 outside the image's domain."""
        ...

    def solid_angle_density(self, dx: float, dy: float) -> np.ndarray:
        """d(omega)/d(pixel area) [sr per pixel] at offset (dx, dy), broadcastable to (H, W)."""
        ...

    def describe(self) -> dict[str, Any]:
        """The mapping's parameters, as recorded in EXR metadata."""
        ...

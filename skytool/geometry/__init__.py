"""Frames, image mappings (lat-long, fisheye) and the sun's position."""

from skytool.geometry.fisheye import Fisheye
from skytool.geometry.latlong import LatLong
from skytool.geometry.projection import Projection

__all__ = ["Fisheye", "LatLong", "Projection"]

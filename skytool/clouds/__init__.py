"""Clouds: cloud types and their optics, cloud volumes (``clouds.npz``) and procedural cloud fields."""

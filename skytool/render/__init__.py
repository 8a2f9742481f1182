"""Rendering environment maps from sky models."""

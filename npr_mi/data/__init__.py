"""Cameras, datasets (NeRF-synthetic layout + ground truth) and light descriptions."""
from .cameras import Camera, look_at, orbit_cameras, sphere_cameras  # noqa: F401

"""Voxel-grid radiance fields: grids, sampling, save/load, fitting."""
from .grid import Field  # noqa: F401

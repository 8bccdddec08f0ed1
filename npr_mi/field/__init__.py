"""Voxel-grid radiance fields: the one Field (grids, queries, normals), its quadrature, AOV march,
shading state and save/load."""
from .grid import Field  # noqa: F401

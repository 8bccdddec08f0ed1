"""Fields built from geometry: signed distance functions and meshes (for tests and detector studies).

Density follows a smoothed occupancy of the signed distance ``s`` (negative inside):
``σ = σ_max · sigmoid(−s / shell)``, so the surface sits where σ = σ_max / 2 and
``shell`` (world units) sets the width of the soft transition.
"""
from __future__ import annotations

import numpy as np

from .grid import Field


def density_from_sdf(sdf: np.ndarray, sigma_max: float, shell: float) -> np.ndarray:
    """σ from signed distances (negative inside) with a logistic shell of width ``shell``."""
    if sigma_max <= 0:
        raise ValueError(f"sigma_max: must be > 0, got {sigma_max}")
    if shell <= 0:
        raise ValueError(f"shell: must be > 0, got {shell}")
    x = np.clip(-np.asarray(sdf, dtype=np.float64) / shell, -60.0, 60.0)
    return (sigma_max / (1.0 + np.exp(-x))).astype(np.float32)


def field_from_sdf(sdf_fn, bbox_min=(-1.0, -1.0, -1.0), bbox_max=(1.0, 1.0, 1.0), res: int = 64,
                   sigma_max: float = 200.0, shell: float | None = None, albedo=(0.8, 0.8, 0.8),
                   roughness: float | None = None) -> Field:
    """A :class:`Field` sampling ``sdf_fn(points (..., 3)) -> distances (...)`` at voxel centres.

    Parameters
    ----------
    sdf_fn : callable
        Signed distance (negative inside), vectorised over numpy points.
    res : int
        Voxels per axis.
    sigma_max : float
        Density deep inside.
    shell : float, optional
        Width of the soft shell; defaults to half a voxel.
    albedo : (3,) or callable
        Constant RGB albedo, or a function of points returning (..., 3).
    roughness : float, optional
        Constant roughness; ``None`` for a diffuse field.
    """
    if int(res) < 2:
        raise ValueError(f"res: must be >= 2, got {res}")
    f = Field(bbox_min, bbox_max, np.zeros((res, res, res), np.float32))
    x = f.voxel_centers()
    shell = float(shell) if shell is not None else 0.5 * float(np.min(f.voxel_size))
    f.sigma = density_from_sdf(sdf_fn(x), sigma_max, shell)
    a = albedo(x) if callable(albedo) else np.broadcast_to(np.asarray(albedo, np.float32), x.shape)
    f.albedo = np.ascontiguousarray(a, dtype=np.float32)
    if roughness is not None:
        f.roughness = np.full(f.sigma.shape, float(roughness), np.float32)
    f.invalidate()
    return f


def sphere_sdf(center=(0.0, 0.0, 0.0), radius: float = 0.6):
    """Signed distance function of a sphere."""
    c = np.asarray(center, dtype=np.float64)
    return lambda p: np.linalg.norm(p - c, axis=-1) - radius

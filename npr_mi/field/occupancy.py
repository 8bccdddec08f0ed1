"""Coarse occupancy grids for empty-space skipping.

A fine voxel is *dense* when its σ exceeds ``threshold``; the dense mask is
dilated by ``dilate`` fine voxels (1 covers the trilinear stencil: σ at a
point depends on the voxels up to one voxel away), and a coarse cell is
*occupied* when any (dilated) dense voxel overlaps it, so skipping is
conservative while the coarse grid stays tight around the density.  The grid's
cells tile the field's box exactly: cell ``(c_z, c_y, c_x)`` covers
``bbox_min + (c + [0, 1)) * extent / shape``.

With the default threshold ``0.01 / diagonal`` (the box diagonal in world units,
the longest chord of any ray), the optical depth a ray can lose by skipping
cells is below 0.01 (opacity error < 1 %) at any scale of the scene: a box
``s`` times larger has densities ``s`` times smaller and a threshold ``s`` times
smaller, so the same voxels are occupied.  The renderer only
skips samples that fall into unoccupied cells and keeps its sample lattice,
so with and without skipping it reads σ at the same points.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from .grid import sanitize_sigma


def _pool_axis(a: np.ndarray, axis: int, factor: int) -> np.ndarray:
    """Max over the fine voxels each coarse cell overlaps (cells tile the box exactly)."""
    n = a.shape[axis]
    m = -(-n // factor)  # ceil
    lo = np.floor(np.arange(m) * n / m).astype(np.int64)
    hi = np.ceil((np.arange(m) + 1) * n / m).astype(np.int64)
    parts = [np.take(a, np.arange(l, h), axis=axis).max(axis=axis, keepdims=True)
             for l, h in zip(lo, hi)]
    return np.concatenate(parts, axis=axis)


def build_occupancy(sigma: np.ndarray, factor: int = 4, threshold: float | None = None,
                    dilate: int = 1, diagonal: float | None = None) -> np.ndarray:
    """Occupancy grid of a σ grid: compare, dilate by a voxel, max-pool by ``factor``.

    Parameters
    ----------
    sigma : (Z, Y, X) array
        Density grid (NaN reads as 0, +inf as occupied).
    factor : int
        Fine voxels per coarse cell along each axis (the coarse grid has
        ``ceil(n / factor)`` cells per axis).
    threshold : float, optional
        σ (world density) above which a cell counts as occupied.  Defaults to
        ``0.01 / diagonal``: at most 0.01 of optical depth along any chord of the box.
    dilate : int
        Fine voxels of dilation of the dense mask (>= 0; 1 keeps skipping
        conservative for trilinear lookups).
    diagonal : float, optional
        Length of the box diagonal in world units; required by the default threshold
        (no box size is assumed).

    Returns
    -------
    (Zo, Yo, Xo) bool array
    """
    if int(factor) != factor or factor < 1:
        raise ValueError(f"factor: must be an integer >= 1, got {factor}")
    if int(dilate) != dilate or dilate < 0:
        raise ValueError(f"dilate: must be an integer >= 0, got {dilate}")
    s = sanitize_sigma(sigma)
    if s.ndim != 3:
        raise ValueError(f"sigma: expected a (Z, Y, X) grid, got shape {s.shape}")
    if threshold is None:
        if diagonal is None:
            raise ValueError("diagonal: the default threshold (0.01 / diagonal) needs the box "
                             "diagonal; give diagonal or threshold")
        diag = float(diagonal)
        if not (np.isfinite(diag) and diag > 0):
            raise ValueError(f"diagonal: must be finite and > 0, got {diagonal}")
        threshold = 0.01 / diag
    threshold = float(threshold)
    if not np.isfinite(threshold) or threshold < 0:
        raise ValueError(f"threshold: must be finite and >= 0, got {threshold}")
    fine = s > threshold
    if dilate > 0 and fine.any():
        fine = ndimage.binary_dilation(fine, structure=np.ones((3, 3, 3), bool), iterations=int(dilate))
    occ = fine
    for axis in range(3):
        occ = _pool_axis(occ, axis, int(factor))
    return occ


def occupied_fraction(occupancy: np.ndarray) -> float:
    """Fraction of occupied cells."""
    occ = np.asarray(occupancy, dtype=bool)
    return float(occ.mean()) if occ.size else 0.0


def sample_support(texels: np.ndarray) -> np.ndarray:
    """Cells of a grid where a trilinear lookup can read one of the marked ``texels``.

    A point in cell ``j`` (cells tile the box, one per texel) interpolates texels
    ``j − 1 … j + 1`` along each axis (clamped at the border), so the support is the
    texel mask dilated by one cell (3×3×3).  Where the result is False, a grid that is
    zero outside ``texels`` reads exactly 0.

    Parameters
    ----------
    texels : (Z, Y, X) array
        Non-zero where a texel may hold a non-zero value.

    Returns
    -------
    (Z, Y, X) bool array
    """
    m = np.asarray(texels)
    if m.ndim != 3:
        raise ValueError(f"texels: expected a (Z, Y, X) grid, got shape {m.shape}")
    m = m.astype(bool)
    if not m.any():
        return m
    return ndimage.binary_dilation(m, structure=np.ones((3, 3, 3), bool))

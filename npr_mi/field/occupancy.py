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

import drjit as dr
import mitsuba as mi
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


def max_pool(a: np.ndarray, factor: int) -> np.ndarray:
    """The (Z, Y, X) mask or grid ``a`` max-pooled to cells of ``factor``³ of its voxels
    (:func:`_pool_axis` along every axis; a partial last cell pools what it has)."""
    for axis in range(3):
        a = _pool_axis(a, axis, int(factor))
    return a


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
    return max_pool(fine, factor)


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


def rays_meeting_cells(cells: np.ndarray, bbox_min, bbox_max, o: np.ndarray, d: np.ndarray,
                       factor: int = 4) -> np.ndarray:
    """Which rays pass through a marked cell of a grid that tiles the box (conservative).

    The mask is max-pooled by ``factor`` (as :func:`build_occupancy`) and dilated by one coarse
    cell, then each ray is sampled every coarse cell along its chord (one Dr.Jit kernel for any
    grid, stopping at the first hit): a ray through a marked cell has a sample within half a
    coarse cell of it, so it is never missed; a ray reported as meeting may pass up to two coarse
    cells off the marked ones.

    Parameters
    ----------
    cells : (Z, Y, X) bool array
        Marked cells.
    bbox_min, bbox_max : (3,) array
        The box the cells tile.
    o, d : (N, 3) float arrays
        Ray origins and directions.
    factor : int
        Cells per coarse cell along each axis (>= 1).

    Returns
    -------
    (N,) bool array
    """
    from ..jit import aligned
    from .grid import ray_box

    m = np.asarray(cells)
    if m.ndim != 3 or 0 in m.shape:
        raise ValueError(f"cells: expected a non-empty (Z, Y, X) grid, got shape {m.shape}")
    if int(factor) < 1:
        raise ValueError(f"factor: must be >= 1, got {factor}")
    o, d = np.asarray(o, np.float32).reshape(-1, 3), np.asarray(d, np.float32).reshape(-1, 3)
    if len(o) != len(d):
        raise ValueError(f"o, d: expected the same number of rays, got {len(o)} and {len(d)}")
    m = m.astype(bool)
    if not m.any() or len(o) == 0:
        return np.zeros(len(o), bool)
    m = ndimage.binary_dilation(max_pool(m, factor), structure=np.ones((3, 3, 3), bool))
    lo = np.asarray(bbox_min, np.float64).reshape(3)
    ext = np.asarray(bbox_max, np.float64).reshape(3) - lo
    scale = np.array(m.shape[::-1], np.float64) / ext
    step = float(np.min(ext / np.array(m.shape[::-1], np.float64)))
    O = mi.Point3f(*[mi.Float(aligned(o[:, k])) for k in range(3)])
    D = mi.Vector3f(*[mi.Float(aligned(d[:, k])) for k in range(3)])
    t0, t1, hit = ray_box(lo, lo + ext, O, D)
    with dr.suspend_grad():
        met = _march_cells(mi.Bool(aligned(m.ravel())), m.shape, lo, scale, step, O, D, t0, t1, hit)
        return np.array(met, bool)


@dr.syntax
def _march_cells(grid, shape, lo, scale, step, o, d, t0, t1, hit):
    # the grid's shape, scale and step as opaque values: one kernel for every grid
    s = mi.Vector3f(*(dr.opaque(mi.Float, float(v)) for v in scale))
    p0 = mi.Vector3f(*(dr.opaque(mi.Float, float(v)) for v in lo))
    Z, Y, X = (dr.opaque(mi.UInt32, int(v)) for v in shape)
    zmax, ymax, xmax = (dr.opaque(mi.Float, float(v - 1)) for v in shape)
    h = dr.opaque(mi.Float, step)
    t = t0 + 0.5 * h
    met = mi.Bool(False)
    act = mi.Bool(hit)
    while act:
        c = (dr.fma(d, t, o) - p0) * s
        ix = mi.UInt32(dr.clip(dr.floor(c.x), 0.0, xmax))
        iy = mi.UInt32(dr.clip(dr.floor(c.y), 0.0, ymax))
        iz = mi.UInt32(dr.clip(dr.floor(c.z), 0.0, zmax))
        met |= dr.gather(mi.Bool, grid, (iz * Y + iy) * X + ix, act)
        t += h
        act &= ~met & (t < t1 + 0.5 * h)
    return met

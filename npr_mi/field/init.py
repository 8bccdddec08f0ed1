"""Initialisation of a fit: the visual hull of the alpha masks as starting density.

Starting from a uniform fog, σ settles into a soft shell whose gradient normals
stay tens of degrees off; carving the box with the masks first gives a solid
that the photometric loss only has to refine.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage


def _centers(bbox_min, bbox_max, res: int) -> np.ndarray:
    lo = np.asarray(bbox_min, np.float64)
    ext = np.asarray(bbox_max, np.float64) - lo
    ax = [lo[a] + (np.arange(res) + 0.5) / res * ext[a] for a in range(3)]
    zz, yy, xx = np.meshgrid(ax[2], ax[1], ax[0], indexing="ij")
    return np.stack([xx, yy, zz], axis=-1)


def visual_hull(cameras, masks, bbox_min, bbox_max, res: int, threshold: float = 0.5,
                supersample: int = 2) -> np.ndarray:
    """Fraction of each voxel inside the visual hull of ``masks``.

    Parameters
    ----------
    cameras : list of npr_mi.data.Camera
    masks : (N, H, W) array
        Alpha (coverage) per view in [0, 1].
    bbox_min, bbox_max : (3,) array
        Box of the grid.
    res : int
        Voxels per axis of the result.
    threshold : float
        A point is inside the hull if its projection has alpha above ``threshold`` in
        every view that sees it (views it projects outside of do not carve it).
    supersample : int
        Points per voxel and axis tested (the result is their mean).

    Returns
    -------
    (res, res, res) float32 array in [0, 1], indexed [z, y, x].
    """
    masks = np.asarray(masks, np.float32)
    if masks.ndim != 3 or len(masks) != len(cameras):
        raise ValueError(f"masks: expected ({len(cameras)}, H, W), got shape {masks.shape}")
    if res < 1 or supersample < 1:
        raise ValueError(f"res/supersample: must be >= 1, got {res}/{supersample}")
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold: must lie in [0, 1), got {threshold}")
    fine = res * supersample
    pts = _centers(bbox_min, bbox_max, fine).reshape(-1, 3)
    inside = np.ones(len(pts), bool)
    for cam, m in zip(cameras, masks):
        if m.shape != (cam.height, cam.width):
            raise ValueError(f"masks: view of shape {m.shape} does not match camera "
                             f"{cam.width}x{cam.height}")
        px, _ = cam.project(pts[inside])
        x, y = px[:, 0] - 0.5, px[:, 1] - 0.5
        seen = np.isfinite(x) & (x >= -0.5) & (x <= cam.width - 0.5) & (y >= -0.5) & \
            (y <= cam.height - 0.5)
        a = np.ones(len(x), np.float32)
        a[seen] = ndimage.map_coordinates(m, [y[seen], x[seen]], order=1, mode="nearest")
        idx = np.flatnonzero(inside)
        inside[idx[a <= threshold]] = False
    occ = inside.reshape(fine, fine, fine).astype(np.float32)
    if supersample > 1:
        s = supersample
        occ = occ.reshape(res, s, res, s, res, s).mean(axis=(1, 3, 5))
    return occ.astype(np.float32)


def hull_density(hull: np.ndarray, sigma_init: float, blur: float = 0.5) -> np.ndarray:
    """Initial σ: ``sigma_init`` times the (slightly blurred) hull fraction."""
    if sigma_init <= 0:
        raise ValueError(f"sigma_init: must be > 0, got {sigma_init}")
    h = ndimage.gaussian_filter(np.asarray(hull, np.float32), blur) if blur > 0 else hull
    return (sigma_init * np.clip(h, 0.0, 1.0)).astype(np.float32)


def hull_mask(hull: np.ndarray, res: int, dilate: int = 1) -> np.ndarray:
    """Boolean (res, res, res) mask of the voxels that may hold density.

    ``hull`` (a :func:`visual_hull` fraction at any resolution) is resampled to
    ``res``; every voxel touching the hull, dilated by ``dilate`` voxels, stays
    free — density outside the visual hull of the masks can only be a floater.
    """
    h = np.asarray(hull, np.float32)
    if h.ndim != 3:
        raise ValueError(f"hull: expected a (Z, Y, X) grid, got shape {h.shape}")
    if res < 1 or dilate < 0:
        raise ValueError(f"res/dilate: must be >= 1 / >= 0, got {res}/{dilate}")
    z = np.array([res / s for s in h.shape])
    m = ndimage.zoom(h, z, order=1, mode="nearest", grid_mode=True) > 1e-3
    if m.shape != (res, res, res):  # zoom rounding
        m = np.pad(m, [(0, max(0, res - s)) for s in m.shape], mode="edge")[:res, :res, :res]
    if dilate > 0:
        m = ndimage.binary_dilation(m, structure=np.ones((3, 3, 3), bool), iterations=int(dilate))
    return m

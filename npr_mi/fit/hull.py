"""Initialisation of a fit: the visual hull of the alpha masks as starting density.

Starting from a uniform fog, σ settles into a soft shell whose gradient normals
stay tens of degrees off; carving the box with the masks first gives a solid
that the photometric loss only has to refine.
"""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..field.grid import as_shape, cell_centers
from ..field.units import REFERENCE_SIDE, density_scale  # noqa: F401  (the fit's density units)


def default_tolerance(n_views: int) -> int:
    """Views that may disagree with the hull by default: one in 25 (none below 25 views)."""
    return int(n_views) // 25


def visual_hull(cameras, masks, bbox_min, bbox_max, res, threshold: float = 0.5,
                supersample: int = 2, tolerance: int | None = None) -> np.ndarray:
    """Fraction of each voxel inside the visual hull of ``masks``.

    Each voxel is split into ``supersample``³ cells; a cell is inside the hull unless
    more than ``tolerance`` views carve it.  Next to voxels wholly inside the hull (the
    surface of a solid part), a view carves a cell when the cell's centre projects off its
    mask (alpha above ``threshold``): a tight hull.  Elsewhere (thin parts: sheets, rods
    narrower than a voxel) a view carves a cell only when no mask pixel lies within the
    cell's projected footprint — a conservative test, so a cell holding any part of a
    thin object stays inside.  A view whose mask does not touch the image border shows
    the whole object and also carves the cells outside its frustum; other views do not
    carve what they do not see
    (:func:`npr_mi.data.bbox.carve_votes`).

    Parameters
    ----------
    cameras : list of npr_mi.data.Camera
    masks : (N, H, W) array, or MaskViews
        Alpha (coverage) per view in [0, 1], or the same prepared once
        (:class:`npr_mi.data.bbox.MaskViews` with this ``threshold``; it then also keeps the
        carvings, so that a second hull at the same lattice costs nothing).
    bbox_min, bbox_max : (3,) array
        Box of the grid.
    res : int or (Z, Y, X) ints
        Voxels per axis of the result (:func:`npr_mi.field.grid.grid_shape` of a box).
    threshold : float
        Alpha above which a pixel belongs to the mask, in [0, 1).
    supersample : int
        Cells per voxel and axis tested (the result is their mean).
    tolerance : int, optional
        Views that may carve a cell that is still kept (mask noise, a sheet seen exactly
        edge-on); default :func:`default_tolerance`.

    Returns
    -------
    (Z, Y, X) float32 array in [0, 1] (``(res, res, res)`` for an int ``res``).
    """
    from npr_mi.data.bbox import MaskViews, carve_votes

    shape = as_shape(res)
    if supersample < 1:
        raise ValueError(f"supersample: must be >= 1, got {supersample}")
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f"threshold: must lie in [0, 1), got {threshold}")
    if not isinstance(masks, MaskViews):
        masks = MaskViews(cameras, masks, threshold)  # validates them; both carvings below share it
    if tolerance is None:
        tolerance = default_tolerance(len(cameras))
    fine = tuple(n * supersample for n in shape)
    cell = (np.asarray(bbox_max, np.float64) - np.asarray(bbox_min, np.float64)) / np.array(fine[::-1])
    box = tuple(np.asarray(bbox_min, np.float64).tolist()) + tuple(np.asarray(bbox_max, np.float64).tolist())

    def carve(radius):
        # kept by the MaskViews: a 32³ hull supersampled twice and a 64³ one carve one lattice
        key = ("visual_hull", box, fine, float(radius), int(tolerance))
        if key not in masks.memo:
            masks.memo[key] = carve_votes(cameras, masks, cell_centers(bbox_min, bbox_max, fine).reshape(-1, 3),
                                          radius=radius, threshold=threshold, tolerance=tolerance,
                                          pixel_margin=0.0)
        return masks.memo[key]

    def fraction(radius):
        keep = carve(radius)
        occ = keep.reshape(fine).astype(np.float32)
        if supersample > 1:
            s = supersample
            occ = occ.reshape(shape[0], s, shape[1], s, shape[2], s).mean(axis=(1, 3, 5))
        return occ

    centre = fraction(0.0)
    footprint = fraction(0.5 * float(np.linalg.norm(cell)))
    # solid parts (next to voxels wholly inside the centre hull) keep the tight centre test
    solid = ndimage.binary_dilation(centre >= 1.0, structure=np.ones((3, 3, 3), bool))
    return np.where(solid, centre, np.maximum(centre, footprint)).astype(np.float32)


def hull_density(hull: np.ndarray, sigma_init: float, blur: float = 0.5) -> np.ndarray:
    """Initial σ: ``sigma_init`` times the (slightly blurred, by ``blur`` voxels) hull fraction.

    ``sigma_init`` is a world density; the fit passes its reference-unit ``sigma_init``
    times :func:`density_scale` of the box, so the initial opacity per voxel does not
    depend on the scene's scale (:mod:`npr_mi.field.units`).
    """
    if sigma_init <= 0:
        raise ValueError(f"sigma_init: must be > 0, got {sigma_init}")
    h = ndimage.gaussian_filter(np.asarray(hull, np.float32), blur) if blur > 0 else hull
    return (sigma_init * np.clip(h, 0.0, 1.0)).astype(np.float32)


def _overlap(n_in: int, n_out: int) -> np.ndarray:
    """(n_in, n_out) 0/1 matrix: input cell i overlaps output cell j (same span, any sizes)."""
    a0 = np.arange(n_in)[:, None] / n_in
    a1 = (np.arange(n_in)[:, None] + 1) / n_in
    b0 = np.arange(n_out)[None, :] / n_out
    b1 = (np.arange(n_out)[None, :] + 1) / n_out
    eps = 1e-9
    return ((a0 < b1 - eps) & (b0 < a1 - eps)).astype(np.float32)


def hull_mask(hull: np.ndarray, res, dilate: int = 1) -> np.ndarray:
    """Boolean mask of the voxels of a ``res`` grid (an int for ``res``³, or a (Z, Y, X) shape)
    that may hold density.

    Every voxel of ``res`` that overlaps a voxel of ``hull`` (a :func:`visual_hull`
    fraction at any resolution) with a non-zero fraction stays free, dilated by
    ``dilate`` voxels — density outside the visual hull of the masks can only be a
    floater.  The overlap test keeps a structure one voxel thin at any ratio of the
    two resolutions.
    """
    h = np.asarray(hull, np.float32)
    if h.ndim != 3:
        raise ValueError(f"hull: expected a (Z, Y, X) grid, got shape {h.shape}")
    shape = as_shape(res)
    if dilate < 0:
        raise ValueError(f"dilate: must be >= 0, got {dilate}")
    m = (h > 1e-3).astype(np.float32)
    for ax in range(3):
        m = np.moveaxis(np.tensordot(m, _overlap(m.shape[ax], shape[ax]), axes=([ax], [0])), -1, ax)
    m = m > 0.5
    if dilate > 0:
        m = ndimage.binary_dilation(m, structure=np.ones((3, 3, 3), bool), iterations=int(dilate))
    return m


def scale_density_params(cfg, k: float):
    """``cfg`` (a FitConfig, densities in reference units) in world units of a box of
    :func:`density_scale` ``k``.

    ``sigma_init``, ``lr_sigma``, ``lr_band`` and ``normal_sigma_sat`` are multiplied by ``k``,
    ``weights.tv_sigma`` divided by ``k²`` (the same regularisation of the same
    opacities); everything else is unchanged.  ``k == 1`` returns ``cfg`` itself.
    See :mod:`npr_mi.field.units` for the units.
    """
    import dataclasses

    if not (np.isfinite(k) and k > 0):
        raise ValueError(f"k: must be finite and > 0, got {k}")
    if k == 1.0:
        return cfg
    return cfg.replace(sigma_init=cfg.sigma_init * k, lr_sigma=cfg.lr_sigma * k, lr_band=cfg.lr_band * k,
                       normal_sigma_sat=cfg.normal_sigma_sat * k,
                       weights=dataclasses.replace(cfg.weights, tv_sigma=cfg.weights.tv_sigma / (k * k)))


def world_config(cfg, bbox_min, bbox_max):
    """``cfg`` (a FitConfig in reference units) with its density settings in world units of the box
    ``[bbox_min, bbox_max]``: :func:`scale_density_params` by :func:`density_scale` of the box."""
    return scale_density_params(cfg, density_scale(bbox_min, bbox_max))

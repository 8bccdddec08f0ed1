"""Density units relative to the field box: what makes settings of σ independent of a scene's scale.

A field stores σ per world unit of length (the march multiplies it by world-space segment
lengths).  An object scaled by ``s`` needs ``σ / s`` for the same opacity across the same
voxels, so every *setting* that is a density (a fit's initial σ, its learning rate and
saturation level, a scan threshold) is stated in **reference units**: densities of the world
rescaled so that the largest side of the field box is :data:`REFERENCE_SIDE` (an object
normalised to [-1, 1]³ in a cube padded by 6 %).  Equivalently, a reference density ``σ_ref``
is an optical depth of ``σ_ref · REFERENCE_SIDE`` across the box side, or ``σ_ref ·
REFERENCE_SIDE / R`` per voxel of an ``R``³ grid, whatever the scene's units.

:func:`density_scale` is the factor ``k`` from reference to world units for a box:
``σ_world = k · σ_ref``.  Quantities built from densities follow:

* learning rates of σ (Adam steps, in σ units) scale with ``k``;
* squared differences of σ (total variation) scale with ``k²``, so their weight with ``1/k²``;
* opacities, optical depths, ray losses, normals (−∇σ/|∇σ|) do not change.

Under these rules a scene scaled by ``s`` (and moved anywhere) gives the same fitted opacities
per voxel, the same images and the same reference-unit parameters.
"""
from __future__ import annotations

import numpy as np

#: Largest side of the field box in which the density settings are stated (reference units).
REFERENCE_SIDE = 2.12


def box_side(bbox_min, bbox_max) -> float:
    """Largest side of the box ``[bbox_min, bbox_max]`` (world units); ``ValueError`` unless it is
    finite with max > min on every axis."""
    lo = np.asarray(bbox_min, np.float64).reshape(3)
    hi = np.asarray(bbox_max, np.float64).reshape(3)
    side = float(np.max(hi - lo))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError(f"bbox: expected a finite box with max > min, got {lo.tolist()} .. {hi.tolist()}")
    return side


def density_scale(bbox_min, bbox_max) -> float:
    """Factor ``k`` from reference-unit densities to world densities of a box: ``REFERENCE_SIDE / side``.

    Parameters
    ----------
    bbox_min, bbox_max : (3,) array
        The field box (world units).

    Returns
    -------
    float
        ``REFERENCE_SIDE / side`` with ``side`` the box's largest side; exactly 1 when
        within 1e-6 of it.  A box ``s`` times larger gives ``k / s``.
    """
    k = REFERENCE_SIDE / box_side(bbox_min, bbox_max)
    return 1.0 if abs(k - 1.0) < 1e-6 else k


def world_density(sigma_ref: float, bbox_min, bbox_max) -> float:
    """A density given in reference units as a world density of the box (``k · sigma_ref``)."""
    return float(sigma_ref) * density_scale(bbox_min, bbox_max)

"""Image-space line detectors: Sobel and Canny (scikit-image) on depth and normal maps.

Silhouettes come from the **depth map**.  Depth is first normalised by the object's depth
range in this view, ``D = (depth − d_min) / (d_max − d_min)`` over the object's pixels, and the
background is filled with the far depth plus a margin, ``D = 1 + margin``; so every
object/background step has a height of at least ``margin`` whatever the scene's scale, and the
thresholds below are in units of the object's depth range.

Creases come from the **normal map**: the gradients of the three channels are combined into one
magnitude, ``|∇n| = sqrt(Σ_c |∇n_c|²)`` (Sobel), or Canny runs on each channel and the results
are joined (Canny).  Background pixels first take the normal of the nearest object pixel, so the
outline makes no step of its own, and lines on the outline itself (the silhouette map's business)
are removed by keeping only pixels at least ``outline_margin`` pixels inside the object (default: the
detector's own reach, 1 for Sobel and 2 for Canny).

Default thresholds (set on analytic spheres and cubes at 64², checked on the spot / fandisk /
primitives test orbits at 256² by ``benchmarks/edges_time_vs_error.py``):

* depth Sobel: ``0.3`` on the normalised depth's Sobel magnitude (scikit-image's Sobel is
  normalised so a step of height ``h`` gives ``0.71 h``; the background step is at least the
  default ``margin = 1``, ~0.71, while a grazing smooth surface stays below ~0.2);
* depth Canny: ``sigma = 1``, hysteresis ``low = 0.5``, ``high = 1.0``.  Canny's magnitudes are
  scikit-image's (Sobel of the Gaussian-smoothed image): about ``3.2 h`` for a step of height
  ``h`` at ``sigma = 1``, so the background step (>= ``margin`` = 1) gives >= 3.2;
* normal Sobel: ``0.4`` on ``|∇n|``, then thinned to one-pixel lines (a sharp crease of angle θ
  is a step of ``2 sin(θ/2)`` and gives ``0.71 · 2 sin(θ/2)``, 0.4 from ~33°; a field's normals
  smear creases over a voxel or two, which lowers the response; the smooth turn of normals near an
  outline stays at ~0.2);
* normal Canny: ``sigma = 1``, ``low = 1.4``, ``high = 2.0`` per channel (a per-channel step of
  ~0.6 seeds a line; the smooth turn of a sphere's normals up to its outline stays below 0.9 at
  64² and less at higher resolutions).

On the 256² test orbits of mesh-voxelised fields these gave crease F of 0.82 / 0.56 / 0.44
(Sobel) and 0.67 / 0.44 / 0.52 (Canny) on fandisk / primitives / spot, with ``depth`` given so
that normal steps at depth discontinuities (occluding contours) are not taken for creases.

The depth Sobel map marks the pixels on *both* sides of a step; ``side="object"`` keeps the
object side only (the side of the contour, one pixel wide where the step is sharp).
"""
from __future__ import annotations

import numpy as np

__all__ = ["normalize_depth", "depth_edges", "normal_edges", "DEFAULTS"]

#: Default detector parameters (see the module notes).
DEFAULTS = {
    ("depth", "sobel"): {"threshold": 0.3},
    ("depth", "canny"): {"sigma": 1.0, "low": 0.5, "high": 1.0},
    ("normal", "sobel"): {"threshold": 0.4},
    ("normal", "canny"): {"sigma": 1.0, "low": 1.4, "high": 2.0},
}


def _object_mask(depth: np.ndarray, mask) -> np.ndarray:
    d = np.asarray(depth)
    if mask is None:
        return np.isfinite(d) & (d > 0)
    m = np.asarray(mask)
    if m.shape != d.shape[:2]:
        raise ValueError(f"mask: shape {m.shape} does not match the image {d.shape[:2]}")
    m = m > 0.5 if m.dtype != bool else m
    if d.ndim == 2:
        m = m & np.isfinite(d)
    return m


def normalize_depth(depth, mask=None, margin: float = 1.0):
    """Depth mapped to [0, 1] over the object, background set to ``1 + margin``.

    Parameters
    ----------
    depth : (H, W) array
        Distance along the ray.  Background pixels are NaN, inf or <= 0 unless ``mask`` is given.
    mask : (H, W) bool or float array, optional
        Object coverage (e.g. opacity > 0.5).
    margin : float
        Background depth beyond the far end of the object, in units of the object's depth range.

    Returns
    -------
    normalized : (H, W) float32
    mask : (H, W) bool
        The object pixels used.
    d_range : (float, float)
        ``(d_min, d_max)`` of the object in this view (equal when it is flat or one pixel).
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth: expected an (H, W) map, got shape {d.shape}")
    if not (np.isfinite(margin) and margin > 0):
        raise ValueError(f"margin: must be a finite value > 0, got {margin}")
    m = _object_mask(d, mask)
    out = np.full(d.shape, 1.0 + margin, np.float32)
    if not m.any():
        return out, m, (0.0, 0.0)
    lo, hi = float(d[m].min()), float(d[m].max())
    rng = hi - lo
    if rng <= 1e-12 * max(abs(hi), 1.0):
        out[m] = 0.5
    else:
        out[m] = ((d[m] - lo) / rng).astype(np.float32)
    return out, m, (lo, hi)


def _check_method(method):
    if method not in ("sobel", "canny"):
        raise ValueError(f"method: expected 'sobel' or 'canny', got {method!r}")


def _canny_params(kind: str, sigma, low, high) -> tuple[float, float, float]:
    """Canny's ``sigma, low, high`` for ``kind`` ("depth" or "normal"): arguments over :data:`DEFAULTS`."""
    p = DEFAULTS[(kind, "canny")]
    s = p["sigma"] if sigma is None else float(sigma)
    lo = p["low"] if low is None else float(low)
    hi = p["high"] if high is None else float(high)
    if not (s >= 0 and 0 <= lo <= hi):
        raise ValueError(f"sigma/low/high: need sigma >= 0 and 0 <= low <= high, got {s}, {lo}, {hi}")
    return s, lo, hi


def depth_edges(depth, mask=None, method: str = "sobel", threshold: float | None = None,
                sigma: float | None = None, low: float | None = None, high: float | None = None,
                margin: float = 1.0, side: str = "object") -> np.ndarray:
    """Silhouette (depth-discontinuity) lines from a depth map.

    Parameters
    ----------
    depth : (H, W) array
        Distance along the ray; background NaN/inf/<= 0 unless ``mask`` is given.
    mask : (H, W) array, optional
        Object coverage.
    method : {"sobel", "canny"}
    threshold : float, optional
        Sobel: threshold on the normalised depth's gradient magnitude (default 0.3).
    sigma, low, high : float, optional
        Canny: Gaussian width (px) and hysteresis thresholds on the normalised depth
        (defaults 1.0, 0.5, 1.0).
    margin : float
        Background depth margin (see :func:`normalize_depth`).
    side : {"object", "both"}
        Sobel only: keep the object side of a step, or both sides.

    Returns
    -------
    (H, W) bool
    """
    from skimage import feature, filters

    _check_method(method)
    if side not in ("object", "both"):
        raise ValueError(f"side: expected 'object' or 'both', got {side!r}")
    dn, m, _ = normalize_depth(depth, mask, margin)
    if not m.any():
        return np.zeros(dn.shape, bool)
    if method == "sobel":
        thr = DEFAULTS[("depth", "sobel")]["threshold"] if threshold is None else float(threshold)
        if not thr > 0:
            raise ValueError(f"threshold: must be > 0, got {threshold}")
        g = filters.sobel(dn, mode="nearest")
        e = g > thr
        if side == "object":
            e &= m
        return e
    s, lo, hi = _canny_params("depth", sigma, low, high)
    return feature.canny(dn, sigma=s, low_threshold=lo, high_threshold=hi, mode="nearest")


def normal_edges(normal, mask=None, method: str = "sobel", threshold: float | None = None,
                 sigma: float | None = None, low: float | None = None, high: float | None = None,
                 outline_margin: int | None = None, depth=None, thin: bool = True) -> np.ndarray:
    """Crease lines from a normal map.

    Parameters
    ----------
    normal : (H, W, 3) array
        World-space unit normals (any value on the background).
    mask : (H, W) array, optional
        Object coverage; default: pixels with a non-zero finite normal.
    method : {"sobel", "canny"}
    threshold : float, optional
        Sobel: threshold on the combined magnitude ``sqrt(Σ_c |∇n_c|²)`` (default 0.4).
    sigma, low, high : float, optional
        Canny per channel (defaults 1.0, 1.4, 2.0).
    outline_margin : int
        Drop pixels within this many pixels of the background (the silhouettes' business; a
        field's normals are also unreliable on its semi-transparent rim).  0 keeps everything.
        Default (``None``): the reach of the detector's own filter, 1 for Sobel (its 3×3
        stencil) and 2 for Canny (its Gaussian blur spreads a normal step by two pixels).
        On the default fits of fandisk, primitives and spot, Sobel with 1 instead of 2 finds
        the creases that run close to the outline: crease F at 1.5 px 0.773 / 0.644 / 0.415
        against 0.710 / 0.623 / 0.366.
    depth : (H, W) array, optional
        The view's depth map: pixels within ``outline_margin`` of a depth discontinuity
        (:func:`depth_edges` on both sides) are dropped too — a normal step where depth jumps is
        an occluding contour, not a crease.
    thin : bool
        Sobel only: thin the thresholded band to one-pixel lines (``skimage.morphology.thin``).

    Returns
    -------
    (H, W) bool
    """
    from scipy import ndimage
    from skimage import feature, filters

    _check_method(method)
    n = np.asarray(normal, dtype=np.float64)
    if n.ndim != 3 or n.shape[-1] != 3:
        raise ValueError(f"normal: expected an (H, W, 3) map, got shape {n.shape}")
    finite = np.all(np.isfinite(n), axis=-1)
    if mask is None:
        m = finite & (np.linalg.norm(np.where(finite[..., None], n, 0.0), axis=-1) > 1e-6)
    else:
        m = _object_mask(n[..., 0], mask) & finite
    if not m.any():
        return np.zeros(m.shape, bool)
    # background takes the nearest object normal, so the outline makes no fake normal step
    _, (iy, ix) = ndimage.distance_transform_edt(~m, return_indices=True)
    n = np.nan_to_num(n)[iy, ix].astype(np.float32)
    if method == "sobel":
        thr = DEFAULTS[("normal", "sobel")]["threshold"] if threshold is None else float(threshold)
        if not thr > 0:
            raise ValueError(f"threshold: must be > 0, got {threshold}")
        g2 = sum(filters.sobel(n[..., c], mode="nearest") ** 2 for c in range(3))
        e = np.sqrt(g2) > thr
        if thin:
            from skimage.morphology import thin as _thin

            e = _thin(e)
    else:
        s, lo, hi = _canny_params("normal", sigma, low, high)
        e = np.zeros(m.shape, bool)
        for c in range(3):
            e |= feature.canny(n[..., c], sigma=s, low_threshold=lo, high_threshold=hi, mode="nearest")
    if outline_margin is None:
        outline_margin = 1 if method == "sobel" else 2
    if int(outline_margin) < 0:
        raise ValueError(f"outline_margin: must be >= 0, got {outline_margin}")
    keep = m
    if int(outline_margin) > 0:
        keep = ndimage.binary_erosion(m, structure=np.ones((3, 3), bool), iterations=int(outline_margin),
                                      border_value=1)
    if depth is not None:
        jumps = depth_edges(depth, m, method="sobel", side="both")
        if int(outline_margin) > 0:
            jumps = ndimage.binary_dilation(jumps, structure=np.ones((3, 3), bool),
                                            iterations=int(outline_margin))
        keep = keep & ~jumps
    return e & keep

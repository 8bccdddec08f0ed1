"""Image metrics: PSNR, albedo PSNR, normal angular error, depth error, mask IoU.

Conventions shared by every function here:

* images are ``(H, W)`` or ``(H, W, C)`` arrays, a mask is ``(H, W)`` (or
  ``(H, W, 1)``), bool or numeric (numeric masks select values ``> 0.5``);
* inputs must be finite where they are measured (a ``ValueError`` names the
  argument otherwise), except where a function says how it treats them;
* a measurement over an empty set of pixels scores as perfect: PSNR returns
  its cap ``max_db`` (100 dB by default), errors return 0 and IoU returns 1,
  so no metric ever returns NaN and only documented cases return inf.
"""
from __future__ import annotations

import numpy as np

__all__ = ["psnr", "albedo_scale", "albedo_psnr", "normal_mae", "depth_rel_err", "mask_iou",
           "MAX_PSNR_DB"]

#: PSNR returned for identical images (and empty masks), in dB.
MAX_PSNR_DB = 100.0


def _image(name, x, ndim=(2, 3)):
    a = np.asarray(x)
    if a.dtype == bool:
        a = a.astype(np.float64)
    if not (np.issubdtype(a.dtype, np.number)):
        raise ValueError(f"{name}: expected a numeric array, got dtype {a.dtype}")
    if a.ndim not in ndim:
        raise ValueError(f"{name}: expected {' or '.join(f'{n}-D' for n in ndim)} array, got shape {a.shape}")
    return a.astype(np.float64, copy=False)


def _same_shape(pred, gt, names=("pred", "gt")):
    if pred.shape != gt.shape:
        raise ValueError(f"{names[0]}: shape {pred.shape} does not match {names[1]} shape {gt.shape}")


def _mask(mask, shape, name="mask"):
    """Boolean (H, W) mask for an image of ``shape``; ``None`` selects everything."""
    hw = tuple(shape[:2])
    if mask is None:
        return np.ones(hw, bool)
    m = np.asarray(mask)
    if m.ndim == 3 and m.shape[2] == 1:
        m = m[..., 0]
    if m.shape != hw:
        raise ValueError(f"{name}: shape {np.shape(mask)} does not match the image size {hw}")
    if m.dtype == bool:
        return m
    if not np.issubdtype(m.dtype, np.number):
        raise ValueError(f"{name}: expected a bool or numeric array, got dtype {m.dtype}")
    with np.errstate(invalid="ignore"):
        return m > 0.5


def _finite(name, a, where):
    vals = a[where]
    if not np.all(np.isfinite(vals)):
        raise ValueError(f"{name}: contains NaN or inf where it is measured")


def _positive(name, v):
    v = float(v)
    if not (v > 0 and np.isfinite(v)):
        raise ValueError(f"{name}: must be a finite number > 0, got {v}")
    return v


def psnr(pred, gt, mask=None, data_range: float = 1.0, max_db: float = MAX_PSNR_DB) -> float:
    """Peak signal-to-noise ratio, over the whole image or the pixels of a mask.

    Parameters
    ----------
    pred, gt : (H, W) or (H, W, C) array_like
        Estimated and reference images (same shape, finite where measured).
    mask : (H, W) array_like, optional
        Pixels to measure (all channels of each); default all pixels.
        Foreground-only PSNR passes the ground-truth alpha mask.
    data_range : float, optional
        Peak value of the signal, default 1.0 (linear or sRGB images in [0, 1]).
    max_db : float, optional
        Cap on the result, returned for identical images and empty masks
        (default 100 dB).

    Returns
    -------
    float
        ``10 log10(data_range**2 / MSE)`` in dB, at most ``max_db``.

    Examples
    --------
    >>> import numpy as np
    >>> round(psnr(np.full((4, 4), 0.6), np.full((4, 4), 0.5)), 6)
    20.0
    """
    p, g = _image("pred", pred), _image("gt", gt)
    _same_shape(p, g)
    m = _mask(mask, g.shape)
    data_range = _positive("data_range", data_range)
    max_db = _positive("max_db", max_db)
    _finite("pred", p, m)
    _finite("gt", g, m)
    if not m.any():
        return max_db
    mse = float(np.mean((p[m] - g[m]) ** 2))
    if mse <= 0.0:
        return max_db
    return float(min(max_db, 10.0 * np.log10(data_range ** 2 / mse)))


def albedo_scale(pred, gt, mask) -> np.ndarray:
    """Per-channel scale that best aligns a predicted albedo with the reference.

    Albedo from inverse rendering is only known up to a scale per channel
    (it trades with the light's intensity), so, following the NeRFactor /
    TensoIR protocol, each channel ``c`` is scaled by
    ``s_c = median(gt_c / pred_c)`` over the foreground.

    Parameters
    ----------
    pred, gt : (H, W, C) array_like
        Predicted and reference albedo.
    mask : (H, W) array_like
        Foreground.

    Returns
    -------
    (C,) ndarray
        The scales; a channel with no foreground pixel where ``pred_c > 0``
        gets scale 1.
    """
    p, g = _image("pred", pred, (3,)), _image("gt", gt, (3,))
    _same_shape(p, g)
    m = _mask(mask, g.shape)
    _finite("pred", p, m)
    _finite("gt", g, m)
    pf, gf = p[m], g[m]                                   # (N, C)
    s = np.ones(p.shape[2])
    for c in range(p.shape[2]):                           # channels, not pixels
        ok = pf[:, c] > 1e-12
        if ok.any():
            s[c] = np.median(gf[ok, c] / pf[ok, c])
    return np.where(np.isfinite(s), s, 1.0)


def albedo_psnr(pred, gt, mask, data_range: float = 1.0, max_db: float = MAX_PSNR_DB) -> float:
    """Foreground PSNR of an albedo after per-channel median scaling.

    Each channel of ``pred`` is multiplied by :func:`albedo_scale`, clipped
    to ``[0, data_range]``, and compared with ``gt`` over ``mask``
    (NeRFactor / TensoIR protocol).

    Parameters
    ----------
    pred, gt : (H, W, C) array_like
        Predicted and reference albedo.
    mask : (H, W) array_like
        Foreground (required: the background has no albedo).
    data_range, max_db : float, optional
        As in :func:`psnr`.

    Returns
    -------
    float
        PSNR in dB (``max_db`` for an empty mask).
    """
    p, g = _image("pred", pred, (3,)), _image("gt", gt, (3,))
    _same_shape(p, g)
    data_range = _positive("data_range", data_range)
    s = albedo_scale(p, g, mask)
    m = _mask(mask, g.shape)
    scaled = np.where(m[..., None], np.clip(p * s, 0.0, data_range), g)
    return psnr(scaled, g, m, data_range=data_range, max_db=max_db)


def normal_mae(pred, gt, mask=None) -> float:
    """Mean angular error between normal maps, in degrees, over the reference foreground.

    Parameters
    ----------
    pred, gt : (H, W, 3) array_like
        Normal maps; need not be unit length.
    mask : (H, W) array_like, optional
        Foreground; default the pixels where ``gt`` is non-zero.  Pixels where
        ``gt`` is zero (or non-finite) are always left out.

    Returns
    -------
    float
        Mean angle in degrees, in [0, 180].  A zero or non-finite predicted
        normal counts as 90° (no information); an empty foreground gives 0.

    Examples
    --------
    >>> import numpy as np
    >>> normal_mae(np.array([[[1.0, 0, 0]]]), np.array([[[0, 0, 2.0]]]))
    90.0
    """
    p, g = _image("pred", pred, (3,)), _image("gt", gt, (3,))
    _same_shape(p, g)
    if g.shape[2] != 3:
        raise ValueError(f"gt: expected 3 channels, got shape {g.shape}")
    m = _mask(mask, g.shape)
    gfin = np.all(np.isfinite(g), axis=2)
    gn = np.linalg.norm(np.where(gfin[..., None], g, 0.0), axis=2)
    m = m & gfin & (gn > 0)
    if not m.any():
        return 0.0
    pv, gv = p[m], g[m]
    pfin = np.all(np.isfinite(pv), axis=1)
    pv = np.where(pfin[:, None], pv, 0.0)
    cross = np.linalg.norm(np.cross(pv, gv), axis=1)
    dot = np.einsum("ij,ij->i", pv, gv)
    ang = np.degrees(np.arctan2(cross, dot))              # exact for any lengths
    pn = np.linalg.norm(pv, axis=1)
    ang = np.where(pn > 0, ang, 90.0)
    return float(np.mean(ang))


def depth_rel_err(pred, gt, mask=None) -> float:
    """Median absolute relative depth error ``median(|pred - gt| / gt)`` over the foreground.

    Parameters
    ----------
    pred, gt : (H, W) array_like
        Depth maps (distance along the ray); ``(H, W, 1)`` is accepted too.
    mask : (H, W) array_like, optional
        Foreground; default every pixel.  Pixels where ``gt`` is not a finite
        positive number are always left out.

    Returns
    -------
    float
        The median relative error (0 for an empty foreground).  A non-finite
        prediction inside the foreground counts as an infinite error, so the
        result is inf only when more than half of the foreground has none.
    """
    p, g = _image("pred", pred), _image("gt", gt)
    if p.ndim == 3 and p.shape[2] == 1:
        p = p[..., 0]
    if g.ndim == 3 and g.shape[2] == 1:
        g = g[..., 0]
    if g.ndim != 2:
        raise ValueError(f"gt: expected an (H, W) depth map, got shape {g.shape}")
    _same_shape(p, g)
    m = _mask(mask, g.shape)
    with np.errstate(invalid="ignore"):
        m = m & np.isfinite(g) & (g > 0)
    if not m.any():
        return 0.0
    pv, gv = p[m], g[m]
    err = np.where(np.isfinite(pv), np.abs(pv - gv) / gv, np.inf)
    return float(np.median(err))


def mask_iou(pred, gt, threshold: float = 0.5) -> float:
    """Intersection over union of two masks (alpha maps binarised at ``threshold``).

    Parameters
    ----------
    pred, gt : (H, W) array_like
        Masks or alpha maps; values ``> threshold`` (or True) are inside.
    threshold : float, optional
        Binarisation threshold for numeric inputs, default 0.5.

    Returns
    -------
    float
        ``|pred ∩ gt| / |pred ∪ gt|`` in [0, 1]; 1 when both are empty.
    """
    threshold = float(threshold)
    if not np.isfinite(threshold):
        raise ValueError(f"threshold: must be finite, got {threshold}")
    masks = []
    for name, x in (("pred", pred), ("gt", gt)):
        a = np.asarray(x)
        if a.ndim == 3 and a.shape[2] == 1:
            a = a[..., 0]
        if a.ndim != 2:
            raise ValueError(f"{name}: expected an (H, W) mask, got shape {np.shape(x)}")
        if a.dtype != bool:
            if not np.issubdtype(a.dtype, np.number):
                raise ValueError(f"{name}: expected a bool or numeric array, got dtype {a.dtype}")
            _finite(name, a, np.ones(a.shape, bool))
            a = a > threshold
        masks.append(a)
    p, g = masks
    _same_shape(p, g)
    union = np.count_nonzero(p | g)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(p & g) / union)

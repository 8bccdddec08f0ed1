"""Occluding contours inside the outline, scored apart from the outline.

A silhouette detector that finds an object's outline scores a high F on a
compact object even when it misses every contour *inside* the outline (one
part in front of another, a gap between bars).  On multi-part scenes those
interior contours are most of the drawing, so they are scored on their own:

* the *outline band* is every pixel within ``tol`` pixels of the mask's
  boundary (pixels whose 4-neighbourhood crosses the mask, on both sides);
* ground-truth and predicted line pixels in the band are the *outline*
  lines, the others the *interior* lines;
* each class gets precision / recall / F with :func:`~npr_mi.metrics.line_prf`
  (same matching and tolerance), plus its pixel counts, so that an empty
  class (a convex object has no interior contour) is visible in a report
  rather than hidden as F = 1.
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import distance_transform_edt

from .lines import DEFAULT_LINE_TOL, _line_map, _tol, line_prf

__all__ = ["mask_outline", "split_contours", "contour_scores"]


def mask_outline(mask, threshold: float = 0.5) -> np.ndarray:
    """Boundary pixels of a mask: those with a 4-neighbour on the other side, both sides, (H, W) bool.

    The image border does not count as outside (an object cut by the frame
    has no outline there).
    """
    m = _line_map("mask", mask, threshold)
    out = np.zeros_like(m)
    dy = m[1:, :] != m[:-1, :]
    dx = m[:, 1:] != m[:, :-1]
    out[1:, :] |= dy
    out[:-1, :] |= dy
    out[:, 1:] |= dx
    out[:, :-1] |= dx
    return out


def split_contours(lines, mask, tol: float = DEFAULT_LINE_TOL) -> tuple[np.ndarray, np.ndarray]:
    """``(outline, interior)`` line maps: the line pixels within ``tol`` px of the mask's
    outline and the others.

    Parameters
    ----------
    lines : (H, W) array_like
        Line map, bool or numeric (``> 0.5``).
    mask : (H, W) array_like
        Object mask, bool or coverage (``> 0.5``).
    tol : float
        Width of the outline band in pixels (default 1.5, the matching tolerance).
    """
    l = _line_map("lines", lines)
    outline = mask_outline(mask)
    if outline.shape != l.shape:
        raise ValueError(f"mask: shape {outline.shape} does not match lines shape {l.shape}")
    tol = _tol(tol)
    if not outline.any():
        return np.zeros_like(l), l.copy()
    band = distance_transform_edt(~outline) <= tol
    return l & band, l & ~band


def contour_scores(pred, gt, mask, tol: float = DEFAULT_LINE_TOL) -> dict:
    """Precision / recall / F of a predicted silhouette map, overall, on the outline and inside it.

    Parameters
    ----------
    pred, gt : (H, W) array_like
        Predicted and ground-truth occluding-contour maps (for open surfaces,
        include the mesh's border lines in ``gt``).
    mask : (H, W) array_like
        Ground-truth object mask; its boundary defines the outline band.
    tol : float
        Matching tolerance and outline band width in pixels (default 1.5).

    Returns
    -------
    dict
        ``{"all" | "outline" | "interior": {"precision", "recall", "f", "n_pred",
        "n_gt", "empty"}}``; ``empty`` is True when both maps of the class are
        empty (its P/R/F of 1 then means "nothing to find, nothing found").

    Examples
    --------
    >>> import numpy as np
    >>> m = np.zeros((32, 32), bool); m[4:28, 4:28] = True
    >>> gt = mask_outline(m) & m; gt[16, 8:24] = True      # outline + one interior contour
    >>> pred = gt.copy(); pred[16, 8:24] = False                # the interior contour missed
    >>> s = contour_scores(pred, gt, m)
    >>> s["outline"]["recall"], s["interior"]["recall"]
    (1.0, 0.0)
    """
    p, g = _line_map("pred", pred), _line_map("gt", gt)
    if p.shape != g.shape:
        raise ValueError(f"pred: shape {p.shape} does not match gt shape {g.shape}")
    (po, pi), (go, gi) = split_contours(p, mask, tol), split_contours(g, mask, tol)
    out = {}
    for name, a, b in (("all", p, g), ("outline", po, go), ("interior", pi, gi)):
        r = line_prf(a, b, tol)
        out[name] = {"precision": r.precision, "recall": r.recall, "f": r.f, "n_pred": int(a.sum()),
                     "n_gt": int(b.sum()), "empty": bool(not a.any() and not b.any())}
    return out

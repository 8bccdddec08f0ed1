"""Strokes: line weight by depth (Eq. 11) and stroke intensity from line maps (Eq. 12–14).

Eq. 11 — the width of a line point at depth ``d``::

    w(d) = a + (d − d_min)(b − a) / (d_max − d_min)

with ``[d_min, d_max]`` the object's depth range *in this view* (not the box diagonal); ``a`` is
the width at the nearest point, ``b`` at the farthest, ``a = b`` gives a constant width and
``d_max = d_min`` (a flat or single-depth view) gives ``w = a``.  Depths outside the range are
clamped to it, so widths stay within ``[min(a, b), max(a, b)]``.

Eq. 12–14 — every line pixel ``c`` of width ``w_c`` stamps a spot ``I_c(x) = max(w_c − dist(x, c), 0)``
with the Euclidean (Eq. 12) or Manhattan (Eq. 13) distance between pixel centres; the spots are
summed and clamped to 1 (Eq. 14).  The sum is evaluated as a stencil over the integer offsets
within the largest width — one vectorised pass per offset, O(H·W·w²) in all.
"""
from __future__ import annotations

import numpy as np

__all__ = ["depth_range", "line_weight", "stroke_intensity", "strokes"]


def depth_range(depth, mask=None) -> tuple[float, float]:
    """``(d_min, d_max)`` of the object's finite, positive depths (or those under ``mask``).

    Returns ``(0, 0)`` for an empty view.
    """
    d = np.asarray(depth, dtype=np.float64)
    m = np.isfinite(d) & (d > 0)
    if mask is not None:
        mk = np.asarray(mask)
        if mk.shape != d.shape:
            raise ValueError(f"mask: shape {mk.shape} does not match depth {d.shape}")
        m &= mk.astype(bool) if mk.dtype == bool else mk > 0.5
    if not m.any():
        return 0.0, 0.0
    return float(d[m].min()), float(d[m].max())


def _check_width(name, v):
    v = float(v)
    if not (np.isfinite(v) and v >= 0):
        raise ValueError(f"{name}: line width must be a finite value >= 0, got {v}")
    return v


def line_weight(depth, a: float, b: float, d_min: float, d_max: float) -> np.ndarray:
    """Eq. 11: widths (pixels) of line points at ``depth``.

    Parameters
    ----------
    depth : array
        Depths of the line points (any shape; NaN/inf read as ``d_max``).
    a, b : float
        Widths at ``d_min`` and ``d_max`` (>= 0).
    d_min, d_max : float
        The object's depth range in this view (``d_max >= d_min``).

    Returns
    -------
    array of float32, same shape as ``depth``
    """
    a, b = _check_width("a", a), _check_width("b", b)
    d_min, d_max = float(d_min), float(d_max)
    if not (np.isfinite(d_min) and np.isfinite(d_max)) or d_max < d_min:
        raise ValueError(f"d_min, d_max: need finite d_max >= d_min, got {d_min}, {d_max}")
    d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=d_max, posinf=d_max, neginf=d_min)
    span = d_max - d_min
    if span <= 1e-12 * max(abs(d_max), 1.0) or a == b:
        return np.full(d.shape, a, np.float32)
    u = np.clip((d - d_min) / span, 0.0, 1.0)
    return (a + u * (b - a)).astype(np.float32)


def stroke_intensity(width, style: str = "euclidean") -> np.ndarray:
    """Eq. 12–14: stroke intensity in [0, 1] from a per-pixel width map.

    Parameters
    ----------
    width : (H, W) array
        Line width ``w_c`` (pixels) at each line pixel, 0 elsewhere.
    style : {"euclidean", "manhattan"}
        Distance of the spots (Eq. 12 or Eq. 13).

    Returns
    -------
    (H, W) float32
        ``min(Σ_c max(w_c − dist(x, c), 0), 1)``.
    """
    if style not in ("euclidean", "manhattan"):
        raise ValueError(f"style: expected 'euclidean' or 'manhattan', got {style!r}")
    w = np.nan_to_num(np.asarray(width, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    if w.ndim != 2:
        raise ValueError(f"width: expected an (H, W) map, got shape {w.shape}")
    w = np.maximum(w, 0.0)
    h, wd = w.shape
    out = np.zeros((h, wd), np.float32)
    wmax = float(w.max()) if w.size else 0.0
    if wmax <= 0:
        return out
    r = int(np.ceil(wmax))  # offsets with dist < wmax contribute
    pad = np.pad(w, r)
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            dist = np.hypot(dy, dx) if style == "euclidean" else abs(dy) + abs(dx)
            if dist >= wmax:
                continue
            # source pixel c = x − (dy, dx): contributes max(w_c − dist, 0) to x
            src = pad[r - dy:r - dy + h, r - dx:r - dx + wd]
            out += np.maximum(src - np.float32(dist), 0.0)
    return np.minimum(out, 1.0)


def strokes(lines, depth=None, a: float = 1.0, b: float | None = None, d_range=None,
            style: str = "euclidean") -> np.ndarray:
    """Line map → stroke intensity, with depth-dependent widths (Eq. 11–14).

    Parameters
    ----------
    lines : (H, W) bool
        Line pixels.
    depth : (H, W) array, optional
        Depth of each line point (needed when ``a != b``).
    a, b : float
        Widths at the nearest and farthest object depth; ``b`` defaults to ``a``.
    d_range : (float, float), optional
        The object's depth range in this view; default: the range of ``depth`` over the lines.
    style : {"euclidean", "manhattan"}

    Returns
    -------
    (H, W) float32 in [0, 1]
    """
    L = np.asarray(lines)
    if L.ndim != 2:
        raise ValueError(f"lines: expected an (H, W) map, got shape {L.shape}")
    L = L.astype(bool) if L.dtype == bool else L > 0.5
    b = a if b is None else b
    a, b = _check_width("a", a), _check_width("b", b)
    if a == b or not L.any():
        wmap = np.where(L, np.float32(a), np.float32(0.0))
    else:
        if depth is None:
            raise ValueError("depth: needed for depth-dependent widths (a != b)")
        depth = np.asarray(depth, dtype=np.float64)
        if depth.shape != L.shape:
            raise ValueError(f"depth: shape {depth.shape} does not match lines {L.shape}")
        if d_range is None:
            d_range = depth_range(np.where(L, depth, np.nan))
        wmap = np.where(L, line_weight(depth, a, b, *d_range), np.float32(0.0))
    return stroke_intensity(wmap, style)

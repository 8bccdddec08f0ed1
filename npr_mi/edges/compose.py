"""Compositing stroke intensities over shaded images (linear RGB in, linear RGB out).

A line layer of intensity ``I`` ∈ [0, 1], colour ``c`` and opacity ``o`` is laid over an image
``x`` as ``x' = x (1 − o I) + c · o I`` (the "over" operator with coverage ``o I``).  Layers are
applied in order, so the last one drawn is on top.

Presets:

* Gooch: dark silhouettes (``(0.02, 0.02, 0.05)``) over light crease lines (``(1, 1, 1)`` at
  opacity 0.8) — on cool-to-warm shading, bright creases read as highlights and dark outlines
  separate the object from the background;
* toon: black silhouettes and creases;
* lines: the lines alone, dark on a white background.
"""
from __future__ import annotations

import numpy as np

__all__ = ["over", "composite", "compose_gooch", "compose_toon", "compose_lines", "STYLE_LINES"]

#: Default line colours (linear RGB) and opacities per style: (silhouette, crease).
STYLE_LINES = {
    "gooch": {"silhouette": ((0.02, 0.02, 0.05), 1.0), "crease": ((1.0, 1.0, 1.0), 0.8)},
    "toon": {"silhouette": ((0.0, 0.0, 0.0), 1.0), "crease": ((0.0, 0.0, 0.0), 1.0)},
    "lines": {"silhouette": ((0.0, 0.0, 0.0), 1.0), "crease": ((0.35, 0.35, 0.35), 1.0)},
}


def _color(c, name):
    c = np.asarray(c, dtype=np.float32).reshape(-1)
    if c.size == 1:
        c = np.repeat(c, 3)
    if c.size != 3 or not np.all(np.isfinite(c)):
        raise ValueError(f"{name}: expected a finite RGB triple, got {c.tolist()}")
    return c


def _opacity(o, name):
    o = float(o)
    if not (0.0 <= o <= 1.0):
        raise ValueError(f"{name}: opacity must lie in [0, 1], got {o}")
    return o


def over(image, intensity, color=(0.0, 0.0, 0.0), opacity: float = 1.0) -> np.ndarray:
    """One line layer over an image.

    Parameters
    ----------
    image : (H, W, 3) or (H, W, 4) float array
        Linear RGB(A); alpha, if present, becomes ``max(alpha, o I)``.
    intensity : (H, W) float array
        Stroke intensity (clamped to [0, 1]; NaN reads as 0).
    color : (3,) floats
        Line colour, linear RGB.
    opacity : float
        Line opacity in [0, 1].

    Returns
    -------
    (H, W, C) float32
    """
    x = np.asarray(image, dtype=np.float32)
    if x.ndim != 3 or x.shape[-1] not in (3, 4):
        raise ValueError(f"image: expected an (H, W, 3|4) array, got shape {x.shape}")
    i = np.asarray(intensity, dtype=np.float32)
    if i.shape != x.shape[:2]:
        raise ValueError(f"intensity: shape {i.shape} does not match the image {x.shape[:2]}")
    c = _color(color, "color")
    k = np.clip(np.nan_to_num(i, nan=0.0), 0.0, 1.0) * _opacity(opacity, "opacity")
    out = x.copy()
    on = k > 0  # lines are sparse: only their pixels change (elsewhere the formula gives x itself)
    kk = k[on][:, None]
    out[on, :3] = x[on, :3] * (1.0 - kk) + c * kk
    if x.shape[-1] == 4:
        out[on, 3] = np.maximum(x[on, 3], k[on])
    return out


def composite(image, layers) -> np.ndarray:
    """Several line layers, in order: ``layers`` = iterable of ``(intensity, color, opacity)``."""
    out = np.asarray(image, dtype=np.float32)
    for intensity, color, opacity in layers:
        if intensity is not None:
            out = over(out, intensity, color, opacity)
    return out


def _pick(style, kind, color, opacity):
    dc, do = STYLE_LINES[style][kind]
    return (dc if color is None else color), (do if opacity is None else opacity)


def compose_gooch(image, silhouette=None, crease=None, silhouette_color=None, crease_color=None,
                  silhouette_opacity=None, crease_opacity=None) -> np.ndarray:
    """Gooch style: light crease lines under dark silhouettes.

    Parameters
    ----------
    image : (H, W, 3|4) float array
        Gooch-shaded linear RGB(A).
    silhouette, crease : (H, W) float arrays, optional
        Stroke intensities.
    silhouette_color, crease_color : (3,) floats, optional
        Defaults: ``STYLE_LINES["gooch"]``.
    silhouette_opacity, crease_opacity : float, optional
        Defaults: 1.0 and 0.8.
    """
    sc, so = _pick("gooch", "silhouette", silhouette_color, silhouette_opacity)
    cc, co = _pick("gooch", "crease", crease_color, crease_opacity)
    return composite(image, [(crease, cc, co), (silhouette, sc, so)])


def compose_toon(image, silhouette=None, crease=None, color=None, opacity=None) -> np.ndarray:
    """Toon style: black lines (silhouettes and creases) over the toon-shaded image."""
    c, o = _pick("toon", "silhouette", color, opacity)
    return composite(image, [(crease, c, o), (silhouette, c, o)])


def compose_lines(silhouette=None, crease=None, shape=None, background=(1.0, 1.0, 1.0),
                  silhouette_color=None, crease_color=None, silhouette_opacity=None,
                  crease_opacity=None) -> np.ndarray:
    """The ``lines`` style: lines alone on a plain background.

    Parameters
    ----------
    silhouette, crease : (H, W) float arrays, optional
        Stroke intensities (at least one, or give ``shape``).
    shape : (int, int), optional
        Image size when no layer is given.
    background : (3,) floats
        Background colour, linear RGB (white by default).
    """
    ref = silhouette if silhouette is not None else crease
    if ref is None and shape is None:
        raise ValueError("silhouette, crease, shape: give at least one")
    h, w = (np.asarray(ref).shape if ref is not None else tuple(shape))[:2]
    img = np.broadcast_to(_color(background, "background"), (h, w, 3)).astype(np.float32)
    sc, so = _pick("lines", "silhouette", silhouette_color, silhouette_opacity)
    cc, co = _pick("lines", "crease", crease_color, crease_opacity)
    return composite(img, [(crease, cc, co), (silhouette, sc, so)])

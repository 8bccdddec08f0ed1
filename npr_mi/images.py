"""Images on disk: the sRGB transfer curve and 8-bit PNG reading and writing.

Colour is linear everywhere inside npr-mi; these are the only functions that
apply or remove the sRGB curve (IEC 61966-2-1, evaluated by Dr.Jit's
``srgb_to_linear`` / ``linear_to_srgb`` on the active variant, already loaded by every
process that reads images) and the only ones that write or read PNG files.

* :func:`encode_srgb` / :func:`decode_srgb` — linear ⇄ sRGB on float arrays;
* :func:`to_uint8` — the 8-bit pixels of a float image (colour channels
  sRGB-encoded unless ``srgb=False``, an alpha channel kept linear);
* :func:`write_png` — :func:`to_uint8` written atomically;
* :func:`read_png` — an 8/16-bit image file as float32 in [0, 1] (optionally
  sRGB-decoded to linear).

Channel layouts: (H, W) grey, (H, W, 1) grey, (H, W, 2) grey + alpha,
(H, W, 3) RGB and (H, W, 4) RGBA; the last channel of the 2- and 4-channel
layouts is a straight (not premultiplied) alpha.
"""
from __future__ import annotations

import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

from .utils import atomic_path


def _clean(x) -> np.ndarray:
    """float64 copy of ``x`` clipped to [0, 1]; NaN reads as 0."""
    return np.clip(np.nan_to_num(np.asarray(x, dtype=np.float64), nan=0.0), 0.0, 1.0)


def encode_srgb(rgb) -> np.ndarray:
    """sRGB-encode linear values (clipped to [0, 1] first; NaN reads as 0).

    Parameters
    ----------
    rgb : array_like
        Linear values of any shape (every element is encoded).

    Returns
    -------
    float32 array
        The sRGB-encoded values in [0, 1], same shape.
    """
    return np.clip(_curve(rgb, encode=True), 0.0, 1.0)


def _curve(x, encode: bool) -> np.ndarray:
    """The sRGB curve (``encode``: linear → sRGB, else its inverse) of ``x`` as float32, same shape."""
    import drjit as dr
    import mitsuba as mi

    a = _clean(x)  # clipped to [0, 1] already
    if a.size == 0:
        return a.astype(np.float32)
    v = mi.Float64(np.ascontiguousarray(a.ravel()))  # float64, as the values are rounded once, to float32
    v = dr.linear_to_srgb(v, clip=False) if encode else dr.srgb_to_linear(v, clip=False)
    return np.asarray(v, dtype=np.float32).reshape(a.shape)


@lru_cache(maxsize=2)
def _code_table(top: int) -> np.ndarray:
    """The linear values of the codes ``k / top``, k = 0 … top (read-only)."""
    t = _curve(np.arange(top + 1, dtype=np.float32) / np.float32(top), encode=False)
    t.flags.writeable = False
    return t


def decode_srgb(x) -> np.ndarray:
    """Linear values of sRGB-encoded values in [0, 1] (clipped first; NaN reads as 0).

    The inverse of :func:`encode_srgb` (the IEC 61966-2-1 curve).  Values that
    are all 8- or 16-bit codes (``k / 255`` or ``k / 65535`` in float32, as :func:`read_png`
    makes them) are looked up in the curve's table of those codes: the same values, without
    evaluating the curve per pixel.
    """
    a = np.asarray(x)
    if a.dtype == np.float32 and a.size > 65536:
        for top in (255, 65535):
            q = np.rint(a * np.float32(top))
            if np.array_equal(q / np.float32(top), a):  # False wherever a is NaN or out of range
                return _code_table(top)[q.astype(np.int64)]
    return _curve(a, encode=False)


def _colour_channels(shape) -> int:
    """How many leading channels of an image of ``shape`` are colour (the rest is alpha)."""
    if len(shape) == 2:
        return 0  # grey without a channel axis: handled as a whole
    if len(shape) != 3 or shape[2] not in (1, 2, 3, 4):
        raise ValueError(f"image: expected (H, W) or (H, W, C) with C in 1..4, got shape {tuple(shape)}")
    return {1: 1, 2: 1, 3: 3, 4: 3}[shape[2]]


def to_uint8(img, srgb: bool = True) -> np.ndarray:
    """The 8-bit pixels of a float image with values in [0, 1].

    Parameters
    ----------
    img : array_like
        (H, W) or (H, W, C), C in 1..4 (see the module docstring).  Values
        are clipped to [0, 1]; NaN reads as 0.
    srgb : bool
        sRGB-encode the colour channels (True, for linear colour) or write
        them as they are (False, for data maps such as normals or masks).
        An alpha channel is never encoded.

    Returns
    -------
    uint8 array
        Same shape, ``round(255·value)``.
    """
    x = np.asarray(img)
    nc = _colour_channels(x.shape)
    out = _clean(x)
    if srgb:
        if nc == 0:
            out = encode_srgb(out).astype(np.float64)
        else:
            out[..., :nc] = encode_srgb(out[..., :nc])
    return np.round(out * 255.0).astype(np.uint8)


def write_png(path, img, srgb: bool = True) -> Path:
    """Write a float image in [0, 1] as an 8-bit PNG, atomically (see :func:`to_uint8`).

    Parameters
    ----------
    path : str or Path
        The PNG to write; its folder is created if needed.
    img : array_like
        (H, W) or (H, W, C) float values, C in 1..4; a boolean mask is
        written as 0/255.
    srgb : bool
        sRGB-encode the colour channels (linear colour) or not (data maps).

    Returns
    -------
    Path
        ``path``.
    """
    import imageio.v3 as iio

    x = np.asarray(img)
    if x.dtype == np.bool_:
        x, srgb = x.astype(np.float32), False
    out = to_uint8(x, srgb=srgb)
    if out.ndim == 3 and out.shape[2] == 1:
        out = out[..., 0]
    with atomic_path(path, suffix=".png") as tmp:
        iio.imwrite(tmp, out, extension=".png")
    return Path(path)


def read_png(path, linear: bool = False) -> np.ndarray:
    """Read an 8- or 16-bit image file (PNG, or any format imageio reads) as float32 in [0, 1].

    Float images are returned as stored.

    Parameters
    ----------
    path : str or Path
        The image file.
    linear : bool
        sRGB-decode the colour channels to linear values (an alpha channel
        stays as stored).  False returns the stored values / 255 (or / 65535).

    Returns
    -------
    float32 array
        (H, W) for grey files, else (H, W, C) as stored; (N, H, W[, C]) for the N
        frames of an animated file.

    Raises
    ------
    ValueError
        When the file is missing or unreadable, or holds neither 8/16-bit nor
        float pixels; the message names the file.
    """
    import imageio.v3 as iio

    try:
        with warnings.catch_warnings():  # imageio's plugin search warns about legacy plugins it tries
            warnings.simplefilter("ignore", DeprecationWarning)
            raw = np.asarray(iio.imread(path))
    except Exception as e:  # imageio raises many types for unreadable files
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(f"{path}: not a readable image ({msg})") from None
    if raw.dtype == np.uint8:
        x = raw.astype(np.float32) / 255.0
    elif raw.dtype == np.uint16:
        x = raw.astype(np.float32) / 65535.0
    elif np.issubdtype(raw.dtype, np.floating):
        x = raw.astype(np.float32)
    else:
        raise ValueError(f"{path}: expected an 8- or 16-bit image, got {raw.dtype}")
    try:
        nc = _colour_channels(x.shape[1:] if x.ndim == 4 else x.shape)  # 4-D: frames of an animation
    except ValueError:
        raise ValueError(f"{path}: unexpected image shape {x.shape}") from None
    if linear:
        if nc == 0:
            x = decode_srgb(x)
        else:
            x[..., :nc] = decode_srgb(x[..., :nc])
    return x.astype(np.float32)

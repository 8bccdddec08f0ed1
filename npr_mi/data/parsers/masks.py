"""Object masks of a dataset's images: alpha channel, mask images or a plain background colour.

The mask becomes the alpha channel of :attr:`Dataset.images`.  Sources, in
order of precedence:

1. ``mask_from_background`` (``--mask-from-background COLOR``): pixels whose
   stored colour (sRGB-encoded in PNG/JPEG, linear in EXR) is within
   ``tolerance`` of ``COLOR`` in every channel are background; combined with
   2. and 3. when present;
2. a per-frame ``mask_path`` image (grey, 0 = background), times the image's
   alpha when it has one;
3. the images' alpha channel.

Without any of these a dataset is refused (RGB-only images would otherwise be
read as an opaque box filling every view), and so is a split whose alpha is 1
in every pixel of every image.  ``require_masks=False`` lifts both refusals
for callers that need only the cameras.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .common import DatasetError, _decode_srgb

#: Default ``--tolerance`` of ``--mask-from-background`` (stored 0–1 units, ≈ 10/255).
DEFAULT_TOLERANCE = 0.04

_NAMED = {"white": (1.0, 1.0, 1.0), "black": (0.0, 0.0, 0.0)}


def parse_color(value, name: str = "--mask-from-background") -> tuple[float, float, float]:
    """A background colour from ``"R,G,B"`` (0–1), ``"#rrggbb"``, ``white``/``black`` or a 3-sequence.

    The colour is the one *stored in the image files* (sRGB-encoded for
    PNG/JPEG), so a white background is ``1,1,1`` whatever the encoding.
    """
    if isinstance(value, str):
        s = value.strip().lower()
        if s in _NAMED:
            return _NAMED[s]
        if re.fullmatch(r"#[0-9a-f]{6}", s):
            return tuple(int(s[i:i + 2], 16) / 255.0 for i in (1, 3, 5))
        parts = s.split(",")
        try:
            rgb = tuple(float(p) for p in parts)
        except ValueError:
            rgb = ()
    else:
        try:
            rgb = tuple(float(v) for v in value)
        except (TypeError, ValueError):
            rgb = ()
    if len(rgb) != 3 or not all(np.isfinite(rgb)) or not all(0.0 <= v <= 1.0 for v in rgb):
        raise ValueError(f"{name}: expected R,G,B in [0, 1], #rrggbb, white or black, got {value!r}")
    return rgb


def check_tolerance(t, name: str = "--tolerance") -> float:
    """``t`` as a float in [0, 1), else ``ValueError`` naming the option."""
    try:
        v = float(t)
    except (TypeError, ValueError):
        v = float("nan")
    if not 0.0 <= v < 1.0:
        raise ValueError(f"{name}: expected a number in [0, 1), got {t!r}")
    return v


@dataclass(frozen=True)
class MaskOptions:
    """How the loader finds the object mask and which paths it accepts.

    Parameters
    ----------
    from_background : (3,) floats or None
        Stored colour of a plain background (see :func:`parse_color`).
    tolerance : float
        Largest per-channel difference from ``from_background`` still background.
    allow_outside_paths : bool
        Accept absolute paths and paths leaving the dataset folder in its files.
    require_masks : bool
        Refuse images without any mask source (True); False gives them alpha 1,
        for callers that need only the cameras (``meta["mask_source"]`` is then ``"none"``).
    """

    from_background: tuple | None = None
    tolerance: float = DEFAULT_TOLERANCE
    allow_outside_paths: bool = False
    require_masks: bool = True

    @classmethod
    def make(cls, mask_from_background=None, tolerance=DEFAULT_TOLERANCE,
             allow_outside_paths: bool = False, require_masks: bool = True) -> "MaskOptions":
        bg = None if mask_from_background is None else parse_color(mask_from_background)
        return cls(bg, check_tolerance(tolerance), bool(allow_outside_paths), bool(require_masks))


def background_mask(x: np.ndarray, color, tolerance: float) -> np.ndarray:
    """(H, W) float32: 0 where every channel of ``x[..., :3]`` is within ``tolerance`` of ``color``, else 1."""
    d = np.max(np.abs(np.asarray(x[..., :3], np.float32) - np.asarray(color, np.float32)), axis=-1)
    return (d > tolerance).astype(np.float32)


def compose_rgba(x: np.ndarray, has_alpha: bool, linear: bool, mask, opts: MaskOptions,
                 image_path, where: str) -> tuple[np.ndarray, str]:
    """Linear RGB + straight alpha (the object mask) of one view, and the mask's source.

    Parameters
    ----------
    x, has_alpha, linear
        The image as returned by :func:`~npr_mi.data.parsers.common.read_pixels`.
    mask : (H, W) array or None
        The view's ``mask_path`` image.
    opts : MaskOptions
    image_path, where
        Name the image and its frame in errors.

    Raises
    ------
    DatasetError
        No mask source at all (an RGB-only image without ``mask_path`` or
        ``--mask-from-background``).
    """
    alpha = x[..., 3] if has_alpha else None
    if opts.from_background is not None:
        a, src = background_mask(x[..., :3], opts.from_background, opts.tolerance), "background"
        if mask is not None:
            a = a * mask
        if alpha is not None:
            a = a * alpha
    elif mask is not None:
        a, src = (mask if alpha is None else mask * alpha), "mask_path"
    elif alpha is not None:
        a, src = alpha, "alpha"
    elif not opts.require_masks:
        a, src = np.ones(x.shape[:2], np.float32), "none"
    else:
        raise DatasetError(f"{image_path}: image has no alpha channel and {where} has no mask_path, so "
                           "there is no object mask (give RGBA images or masks, or pass "
                           "--mask-from-background COLOR)")
    rgb = x[..., :3] if linear else _decode_srgb(x[..., :3])
    return np.concatenate([rgb, np.asarray(a, np.float32)[..., None]], axis=2).astype(np.float32), src


def check_not_all_opaque(images: np.ndarray, sources: list, first_image, what: str,
                         require: bool = True) -> None:
    """Refuse a split whose alpha-channel masks are 1 everywhere (no object mask at all)."""
    if sources and all(s == "alpha" for s in sources) and bool(np.all(images[..., 3] >= 1.0)) \
            and require:
        raise DatasetError(f"{first_image}: the alpha channel is 1 in every pixel of every image of {what}, "
                           "so there is no object mask (give masks or pass --mask-from-background COLOR)")

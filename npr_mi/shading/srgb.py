"""Linear RGB → sRGB, only where 8-bit images are written (colour-science)."""
from __future__ import annotations

import numpy as np


def encode_srgb(rgb: np.ndarray) -> np.ndarray:
    """sRGB-encode linear RGB in [0, 1] (values are clipped first; NaN reads as 0).

    Uses colour-science's IEC 61966-2-1 transfer function.
    """
    import colour

    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64), nan=0.0), 0.0, 1.0)
    return np.asarray(colour.cctf_encoding(x, function="sRGB"), dtype=np.float32)


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """sRGB-encoded 8-bit image of linear RGB (H, W, 3) or grey (H, W)."""
    return np.round(encode_srgb(rgb) * 255.0).astype(np.uint8)

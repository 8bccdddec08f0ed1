"""Multi-layer OpenEXR files: named layers of (H, W) or (H, W, C) float arrays.

A *layer* is a group of channels sharing a prefix, written as
``<layer>.<channel>`` (the convention Mitsuba, Blender and Nuke use for AOVs):

========  ==========================  =============================
channels  channel names               example
========  ==========================  =============================
1         ``Y``                       ``depth.Y``, ``mask.Y``
3         ``R G B`` (``X Y Z`` for    ``albedo.R``, ``normal.X``
          vector layers, see below)
4         ``R G B A``                 ``rgba.R`` ... ``rgba.A``
other C   ``0 1 2 ...``               ``feature.0`` ...
========  ==========================  =============================

Layers named ``normal``, ``position``, ``P``, ``N`` or ending in ``_normal``
are vector layers and use ``X Y Z``.  A top-level (un-prefixed) RGB(A) image is
read back as the layer ``""``.  Data are stored as 32-bit float (``half=True``
stores 16-bit) with ZIP compression.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from npr_mi.utils import atomic_path

_ORDERS = ("RGBA", "XYZ", "Y")


def _is_vector(name: str) -> bool:
    return name in ("normal", "position", "P", "N") or name.endswith("_normal")


def _channel_names(name: str, c: int) -> list[str]:
    if c == 1:
        names = ["Y"]
    elif c == 3:
        names = list("XYZ") if _is_vector(name) else list("RGB")
    elif c == 4:
        names = list("RGBA")
    else:
        names = [str(i) for i in range(c)]
    return [f"{name}.{n}" if name else n for n in names]


def write_exr(path, layers: dict, half: bool = False) -> Path:
    """Write ``layers`` (name -> (H, W) or (H, W, C) array) to a multi-layer EXR, atomically.

    Parameters
    ----------
    path : str or Path
        Output file (``.exr``).
    layers : dict of str to ndarray
        Every array has the same height and width.  Boolean and integer arrays
        are stored as float.
    half : bool
        Store 16-bit floats instead of 32-bit.

    Returns
    -------
    Path
        ``path``.
    """
    import OpenEXR

    if not layers:
        raise ValueError("layers: at least one layer is needed")
    dtype = np.float16 if half else np.float32
    channels, shape = {}, None
    for name, arr in layers.items():
        a = np.asarray(arr)
        if a.ndim == 2:
            a = a[..., None]
        if a.ndim != 3:
            raise ValueError(f"layers[{name!r}]: expected (H, W) or (H, W, C), got shape {a.shape}")
        if shape is None:
            shape = a.shape[:2]
        elif a.shape[:2] != shape:
            raise ValueError(f"layers[{name!r}]: size {a.shape[:2]} differs from {shape}")
        for i, cname in enumerate(_channel_names(name, a.shape[2])):
            channels[cname] = np.ascontiguousarray(a[..., i].astype(dtype))
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    path = Path(path)
    with atomic_path(path, suffix=".exr") as tmp:
        with OpenEXR.File(header, channels) as f:
            f.write(str(tmp))
    return path


def read_exr(path) -> dict[str, np.ndarray]:
    """Read a multi-layer EXR into ``{layer: (H, W) or (H, W, C) float32 array}``.

    Single-channel layers come back as (H, W); the others as (H, W, C) with the
    channels in R G B A / X Y Z order (other names sorted).

    Raises
    ------
    FileNotFoundError
        ``path`` does not exist.
    ValueError
        The file is not a readable EXR (the message names the file).
    """
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such EXR file")
    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            raw = {k: np.asarray(v.pixels, dtype=np.float32) for k, v in f.channels().items()}
    except Exception as e:  # OpenEXR raises plain RuntimeError/Exception
        raise ValueError(f"{path}: not a readable EXR file ({str(e).splitlines()[0] if str(e) else e})")
    groups: dict[str, dict[str, np.ndarray]] = {}
    for full, px in raw.items():
        layer, _, ch = full.rpartition(".")
        groups.setdefault(layer, {})[ch] = px
    out = {}
    for layer, chans in groups.items():
        if len(chans) == 1:
            out[layer] = next(iter(chans.values()))
            continue

        def key(c):
            for order in _ORDERS:
                if c in order and set(chans) <= set(order):
                    return (0, order.index(c), c)
            return (1, int(c) if c.isdigit() else 0, c)

        names = sorted(chans, key=key)
        out[layer] = np.stack([chans[c] for c in names], axis=-1)
    return out

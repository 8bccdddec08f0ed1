"""Field files: one ``.npz`` per field, written atomically, validated on load.

Layout (format :data:`FORMAT` version :data:`FORMAT_VERSION`)
------------------------------------------------------------------
``format``      the string ``"npr-mi-field"``
``version``     integer format version
``bbox_min``, ``bbox_max``  (3,) float64
``sigma``       (Z, Y, X) float32
``albedo``      (Z, Y, X, 3) float32, optional
``roughness``   (Z, Y, X) float32, optional
``normal``      (Z, Y, X, 3) float32, optional
``occupancy``   (Zo, Yo, Xo) bool, optional
``meta``        JSON text of ``Field.meta`` (fit config, dataset hash, ...)

Any problem reading a file — missing, truncated, corrupt, not a field file, a
file of another format version, inconsistent arrays — raises
:class:`FieldFileError` (a ``ValueError``) whose one-line message names the file.
"""
from __future__ import annotations

import dataclasses
import json
import zipfile
from pathlib import Path

import numpy as np

from ..utils import atomic_path
from .grid import Field

FORMAT = "npr-mi-field"
FORMAT_VERSION = 1
_GRIDS = ("sigma", "albedo", "roughness", "normal", "occupancy")


class FieldFileError(ValueError):
    """A field file that cannot be read (message: one line naming the file)."""


def _json_default(o):
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return dataclasses.asdict(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "to_dict"):
        return o.to_dict()
    raise TypeError(f"meta: {type(o).__name__} is not JSON-serialisable")


def save_field(field: Field, path, compress: bool = True) -> Path:
    """Write ``field`` to ``path`` (``.npz``) atomically; return the path.

    Parameters
    ----------
    field : Field
    path : str or Path
        Destination; parent folders are created.  A reader never sees a
        half-written file (temporary file, then rename).
    compress : bool
        zip-deflate the arrays (smaller, slower to write).
    """
    if not isinstance(field, Field):
        raise ValueError(f"field: expected a Field, got {type(field).__name__}")
    path = Path(path)
    try:
        meta = json.dumps(field.meta or {}, default=_json_default, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise ValueError(f"meta: cannot be stored in {path}: {e}") from None
    arrays = {"format": np.array(FORMAT), "version": np.array(FORMAT_VERSION, dtype=np.int64),
              "bbox_min": np.asarray(field.bbox_min, np.float64),
              "bbox_max": np.asarray(field.bbox_max, np.float64), "meta": np.array(meta)}
    for name in _GRIDS:
        a = getattr(field, name)
        if a is not None:
            arrays[name] = np.ascontiguousarray(a, dtype=bool if name == "occupancy" else np.float32)
    if field.band is not None:
        b = field.band
        arrays["band_index"] = np.ascontiguousarray(b.index, np.int32)
        arrays["band_shape"] = np.asarray(b.shape, np.int64)
        arrays["band_brick"] = np.array(b.brick, np.int64)
        for k, v in b.grids.items():
            arrays["band_" + k] = np.ascontiguousarray(v, np.float32)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            (np.savez_compressed if compress else np.savez)(fh, **arrays)
    return path


def load_field(path) -> Field:
    """Read a field written by :func:`save_field`.

    Raises
    ------
    FieldFileError
        One line naming the file: missing, truncated or corrupt, not an
        npr-mi field, another format version, or inconsistent arrays.
    """
    path = Path(path)
    if not path.is_file():
        raise FieldFileError(f"field file {path}: no such file")
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            if "format" not in keys or str(z["format"][()]) != FORMAT:
                raise FieldFileError(f"field file {path}: not an npr-mi field file "
                                     f"(no '{FORMAT}' format marker)")
            version = int(z["version"][()]) if "version" in keys else -1
            if version != FORMAT_VERSION:
                raise FieldFileError(f"field file {path}: format version {version}, "
                                     f"this npr-mi reads version {FORMAT_VERSION}")
            missing = [k for k in ("bbox_min", "bbox_max", "sigma") if k not in keys]
            if missing:
                raise FieldFileError(f"field file {path}: missing arrays {', '.join(missing)}")
            data = {k: np.array(z[k]) for k in keys if k in _GRIDS or k.startswith("bbox")}
            band = {k[5:]: np.array(z[k]) for k in keys if k.startswith("band_")}
            meta_txt = str(z["meta"][()]) if "meta" in keys else "{}"
    except FieldFileError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError, TypeError) as e:
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise FieldFileError(f"field file {path}: truncated or corrupt ({msg})") from None
    try:
        meta = json.loads(meta_txt)
        if not isinstance(meta, dict):
            raise ValueError("meta is not a JSON object")
    except RecursionError:
        raise FieldFileError(f"field file {path}: bad meta (nested too deeply)") from None
    except ValueError as e:
        raise FieldFileError(f"field file {path}: bad meta ({e})") from None
    try:
        bnd = None
        if band:
            from .band import BAND_GRIDS, Band

            for k in ("index", "shape", "brick"):
                if k not in band:
                    raise ValueError(f"band: missing array band_{k}")
            bnd = Band(band["index"], tuple(int(n) for n in band["shape"]),
                       {k: v for k, v in band.items() if k in BAND_GRIDS}, int(band["brick"]))
        return Field(data["bbox_min"], data["bbox_max"], data["sigma"], data.get("albedo"),
                     data.get("roughness"), data.get("normal"), data.get("occupancy"), meta, band=bnd)
    except ValueError as e:
        raise FieldFileError(f"field file {path}: {str(e).splitlines()[0]}") from None

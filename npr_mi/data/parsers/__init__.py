"""Dataset readers, one module per on-disk format, behind one :func:`load_dataset`.

========================  ==============================================  ==================
layout                    recognised by (in this order)                   module
========================  ==============================================  ==================
``tensoir``               view folders ``<split>_<NNN>/metadata.json``    :mod:`.tensoir`
``nerf-synthetic``        ``transforms_<split>.json`` (also npr-mi's own) :mod:`.nerf_synthetic`
``nerfstudio``            ``transforms.json``                             :mod:`.nerfstudio`
========================  ==============================================  ==================

Every reader returns a :class:`~npr_mi.data.parsers.common.Dataset` (cameras,
linear RGB + mask-as-alpha images, optional ground truth, lights and meta) and
reports every problem as one :class:`~npr_mi.data.parsers.common.DatasetError`
line naming the file.  Object masks come from the images' alpha, ``mask_path``
images or ``mask_from_background`` (see :mod:`.masks`).
"""
from __future__ import annotations

import re
from pathlib import Path

from .common import Dataset, DatasetError, read_image, read_json, validate_pose  # noqa: F401
from .masks import DEFAULT_TOLERANCE, MaskOptions, parse_color  # noqa: F401

LAYOUTS = ("nerf-synthetic", "nerfstudio", "tensoir")


def detect_layout(root) -> str:
    """The layout of a dataset folder (one of :data:`LAYOUTS`); ``DatasetError`` when none fits."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    from .tensoir import view_folders

    if view_folders(root):   # checked first: these folders carry albedo/normal ground truth
        return "tensoir"
    if any(root.glob("transforms_*.json")):
        return "nerf-synthetic"
    if (root / "transforms.json").exists():
        return "nerfstudio"
    raise DatasetError(f"{root}: not a dataset folder (no transforms_<split>.json, transforms.json "
                       "or TensoIR view folders <split>_*/metadata.json)")


def load_dataset(path, split: str = "train", gt: bool = True, *, mask_from_background=None,
                 tolerance: float = DEFAULT_TOLERANCE, allow_outside_paths: bool = False,
                 require_masks: bool = True, layout: str | None = None) -> Dataset:
    """Read one split of a dataset in any supported layout.

    Parameters
    ----------
    path : str or Path
        The dataset folder.
    split : str
        'train', 'val', 'test', ... (letters, digits, ``_`` and ``-``).
    gt : bool
        Read the ground truth when the dataset has some (npr-mi's EXRs, TensoIR's
        albedo/normal images).
    mask_from_background : str or (3,) floats, optional
        Colour of a plain background as stored in the images (``"1,1,1"``,
        ``"#ffffff"``, ``"white"``): pixels within ``tolerance`` of it are
        background.  For RGB images without alpha or mask files.
    tolerance : float
        Per-channel tolerance of ``mask_from_background`` (stored 0–1 units).
    allow_outside_paths : bool
        Accept absolute paths and ``..`` paths leaving the dataset folder.
    require_masks : bool
        Refuse images without any object mask (default).  False reads them
        with alpha 1, for callers that need only the cameras (e.g. the camera
        path of a render); never for fitting.
    layout : str, optional
        Force a layout instead of detecting it.

    Returns
    -------
    Dataset

    Raises
    ------
    DatasetError (a ValueError)
        A missing, corrupt or incomplete dataset: a bad transforms file, pose,
        intrinsics, image, mask, ``meta.json`` or ``lights.json``, or images
        without any object mask; one line naming the file and frame.
    ValueError
        Invalid arguments (``split``, ``mask_from_background``, ``tolerance``).
    """
    if not isinstance(split, str) or not re.fullmatch(r"[A-Za-z0-9_\-]+", split):
        raise ValueError(f"split: expected a split name (letters, digits, _ or -), got {split!r}")
    opts = MaskOptions.make(mask_from_background, tolerance, allow_outside_paths, require_masks)
    root = Path(path)
    if layout is None:
        layout = detect_layout(root)
    elif layout not in LAYOUTS:
        raise ValueError(f"layout: expected one of {', '.join(LAYOUTS)}, got {layout!r}")
    elif not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    if layout == "nerf-synthetic":
        from .nerf_synthetic import load
    elif layout == "nerfstudio":
        from .nerfstudio import load
    else:
        from .tensoir import load
    try:
        return load(root, split, gt=gt, opts=opts)
    except RecursionError:
        raise DatasetError(f"{root}: a dataset file is nested too deeply to read") from None
    except MemoryError:
        raise DatasetError(f"{root}: the {split} split does not fit in memory") from None

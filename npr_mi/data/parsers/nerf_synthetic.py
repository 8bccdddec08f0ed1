"""NeRF-synthetic / Blender layout, and npr-mi's own datasets (the same layout plus ground truth).

Files read::

    ROOT/transforms_<split>.json   one per split (train, val, test, ...)
    ROOT/<file_path>[.png]         the frames' images (RGBA; RGB with a mask option)
    ROOT/lights.json, meta.json    when present (npr-mi datasets)

``transforms_<split>.json`` keys
    ``camera_angle_x`` (horizontal fov, radians, in (0, π)) or the
    nerfstudio / instant-ngp intrinsics ``fl_x``, ``fl_y``, ``cx``, ``cy``
    (file-wide or per frame, see :func:`~npr_mi.data.parsers.common.frame_camera`);
    optional ``w``, ``h`` (must match the images); ``frames``: a non-empty list
    of ``{"file_path": "./train/r_0"`` (extension optional), ``"transform_matrix"``:
    4×4 camera-to-world (Blender/OpenGL convention), optional ``"mask_path"``,
    and in npr-mi datasets ``"gt"`` (EXR of ground-truth layers) and
    ``"lines"`` (line-map PNGs)``}``.  Other keys (``rotation``, ...) are ignored.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .common import Dataset, DatasetError, read_frame, read_json, read_lights_of, read_meta, safe_path
from .masks import MaskOptions, check_not_all_opaque

#: Ground-truth layers an npr-mi dataset's EXR must hold.
GT_LAYERS = ("albedo", "depth", "normal", "roughness", "mask")


def splits(root: Path) -> list[str]:
    """The split names of a NeRF-synthetic folder (from its ``transforms_<split>.json`` files)."""
    return sorted(p.name[len("transforms_"):-len(".json")] for p in Path(root).glob("transforms_*.json"))


def read_transforms(path: Path) -> dict:
    """``transforms_<split>.json`` checked for its structure; errors name the file and frame."""
    tf = read_json(path, dict, "a JSON object with 'camera_angle_x' and 'frames'")
    if "camera_angle_x" not in tf and "fl_x" not in tf:
        frames = tf.get("frames")
        if not (isinstance(frames, list) and frames and all(isinstance(f, dict) and "fl_x" in f for f in frames)):
            raise DatasetError(f"{path}: missing 'camera_angle_x'")
    frames = tf.get("frames")
    if not isinstance(frames, list) or not frames:
        raise DatasetError(f"{path}: missing or empty 'frames'")
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict) or "file_path" not in fr:
            raise DatasetError(f"{path}: frames[{i}] lacks 'file_path'")
    return tf


def load(root, split: str = "train", gt: bool = True, opts: MaskOptions | None = None) -> Dataset:
    """Read one split of a NeRF-synthetic (or npr-mi) dataset folder.

    Parameters
    ----------
    root : Path
        The dataset folder.
    split : str
        The split (``transforms_<split>.json``).
    gt : bool
        Read npr-mi's ground truth when the frames name it.
    opts : MaskOptions, optional
        Mask source and path policy.

    Returns
    -------
    Dataset
    """
    opts = opts or MaskOptions()
    root = Path(root)
    tf_path = root / f"transforms_{split}.json"
    if not tf_path.exists():
        have = splits(root)
        raise DatasetError(f"{tf_path}: no such file" + (f" (splits here: {', '.join(have)})" if have else ""))
    tf = read_transforms(tf_path)

    images, cams, gts, fps, srcs = [], [], [], [], []
    size = None
    any_gt = False
    first_image = None
    for i, fr in enumerate(tf["frames"]):
        rgba, src, img_path, cam = read_frame(root, tf, tf_path, fr, i, opts, size)
        first_image = first_image or img_path
        if size is None:
            size = rgba.shape[:2]
        cams.append(cam)
        images.append(rgba)
        srcs.append(src)
        fps.append(fr["file_path"])
        g = None
        if gt and fr.get("gt"):
            g = _read_gt(root, fr, rgba.shape[:2], tf_path, i, opts)
            any_gt = True
        gts.append(g)
    if any_gt and any(g is None for g in gts):
        raise DatasetError(f"{tf_path}: some frames have ground truth and others do not")
    images = np.stack(images).astype(np.float32)
    check_not_all_opaque(images, srcs, first_image, tf_path.name, opts.require_masks)

    meta = read_meta(root)
    meta = {**meta, "split": split, "path": str(root),
            "layout": "nerf-synthetic",
            "mask_source": srcs[0]}
    return Dataset(cameras=cams, images=images, gt=gts if any_gt else None,
                   lights=read_lights_of(root, opts), meta=meta, file_paths=fps)


def _read_gt(root: Path, fr: dict, size, tf_path: Path, i: int, opts: MaskOptions) -> dict:
    from npr_mi.images import read_png

    from ..exr import read_exr

    where = f"{tf_path.name} frames[{i}]"
    p = safe_path(root, fr["gt"], f"{where}.gt", opts.allow_outside_paths)
    try:
        layers = read_exr(p)
    except FileNotFoundError:
        raise DatasetError(f"{p}: ground truth of {where} not found") from None
    except (OSError, ValueError) as e:
        raise DatasetError(str(e).splitlines()[0] if str(e) else f"{p}: unreadable ground truth") from None
    for name in GT_LAYERS:
        if name not in layers:
            raise DatasetError(f"{p}: missing layer {name!r}")
    g = {}
    for name, a in layers.items():
        if a.shape[:2] != tuple(size):
            raise DatasetError(f"{p}: layer {name!r} is {a.shape[1]}x{a.shape[0]}, expected {size[1]}x{size[0]}")
        g[name] = np.nan_to_num(a.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    lines = fr.get("lines") or {}
    if not isinstance(lines, dict):
        raise DatasetError(f"{tf_path}: frames[{i}].lines must be an object of line-map paths")
    for t, rel in lines.items():
        lp = safe_path(root, rel, f"{where}.lines.{t}", opts.allow_outside_paths)
        try:
            m = read_png(lp)
        except ValueError:
            raise DatasetError(f"{lp}: line map of {where} missing or unreadable") from None
        if m.ndim == 3:
            m = m[..., 0]
        if m.shape != tuple(size):
            raise DatasetError(f"{lp}: line map is {m.shape[1]}x{m.shape[0]}, expected {size[1]}x{size[0]}")
        g[t] = m > 0.5
    return g

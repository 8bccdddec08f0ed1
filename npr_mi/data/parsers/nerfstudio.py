"""nerfstudio's ``transforms.json`` layout (one file for every split).

Keys read
    ``frames``: list of ``{"file_path", "transform_matrix"`` (4×4 camera-to-world,
    OpenGL convention, as nerfstudio writes it), optional ``"mask_path"`` (grey
    image, 0 = background) and per-frame intrinsics``}``;
    intrinsics file-wide or per frame: ``fl_x``, ``fl_y``, ``cx``, ``cy``, ``w``,
    ``h``, ``camera_model`` (``OPENCV``/``PINHOLE``/``SIMPLE_PINHOLE``; lens
    distortion ``k1``–``k4``, ``p1``, ``p2`` must be 0: undistorted images only);
    ``applied_transform`` (3×4 or 4×4) and ``applied_scale``, kept in
    ``meta`` (the poses are used as written, in the file's world units);
    ``train_filenames`` / ``val_filenames`` / ``test_filenames``: the split's
    frames by ``file_path``.

Splits
    With ``<split>_filenames`` present, the frames listed there (``test`` falls
    back on ``val_filenames`` and vice versa).  Otherwise the frames, sorted by
    ``file_path``, are split deterministically: ``ceil(0.9 n)`` training frames
    evenly spaced over the sequence (always the first and last), the rest
    ``val``/``test``; ``all`` gives every frame.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from .common import (Dataset, DatasetError, _short, number, read_frame, read_json, read_lights_of,
                     read_meta)
from .masks import MaskOptions, check_not_all_opaque

TRAIN_FRACTION = 0.9
SPLITS = ("train", "val", "test", "all")


def _norm(p: str) -> str:
    return os.path.normpath(p.replace("\\", "/"))


def split_indices(file_paths: list, split: str, tf: dict, where: str) -> list[int]:
    """Indices of the frames of ``split`` (see the module docstring)."""
    if split not in SPLITS:
        raise DatasetError(f"{where}: no split {split!r} (nerfstudio datasets have {', '.join(SPLITS)})")
    n = len(file_paths)
    if split == "all":
        return list(range(n))
    keys = [f"{split}_filenames"] + (["val_filenames", "test_filenames"] if split != "train" else [])
    key = next((k for k in keys if k in tf), None)
    if key is not None:
        names = tf[key]
        if not isinstance(names, list) or not all(isinstance(x, str) for x in names):
            raise DatasetError(f"{where}: {key} must be a list of file paths, got {_short(names)}")
        index = {_norm(p): i for i, p in enumerate(file_paths)}
        out = []
        for x in names:
            if _norm(x) not in index:
                raise DatasetError(f"{where}: {key} names {x!r}, which is no frame's file_path")
            out.append(index[_norm(x)])
        if not out:
            raise DatasetError(f"{where}: {key} is empty")
        return sorted(set(out))
    n_train = math.ceil(TRAIN_FRACTION * n)
    train = sorted(set(np.linspace(0, n - 1, n_train).round().astype(int).tolist()))
    if split == "train":
        return train
    rest = [i for i in range(n) if i not in set(train)]
    if not rest:
        raise DatasetError(f"{where}: {n} frame(s) leave none for the {split!r} split "
                           "(give val_filenames/test_filenames, or load split 'all')")
    return rest


def _matrix_meta(tf: dict, key: str, where: str):
    m = tf[key]
    try:
        a = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        a = None
    if a is None or a.shape not in ((3, 4), (4, 4)) or not np.all(np.isfinite(a)):
        raise DatasetError(f"{where}: {key} must be a finite 3x4 or 4x4 matrix, got {_short(m)}")
    if a.shape == (3, 4):
        a = np.vstack([a, [0.0, 0.0, 0.0, 1.0]])
    return a.tolist()


def load(root, split: str = "train", gt: bool = True, opts: MaskOptions | None = None) -> Dataset:
    """Read one split of a nerfstudio dataset folder (``transforms.json``).

    Parameters
    ----------
    root : Path
        The dataset folder.
    split : str
        ``train``, ``val``, ``test`` or ``all``.
    gt : bool
        Unused (nerfstudio datasets have no ground truth); kept for the common signature.
    opts : MaskOptions, optional
        Mask source and path policy.

    Returns
    -------
    Dataset
    """
    opts = opts or MaskOptions()
    root = Path(root)
    tf_path = root / "transforms.json"
    tf = read_json(tf_path, dict, "a JSON object with 'frames'")
    frames = tf.get("frames")
    if not isinstance(frames, list) or not frames:
        raise DatasetError(f"{tf_path}: missing or empty 'frames'")
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict) or "file_path" not in fr:
            raise DatasetError(f"{tf_path}: frames[{i}] lacks 'file_path'")
        if not isinstance(fr["file_path"], str):
            raise DatasetError(f"{tf_path}: frames[{i}].file_path must be a non-empty string, "
                               f"got {_short(fr['file_path'])}")
    order = sorted(range(len(frames)), key=lambda i: frames[i]["file_path"])
    chosen = split_indices([frames[i]["file_path"] for i in order], split, tf, str(tf_path))

    images, cams, fps, srcs = [], [], [], []
    first_image = None
    for j in chosen:
        i = order[j]
        fr = frames[i]
        rgba, src, img_path, cam = read_frame(root, tf, tf_path, fr, i, opts)
        first_image = first_image or img_path
        cams.append(cam)
        if images and rgba.shape != images[0].shape:
            raise DatasetError(f"{img_path}: image is {rgba.shape[1]}x{rgba.shape[0]}, expected "
                               f"{images[0].shape[1]}x{images[0].shape[0]} like the rest of the {split!r} split")
        images.append(rgba)
        srcs.append(src)
        fps.append(fr["file_path"])
    images = np.stack(images).astype(np.float32)
    check_not_all_opaque(images, srcs, first_image, f"{tf_path.name} ({split!r} split)", opts.require_masks)

    meta = read_meta(root)
    for key in ("applied_transform",):
        if key in tf:
            meta[key] = _matrix_meta(tf, key, str(tf_path))
    if "applied_scale" in tf:
        meta["applied_scale"] = number(tf["applied_scale"], f"{tf_path}: applied_scale", lo=0.0)
    meta = {**meta, "split": split, "path": str(root), "layout": "nerfstudio", "mask_source": srcs[0]}
    return Dataset(cameras=cams, images=images, gt=None, lights=read_lights_of(root, opts), meta=meta,
                   file_paths=fps)

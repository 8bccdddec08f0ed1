"""TensoIR's synthetic layout (after NeRFactor's): one folder per view.

Files read::

    ROOT/<split>_<NNN>/metadata.json   camera of the view
    ROOT/<split>_<NNN>/rgba.png        the view (RGBA, sRGB); rgba_<light>.png with ``light``
    ROOT/<split>_<NNN>/albedo.png      ground-truth albedo (RGBA, *linear* 8-bit values)
    ROOT/<split>_<NNN>/normal.png      ground-truth world-space normal, (n + 1) / 2, alpha = object

``metadata.json`` keys
    ``imw``, ``imh`` (image size), ``cam_angle_x`` (horizontal fov, radians),
    ``cam_transform_mat`` (the 4×4 camera-to-world matrix in the Blender
    convention, row-major, as a string of 16 comma-separated numbers or a
    list).  Views are sorted by folder name.

Ground truth (``gt``) per view: ``albedo`` (linear, 0 off the object),
``normal`` (unit, turned towards the camera, 0 off the object) and ``mask``
(1 where the image's alpha > 0.5) — what :func:`npr_mi.eval.evaluate` scores;
there is no depth.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .common import (Dataset, DatasetError, _short, frame_camera, number, positive_int, read_json,
                     read_lights_of, read_meta, read_pixels, validate_pose)
from .masks import MaskOptions, check_not_all_opaque, compose_rgba

_VIEW = re.compile(r"^([A-Za-z0-9-]+)_(\d+)$")


def view_folders(root, split: str | None = None) -> list[Path]:
    """View folders ``<split>_<NNN>/`` holding a ``metadata.json`` (any split when None), sorted."""
    out = []
    try:
        entries = list(Path(root).iterdir())
    except OSError:
        return []
    for d in entries:
        m = _VIEW.match(d.name)
        if m and (split is None or m.group(1) == split) and (d / "metadata.json").is_file():
            out.append(d)
    return sorted(out, key=lambda d: (len(d.name), d.name))


def _pose(value, where: str) -> np.ndarray:
    if isinstance(value, str):
        try:
            value = [float(x) for x in value.split(",")]
        except ValueError:
            raise DatasetError(f"{where} must be 16 comma-separated numbers, got {_short(value)}") from None
    a = None
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        pass
    if a is not None and a.size == 16 and a.ndim in (1, 2):
        value = a.reshape(4, 4)
    return validate_pose(value, where)


def _gt(d: Path, rgba: np.ndarray, cam, where: str) -> dict:
    size = rgba.shape[:2]
    out = {}
    for name in ("albedo", "normal"):
        p = d / f"{name}.png"
        x, has_alpha, _ = read_pixels(p)
        if x.shape[:2] != size:
            raise DatasetError(f"{p}: is {x.shape[1]}x{x.shape[0]}, expected {size[1]}x{size[0]} ({where})")
        a = x[..., 3] if has_alpha else rgba[..., 3]
        on = a > 0.5
        if name == "albedo":
            out["albedo"] = np.where(on[..., None], x[..., :3], 0.0).astype(np.float32)
        else:
            n = 2.0 * x[..., :3].astype(np.float64) - 1.0
            ln = np.linalg.norm(n, axis=-1, keepdims=True)
            on &= ln[..., 0] > 1e-3
            n = np.where(on[..., None], n / np.maximum(ln, 1e-12), 0.0)
            _, dirs = cam.rays()
            flip = np.sum(n * dirs, axis=-1, keepdims=True) > 0
            out["normal"] = np.where(flip, -n, n).astype(np.float32)
    out["mask"] = (rgba[..., 3] > 0.5).astype(np.float32)
    return out


def load(root, split: str = "train", gt: bool = True, opts: MaskOptions | None = None,
         light: str | None = None) -> Dataset:
    """Read one split of a TensoIR synthetic dataset folder.

    Parameters
    ----------
    root : Path
        The dataset folder.
    split : str
        The prefix of the view folders (``train``, ``test``).
    gt : bool
        Read ``albedo.png`` and ``normal.png`` when every view has them.
    opts : MaskOptions, optional
        Mask source and path policy.
    light : str, optional
        Read ``rgba_<light>.png`` (one of the relit images) instead of ``rgba.png``.

    Returns
    -------
    Dataset
    """
    opts = opts or MaskOptions()
    root = Path(root)
    views = view_folders(root, split)
    if not views:
        have = sorted({_VIEW.match(d.name).group(1) for d in view_folders(root)})
        raise DatasetError(f"{root}: no TensoIR view folders {split}_*/metadata.json"
                           + (f" (splits here: {', '.join(have)})" if have else ""))
    name = "rgba.png" if light is None else f"rgba_{light}.png"
    images, cams, gts, fps, srcs = [], [], [], [], []
    has_gt = gt and all((d / "albedo.png").is_file() and (d / "normal.png").is_file() for d in views)
    for d in views:
        mp = d / "metadata.json"
        md = read_json(mp, dict, "a JSON object with 'cam_transform_mat' and 'cam_angle_x'")
        for k in ("cam_transform_mat", "cam_angle_x"):
            if k not in md:
                raise DatasetError(f"{mp}: missing {k!r}")
        c2w = _pose(md["cam_transform_mat"], f"{mp}: cam_transform_mat")
        fov = number(md["cam_angle_x"], f"{mp}: cam_angle_x", lo=0.0, hi=np.pi)
        img_path = d / name
        if not img_path.is_file():
            raise DatasetError(f"{img_path}: image of view {d.name} not found")
        x, has_alpha, linear = read_pixels(img_path)
        size = x.shape[:2]
        for k, n in (("imw", size[1]), ("imh", size[0])):
            if k in md and positive_int(md[k], f"{mp}: {k}") != n:
                raise DatasetError(f"{img_path}: image is {size[1]}x{size[0]}, but {mp.name} says "
                                   f"{k} = {md[k]}")
        if images and size != images[0].shape[:2]:
            raise DatasetError(f"{img_path}: image is {size[1]}x{size[0]}, expected "
                               f"{images[0].shape[1]}x{images[0].shape[0]} like the rest of the split")
        rgba, src = compose_rgba(x, has_alpha, linear, None, opts, img_path, f"view {d.name}")
        cam = frame_camera({"camera_angle_x": fov}, {}, c2w, size, str(mp), str(mp), img_path)
        images.append(rgba)
        cams.append(cam)
        srcs.append(src)
        fps.append(f"{d.name}/{name}")
        if has_gt:
            gts.append(_gt(d, rgba, cam, f"view {d.name}"))
    images = np.stack(images).astype(np.float32)
    check_not_all_opaque(images, srcs, views[0] / name, f"the {split!r} views", opts.require_masks)
    meta = {**read_meta(root), "split": split, "path": str(root), "layout": "tensoir", "mask_source": srcs[0]}
    return Dataset(cameras=cams, images=images, gt=gts if has_gt else None, lights=read_lights_of(root, opts),
                   meta=meta, file_paths=fps)

"""A plain NeRF-synthetic copy of a dataset: what a user's dataset holds, and nothing more.

:func:`plain_copy` copies ``transforms_<split>.json`` (only ``camera_angle_x`` and, per frame,
``file_path`` and ``transform_matrix``) and the RGBA PNG of every frame; no ground truth, no
line maps, no ``meta.json`` (so no box hint and no material table) and, unless asked, no
``lights.json``.  Fitting such a copy and evaluating the fit against the original dataset
measures what a fit does on data npr-mi did not make.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

#: The splits copied when they exist.
PLAIN_SPLITS = ("train", "val", "test")


def _frame_png(src: Path, file_path, where: str) -> Path:
    if not isinstance(file_path, str) or not file_path:
        raise ValueError(f"{where}: file_path: expected a relative image path, got {file_path!r}")
    rel = Path(file_path)
    if rel.is_absolute() or ".." in rel.parts:
        raise ValueError(f"{where}: file_path {file_path!r} leaves the dataset folder")
    p = src / rel
    p = p if p.suffix.lower() == ".png" else p.with_name(p.name + ".png")
    if not p.is_file():
        raise ValueError(f"{where}: no image {p}")
    return p


def plain_copy(src, dst, lights: bool = False) -> Path:
    """Copy dataset ``src`` into the new folder ``dst`` as a plain NeRF-synthetic dataset.

    Parameters
    ----------
    src : str or Path
        A dataset folder (``transforms_train.json`` and RGBA PNGs; any extra files are ignored).
    dst : str or Path
        The copy; it must not exist or be an empty folder.  It is written into a temporary
        folder next to it and renamed at the end, so an error leaves nothing behind.
    lights : bool
        Also copy ``lights.json`` and the environment maps it names (a copy with known lights).

    Returns
    -------
    Path
        ``dst``.

    Raises
    ------
    FileNotFoundError
        ``src`` has no ``transforms_train.json``.
    ValueError
        ``dst`` is not empty or is inside ``src``, a transforms file is not valid, a frame's
        image is missing, or ``lights`` is set and ``src`` has no ``lights.json``.  The message
        names the file.
    """
    from npr_mi.utils import raise_if_interrupted, remove_stale_temporaries, temp_prefix

    src, dst = Path(src), Path(dst)
    if not (src / "transforms_train.json").is_file():
        raise FileNotFoundError(f"{src}: no transforms_train.json (not a dataset folder)")
    if dst.exists() and (not dst.is_dir() or any(dst.iterdir())):
        raise ValueError(f"{dst}: exists and is not an empty folder")
    rs, rd = src.resolve(), dst.resolve()
    if rd == rs or rs in rd.parents:
        raise ValueError(f"{dst}: lies inside the source dataset {src}")
    if lights and not (src / "lights.json").is_file():
        raise ValueError(f"{src / 'lights.json'}: no such file (lights=True)")
    dst.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(dst)
    tmp = Path(tempfile.mkdtemp(prefix=temp_prefix(dst), dir=dst.parent))
    try:
        for split in PLAIN_SPLITS:
            tf = src / f"transforms_{split}.json"
            if not tf.is_file():
                continue
            try:
                d = json.loads(tf.read_text())
                frames_in = d["frames"]
                out = {"camera_angle_x": float(d["camera_angle_x"]), "frames": []}
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise ValueError(f"{tf}: not a valid transforms file ({e})") from None
            for i, fr in enumerate(frames_in):
                where = f"{tf}: frames[{i}]"
                if not isinstance(fr, dict) or "transform_matrix" not in fr:
                    raise ValueError(f"{where}: expected an object with file_path and transform_matrix")
                png = _frame_png(src, fr.get("file_path"), where)
                rel = png.relative_to(src)
                (tmp / rel.parent).mkdir(parents=True, exist_ok=True)
                shutil.copyfile(png, tmp / rel)
                out["frames"].append({"file_path": fr["file_path"], "transform_matrix": fr["transform_matrix"]})
            (tmp / tf.name).write_text(json.dumps(out, indent=2, allow_nan=False) + "\n")
        if lights:
            from .lights import read_lights

            shutil.copyfile(src / "lights.json", tmp / "lights.json")
            for light in read_lights(src / "lights.json"):
                name = light.get("filename") if light.get("type") == "envmap" else None
                if name:
                    if Path(name).is_absolute() or ".." in Path(name).parts or not (src / name).is_file():
                        raise ValueError(f"{src / 'lights.json'}: envmap file {name!r} is not in the dataset")
                    (tmp / name).parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(src / name, tmp / name)
        umask = os.umask(0)
        os.umask(umask)
        for dirpath, dirnames, filenames in os.walk(tmp):
            os.chmod(dirpath, 0o777 & ~umask)
            for f in filenames:
                os.chmod(os.path.join(dirpath, f), 0o666 & ~umask)
        raise_if_interrupted()
        if dst.exists():
            dst.rmdir()
        os.replace(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return dst

"""Multi-view datasets in the NeRF-synthetic layout, with ground truth.

:func:`make_dataset` renders a Mitsuba scene into a folder; :func:`load_dataset`
reads it back — and reads any plain NeRF-synthetic / Blender dataset (RGBA
images, no ground truth, any resolution).

Layout written by :func:`make_dataset`::

    OUT/
      transforms_train.json    transforms_test.json
      train/r_0.png            RGBA, 8-bit sRGB colour, *straight* alpha
      train/r_0_gt.exr         ground-truth AOVs (multi-layer EXR, linear)
      train/r_0_silhouette.png train/r_0_crease.png train/r_0_border.png
      test/...                 the same for the test orbit
      lights.json              the scene's emitters (see :mod:`npr_mi.data.lights`)
      meta.json                scene name, bbox, materials, settings
      envmap.exr               only when the scene has an environment map

``transforms_<split>.json`` (NeRF keys first, ours after them)
    ``camera_angle_x``: horizontal field of view in radians;
    ``w``, ``h``: image size;
    ``frames``: list of ``{"file_path": "./train/r_0"`` (no extension, as in
    NeRF), ``"transform_matrix"``: 4×4 camera-to-world in the Blender/OpenGL
    convention (camera looks down −z, +y up), ``"gt": "./train/r_0_gt.exr"``,
    ``"lines": {"silhouette": "./train/r_0_silhouette.png", ...}}``.

``r_<i>_gt.exr`` layers (see :mod:`npr_mi.data.exr` for channel names)
    ``albedo`` (RGB, ``bsdf.eval_diffuse_reflectance``), ``depth`` (Y,
    distance along the ray), ``normal`` (XYZ, unit world-space shading normal
    turned towards the camera), ``roughness`` (Y, perceptual roughness, see
    :mod:`npr_mi.data.groundtruth`), ``mask`` (Y, 1 on the object), ``line_depth``
    (Y, distance to the visible line point in line pixels).  All are sampled
    by one ray through each pixel centre; background pixels are 0.

Line PNGs
    8-bit grey, 255 on the 1-pixel line, 0 elsewhere (from
    :func:`npr_mi.data.gt_lines.mesh_lines`).

``meta.json``
    ``format`` ("npr-mi-dataset"), ``version``, ``scene`` (name), ``scene_file``,
    ``scene_sha256``, ``bbox`` ([[min xyz], [max xyz]] of the scene's shapes),
    ``all_diffuse`` (bool), ``materials`` (per shape: ``shape``, ``bsdf``,
    ``roughness``, ``diffuse``), ``background`` ("transparent": emitters are
    hidden from camera rays, background pixels have alpha 0 and colour 0),
    ``settings`` (the :class:`DatasetConfig`), ``integrator`` (``path`` with
    ``max_depth``, ``hide_emitters``, ``rfilter``, ``sampler`` and ``spp_used``,
    the sample count after rounding for the sampler), ``splits`` (view
    counts), ``line_types``.

Train cameras lie on a Fibonacci sphere (seeded rotation,
:func:`~npr_mi.data.cameras.sphere_cameras`); test cameras are consecutive
frames of an orbit (:func:`~npr_mi.data.cameras.orbit_cameras`), for flicker.
Rendering is seeded per view, so the same settings give the same files.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from npr_mi.utils import atomic_path, progress

from .cameras import Camera, orbit_cameras, sphere_cameras

FORMAT = "npr-mi-dataset"
VERSION = 1
SPLITS = ("train", "test")
LINE_TYPES = ("silhouette", "crease", "border")
GT_LAYERS = ("albedo", "depth", "normal", "roughness", "mask")


class DatasetError(ValueError):
    """A dataset folder or file that cannot be read; the message names it."""


def scenes_dir() -> Path:
    """The ``scenes/`` folder shipped with npr-mi."""
    return Path(__file__).resolve().parents[2] / "scenes"


def default_scene() -> Path:
    """The default scene, ``scenes/spot.xml``."""
    return scenes_dir() / "spot.xml"


# ---------------------------------------------------------------- config ---
@dataclass
class DatasetConfig:
    """How a dataset is rendered.

    Parameters
    ----------
    views : int
        Training views (>= 1), spread over the sphere.
    test_views : int
        Test views (>= 1), consecutive frames of an orbit.
    res : int
        Image width and height in pixels (>= 8).
    spp : int
        Path-tracing samples per pixel (>= 1), rounded to the nearest square for
        the stratified sampler (128 -> 121, see :class:`~npr_mi.data.groundtruth.ViewRenderer`).
    seed : int
        Seeds the camera placement and the renders (>= 0).
    max_depth : int
        Path length of the path tracer (3: direct light and one indirect bounce).
    radius : float
        Camera distance from the origin.
    fov_deg : float
        Horizontal field of view in degrees.
    elevation_deg : float
        Elevation of the test orbit.
    crease_deg : float
        Crease threshold of the ground-truth lines.
    """

    views: int = 48
    test_views: int = 16
    res: int = 256
    spp: int = 128
    seed: int = 0
    max_depth: int = 3
    radius: float = 4.5
    fov_deg: float = 45.0
    elevation_deg: float = 20.0
    crease_deg: float = 30.0

    def validate(self) -> "DatasetConfig":
        """Raise ``ValueError`` naming the first invalid field (as its ``--option``)."""
        lows = {"views": 1, "test_views": 1, "res": 8, "spp": 1, "seed": 0, "max_depth": 1}
        for f in fields(self):
            v = getattr(self, f.name)
            opt = "--" + f.name.replace("_", "-")
            if f.name in lows:
                if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                    raise ValueError(f"{opt}: expected an integer, got {v!r}")
                if v < lows[f.name]:
                    raise ValueError(f"{opt}: must be >= {lows[f.name]}, got {v}")
            elif not np.isfinite(float(v)):
                raise ValueError(f"{opt}: must be finite, got {v}")
        if self.radius <= 0:
            raise ValueError(f"--radius: must be > 0, got {self.radius}")
        if not 0 < self.fov_deg < 180:
            raise ValueError(f"--fov-deg: must lie in (0, 180), got {self.fov_deg}")
        if not 0 <= self.crease_deg < 180:
            raise ValueError(f"--crease-deg: must lie in [0, 180), got {self.crease_deg}")
        return self

    def cameras(self, split: str) -> list[Camera]:
        """The cameras of ``split`` ('train' or 'test')."""
        fov = np.radians(self.fov_deg)
        if split == "train":
            return sphere_cameras(self.views, self.radius, fov, self.res, seed=self.seed)
        if split == "test":
            return orbit_cameras(self.test_views, self.radius, fov, self.res, elevation_deg=self.elevation_deg)
        raise ValueError(f"split: expected 'train' or 'test', got {split!r}")


# ---------------------------------------------------------------- images ---
def _encode_srgb8(rgb: np.ndarray) -> np.ndarray:
    import colour

    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64)), 0.0, 1.0)
    return np.round(np.asarray(colour.cctf_encoding(x, function="sRGB")) * 255.0).astype(np.uint8)


def _decode_srgb(x: np.ndarray) -> np.ndarray:
    import colour

    return np.asarray(colour.cctf_decoding(np.asarray(x, dtype=np.float64), function="sRGB"), dtype=np.float32)


def write_rgba_png(path, rgba: np.ndarray) -> Path:
    """Write linear RGB + straight alpha (H, W, 4) as an 8-bit sRGB RGBA PNG (atomically)."""
    import imageio.v3 as iio

    rgba = np.asarray(rgba, dtype=np.float32)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"rgba: expected (H, W, 4), got {rgba.shape}")
    out = np.empty(rgba.shape, dtype=np.uint8)
    out[..., :3] = _encode_srgb8(rgba[..., :3])
    out[..., 3] = np.round(np.clip(np.nan_to_num(rgba[..., 3]), 0, 1) * 255.0).astype(np.uint8)
    with atomic_path(path, suffix=".png") as tmp:
        iio.imwrite(tmp, out, extension=".png")
    return Path(path)


def read_image(path) -> np.ndarray:
    """Read an 8/16-bit sRGB PNG/JPEG (or a linear EXR) as (H, W, 4) float32 linear RGB + straight alpha.

    Images without alpha get alpha 1; grey images are expanded to RGB.
    """
    import imageio.v3 as iio

    path = Path(path)
    if path.suffix.lower() == ".exr":
        from .exr import read_exr

        layers = read_exr(path)
        img = layers.get("", next(iter(layers.values())))
        img = np.asarray(img, dtype=np.float32)
        if img.ndim == 2:
            img = img[..., None]
        if img.shape[2] == 1:
            img = np.repeat(img, 3, axis=2)
        if img.shape[2] == 3:
            img = np.concatenate([img, np.ones_like(img[..., :1])], axis=2)
        return img[..., :4]
    try:
        raw = iio.imread(path)
    except Exception as e:
        raise DatasetError(f"{path}: not a readable image ({str(e).splitlines()[0] if str(e) else type(e).__name__})")
    if raw.ndim == 2:
        raw = raw[..., None]
    if raw.ndim != 3:
        raise DatasetError(f"{path}: unexpected image shape {raw.shape}")
    scale = 65535.0 if raw.dtype == np.uint16 else 255.0 if raw.dtype == np.uint8 else 1.0
    x = raw.astype(np.float32) / scale
    if x.shape[2] in (1, 2):
        x = np.concatenate([np.repeat(x[..., :1], 3, axis=2), x[..., 1:]], axis=2)
    rgb = _decode_srgb(x[..., :3])
    a = x[..., 3] if x.shape[2] >= 4 else np.ones(x.shape[:2], dtype=np.float32)
    return np.concatenate([rgb, a[..., None]], axis=2).astype(np.float32)


def _write_mask_png(path, m: np.ndarray) -> None:
    import imageio.v3 as iio

    with atomic_path(path, suffix=".png") as tmp:
        iio.imwrite(tmp, (np.asarray(m) > 0).astype(np.uint8) * 255, extension=".png")


# ---------------------------------------------------------------- writing ---
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _view_seed(seed: int, split: str, i: int) -> int:
    return (seed * 1_000_003 + (0 if split == "train" else 500_009) + i) % (2 ** 31)


def _write_json(path: Path, obj) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=2) + "\n")


def _publish_permissions(root: Path) -> None:
    """Temp files/dirs are private (0600/0700); give the finished dataset the usual modes."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(root, 0o777 & ~umask)
    for dirpath, dirnames, filenames in os.walk(root):
        for d in dirnames:
            os.chmod(os.path.join(dirpath, d), 0o777 & ~umask)
        for f in filenames:
            os.chmod(os.path.join(dirpath, f), 0o666 & ~umask)


def _prepare_out(out: Path, overwrite: bool) -> Path:
    """Check ``out`` and create the temporary folder next to it; errors name ``out``."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise ValueError(f"{out}: exists and is not empty (pass --overwrite to replace it)")
    anc = out.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise ValueError(f"{out}: cannot write the dataset here ({anc} is not a directory)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    except OSError as e:
        raise ValueError(f"{out}: cannot write the dataset here ({e.strerror or e})") from None
    return tmp


def _commit(tmp: Path, out: Path) -> None:
    """Move the finished temporary folder onto ``out`` (replacing an old one)."""
    _publish_permissions(tmp)
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def make_dataset(scene_path, out, config: DatasetConfig | None = None, overwrite: bool = False,
                 lines: bool = True) -> Path:
    """Render ``scene_path`` into a dataset folder ``out`` (layout in the module docstring).

    The dataset is written into a temporary folder next to ``out`` and
    renamed onto it at the end: on any error nothing is left behind.

    Parameters
    ----------
    scene_path : str or Path
        Mitsuba XML scene with at least one shape.
    out : str or Path
        Output folder; it must not exist, be empty, or ``overwrite`` must be set.
    config : DatasetConfig, optional
        Views, resolution, samples, seed... (defaults: 48 + 16 views, 256², 128 spp).
    overwrite : bool
        Replace a non-empty ``out``.
    lines : bool
        Also write the ground-truth line maps.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    FileNotFoundError
        The scene file does not exist.
    ValueError
        Invalid settings, a scene Mitsuba rejects or without shapes, or an
        ``out`` that cannot be written; the message names the argument or file.
    """
    from .exr import write_exr
    from .lights import scene_lights, write_lights
    from .groundtruth import ViewRenderer, load_scene, material_table, render_gt

    config = (config or DatasetConfig()).validate()
    scene_path = Path(scene_path)
    if not scene_path.is_file():
        raise FileNotFoundError(f"{scene_path}: no such scene file")
    out = Path(out)
    tmp = _prepare_out(out, overwrite)
    try:
        scene = load_scene(scene_path)
        if lines:
            from npr_mi.data.gt_lines import mesh_lines
        materials = material_table(scene)
        lights = scene_lights(scene, out_dir=tmp, scene_dir=scene_path.parent)
        write_lights(tmp / "lights.json", lights)
        renderer = ViewRenderer(scene, spp=config.spp, max_depth=config.max_depth)

        cams = {s: config.cameras(s) for s in SPLITS}
        bar = progress(total=sum(len(c) for c in cams.values()), desc=f"dataset {scene_path.stem}", unit="view")
        for split in SPLITS:
            (tmp / split).mkdir()
            frames = []
            for i, cam in enumerate(cams[split]):
                stem = f"{split}/r_{i}"
                rgba = renderer.render(cam, seed=_view_seed(config.seed, split, i))
                write_rgba_png(tmp / f"{stem}.png", rgba)
                gt = render_gt(scene, cam, materials)
                frame = {"file_path": f"./{stem}", "transform_matrix": cam.c2w.tolist(), "gt": f"./{stem}_gt.exr"}
                if lines:
                    lm = mesh_lines(scene, cam, crease_deg=config.crease_deg)
                    frame["lines"] = {}
                    for t in LINE_TYPES:
                        _write_mask_png(tmp / f"{stem}_{t}.png", lm[t])
                        frame["lines"][t] = f"./{stem}_{t}.png"
                    if "depth" in lm:
                        gt["line_depth"] = np.nan_to_num(np.asarray(lm["depth"], dtype=np.float32), nan=0.0)
                write_exr(tmp / f"{stem}_gt.exr", gt)
                frames.append(frame)
                bar.update(1)
            _write_json(tmp / f"transforms_{split}.json", {
                "camera_angle_x": float(np.radians(config.fov_deg)), "w": config.res, "h": config.res,
                "frames": frames})
        bar.close()

        bb = scene.bbox()
        meta = {
            "format": FORMAT, "version": VERSION, "scene": scene_path.stem,
            "scene_file": str(scene_path.resolve()), "scene_sha256": _sha256(scene_path),
            "bbox": [[float(x) for x in bb.min], [float(x) for x in bb.max]],
            "all_diffuse": all(m["diffuse"] for m in materials),
            "materials": [{k: v for k, v in m.items() if k != "index"} for m in materials],
            "background": "transparent",
            "settings": asdict(config),
            "integrator": {"type": "path", "max_depth": config.max_depth, "hide_emitters": True,
                           "rfilter": "box", "sampler": renderer.sampler, "spp_used": renderer.spp_used},
            "splits": {s: len(cams[s]) for s in SPLITS},
            "line_types": list(LINE_TYPES) if lines else [],
        }
        _write_json(tmp / "meta.json", meta)
        _commit(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def dataset_matches(path, scene_path, config: DatasetConfig) -> bool:
    """True when ``path`` holds a complete dataset of ``scene_path`` made with ``config``."""
    path = Path(path)
    try:
        meta = json.loads((path / "meta.json").read_text())
        ok = (meta.get("format") == FORMAT and meta.get("version") == VERSION
              and meta.get("scene_sha256") == _sha256(Path(scene_path))
              and meta.get("settings") == asdict(config))
        return bool(ok) and all((path / f"transforms_{s}.json").is_file() for s in SPLITS)
    except (OSError, ValueError):
        return False


# ---------------------------------------------------------------- reading ---
@dataclass
class Dataset:
    """One split of a dataset.

    Attributes
    ----------
    cameras : list of Camera
    images : (N, H, W, 4) float32
        Linear RGB and straight alpha.
    gt : list of dict or None
        Per view ``albedo`` (H, W, 3), ``depth``, ``normal`` (H, W, 3),
        ``roughness``, ``mask`` (H, W) float32, ``line_depth`` when present,
        and the line maps ``silhouette``, ``crease``, ``border`` (H, W) bool;
        None for a dataset without ground truth.
    lights : list of dict or None
        ``lights.json`` (see :mod:`npr_mi.data.lights`), None when absent.
    meta : dict
        ``meta.json`` (empty for a plain NeRF dataset), plus ``split`` and ``path``.
    file_paths : list of str
        The frames' ``file_path`` entries.
    """

    cameras: list
    images: np.ndarray
    gt: list | None
    lights: list | None
    meta: dict
    file_paths: list = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.cameras)

    @property
    def height(self) -> int:
        return int(self.images.shape[1])

    @property
    def width(self) -> int:
        return int(self.images.shape[2])

    def gt_stack(self, name: str) -> np.ndarray:
        """Ground-truth layer ``name`` of every view stacked: (N, H, W[, C])."""
        if self.gt is None:
            raise ValueError("gt: this dataset has no ground truth")
        if name not in self.gt[0]:
            raise ValueError(f"name: no ground-truth layer {name!r} (have {sorted(self.gt[0])})")
        return np.stack([g[name] for g in self.gt])


def _resolve(root: Path, rel: str, exts=(".png",)) -> Path:
    p = root / rel
    if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff") and p.is_file():
        return p
    for e in exts + (".png", ".jpg", ".jpeg", ".exr"):
        q = p.with_name(p.name + e)
        if q.is_file():
            return q
    return p if p.suffix else p.with_name(p.name + exts[0])


def _read_transforms(path: Path) -> dict:
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    try:
        tf = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not valid JSON (not UTF-8 text)") from None
    if not isinstance(tf, dict):
        raise DatasetError(f"{path}: expected a JSON object with 'camera_angle_x' and 'frames'")
    if "camera_angle_x" not in tf and not ("fl_x" in tf and "w" in tf):
        raise DatasetError(f"{path}: missing 'camera_angle_x'")
    frames = tf.get("frames")
    if not isinstance(frames, list) or not frames:
        raise DatasetError(f"{path}: missing or empty 'frames'")
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict) or "file_path" not in fr:
            raise DatasetError(f"{path}: frames[{i}] lacks 'file_path'")
        m = fr.get("transform_matrix")
        try:
            ok = np.asarray(m, dtype=np.float64).shape == (4, 4) and np.all(np.isfinite(m))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise DatasetError(f"{path}: frames[{i}].transform_matrix is not a finite 4x4 matrix")
    return tf


def load_dataset(path, split: str = "train", gt: bool = True) -> Dataset:
    """Read one split of an npr-mi dataset or of a plain NeRF-synthetic / Blender dataset.

    Parameters
    ----------
    path : str or Path
        The dataset folder (holding ``transforms_<split>.json``).
    split : str
        'train', 'test', 'val', ...
    gt : bool
        Read the ground truth when present.

    Returns
    -------
    Dataset

    Raises
    ------
    DatasetError (a ValueError)
        A missing, corrupt or incomplete ``transforms_<split>.json``, a
        missing or unreadable image, images of differing sizes or of a size
        other than the json's ``w``/``h``; the message names the file.
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: no such dataset folder")
    if not isinstance(split, str) or not split:
        raise ValueError(f"split: expected a split name, got {split!r}")
    tf_path = root / f"transforms_{split}.json"
    tf = _read_transforms(tf_path)

    images, cams, gts, fps = [], [], [], []
    size = (int(tf["h"]), int(tf["w"])) if "w" in tf and "h" in tf else None
    any_gt = False
    for i, fr in enumerate(tf["frames"]):
        img_path = _resolve(root, fr["file_path"])
        if not img_path.is_file():
            raise DatasetError(f"{img_path}: image of {tf_path.name} frames[{i}] not found")
        img = read_image(img_path)
        if size is None:
            size = img.shape[:2]
        if img.shape[:2] != tuple(size):
            raise DatasetError(f"{img_path}: image is {img.shape[1]}x{img.shape[0]}, "
                               f"expected {size[1]}x{size[0]} like the rest of {tf_path.name}")
        h, w = img.shape[:2]
        if "camera_angle_x" in tf:
            fov_x = float(tf["camera_angle_x"])
        else:
            fov_x = 2.0 * np.arctan(0.5 * float(tf["w"]) / float(tf["fl_x"]))
        try:
            cams.append(Camera(np.asarray(fr["transform_matrix"], dtype=np.float64), w, h, fov_x))
        except ValueError as e:
            raise DatasetError(f"{tf_path}: frames[{i}]: {e}") from None
        images.append(img)
        fps.append(fr["file_path"])
        g = None
        if gt and fr.get("gt"):
            g = _read_gt(root, fr, (h, w), tf_path, i)
            any_gt = True
        gts.append(g)
    if any_gt and any(g is None for g in gts):
        raise DatasetError(f"{tf_path}: some frames have ground truth and others do not")

    lights = None
    if (root / "lights.json").is_file():
        from .lights import read_lights

        try:
            lights = read_lights(root / "lights.json")
        except ValueError as e:
            raise DatasetError(str(e)) from None
    meta = {}
    if (root / "meta.json").is_file():
        try:
            meta = json.loads((root / "meta.json").read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"{root / 'meta.json'}: not valid JSON ({e.msg} at line {e.lineno})") from None
    meta = {**meta, "split": split, "path": str(root)}
    return Dataset(cameras=cams, images=np.stack(images).astype(np.float32), gt=gts if any_gt else None,
                   lights=lights, meta=meta, file_paths=fps)


def _read_gt(root: Path, fr: dict, size, tf_path: Path, i: int) -> dict:
    import imageio.v3 as iio

    from .exr import read_exr

    p = root / fr["gt"]
    try:
        layers = read_exr(p)
    except FileNotFoundError:
        raise DatasetError(f"{p}: ground truth of {tf_path.name} frames[{i}] not found") from None
    except ValueError as e:
        raise DatasetError(str(e)) from None
    for name in GT_LAYERS:
        if name not in layers:
            raise DatasetError(f"{p}: missing layer {name!r}")
    g = {}
    for name, a in layers.items():
        if a.shape[:2] != tuple(size):
            raise DatasetError(f"{p}: layer {name!r} is {a.shape[1]}x{a.shape[0]}, expected {size[1]}x{size[0]}")
        g[name] = a.astype(np.float32)
    for t, rel in (fr.get("lines") or {}).items():
        lp = root / rel
        try:
            m = iio.imread(lp)
        except Exception:
            raise DatasetError(f"{lp}: line map of {tf_path.name} frames[{i}] missing or unreadable") from None
        if m.ndim == 3:
            m = m[..., 0]
        if m.shape != tuple(size):
            raise DatasetError(f"{lp}: line map is {m.shape[1]}x{m.shape[0]}, expected {size[1]}x{size[0]}")
        g[t] = m > 127
    return g

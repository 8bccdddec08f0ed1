"""What every dataset parser shares: the :class:`Dataset` it returns, its error type,
image and JSON reading, path and pose validation.

Every problem with a dataset is a :class:`DatasetError` whose message is one
line naming the file (and, for a frame, its index and ``file_path``).
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath, PureWindowsPath

import numpy as np

#: Deepest nesting of arrays/objects accepted in a dataset's JSON files.
MAX_JSON_DEPTH = 64
#: Largest JSON file read (bytes).
MAX_JSON_BYTES = 256 * 1024 * 1024
#: Tolerance on ``max |RᵀR − I|`` of a pose's rotation part.
ORTHONORMAL_TOL = 2e-3
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff", ".webp", ".bmp")


class DatasetError(ValueError):
    """A dataset folder or file that cannot be read; the message names it."""


def _first_line(e: BaseException) -> str:
    s = str(e).strip()
    return s.splitlines()[0] if s else type(e).__name__


# ---------------------------------------------------------------- dataset ---
@dataclass
class Dataset:
    """One split of a dataset, whatever its format.

    Attributes
    ----------
    cameras : list of Camera
        One pinhole camera per view (pose, image size, intrinsics).
    images : (N, H, W, 4) float32
        Linear RGB and straight alpha; alpha is the object mask (from the
        images' alpha channel, a ``mask_path`` image or the background colour,
        see ``meta["mask_source"]``).
    gt : list of dict or None
        Per view ground-truth layers: ``albedo`` (H, W, 3), ``normal`` (H, W, 3),
        ``mask`` (H, W) float32 and, for npr-mi datasets, ``depth``,
        ``roughness``, ``line_depth`` and the line maps ``silhouette``,
        ``crease``, ``border`` (H, W) bool; None for a dataset without ground truth.
    lights : list of dict or None
        ``lights.json`` (see :mod:`npr_mi.data.lights`), None when absent.
    meta : dict
        ``meta.json`` when present (``bbox`` there is a hint of the object's
        box), plus ``split``, ``path``, ``layout`` (the parser: ``"nerf-synthetic"``,
        ``"nerfstudio"`` or ``"tensoir"``) and ``mask_source`` (``"alpha"``,
        ``"mask_path"`` or ``"background"``).
    file_paths : list of str
        The frames' image paths as written in the dataset.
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

    @property
    def rgb(self) -> np.ndarray:
        """(N, H, W, 3) linear RGB (straight, not premultiplied)."""
        return self.images[..., :3]

    @property
    def masks(self) -> np.ndarray:
        """(N, H, W) object coverage in [0, 1] (the alpha channel)."""
        return self.images[..., 3]

    @property
    def bbox_hint(self) -> np.ndarray | None:
        """(2, 3) box ``[min, max]`` from ``meta.json``, or None when the dataset gives none."""
        b = self.meta.get("bbox")
        return None if b is None else np.asarray(b, dtype=np.float64)

    def gt_stack(self, name: str) -> np.ndarray:
        """Ground-truth layer ``name`` of every view stacked: (N, H, W[, C])."""
        if self.gt is None:
            raise ValueError("gt: this dataset has no ground truth")
        if name not in self.gt[0]:
            raise ValueError(f"name: no ground-truth layer {name!r} (have {sorted(self.gt[0])})")
        return np.stack([g[name] for g in self.gt])


# ------------------------------------------------------------------ JSON ---
def _depth(obj) -> int:
    """Nesting depth of a JSON value (iterative, so it never recurses)."""
    deepest, stack = 0, [(obj, 1)]
    while stack:
        x, d = stack.pop()
        if isinstance(x, (list, dict)):
            deepest = max(deepest, d)
            if deepest > MAX_JSON_DEPTH:
                return deepest
            stack.extend((v, d + 1) for v in (x.values() if isinstance(x, dict) else x))
    return deepest


def read_json(path, expect: type | None = None, what: str = "a JSON object"):
    """Read a JSON file; every failure is one :class:`DatasetError` line naming ``path``.

    Parameters
    ----------
    path : str or Path
        The file.
    expect : type, optional
        Required type of the top-level value (``dict`` or ``list``).
    what : str
        How the expected value is described in the error.
    """
    path = Path(path)
    try:
        if path.stat().st_size > MAX_JSON_BYTES:
            raise DatasetError(f"{path}: larger than {MAX_JSON_BYTES >> 20} MiB, not a dataset file")
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise DatasetError(f"{path}: is a directory, expected a JSON file") from None
    except OSError as e:
        raise DatasetError(f"{path}: cannot read ({e.strerror or _first_line(e)})") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise DatasetError(f"{path}: not valid JSON (not UTF-8 text)") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e.msg} at line {e.lineno})") from None
    except RecursionError:
        raise DatasetError(f"{path}: not valid JSON (nested deeper than {MAX_JSON_DEPTH} levels)") from None
    except ValueError as e:  # e.g. integers with too many digits
        raise DatasetError(f"{path}: not valid JSON ({_first_line(e)})") from None
    if _depth(obj) > MAX_JSON_DEPTH:
        raise DatasetError(f"{path}: not valid JSON (nested deeper than {MAX_JSON_DEPTH} levels)")
    if expect is not None and not isinstance(obj, expect):
        raise DatasetError(f"{path}: expected {what}, got {_type_name(obj)}")
    return obj


def _type_name(x) -> str:
    return {dict: "an object", list: "an array", str: "a string", bool: "a boolean",
            type(None): "null", int: "a number", float: "a number"}.get(type(x), type(x).__name__)


def _short(x, n: int = 40) -> str:
    try:
        s = json.dumps(x)
    except (TypeError, ValueError, RecursionError):
        s = repr(type(x))
    return s if len(s) <= n else s[: n - 3] + "..."


def number(x, where: str, lo: float | None = None, hi: float | None = None,
           lo_open: bool = True, hi_open: bool = True) -> float:
    """``x`` as a finite float within the given bounds, else a :class:`DatasetError` naming ``where``."""
    ok = isinstance(x, (int, float)) and not isinstance(x, bool)
    v = float(x) if ok and (not isinstance(x, int) or abs(x) < 2 ** 63) else math.nan
    if ok and math.isfinite(v):
        if lo is not None and (v <= lo if lo_open else v < lo):
            ok = False
        if hi is not None and (v >= hi if hi_open else v > hi):
            ok = False
    else:
        ok = False
    if not ok:
        lb = "-inf" if lo is None else f"{lo:g}"
        ub = "inf" if hi is None else ("pi" if hi == math.pi else f"{hi:g}")
        rng = f"{'(' if lo_open else '['}{lb}, {ub}{')' if hi_open else ']'}"
        raise DatasetError(f"{where} must be a number in {rng}, got {_short(x)}")
    return v


def positive_int(x, where: str) -> int:
    """``x`` as an int >= 1 (integral floats accepted), else a :class:`DatasetError`."""
    if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(float(x)) \
            or float(x) != int(x) or not 1 <= int(x) <= 1 << 16:
        raise DatasetError(f"{where} must be a whole number in [1, 65536], got {_short(x)}")
    return int(x)


# ----------------------------------------------------------------- paths ---
def safe_path(root: Path, rel, where: str, allow_outside: bool = False) -> Path:
    """The file ``rel`` of a dataset file, refused when it leaves the dataset folder.

    Parameters
    ----------
    root : Path
        The dataset folder (relative paths are relative to it).
    rel : str
        The path as written in the dataset (``./train/r_0``, ``images/a.png``).
    where : str
        Names the entry in errors (``transforms_train.json frames[3].file_path``).
    allow_outside : bool
        Accept absolute paths and paths with ``..`` that leave ``root``.
    """
    if not isinstance(rel, str) or not rel.strip():
        raise DatasetError(f"{where} must be a non-empty string, got {_short(rel)}")
    if "\x00" in rel:
        raise DatasetError(f"{where}: path contains a NUL character")
    absolute = PurePosixPath(rel).is_absolute() or PureWindowsPath(rel).is_absolute() \
        or bool(PureWindowsPath(rel).drive)
    if absolute:
        if not allow_outside:
            raise DatasetError(f"{where}: absolute path {rel!r} refused, paths must stay inside "
                               f"{root} (pass --allow-outside-paths to accept it)")
        return Path(rel)
    norm = os.path.normpath(rel.replace("\\", "/"))
    if (norm == ".." or norm.startswith("../")) and not allow_outside:
        raise DatasetError(f"{where}: path {rel!r} leaves the dataset folder {root} "
                           "(pass --allow-outside-paths to accept it)")
    return root / norm


def resolve_image(p: Path) -> Path:
    """``p`` itself when it is an image file, else ``p`` + the first image extension that exists.

    NeRF-synthetic writes ``file_path`` without extension (``./train/r_0``).
    """
    if p.suffix.lower() in IMAGE_EXTS and p.is_file():
        return p
    for e in (".png", ".jpg", ".jpeg", ".exr", ".PNG", ".JPG", ".JPEG", ".webp", ".tif", ".tiff"):
        q = p.with_name(p.name + e)
        if q.is_file():
            return q
    return p if p.suffix else p.with_name(p.name + ".png")


# ---------------------------------------------------------------- images ---
def _decode_srgb(x: np.ndarray) -> np.ndarray:
    from npr_mi.images import decode_srgb

    return decode_srgb(x)


def read_pixels(path) -> tuple[np.ndarray, bool, bool]:
    """Raw pixel values of an image file.

    Returns
    -------
    x : (H, W, C) float32
        Values in [0, 1] as stored (8/16-bit scaled; EXR as is), C in 1..4.
    has_alpha : bool
        The file has an alpha channel.
    linear : bool
        The values are linear (EXR) rather than sRGB-encoded.
    """
    path = Path(path)
    if path.suffix.lower() == ".exr":
        from ..exr import read_exr

        try:
            layers = read_exr(path)
        except (OSError, ValueError) as e:
            raise DatasetError(f"{path}: not a readable image ({_first_line(e)})") from None
        if not layers:
            raise DatasetError(f"{path}: not a readable image (no layers)")
        img = np.asarray(layers.get("", layers.get("rgba", next(iter(layers.values())))), dtype=np.float32)
        if img.ndim == 2:
            img = img[..., None]
        if img.ndim != 3 or not 1 <= img.shape[2] <= 4:
            raise DatasetError(f"{path}: unexpected image shape {img.shape}")
        if img.shape[2] == 1:
            img = np.repeat(img, 3, axis=2)
        elif img.shape[2] == 2:
            img = np.concatenate([np.repeat(img[..., :1], 3, axis=2), img[..., 1:]], axis=2)
        return np.nan_to_num(img, nan=0.0, posinf=0.0, neginf=0.0), img.shape[2] == 4, True
    from npr_mi.images import read_png

    try:
        x = read_png(path)
    except ValueError as e:
        raise DatasetError(_first_line(e)) from None
    if x.ndim == 4 and x.shape[0] >= 1:   # multi-frame (GIF/APNG): the first frame
        x = x[0]
    if x.ndim == 2:
        x = x[..., None]
    if x.ndim != 3 or not 1 <= x.shape[2] <= 4 or x.shape[0] < 1 or x.shape[1] < 1:
        raise DatasetError(f"{path}: unexpected image shape {x.shape}")
    x = np.clip(np.nan_to_num(x, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0).astype(np.float32)
    c = x.shape[2]
    if c in (1, 2):
        x = np.concatenate([np.repeat(x[..., :1], 3, axis=2), x[..., 1:]], axis=2)
    return x, c in (2, 4), False


def read_image(path) -> np.ndarray:
    """Read an 8/16-bit sRGB PNG/JPEG (or a linear EXR) as (H, W, 4) float32 linear RGB + straight alpha.

    Images without alpha get alpha 1; grey images are expanded to RGB.
    """
    x, has_alpha, linear = read_pixels(path)
    rgb = x[..., :3] if linear else _decode_srgb(x[..., :3])
    a = x[..., 3] if has_alpha else np.ones(x.shape[:2], dtype=np.float32)
    return np.concatenate([rgb, a[..., None]], axis=2).astype(np.float32)


def read_mask(path, size=None, where: str = "") -> np.ndarray:
    """A mask image as (H, W) float32 in [0, 1] (first channel; alpha when the file has only alpha varying)."""
    x, has_alpha, _ = read_pixels(path)
    m = x[..., 0]
    if has_alpha and np.all(m == m.flat[0]):
        m = x[..., 3]
    if size is not None and m.shape != tuple(size):
        raise DatasetError(f"{path}: mask is {m.shape[1]}x{m.shape[0]}, expected {size[1]}x{size[0]}"
                           + (f" ({where})" if where else ""))
    return np.clip(m, 0.0, 1.0).astype(np.float32)


# ----------------------------------------------------------------- poses ---
def validate_pose(m, where: str) -> np.ndarray:
    """A camera-to-world matrix as (4, 4) float64, refused unless finite, rigid and invertible.

    Accepts 4×4 or 3×4 (bottom row ``0 0 0 1`` implied).  The rotation part
    must be orthonormal within :data:`ORTHONORMAL_TOL` with determinant +1.
    """
    try:
        a = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError, OverflowError, RecursionError):
        a = None
    if a is None or a.shape not in ((4, 4), (3, 4)):
        shape = "" if a is None else f", got shape {a.shape}"
        raise DatasetError(f"{where} is not a 4x4 matrix of numbers{shape}")
    if not np.all(np.isfinite(a)):
        raise DatasetError(f"{where} has NaN or infinite entries")
    if np.max(np.abs(a)) > 1e12:
        raise DatasetError(f"{where} has entries beyond 1e12 in magnitude")
    if a.shape == (3, 4):
        a = np.vstack([a, [0.0, 0.0, 0.0, 1.0]])
    if np.max(np.abs(a[3] - [0.0, 0.0, 0.0, 1.0])) > 1e-6:
        raise DatasetError(f"{where}: bottom row must be [0, 0, 0, 1], got {a[3].tolist()}")
    r = a[:3, :3]
    det = float(np.linalg.det(r))
    if abs(det) < 1e-9:
        raise DatasetError(f"{where} is singular (rotation determinant {det:.3g})")
    err = float(np.max(np.abs(r.T @ r - np.eye(3))))
    if err > ORTHONORMAL_TOL:
        raise DatasetError(f"{where}: rotation is not orthonormal (max |R^T R - I| = {err:.3g}, "
                           f"tolerance {ORTHONORMAL_TOL:g})")
    if det < 0:
        raise DatasetError(f"{where}: rotation is a reflection (determinant {det:.3g})")
    return a


# ------------------------------------------------------------ intrinsics ---
_PINHOLE_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE", "PERSPECTIVE", "SIMPLE_RADIAL", "RADIAL")
_DISTORTION = ("k1", "k2", "k3", "k4", "k5", "k6", "p1", "p2")


def frame_camera(tf: dict, fr: dict, c2w: np.ndarray, img_size, where: str, tf_where: str,
                 image_path=None):
    """The :class:`~npr_mi.data.cameras.Camera` of one frame from NeRF / nerfstudio intrinsics.

    Keys are read from the frame first, then from the file: ``fl_x`` (or
    ``camera_angle_x``), ``fl_y`` (or ``camera_angle_y``; default ``fl_x``),
    ``cx``, ``cy`` (default the image centre), ``w``, ``h`` (must match the
    image), ``camera_model`` (pinhole models only; lens distortion refused).

    Parameters
    ----------
    tf, fr : dict
        The transforms file and the frame.
    c2w : (4, 4) array
        The validated pose.
    img_size : (H, W)
        The image's size.
    where, tf_where : str
        Name the frame and the file in errors.
    image_path : Path, optional
        Names the image when its size does not match ``w``, ``h``.
    """
    from ..cameras import Camera

    def get(k):
        return fr[k] if k in fr else tf.get(k)

    h, w = img_size
    model = get("camera_model")
    if model is not None:
        if not isinstance(model, str):
            raise DatasetError(f"{where}: camera_model must be a string, got {_short(model)}")
        if model.upper() not in _PINHOLE_MODELS:
            raise DatasetError(f"{where}: camera_model {model!r} is not supported (pinhole cameras only: "
                               f"{', '.join(_PINHOLE_MODELS[:3])})")
    dist = {}
    for k in _DISTORTION:
        v = get(k)
        if v is not None:
            v = number(v, f"{where}: {k}")
            if v != 0.0:
                dist[k] = v
    if dist:
        shown = ", ".join(f"{k}={v:g}" for k, v in dist.items())
        raise DatasetError(f"{where}: lens distortion ({shown}) is not supported; undistort the images "
                           "first (e.g. with COLMAP's image_undistorter) and set the coefficients to 0")
    jw = positive_int(get("w"), f"{where}: w") if get("w") is not None else w
    jh = positive_int(get("h"), f"{where}: h") if get("h") is not None else h
    if (jw, jh) != (w, h):
        raise DatasetError(f"{image_path or where}: image is {w}x{h}, expected {jw}x{jh} "
                           f"(the w, h of {tf_where})")
    if get("fl_x") is not None:
        fx = number(get("fl_x"), f"{where}: fl_x", lo=0.0)
    elif get("camera_angle_x") is not None or "camera_angle_x" in fr or "camera_angle_x" in tf:
        fov = number(get("camera_angle_x"), f"{tf_where}: camera_angle_x", lo=0.0, hi=math.pi)
        fx = 0.5 * w / math.tan(0.5 * fov)
    else:
        raise DatasetError(f"{tf_where}: missing 'camera_angle_x' (or 'fl_x')")
    if get("fl_y") is not None:
        fy = number(get("fl_y"), f"{where}: fl_y", lo=0.0)
    elif get("camera_angle_y") is not None:
        fy = 0.5 * h / math.tan(0.5 * number(get("camera_angle_y"), f"{where}: camera_angle_y",
                                            lo=0.0, hi=math.pi))
    else:
        fy = fx
    cx = number(get("cx"), f"{where}: cx", lo=-w, hi=2 * w) if get("cx") is not None else 0.5 * w
    cy = number(get("cy"), f"{where}: cy", lo=-h, hi=2 * h) if get("cy") is not None else 0.5 * h
    if 0.5 * w / fx > 1e4 or 0.5 * h / fy > 1e4 or fx > 1e7 or fy > 1e7:
        raise DatasetError(f"{where}: focal length fx={fx:g} fy={fy:g} is implausible for a {w}x{h} image")
    try:
        return Camera.from_intrinsics(c2w, w, h, fx, fy, cx, cy)
    except ValueError as e:
        raise DatasetError(f"{where}: {e}") from None


def read_view(root: Path, fr: dict, where: str, opts, size=None):
    """The RGBA image (linear RGB + mask as alpha) of one frame with ``file_path`` / ``mask_path``.

    Returns ``(rgba, mask_source, image_path)``.
    """
    from .masks import compose_rgba

    p = safe_path(root, fr.get("file_path"), f"{where}.file_path", opts.allow_outside_paths)
    try:
        img_path = resolve_image(p)
        found = img_path.is_file()
    except OSError as e:   # e.g. a name too long for the file system
        raise DatasetError(f"{where}.file_path: cannot use {fr['file_path'][:80]!r} "
                           f"({e.strerror or _first_line(e)})") from None
    if not found:
        raise DatasetError(f"{img_path}: image of {where} not found")
    x, has_alpha, linear = read_pixels(img_path)
    if size is not None and x.shape[:2] != tuple(size):
        raise DatasetError(f"{img_path}: image is {x.shape[1]}x{x.shape[0]}, "
                           f"expected {size[1]}x{size[0]} ({where})")
    mask = None
    if fr.get("mask_path") is not None:
        mp = safe_path(root, fr["mask_path"], f"{where}.mask_path", opts.allow_outside_paths)
        try:
            mp = resolve_image(mp)
            found = mp.is_file()
        except OSError as e:
            raise DatasetError(f"{where}.mask_path: cannot use {fr['mask_path'][:80]!r} "
                               f"({e.strerror or _first_line(e)})") from None
        if not found:
            raise DatasetError(f"{mp}: mask of {where} not found")
        mask = read_mask(mp, x.shape[:2], where)
    rgba, src = compose_rgba(x, has_alpha, linear, mask, opts, img_path, where)
    return rgba, src, img_path


def read_frame(root: Path, tf: dict, tf_path: Path, fr: dict, i: int, opts, size=None):
    """Frame ``i`` of a transforms file: its validated pose, RGBA image and camera.

    Returns ``(rgba, mask_source, image_path, camera)``; errors name the file and the frame.
    """
    v = fr.get("file_path")
    name = repr(v) if isinstance(v, str) and len(v) < 200 else "the frame"
    c2w = validate_pose(fr.get("transform_matrix"), f"{tf_path}: frames[{i}].transform_matrix of {name}")
    rgba, src, img_path = read_view(root, fr, f"{tf_path.name} frames[{i}]", opts, size)
    cam = frame_camera(tf, fr, c2w, rgba.shape[:2], f"{tf_path}: frames[{i}]", str(tf_path), img_path)
    return rgba, src, img_path, cam


def read_meta(root: Path) -> dict:
    """``meta.json`` of a dataset folder (``{}`` when absent), its ``bbox`` hint validated."""
    p = root / "meta.json"
    if not p.exists():
        return {}
    meta = read_json(p, dict, "a JSON object")
    if "bbox" in meta:
        b = meta["bbox"]
        try:
            a = np.asarray(b, dtype=np.float64)
            ok = a.shape == (2, 3) and bool(np.all(np.isfinite(a))) and bool(np.all(a[1] >= a[0]))
        except (TypeError, ValueError, OverflowError):
            ok = False
        if not ok:
            raise DatasetError(f"{p}: bbox must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] of finite "
                               f"numbers with max >= min, got {_short(b)}")
        meta["bbox"] = a.tolist()
    for k in ("all_diffuse", "diffuse_only"):
        if k in meta and not isinstance(meta[k], bool):
            raise DatasetError(f"{p}: {k} must be true or false, got {_short(meta[k])}")
    return meta


def read_lights_of(root: Path, opts=None):
    """``lights.json`` of a dataset folder (None when absent); envmap files must stay inside ``root``."""
    p = root / "lights.json"
    if not p.exists():
        return None
    from ..lights import read_lights

    try:
        lights = read_lights(p)
    except DatasetError:
        raise
    except ValueError as e:
        raise DatasetError(_first_line(e)) from None
    allow = bool(getattr(opts, "allow_outside_paths", False))
    for i, L in enumerate(lights):
        if L.get("type") == "envmap" and L.get("filename") is not None:
            safe_path(root, L["filename"], f"{p}: [{i}].filename", allow)
    return lights

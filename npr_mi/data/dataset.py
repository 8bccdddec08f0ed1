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
      .npr-mi-dataset          marker: the entries npr-mi wrote (``--overwrite`` replaces only these folders)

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
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from npr_mi.utils import atomic_path, progress

from .cameras import Camera, frame_box, orbit_cameras, sphere_cameras
from .parsers import Dataset, DatasetError, load_dataset, read_image  # noqa: F401  (the read side)
from .parsers.nerf_synthetic import GT_LAYERS  # noqa: F401

FORMAT = "npr-mi-dataset"
#: 2: the crease maps also hold the lines where separate parts meet (``gt_lines.intersection_lines``).
VERSION = 2
SPLITS = ("train", "test")
LINE_TYPES = ("silhouette", "crease", "border")
#: Written into every dataset folder: ``--overwrite`` replaces only folders that hold it (JSON list of the
#: top-level entries written).
MARKER = ".npr-mi-dataset"
#: The top-level entries of a dataset folder (besides the environment maps of the scene's emitters).
_DATASET_ENTRIES = {"transforms_train.json", "transforms_test.json", "train", "test", "lights.json", "meta.json",
                    MARKER}
#: Upper bounds of the settings, checked before rendering.
MAX_RES = 4096
MAX_SPP = 4096
MAX_VIEWS = 10_000
MAX_SAMPLES = 1 << 28  # res² x spp of one view (one wavefront)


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
    radius : float or None
        Camera distance from the centre of the scene's box, in half-extents of the box
        (half its largest extent): the cameras frame a scene of any units and offset as
        they frame one normalised to [-1, 1]³ (where it is the distance in world units).
        None (the default): the distance at which the object fills ``fill`` of the
        pictures (:func:`~npr_mi.data.framing.framing_distance`).
    fill : float
        With ``radius=None``: median share of the picture (the larger of width and
        height) the object covers, in (0, 0.95); no view cuts the object.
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
    radius: float | None = None
    fov_deg: float = 45.0
    elevation_deg: float = 20.0
    crease_deg: float = 30.0
    fill: float = 0.7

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
            elif f.name == "radius" and v is None:
                continue
            elif isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"{opt}: expected a number, got {v!r}")
            elif not np.isfinite(float(v)):
                raise ValueError(f"{opt}: must be finite, got {v}")
        if self.radius is not None and self.radius <= 0:
            raise ValueError(f"--radius: must be > 0, got {self.radius}")
        if not 0 < self.fill < 0.95:
            raise ValueError(f"--fill: must lie in (0, 0.95), got {self.fill}")
        if not 0 < self.fov_deg < 180:
            raise ValueError(f"--fov-deg: must lie in (0, 180), got {self.fov_deg}")
        if not 0 <= self.crease_deg < 180:
            raise ValueError(f"--crease-deg: must lie in [0, 180), got {self.crease_deg}")
        for name, hi in (("views", MAX_VIEWS), ("test_views", MAX_VIEWS), ("res", MAX_RES), ("spp", MAX_SPP),
                         ("max_depth", 64)):
            if getattr(self, name) > hi:
                raise ValueError(f"--{name.replace('_', '-')}: at most {hi}, got {getattr(self, name)}")
        if self.res * self.res * self.spp > MAX_SAMPLES:
            raise ValueError(f"--spp: at most {max(1, MAX_SAMPLES // (self.res * self.res))} at --res {self.res} "
                             f"(a view traces res² x spp <= {MAX_SAMPLES} samples in one pass), got {self.spp}")
        return self

    def frame(self, bbox=None, points=None) -> tuple[np.ndarray, float, float]:
        """Centre of the scene box, its size (half its largest extent) and the camera
        radius in half-extents (``radius``, or the one that makes the object fill
        ``fill`` of the pictures; ``points`` on its surface, default the box corners)."""
        if bbox is None:
            lo, hi = -np.ones(3), np.ones(3)
        else:
            lo, hi = (bbox.min, bbox.max) if hasattr(bbox, "min") else bbox
            lo, hi = np.array(lo, dtype=np.float64), np.array(hi, dtype=np.float64)
        centre, size = frame_box(lo, hi)
        if self.radius is not None:
            return centre, size, float(self.radius)
        from .framing import framing_distance

        if points is None:
            points = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        fov = np.radians(self.fov_deg)
        rot = [c.c2w[:3, :3] for c in self._placed(centre, size, fov)]
        return centre, size, framing_distance(points, rot, centre, fov, fill=self.fill) / size

    def _placed(self, centre, size, fov, radius=1.0):
        train = sphere_cameras(self.views, radius * size, fov, self.res, seed=self.seed, target=centre)
        test = orbit_cameras(self.test_views, radius * size, fov, self.res, elevation_deg=self.elevation_deg,
                             target=centre)
        return train + test

    def cameras(self, split: str, bbox=None, points=None) -> list[Camera]:
        """The cameras of ``split`` ('train' or 'test') around the scene box ``bbox``
        (``[[min xyz], [max xyz]]`` or a Mitsuba bounding box; default [-1, 1]³), at
        the distance of :meth:`frame` (``points``: the object's surface points for
        ``radius=None``)."""
        fov = np.radians(self.fov_deg)
        centre, size, r = self.frame(bbox, points)
        radius = r * size
        if split == "train":
            return sphere_cameras(self.views, radius, fov, self.res, seed=self.seed, target=centre)
        if split == "test":
            return orbit_cameras(self.test_views, radius, fov, self.res, elevation_deg=self.elevation_deg,
                                 target=centre)
        raise ValueError(f"split: expected 'train' or 'test', got {split!r}")


# ---------------------------------------------------------------- images ---
def write_rgba_png(path, rgba: np.ndarray) -> Path:
    """Write linear RGB + straight alpha (H, W, 4) as an 8-bit sRGB RGBA PNG (atomically)."""
    from npr_mi.images import write_png

    rgba = np.asarray(rgba, dtype=np.float32)
    if rgba.ndim != 3 or rgba.shape[2] != 4:
        raise ValueError(f"rgba: expected (H, W, 4), got {rgba.shape}")
    return write_png(path, rgba)


def _write_mask_png(path, m: np.ndarray) -> None:
    from npr_mi.images import write_png

    write_png(path, np.asarray(m) > 0)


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
        tmp.write_text(json.dumps(obj, indent=2, allow_nan=False) + "\n")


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


def _written_by_npr_mi(out: Path) -> list[str] | None:
    """The top-level entries npr-mi wrote into dataset folder ``out``, or None when it did not write it."""
    marker = out / MARKER
    if marker.is_file():
        try:
            names = json.loads(marker.read_text())
        except (OSError, ValueError):
            return None
        return [str(n) for n in names] if isinstance(names, list) else None
    try:  # a dataset written before the marker existed
        meta = json.loads((out / "meta.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        return None
    return sorted(_DATASET_ENTRIES | {p.name for p in out.glob("envmap*")})


def _check_out(out: Path, overwrite: bool, scene_path: Path) -> None:
    """Refuse an ``out`` that must not be written or replaced; errors name ``out``."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a directory")
    rs, ro = scene_path.resolve(), out.resolve()
    if rs == ro or ro in rs.parents:
        raise ValueError(f"{out}: holds the input scene {scene_path}; write the dataset elsewhere")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise ValueError(f"{out}: exists and is not empty (pass --overwrite to replace it)")
        ours = _written_by_npr_mi(out)
        if ours is None:
            raise ValueError(f"{out}: --overwrite replaces only a dataset folder written by npr-mi, "
                             f"and this one is not (no {MARKER}); remove it yourself or pick another folder")
        other = sorted(p.name for p in out.iterdir() if p.name not in ours)
        if other:
            raise ValueError(f"{out}: --overwrite would delete {other[0]!r}"
                             f"{f' and {len(other) - 1} more' if len(other) > 1 else ''}, which npr-mi did not "
                             f"write; move it out first")


def _prepare_out(out: Path) -> Path:
    """Create the temporary folder next to ``out`` (after removing stale ones); errors name ``out``."""
    from npr_mi.utils import remove_stale_temporaries, temp_prefix

    remove_stale_temporaries(out)
    try:
        return Path(tempfile.mkdtemp(prefix=temp_prefix(out), dir=out.parent))
    except OSError as e:
        raise ValueError(f"{out}: cannot write the dataset here ({e.strerror or e})") from None


def _commit(tmp: Path, out: Path) -> None:
    """Move the finished temporary folder onto ``out`` (replacing an old one)."""
    from ..utils import raise_if_interrupted

    raise_if_interrupted()
    names = sorted({p.name for p in tmp.iterdir()} | {MARKER})
    (tmp / MARKER).write_text(json.dumps(names) + "\n")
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
    renamed onto it at the end: on any error nothing is left behind.  While
    it is written, the lock ``.<out>.lock`` keeps a second process from
    writing the same folder (it fails at once); temporaries left by killed
    runs are removed (and reported on stderr).  Every dataset folder holds
    the marker :data:`MARKER`; ``overwrite`` replaces only such a folder, and
    only when it holds nothing npr-mi did not write.

    Parameters
    ----------
    scene_path : str or Path
        Mitsuba XML scene with at least one shape.
    out : str or Path
        Output folder; it must not exist, be empty, or ``overwrite`` must be set.
    config : DatasetConfig, optional
        Views, resolution, samples, seed... (defaults: 48 + 16 views, 256², 128 spp).
    overwrite : bool
        Replace a non-empty ``out`` that npr-mi wrote.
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
        Invalid settings, a scene Mitsuba rejects or without shapes, an
        ``out`` that cannot be written, must not be replaced, or is being
        written by another process; the message names the argument or file.
    """
    config = (config or DatasetConfig()).validate()
    scene_path = Path(scene_path)
    if not scene_path.is_file():
        raise FileNotFoundError(f"{scene_path}: no such scene file")
    out = Path(out)
    _check_out(out, overwrite, scene_path)
    from npr_mi.utils import check_writable, output_lock

    check_writable(out.parent, "OUT", out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with output_lock(out, "OUT"):
        _check_out(out, overwrite, scene_path)  # again: another process may have written it meanwhile
        tmp = _prepare_out(out)
        try:
            _render_dataset(scene_path, tmp, config, lines)
            _commit(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return out


def _render_dataset(scene_path: Path, tmp: Path, config: DatasetConfig, lines: bool) -> None:
    """Render every view and file of the dataset into the folder ``tmp``."""
    from .exr import write_exr
    from .lights import scene_lights, write_lights
    from .groundtruth import ViewRenderer, load_scene, material_table, render_gt

    scene = load_scene(scene_path)
    if lines:
        from npr_mi.data.gt_lines import mesh_lines
    materials = material_table(scene)
    lights = scene_lights(scene, out_dir=tmp, scene_dir=scene_path.parent)
    write_lights(tmp / "lights.json", lights)
    renderer = ViewRenderer(scene, spp=config.spp, max_depth=config.max_depth)

    from .framing import scene_points, view_fill

    points = scene_points(scene)
    _, size, radius = config.frame(scene.bbox(), points)
    framed = replace(config, radius=radius)
    cams = {s: framed.cameras(s, bbox=scene.bbox()) for s in SPLITS}
    fills = np.array([view_fill(points, c) for s in SPLITS for c in cams[s]])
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
        "framing": {"radius": radius, "distance": radius * size, "fill_median": float(np.median(fills[:, 0])),
                    "fill_range": [float(fills[:, 0].min()), float(fills[:, 0].max())],
                    "reach_max": float(fills[:, 1].max())},
        "integrator": {"type": "path", "max_depth": config.max_depth, "hide_emitters": True,
                       "rfilter": "box", "sampler": renderer.sampler, "spp_used": renderer.spp_used},
        "splits": {s: len(cams[s]) for s in SPLITS},
        "line_types": list(LINE_TYPES) if lines else [],
    }
    _write_json(tmp / "meta.json", meta)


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

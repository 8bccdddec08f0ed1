"""What a fit trains on: posed RGBA images, lights and the field box, from a dataset.

:func:`fit_data` is the adapter from a dataset (folder or loaded) to :class:`FitData`,
and the one place where the fit chooses the box of its field (its ``fit_bbox`` call,
see :mod:`npr_mi.data.bbox`); :func:`field_box` pads a scene box into a cube.
:class:`Rays` holds every training ray that meets that box, with its target colour
over the known background, and hands out the random batches of the loop.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import mitsuba as mi
import numpy as np

from ..data.bbox import cube_box
from ..field.grid import ray_box_np
from ..field.shading_model import normalize_lights
from ..jit import aligned
from ..shading.lights import model_lights
from .config import BOXES


@dataclass
class FitData:
    """Training data of a fit (arrays in, as the dataset reader gives them).

    Attributes
    ----------
    cameras : list of Camera
    images : (N, H, W, 4) float32
        Linear RGB and straight alpha.
    lights : list of dict
        Known lights (empty: unknown, an SH environment is fitted).
    bbox_min, bbox_max : (3,) array
        Box of the field.
    diffuse_only : bool
        Every material is diffuse (no specular lobe, no roughness grid).
    """

    cameras: list
    images: np.ndarray
    lights: list
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    diffuse_only: bool = False

    def mask_views(self, threshold: float = 0.5):
        """The alpha masks prepared for carving (:class:`npr_mi.data.bbox.MaskViews`), made once
        per ``threshold``: the fit's start and its carve share them and their hulls."""
        from ..data.bbox import MaskViews

        cache = self.__dict__.setdefault("_mask_views", {})
        if threshold not in cache:
            cache[threshold] = MaskViews(self.cameras, self.images[..., 3], threshold)
        return cache[threshold]

    def __post_init__(self):
        self.images = np.asarray(self.images, np.float32)
        if self.images.ndim != 4 or self.images.shape[-1] != 4:
            raise ValueError(f"images: expected (N, H, W, 4) RGBA, got shape {self.images.shape}")
        if len(self.cameras) != len(self.images) or len(self.cameras) == 0:
            raise ValueError(f"cameras: expected {len(self.images)} cameras, got {len(self.cameras)}")
        for i, c in enumerate(self.cameras):
            if (c.height, c.width) != self.images.shape[1:3]:
                raise ValueError(f"cameras[{i}]: {c.width}x{c.height} does not match the images "
                                 f"{self.images.shape[2]}x{self.images.shape[1]}")
        self.bbox_min = np.asarray(self.bbox_min, np.float64).reshape(3)
        self.bbox_max = np.asarray(self.bbox_max, np.float64).reshape(3)
        if not np.all(self.bbox_max > self.bbox_min):
            raise ValueError(f"bbox: max {self.bbox_max} must exceed min {self.bbox_min}")
        if not np.all(np.isfinite(self.images)):
            raise ValueError("images: contain NaN or infinite values")
        normalize_lights(self.lights)

    def digest(self) -> str:
        """Hash of the training data (images, cameras, lights, box)."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.images).tobytes())
        for c in self.cameras:
            h.update(np.asarray(c.c2w, np.float64).tobytes())
            h.update(np.float64(c.fov_x).tobytes())
            if not c.centred:  # non-square pixels or an off-centre principal point
                h.update(np.asarray([c.fy, c.cx, c.cy], np.float64).tobytes())
        h.update(json.dumps(jsonable(self.lights), sort_keys=True).encode())
        h.update(self.bbox_min.tobytes() + self.bbox_max.tobytes())
        return h.hexdigest()[:16]


def jsonable(x):
    """``x`` with numpy arrays and scalars turned into lists and Python numbers."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def fit_data(dataset, split: str = "train", hide_lights: bool = False, bbox=None, box: str = "aspect",
             cells: int = 32) -> FitData:
    """:class:`FitData` from a dataset directory or a loaded dataset.

    ``dataset`` is a path (read with ``npr_mi.data.load_dataset``) or an object
    with ``cameras``, ``images``, ``lights`` and ``meta`` (``bbox``,
    ``diffuse_only``).  ``hide_lights`` drops the lights (unknown-light fit); so do
    lights the model cannot shade (:func:`npr_mi.shading.lights.model_lights`).
    The box is ``bbox`` (``(min xyz, max xyz)``, e.g. ``--bbox``) when given, else a box
    around the visual hull of the masks, with ``meta.bbox`` as a hint
    (:func:`npr_mi.data.bbox.fit_bbox`): with ``box="aspect"`` it follows the object's aspect
    in whole cells of its largest side / ``cells`` (the first stage's resolution, so that every
    stage's voxels are cubic), with ``box="cube"`` it is a cube (:attr:`FitConfig.box`).
    """
    if box not in BOXES:
        raise ValueError(f"box: expected one of {', '.join(BOXES)}, got {box!r}")
    if isinstance(dataset, FitData):
        return dataset
    if isinstance(dataset, (str, os.PathLike)):
        p = Path(dataset)
        if not p.exists():
            raise FileNotFoundError(f"dataset: {p} does not exist")
        from ..data import load_dataset

        dataset = load_dataset(p, split, gt=False)  # a fit reads no ground truth
    get = (lambda k, d=None: dataset.get(k, d)) if isinstance(dataset, dict) else \
        (lambda k, d=None: getattr(dataset, k, d))
    meta = get("meta", {}) or {}
    if not isinstance(meta, dict):
        meta = vars(meta)
    from ..data.bbox import fit_bbox

    cameras, images = list(get("cameras")), np.asarray(get("images"), np.float32)
    bbox_min, bbox_max = fit_bbox(cameras, images[..., 3], hint=meta.get("bbox"), override=bbox,
                                  aspect=box == "aspect", cells=int(cells))
    diffuse = bool(meta.get("all_diffuse", meta.get("diffuse_only", False)))
    lights = [] if hide_lights else (model_lights(get("lights", [])) or [])
    return FitData(cameras, images, lights, bbox_min, bbox_max, diffuse)


def field_box(bbox=None, margin: float = 0.06):
    """Cubic field box around a scene box ``[[min], [max]]`` (default [-1, 1]³), padded by ``margin``."""
    if bbox is None:
        bbox = ([-1.0] * 3, [1.0] * 3)
    b = np.asarray(bbox, np.float64).reshape(2, 3)
    return cube_box(b[0], b[1], margin)


class Rays:
    """All training rays that hit the box, with their targets over the background.

    Attributes
    ----------
    o, d : (M, 3) float32
        Origins and unit directions.
    rgb : (M, 3) float32
        Reference colour composited over ``background``.
    alpha : (M,) float32
        Reference opacity.
    """

    def __init__(self, data: FitData, background):
        os_, ds_, rgb_, a_ = [], [], [], []
        bg = np.asarray(background, np.float32)
        for cam, img in zip(data.cameras, data.images):
            o, d = cam.rays()
            o, d = o.reshape(-1, 3), d.reshape(-1, 3)
            _, _, hit = ray_box_np(data.bbox_min, data.bbox_max, o, d)
            px = img.reshape(-1, 4)
            a = px[:, 3:4]
            os_.append(o[hit])
            ds_.append(d[hit])
            rgb_.append((px[hit, :3] * a[hit] + bg * (1.0 - a[hit])))
            a_.append(a[hit, 0])
        self.o = np.concatenate(os_).astype(np.float32)
        self.d = np.concatenate(ds_).astype(np.float32)
        self.rgb = np.concatenate(rgb_).astype(np.float32)
        self.alpha = np.concatenate(a_).astype(np.float32)
        if len(self.o) == 0:
            raise ValueError("dataset: no training ray hits the bounding box")
        #: The last stage's ray pool and the support it was made for (see ``fit.loop.rays_meeting``).
        self.pool_cache: dict = {}

    def __len__(self):
        return len(self.o)

    def draw(self, seed: int, stage: int, it: int, n: int, pool=None):
        """The batch of step ``it`` of ``stage``: ray indices and per-ray jitter in [0, 1).

        Drawn among the rays ``pool`` (indices) when given, else among all.  Seeded by
        ``(seed, stage, it)`` alone, so a resumed fit draws the same batches.
        """
        rng = np.random.default_rng([seed, stage, it])
        idx = rng.integers(0, len(self) if pool is None else len(pool), n)
        if pool is not None:
            idx = np.asarray(pool)[idx]
        jitter = rng.random(n, dtype=np.float32)
        return idx, jitter

    def batch(self, idx):
        """Dr.Jit ``(o, d, rgb, alpha)`` of the rays ``idx``."""
        f = lambda a: mi.Float(aligned(a))  # noqa: E731
        return (mi.Point3f(*[f(self.o[idx, k]) for k in range(3)]),
                mi.Vector3f(*[f(self.d[idx, k]) for k in range(3)]),
                mi.Color3f(*[f(self.rgb[idx, k]) for k in range(3)]),
                f(self.alpha[idx]))

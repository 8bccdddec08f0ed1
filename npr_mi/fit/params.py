"""The fit's parameters: numpy grids and light vectors, their stage-0 values, resampling, upload,
and the fitted :class:`~npr_mi.field.grid.Field` they become.

Layout: grids ``(Z, Y, X, C)`` float32 — ``sigma`` (C = 1), ``albedo`` (3), ``roughness`` (1),
``normal`` (3, refinement stage only); light vectors (unknown lights only) ``env`` (3 per SH
coefficient), ``sun_dir``, ``sun_E`` (3 each).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..field.grid import Field
from ..field.normals import normal_blur_voxels, smoothed_normals
from ..field.occupancy import build_occupancy
from ..field.sh import constant_radiance_coeffs
from ..jit import upload as _upload
from .config import FitConfig
from .data import FitData, jsonable
from .hull import hull_density, visual_hull


def initial_params(data: FitData, cfg: FitConfig, specular: bool, unknown_lights: bool) -> dict:
    """Numpy parameters of stage 0: σ of the visual hull, albedo (and roughness) 0.5, lights."""
    R = cfg.resolutions[0]
    hull = visual_hull(data.cameras, data.images[..., 3], data.bbox_min, data.bbox_max, R,
                       cfg.hull_threshold)
    p = {"sigma": hull_density(hull, cfg.sigma_init)[..., None],
         "albedo": np.full((R, R, R, 3), 0.5, np.float32)}
    if specular:
        p["roughness"] = np.full((R, R, R, 1), 0.5, np.float32)
    if unknown_lights:
        p["env"] = constant_radiance_coeffs((0.5, 0.5, 0.5), cfg.sh_degree).ravel()
        if cfg.fit_sun:
            p["sun_dir"] = np.array([0.3, 1.0, 0.4], np.float32)
            p["sun_E"] = np.array([1.5, 1.5, 1.5], np.float32)
    return p


def upsample(params: dict, res: int) -> dict:
    """Grids of ``params`` resampled (trilinear, clamped borders) to ``res``³; vectors unchanged."""
    out = {}
    for k, v in params.items():
        if v.ndim == 4 and v.shape[0] != res:
            t = dr.resample(mi.TensorXf(v), (res, res, res, v.shape[3]), filter="linear",
                            boundary="nearest")
            out[k] = np.array(t, np.float32).reshape(res, res, res, v.shape[3])
        else:
            out[k] = v
    return out


def upload(v: np.ndarray):
    """A numpy parameter as Dr.Jit: ``mi.TensorXf`` for a grid, ``mi.Float`` for a vector."""
    v = np.asarray(v, np.float32)
    return _upload(v, mi.TensorXf if v.ndim == 4 else mi.Float)


def stage_field(data: FitData, params: dict) -> Field:
    """The :class:`Field` of a stage's numpy parameters (its grids get bound to tensors)."""
    return Field(data.bbox_min, data.bbox_max, params["sigma"][..., 0], albedo=params.get("albedo"),
                 roughness=params["roughness"][..., 0] if "roughness" in params else None,
                 normal=params.get("normal"))


def result_field(params: dict, cfg: FitConfig, data: FitData, seed: int, stats: list,
                 specular: bool) -> Field:
    """The fitted :class:`Field`: grids, occupancy and, in ``meta``, its shading state and provenance."""
    meta = {
        "fit_config": cfg.to_dict(), "seed": int(seed), "dataset_hash": data.digest(),
        "lights": jsonable(data.lights), "background": list(cfg.background),
        "specular": bool(specular), "fixed_f0": float(cfg.fixed_f0),
        "sh_degree": int(cfg.sh_degree), "fit_stats": stats,
        "fit_seconds": float(sum(s["seconds"] for s in stats)),
    }
    for k in ("env", "sun_dir", "sun_E"):
        if k in params:
            meta[k] = np.asarray(params[k], np.float64).tolist()
    sigma = params["sigma"][..., 0]
    if "normal" in params:  # the grid the refinement stage shaded with (learned if lr_normal > 0)
        normal = params["normal"].astype(np.float32)
        meta["normal_source"] = "learned" if cfg.lr_normal > 0 else "smoothed"
        meta["shaded_with_normal_grid"] = True
    elif cfg.normal_grid_blur > 0:
        normal = smoothed_normals(sigma, normal_blur_voxels(cfg.normal_grid_blur, sigma.shape[0]),
                                  cfg.normal_sigma_sat)
        meta["normal_source"] = "smoothed"
    else:
        normal = None
    diag = float(np.linalg.norm(data.bbox_max - data.bbox_min))
    return Field(data.bbox_min, data.bbox_max, sigma, albedo=params.get("albedo"), normal=normal,
                 roughness=params["roughness"][..., 0] if "roughness" in params else None,
                 occupancy=build_occupancy(sigma, factor=4, diagonal=diag), meta=meta)

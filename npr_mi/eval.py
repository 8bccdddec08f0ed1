"""Evaluation of a fitted field against a dataset's held-out views.

:func:`evaluate` renders every test view twice — the AOVs with
:func:`npr_mi.field.march.render_aovs` (what every style consumes) and the RGB
re-shaded by the fit's forward model — and compares them with the ground truth.
The RGB is lit by the dataset's lights when it has lights the model can shade
with (``lights="dataset"``), or by the lights the fit estimated and saved in the
field (``lights="fitted"``: the SH environment and sun of a fit with hidden
lights, or the lights a known-light fit used); ``settings.lights`` says which.

Report keys
-----------
``psnr``               mean over views of the PSNR of the re-shaded RGB, both sides composited over
                       the white background (dB)
``psnr_fg``            the same over the ground-truth foreground only
``albedo_psnr``        foreground PSNR of the albedo AOV after per-channel median scaling
                       (NeRFactor / TensoIR protocol), pooled over views; None for a field
                       without albedo
``normal_mae_deg``     mean angular error of the normal AOV over the ground-truth foreground (degrees)
``depth_rel_err``      median |depth − gt| / gt over the foreground (depth along the ray); None
                       for a dataset without depth ground truth
``mask_iou``           IoU of opacity > 0.5 with the ground-truth mask, pooled over views
``render_ms_per_frame`` mean wall milliseconds of one AOV render (albedo, depth, normal, opacity;
                       the first view includes kernel compilation)
``rgb_ms_per_frame``   mean wall milliseconds of one re-shaded RGB render
``fit_seconds``        wall seconds of the fit (from the field file), or None
``lights``             which lights re-shaded the RGB: ``"dataset"`` or ``"fitted"``
``views``, ``resolution``, ``split``, ``settings``  what was measured and how
"""
from __future__ import annotations

import time

import numpy as np

EVAL_AOVS = ("albedo", "depth", "normal", "opacity")


def _load(dataset, split):
    from .data import load_dataset

    if hasattr(dataset, "cameras") and hasattr(dataset, "images"):
        return dataset
    return load_dataset(dataset, split)


def _usable_lights(lights):
    from .shading.lights import model_lights

    return model_lights(lights)


#: Values of the ``lights`` argument of :func:`evaluate`.
EVAL_LIGHTS = ("auto", "dataset", "fitted")


def _eval_model(field, ds, lights: str, background):
    """The shading model that re-shades the test views, and which lights it uses."""
    from .field.shading_model import ShadingModel

    if lights not in EVAL_LIGHTS:
        raise ValueError(f"lights: expected one of {', '.join(EVAL_LIGHTS)}, got {lights!r}")
    usable = _usable_lights(ds.lights)
    if lights == "dataset" and not usable:
        raise ValueError("lights: the dataset has no lights the model can shade with "
                         "(no lights.json, or an emitter other than directional, point, constant); "
                         "use lights='fitted'")
    if lights == "fitted" or (lights == "auto" and not usable):
        meta = field.meta or {}
        if "fit_config" not in meta:
            raise ValueError("lights: 'fitted' needs a field written by npr-mi fit (it carries the lights)")
        return ShadingModel.from_field(field, background=background), "fitted"
    return ShadingModel.from_field(field, lights=usable, background=background), "dataset"


def evaluate(field, dataset, split: str = "test", max_views: int | None = None,
             background=(1.0, 1.0, 1.0), normals: str = "auto", model=None,
             lights: str = "auto") -> dict:
    """Evaluate ``field`` on the ``split`` views of ``dataset``.

    Parameters
    ----------
    field : Field or path
        A fitted field (or its ``.npz``).
    dataset : path or npr_mi.data.Dataset
        A dataset with ground truth (the test split is read from a path).
    split : str
        Which split to measure on.
    max_views : int, optional
        Measure only the first ``max_views`` views.
    background : (3,) floats
        Background the RGB comparison composites over (white by default).
    normals : str
        Normal mode of the AOV renderer.
    model : ShadingModel, optional
        Forward model that renders the RGB (then ``lights`` only labels the report);
        default the field's own shaded model lit as ``lights`` says.
    lights : {'auto', 'dataset', 'fitted'}
        ``dataset``: the dataset's lights (an error when it has none the model can
        shade with); ``fitted``: the lights saved in the field (estimated by a fit
        with hidden lights); ``auto``: the dataset's when usable, else the field's.

    Returns
    -------
    dict
        See the module docstring for the keys.
    """
    from . import metrics
    from .field.shading_model import render_rgb
    from .field.grid import Field
    from .field.io import load_field
    from .field.march import render_aovs

    if lights not in EVAL_LIGHTS:
        raise ValueError(f"lights: expected one of {', '.join(EVAL_LIGHTS)}, got {lights!r}")
    if not isinstance(field, Field):
        field = load_field(field)
    ds = _load(dataset, split)
    if ds.gt is None:
        raise ValueError("dataset: has no ground truth to evaluate against")
    n = len(ds.cameras) if max_views is None else min(int(max_views), len(ds.cameras))
    if n < 1:
        raise ValueError(f"max_views: must be >= 1, got {max_views}")
    bg = np.asarray(background, np.float32)
    if model is None:
        model, used = _eval_model(field, ds, lights, tuple(bg.tolist()))
    else:
        used = lights if lights in ("dataset", "fitted") else (
            "dataset" if _usable_lights(ds.lights) else "fitted")
    step_scale = float((field.meta.get("fit_config") or {}).get("step_scale", 0.75))

    has_albedo = field.albedo is not None
    aov_names = EVAL_AOVS if has_albedo else tuple(a for a in EVAL_AOVS if a != "albedo")
    psnrs, psnr_fg, t_aov, t_rgb = [], [], [], []
    alb_p, alb_g, nrm_p, nrm_g, dep_p, dep_g, msk_p, msk_g = ([] for _ in range(8))
    for i in range(n):
        cam, img, gt = ds.cameras[i], ds.images[i], ds.gt[i]
        t0 = time.perf_counter()
        aov = render_aovs(field, cam, aovs=aov_names, normals=normals)
        t_aov.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        rgb, _ = render_rgb(model, cam, step_scale=step_scale)
        t_rgb.append(time.perf_counter() - t0)
        a = img[..., 3:4]
        ref = img[..., :3] * a + bg * (1.0 - a)
        mask = gt["mask"] > 0.5
        psnrs.append(metrics.psnr(np.clip(rgb, 0, 1), np.clip(ref, 0, 1)))
        psnr_fg.append(metrics.psnr(np.clip(rgb, 0, 1), np.clip(ref, 0, 1), mask=mask))
        if has_albedo:
            alb_p.append(aov["albedo"])
            alb_g.append(gt["albedo"])
        nrm_p.append(aov["normal"])
        nrm_g.append(gt["normal"])
        if "depth" in gt:  # datasets without depth ground truth (TensoIR) score the rest
            dep_p.append(aov["depth"])
            dep_g.append(gt["depth"])
        msk_p.append(aov["opacity"])
        msk_g.append(mask.astype(np.float32))
    cat = lambda xs: np.concatenate(xs, axis=1)  # noqa: E731  (views side by side)
    fg = cat(msk_g) > 0.5
    stats = field.meta.get("fit_stats") or []
    return {
        "psnr": float(np.mean(psnrs)),
        "psnr_fg": float(np.mean(psnr_fg)),
        "albedo_psnr": float(metrics.albedo_psnr(cat(alb_p), cat(alb_g), fg)) if has_albedo else None,
        "normal_mae_deg": float(metrics.normal_mae(cat(nrm_p), cat(nrm_g), fg)),
        "depth_rel_err": (float(metrics.depth_rel_err(cat(dep_p), cat(dep_g), fg))
                          if len(dep_g) == n else None),
        "mask_iou": float(metrics.mask_iou(cat(msk_p), cat(msk_g))),
        "render_ms_per_frame": 1e3 * float(np.mean(t_aov)),
        "rgb_ms_per_frame": 1e3 * float(np.mean(t_rgb)),
        "fit_seconds": field.meta.get("fit_seconds"),
        "fit_stats": stats,
        "lights": used,
        "views": n,
        "resolution": [int(ds.images.shape[2]), int(ds.images.shape[1])],
        "split": split,
        "settings": {"background": bg.tolist(), "normals": normals, "aovs": list(EVAL_AOVS),
                     "lights": used,
                     "fit_config": field.meta.get("fit_config"),
                     "grid_resolution": list(field.resolution),
                     "band": None if field.band is None else {
                         "shape": list(field.band.shape), "bricks": field.band.count,
                         "fraction": field.band.fraction, "mbytes": field.band.nbytes() / 2 ** 20}},
    }

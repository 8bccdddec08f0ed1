"""Fitting a field to posed images by inverse volume rendering (coarse to fine, checkpointed).

The loop, per stage ``s`` of :attr:`FitConfig.resolutions`:

1. grids at resolution ``R_s`` (stage 0: σ from the visual hull of the masks, albedo
   0.5; later stages: the previous stage resampled with ``dr.resample``);
2. shadow grids from the current σ (refreshed every ``shadow_refresh`` steps);
3. ``iterations[s]`` Adam steps; each draws ``batch_rays`` random training rays
   (seeded by ``(seed, stage, step)``), renders them with the ``field_fit``
   integrator (primal), evaluates the loss on the ray colours/opacities, and
   back-propagates the ray adjoints by radiative backpropagation, plus the grid
   regularisers;
4. a checkpoint (atomic) of the stage result.

Learning rates are multiplied by ``lr_decay_per_stage`` at each stage; Adam state
is reset with every resolution change, so a resumed fit replays exactly the same
steps as an uninterrupted one.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import drjit as dr
import mitsuba as mi
import numpy as np
from scipy import ndimage

from ..jit import aligned as _aligned
from ..utils import atomic_path, progress
from .config import FitConfig, preset as make_preset
from .grid import Field
from .init import hull_density, hull_mask, visual_hull
from .sh import constant_radiance_coeffs, sh_count
from .shading_model import ShadingModel, normalize_lights

CHECKPOINT_VERSION = 1

#: Dataset light types the shading model renders; any other light makes the fit treat
#: the lighting as unknown (SH environment + optional sun).
MODEL_LIGHT_TYPES = ("directional", "point", "constant")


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
        h.update(json.dumps(_jsonable(self.lights), sort_keys=True).encode())
        h.update(self.bbox_min.tobytes() + self.bbox_max.tobytes())
        return h.hexdigest()[:16]


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def fit_data(dataset, split: str = "train", hide_lights: bool = False) -> FitData:
    """:class:`FitData` from a dataset directory or a loaded dataset.

    ``dataset`` is a path (read with ``npr_mi.data.load_dataset``) or an object
    with ``cameras``, ``images``, ``lights`` and ``meta`` (``bbox``,
    ``diffuse_only``).  ``hide_lights`` drops the lights (unknown-light fit).
    """
    if isinstance(dataset, FitData):
        return dataset
    if isinstance(dataset, (str, os.PathLike)):
        p = Path(dataset)
        if not p.exists():
            raise FileNotFoundError(f"dataset: {p} does not exist")
        from ..data import load_dataset

        dataset = load_dataset(p, split)
    get = (lambda k, d=None: dataset.get(k, d)) if isinstance(dataset, dict) else \
        (lambda k, d=None: getattr(dataset, k, d))
    meta = get("meta", {}) or {}
    if not isinstance(meta, dict):
        meta = vars(meta)
    bbox = meta.get("bbox")
    bbox_min, bbox_max = field_box(bbox)
    diffuse = bool(meta.get("all_diffuse", meta.get("diffuse_only", False)))
    lights = [] if hide_lights else list(get("lights", []) or [])
    if any(L.get("type") not in MODEL_LIGHT_TYPES for L in lights):
        lights = []  # lights the model cannot shade with: estimate an SH environment instead
    return FitData(list(get("cameras")), np.asarray(get("images"), np.float32), lights,
                   bbox_min, bbox_max, diffuse)


def field_box(bbox=None, margin: float = 0.06):
    """Cubic field box around a scene box ``[[min], [max]]`` (default [-1, 1]³), padded by ``margin``."""
    if bbox is None:
        bbox = ([-1.0] * 3, [1.0] * 3)
    b = np.asarray(bbox, np.float64).reshape(2, 3)
    if not np.all(np.isfinite(b)) or not np.all(b[1] > b[0]):
        raise ValueError(f"bbox: expected [[min xyz], [max xyz]] with max > min, got {b.tolist()}")
    c = 0.5 * (b[0] + b[1])
    h = 0.5 * float(np.max(b[1] - b[0])) * (1.0 + margin)
    return c - h, c + h


# ------------------------------------------------------------------ state ---
def _model_for(data: FitData, cfg: FitConfig, kind: str, specular: bool | None = None) -> ShadingModel:
    spec = cfg.specular and not data.diffuse_only if specular is None else specular
    m = ShadingModel(data.bbox_min, data.bbox_max, data.lights, kind=kind, specular=spec,
                     f0=cfg.fixed_f0, sh_degree=cfg.sh_degree, fit_sun=cfg.fit_sun,
                     background=cfg.background)
    m.ambient_occlusion = bool(cfg.ambient_occlusion)
    return m


def _initial_params(data: FitData, cfg: FitConfig, model: ShadingModel) -> dict:
    """Numpy parameters of stage 0."""
    R = cfg.resolutions[0]
    hull = visual_hull(data.cameras, data.images[..., 3], data.bbox_min, data.bbox_max, R,
                       cfg.hull_threshold)
    p = {"sigma": hull_density(hull, cfg.sigma_init)[..., None]}
    if model.kind == "emissive":
        K = sh_count(model.sh_degree)
        sh = np.zeros((R, R, R, 3 * K), np.float32)
        sh[..., :3] = constant_radiance_coeffs((0.5, 0.5, 0.5), model.sh_degree)[0]
        p["sh"] = sh
        return p
    p["albedo"] = np.full((R, R, R, 3), 0.5, np.float32)
    if model.specular:
        p["roughness"] = np.full((R, R, R, 1), 0.5, np.float32)
    if model.unknown_lights:
        p["env"] = constant_radiance_coeffs((0.5, 0.5, 0.5), model.sh_degree).ravel()
        if model.fit_sun:
            p["sun_dir"] = np.array([0.3, 1.0, 0.4], np.float32)
            p["sun_E"] = np.array([1.5, 1.5, 1.5], np.float32)
    return p


def _upsample(params: dict, res: int) -> dict:
    out = {}
    for k, v in params.items():
        if v.ndim == 4 and v.shape[0] != res:
            t = dr.resample(mi.TensorXf(v), (res, res, res, v.shape[3]), filter="linear",
                            boundary="nearest")
            out[k] = np.array(t, np.float32).reshape(res, res, res, v.shape[3])
        else:
            out[k] = v
    return out


def _to_dr(name: str, v: np.ndarray):
    v = _aligned(np.asarray(v, np.float32))
    return mi.TensorXf(v) if v.ndim == 4 else mi.Float(v)


def _tv(t: mi.TensorXf):
    """Mean squared forward differences of a (Z, Y, X, C) tensor along its three axes."""
    total = None
    for ax in range(3):
        sl_a = [slice(None)] * 4
        sl_b = [slice(None)] * 4
        sl_a[ax] = slice(1, None)
        sl_b[ax] = slice(None, -1)
        d = t[tuple(sl_a)] - t[tuple(sl_b)]
        m = dr.mean(dr.square(d.array))
        total = m if total is None else total + m
    return total


# ------------------------------------------------------------- checkpoint ---
def checkpoint_path(out_path) -> Path:
    """Where the stage checkpoints of a fit writing ``out_path`` live."""
    p = Path(out_path)
    return p.with_name(p.name + ".ckpt.npz")


def _save_checkpoint(path: Path, stage: int, params: dict, cfg: FitConfig, seed: int,
                     digest: str, kind: str, stats: list) -> None:
    header = {"version": CHECKPOINT_VERSION, "stage": stage, "config": cfg.to_dict(),
              "seed": seed, "digest": digest, "kind": kind, "stats": stats}
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, header=np.frombuffer(json.dumps(header).encode(), np.uint8),
                     **{f"p_{k}": v for k, v in params.items()})


def _load_checkpoint(path: Path):
    try:
        with np.load(path) as z:
            header = json.loads(bytes(z["header"]).decode())
            params = {k[2:]: z[k] for k in z.files if k.startswith("p_")}
    except Exception as e:  # noqa: BLE001  (zip/json/key errors of a damaged file)
        raise ValueError(f"checkpoint {path}: unreadable ({type(e).__name__})") from None
    if header.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint {path}: version {header.get('version')} "
                         f"(expected {CHECKPOINT_VERSION})")
    return header, params


# ------------------------------------------------------------------- fit ---
@dataclass
class FitResult:
    """Outcome of :func:`fit_field`.

    Attributes
    ----------
    field : Field
        The fitted grids; ``meta`` holds the config, lights, environment and stats.
    model : ShadingModel
        The forward model with the final parameters (renders the fit).
    params : dict
        Final parameters as numpy arrays.
    stats : list of dict
        Per stage: ``stage, resolution, iterations, seconds, loss`` (mean of the last 20
        steps), ``loss_first`` (first step), ``psnr`` (running training PSNR).
    """

    field: Field
    model: ShadingModel
    params: dict
    stats: list


class _Rays:
    """All training rays that hit the box, with their targets over the background."""

    def __init__(self, data: FitData, background):
        os_, ds_, rgb_, a_ = [], [], [], []
        bg = np.asarray(background, np.float32)
        lo, hi = data.bbox_min, data.bbox_max
        for cam, img in zip(data.cameras, data.images):
            o, d = cam.rays()
            o, d = o.reshape(-1, 3), d.reshape(-1, 3)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / d
                t0 = (lo - o) * inv
                t1 = (hi - o) * inv
            tn = np.nanmax(np.minimum(t0, t1), axis=1)
            tf = np.nanmin(np.maximum(t0, t1), axis=1)
            hit = tf > np.maximum(tn, 0.0)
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

    def __len__(self):
        return len(self.o)

    def batch(self, idx):
        f = lambda a: mi.Float(_aligned(a))  # noqa: E731
        return (mi.Point3f(*[f(self.o[idx, k]) for k in range(3)]),
                mi.Vector3f(*[f(self.d[idx, k]) for k in range(3)]),
                mi.Color3f(*[f(self.rgb[idx, k]) for k in range(3)]),
                f(self.alpha[idx]))


def _integrator(cfg: FitConfig):
    return mi.load_dict({"type": "field_fit", "step_scale": float(cfg.step_scale),
                         "normal_weight": float(cfg.weights.normal)})


def _to_field(model: ShadingModel, params: dict, cfg: FitConfig, data: FitData, seed: int,
              stats: list, kind: str) -> Field:
    meta = {
        "fit_config": cfg.to_dict(), "seed": int(seed), "dataset_hash": data.digest(),
        "kind": kind, "lights": _jsonable(data.lights), "background": list(cfg.background),
        "specular": bool(model.specular), "fixed_f0": float(cfg.fixed_f0),
        "sh_degree": int(model.sh_degree), "fit_stats": stats,
        "fit_seconds": float(sum(s["seconds"] for s in stats)),
    }
    for k in ("env", "sun_dir", "sun_E"):
        if k in params:
            meta[k] = np.asarray(params[k], np.float64).tolist()
    from .occupancy import build_occupancy

    sigma = params["sigma"][..., 0]
    diag = float(np.linalg.norm(data.bbox_max - data.bbox_min))
    if "normal" in params:  # the grid the refinement stage shaded with (learned if lr_normal > 0)
        normal = params["normal"].astype(np.float32)
        meta["normal_source"] = "learned" if cfg.lr_normal > 0 else "smoothed"
        meta["shaded_with_normal_grid"] = True
    elif cfg.normal_grid_blur > 0 and kind == "shaded":
        normal = smoothed_normals(sigma, _normal_blur(cfg, sigma.shape[0]), cfg.normal_sigma_sat)
        meta["normal_source"] = "smoothed"
    else:
        normal = None
    f = Field(data.bbox_min, data.bbox_max, sigma,
              albedo=params.get("albedo"), normal=normal,
              roughness=params["roughness"][..., 0] if "roughness" in params else None,
              occupancy=build_occupancy(sigma, factor=4, diagonal=diag),
              meta=meta)
    return f


def _normal_blur(cfg: FitConfig, res: int) -> float:
    """Blur (voxels of a ``res`` grid) of the smoothed-σ normal grid: the same world width at any res."""
    return cfg.normal_grid_blur * res / 64.0


def smoothed_normals(sigma: np.ndarray, blur: float, sigma_sat: float | None = None) -> np.ndarray:
    """Normal grid ``−∇(G_blur * o) / |∇(G_blur * o)|`` of the occupancy ``o = min(σ/σ_sat, 1)``.

    ``G_blur`` is a Gaussian of ``blur`` voxels.  Saturating σ first (``sigma_sat``, a density
    per world unit; None: ``o = σ``) keeps the unconstrained density variations inside an
    opaque object from bending the normals near its surface: on the fitted default-preset
    spot (128³, blur 2) the test-view normal error fell from 7.6° (raw σ) to 5.7°
    (``sigma_sat`` 20), on primitives (blur 1.5) from 9.0° to 6.9°.  The blur trades noise on
    smooth surfaces against rounded creases.  Where the gradient vanishes the entry is zero
    (renderers then fall back to −d).
    """
    if blur < 0:
        raise ValueError(f"blur: must be >= 0, got {blur}")
    if sigma_sat is not None and not sigma_sat > 0:
        raise ValueError(f"sigma_sat: must be > 0, got {sigma_sat}")
    s = np.nan_to_num(np.asarray(sigma, np.float64), nan=0.0, posinf=1e4, neginf=0.0)
    s = np.clip(s, 0.0, 1e4) if sigma_sat is None else np.clip(s / sigma_sat, 0.0, 1.0)
    if blur > 0:
        s = ndimage.gaussian_filter(s, blur, mode="nearest")
    gz, gy, gx = np.gradient(s)
    g = np.stack([gx, gy, gz], axis=-1)
    n = np.linalg.norm(g, axis=-1, keepdims=True)
    tiny = 1e-6 if sigma_sat is None else 1e-9
    out = np.where(n > tiny, -g / np.maximum(n, tiny), 0.0)
    return out.astype(np.float32)


def fit_field(data: FitData, config: FitConfig | None = None, seed: int = 0,
              checkpoint: str | os.PathLike | None = None, resume: bool = False,
              kind: str = "shaded", specular: bool | None = None, callback=None,
              stop_after_stage: int | None = None, desc: str = "fit") -> FitResult:
    """Fit a field to ``data``.

    Parameters
    ----------
    data : FitData
    config : FitConfig, optional
        Defaults to the ``default`` preset.
    seed : int
        Seed of the ray batches and jitter.
    checkpoint : path, optional
        Checkpoint file written (atomically) after each stage.
    resume : bool
        Continue from ``checkpoint`` if it exists (it must come from the same config,
        seed and data).
    kind : {'shaded', 'emissive'}
        Inverse rendering, or the emissive-only baseline.
    specular : bool, optional
        Override the config/dataset choice of a specular lobe.
    callback : callable, optional
        ``callback(stage, field, model, stats_entry)`` after each stage (outside the timing).
    stop_after_stage : int, optional
        Stop after this stage (used to test resuming).
    desc : str
        Progress bar label.
    """
    cfg = config or make_preset("default")
    if not isinstance(cfg, FitConfig):
        raise ValueError(f"config: expected a FitConfig, got {type(cfg).__name__}")
    if resume and checkpoint is None:
        raise ValueError("resume: needs a checkpoint path")
    seed = int(seed)
    model = _model_for(data, cfg, kind, specular)
    digest = data.digest()
    rays = _Rays(data, cfg.background)
    integ = _integrator(cfg)
    integ.model = model
    frozen = set(cfg.frozen)

    start_stage, stats, params = 0, [], None
    shadows_current = False  # shadow grids computed from the current σ
    ck = Path(checkpoint) if checkpoint is not None else None
    if resume and ck is not None and ck.exists():
        header, params = _load_checkpoint(ck)
        if header["config"] != cfg.to_dict() or header["seed"] != seed or \
                header["digest"] != digest or header["kind"] != kind:
            raise ValueError(f"checkpoint {ck}: made by a fit with another config, seed or dataset")
        start_stage = int(header["stage"]) + 1
        stats = list(header["stats"])
    if params is None:
        params = _initial_params(data, cfg, model)
    hull = None
    if cfg.hull_carve:
        hull = visual_hull(data.cameras, data.images[..., 3], data.bbox_min, data.bbox_max,
                           max(64, cfg.resolutions[0]), cfg.hull_threshold, supersample=1)

    w = cfg.weights
    lr0 = {"sigma": cfg.lr_sigma, "albedo": cfg.lr_albedo, "roughness": cfg.lr_roughness,
           "sh": cfg.lr_sh, "env": cfg.lr_light, "sun_dir": cfg.lr_light, "sun_E": cfg.lr_light,
           "normal": cfg.lr_normal}
    B = int(cfg.batch_rays)
    n_grid_stages = len(cfg.resolutions)
    refine_stage = kind == "shaded" and cfg.refine_iterations > 0
    for stage in range(start_stage, n_grid_stages + int(refine_stage)):
        t_stage = time.perf_counter()
        refine = stage == n_grid_stages  # the shading-refinement stage (σ frozen)
        R = cfg.resolutions[min(stage, n_grid_stages - 1)]
        params = _upsample(params, R)
        decay = cfg.lr_decay_per_stage ** min(stage, n_grid_stages - 1)
        normal0 = None
        if refine:
            normal0 = smoothed_normals(params["sigma"][..., 0], _normal_blur(cfg, R),
                                       cfg.normal_sigma_sat)
            if "normal" not in params:
                params["normal"] = normal0
        model.use_normal_grid = refine
        opt = mi.ad.Adam(lr=1.0)
        fixed = {}
        for k, v in params.items():
            key = "env" if k == "env" else ("sun" if k.startswith("sun") else k)
            if key in frozen or (refine and k == "sigma") or (k == "normal" and cfg.lr_normal <= 0):
                fixed[k] = _to_dr(k, v)
            else:
                opt[k] = _to_dr(k, v)
                opt.set_learning_rate({k: lr0[k] * decay})
        model.set_params({**fixed, **{k: opt[k] for k in opt.keys()}})
        fit_sigma = "sigma" in opt.keys()  # else the shadow grids stay valid and nothing is carved
        carve = None
        if hull is not None and fit_sigma:
            carve = mi.TensorXf(_aligned(hull_mask(hull, R, dilate=2).astype(np.float32)[..., None]))
        model.refresh_shadows(cfg.light_grid_res)
        shadows_current = not fit_sigma
        n_it = cfg.refine_iterations if refine else cfg.iterations[stage]
        learn_normal = "normal" in opt.keys()
        N0 = mi.TensorXf(_aligned(normal0)) if learn_normal and w.normal_prior > 0 else None
        losses, mses = [], []
        δN = mi.Float(w.normal / B) if w.normal > 0 else None
        bar = progress(range(n_it), desc=f"{desc} {R}³" + (" refine" if refine else ""),
                       leave=False)
        for it in bar:
            rng = np.random.default_rng([seed, stage, it])
            idx = rng.integers(0, len(rays), B)
            jit = rng.random(B, dtype=np.float32)
            o, d, target, alpha = rays.batch(idx)
            jitter = mi.Float(_aligned(jit))
            if fit_sigma and it > 0 and cfg.shadow_refresh > 0 and it % cfg.shadow_refresh == 0:
                model.refresh_shadows(cfg.light_grid_res)
            with dr.suspend_grad():
                L, A = integ.march(dr.ADMode.Primal, o, d, jitter)
                dr.eval(L, A)
            dr.enable_grad(L, A)
            err = L - target
            loss = w.photometric * dr.mean(dr.sum(dr.abs(err)) / 3.0)
            if w.alpha > 0:
                loss += w.alpha * dr.mean(dr.abs(A - alpha))
            if w.entropy > 0:
                Ac = dr.clip(A, 1e-4, 1.0 - 1e-4)
                loss += w.entropy * dr.mean(-(Ac * dr.log(Ac) + (1.0 - Ac) * dr.log(1.0 - Ac)))
            mse = dr.mean(dr.sum(dr.square(dr.detach(err))) / 3.0)
            dr.backward(loss)
            δL, δA = dr.grad(L), dr.grad(A)
            dr.disable_grad(L, A)
            integ.march(dr.ADMode.Backward, o, d, jitter, δL=δL, δA=δA, L_total=L, A_total=A,
                        δN=δN)
            reg = None
            tv_now = it % cfg.tv_every == 0  # full-grid TV is costly: every k-th step, k× weight
            if tv_now and w.tv_sigma > 0 and "sigma" in opt:
                reg = (cfg.tv_every * w.tv_sigma) * _tv(opt["sigma"])
            if tv_now and w.tv_albedo > 0 and "albedo" in opt:
                r2 = (cfg.tv_every * w.tv_albedo) * _tv(opt["albedo"])
                reg = r2 if reg is None else reg + r2
            if N0 is not None:
                r2 = w.normal_prior * dr.mean(dr.square((opt["normal"] - N0).array))
                reg = r2 if reg is None else reg + r2
            if reg is not None:
                dr.backward(reg)
            for k in opt.keys():
                g = dr.grad(opt[k])
                dr.set_grad(opt[k], dr.select(dr.isfinite(g), g, 0.0))
            opt.step()
            if "sigma" in opt:
                s_new = dr.clip(opt["sigma"], 0.0, 1e4)
                opt["sigma"] = s_new * carve if carve is not None else s_new
            for k in ("albedo", "roughness"):
                if k in opt:
                    opt[k] = dr.clip(opt[k], 0.0, 1.0)
            if learn_normal:
                opt["normal"] = dr.clip(opt["normal"], -1.0, 1.0)
            model.set_params({k: opt[k] for k in opt.keys()})
            lv, mv = float(loss[0]), float(mse[0])
            losses.append(lv)
            mses.append(mv)
            if it % 10 == 0 or it == n_it - 1:
                bar.set_postfix(loss=f"{lv:.4f}",
                                psnr=f"{-10 * math.log10(max(np.mean(mses[-20:]), 1e-10)):.2f}")
        params = {k: np.array(opt[k] if k in opt else fixed[k], np.float32).reshape(params[k].shape)
                  for k in params}
        seconds = time.perf_counter() - t_stage
        tail = mses[-max(1, min(20, len(mses))):] if mses else [float("nan")]
        entry = {"stage": stage, "resolution": R, "iterations": n_it, "seconds": seconds,
                 "kind": "refine" if refine else "grid",
                 "loss": float(np.mean(losses[-20:])) if losses else float("nan"),
                 "loss_first": float(losses[0]) if losses else float("nan"),
                 "psnr": float(-10 * math.log10(max(float(np.mean(tail)), 1e-10)))}
        stats.append(entry)
        if ck is not None:
            _save_checkpoint(ck, stage, params, cfg, seed, digest, kind, stats)
        if callback is not None:
            model.set_params({k: _to_dr(k, v) for k, v in params.items()})
            if not shadows_current:
                model.refresh_shadows(cfg.light_grid_res)
                shadows_current = True
            callback(stage, _to_field(model, params, cfg, data, seed, stats, kind), model, entry)
        if stop_after_stage is not None and stage >= stop_after_stage:
            break
    model.use_normal_grid = "normal" in params
    model.set_params({k: _to_dr(k, v) for k, v in params.items()})
    if not shadows_current:
        model.refresh_shadows(cfg.light_grid_res)
    field = _to_field(model, params, cfg, data, seed, stats, kind)
    return FitResult(field, model, params, stats)


def fit(dataset, out_path, preset: str = "default", resume: bool = False, seed: int = 0,
        config: FitConfig | None = None, specular: bool | None = None,
        hide_lights: bool = False) -> FitResult:
    """Fit ``dataset`` (a directory) and write the field to ``out_path`` (``.npz``).

    Stage checkpoints go to ``out_path + '.ckpt.npz'`` and are removed once the field
    is written; ``resume=True`` continues from it.
    """
    out_path = Path(out_path)
    if out_path.suffix != ".npz":
        raise ValueError(f"out: expected a .npz path, got {out_path}")
    cfg = config or make_preset(preset)
    data = fit_data(dataset, "train", hide_lights=hide_lights)
    ck = checkpoint_path(out_path)
    res = fit_field(data, cfg, seed=seed, checkpoint=ck, resume=resume, specular=specular)
    save_fit(res.field, out_path)
    if ck.exists():
        ck.unlink()
    return res


def save_fit(field: Field, path) -> None:
    """Write a fitted field (atomically) with the shared field file format."""
    from .io import save_field

    save_field(field, path)


def shades_with_normal_grid(field: Field) -> bool:
    """Whether ``field``'s fit shaded with its normal grid (the refinement stage), so that its
    model renders with that grid rather than with −∇σ."""
    return field.normal is not None and bool((field.meta or {}).get("shaded_with_normal_grid"))


def model_params_from_field(field: Field) -> dict:
    """Parameters (numpy, model layout) of a fitted field."""
    p = {"sigma": np.asarray(field.sigma, np.float32)[..., None]}
    if field.albedo is not None:
        p["albedo"] = np.asarray(field.albedo, np.float32)
    if field.roughness is not None:
        p["roughness"] = np.asarray(field.roughness, np.float32)[..., None]
    if shades_with_normal_grid(field):
        p["normal"] = np.asarray(field.normal, np.float32)
    for k in ("env", "sun_dir", "sun_E"):
        if k in field.meta:
            p[k] = np.asarray(field.meta[k], np.float32)
    return p


def model_from_field(field: Field, lights=None, background=None) -> ShadingModel:
    """The forward model of a fitted field.

    ``lights`` (e.g. a dataset's) replace the lights the fit used; lights the model cannot
    shade with (types other than :data:`MODEL_LIGHT_TYPES`) are ignored in favour of the
    field's own (its fitted environment when the fit had unknown lights).
    """
    m = field.meta or {}
    if lights is not None and (not lights or any(
            L.get("type") not in MODEL_LIGHT_TYPES for L in lights)):
        lights = None
    lights = m.get("lights", []) if lights is None else lights
    bg = m.get("background", (1.0, 1.0, 1.0)) if background is None else background
    model = ShadingModel(field.bbox_min, field.bbox_max, lights, kind="shaded",
                         specular=field.roughness is not None, f0=m.get("fixed_f0", 0.04),
                         sh_degree=m.get("sh_degree", 2), fit_sun="sun_dir" in m,
                         background=bg)
    model.ambient_occlusion = bool(m.get("fit_config", {}).get("ambient_occlusion", False))
    model.use_normal_grid = shades_with_normal_grid(field)
    params = model_params_from_field(field)
    model.set_params({k: _to_dr(k, v) for k, v in params.items()
                      if k in model.needed_params()})
    model.refresh_shadows(int(m.get("fit_config", {}).get("light_grid_res", 64)))
    return model


def render_rgb(model: ShadingModel, camera, step_scale: float = 0.75, batch: int = 1 << 18):
    """Render a fitted model from ``camera``: linear RGB over the model's background, and opacity.

    Returns
    -------
    rgb : (H, W, 3) float32
    alpha : (H, W) float32
    """
    integ = mi.load_dict({"type": "field_fit", "step_scale": float(step_scale)})
    integ.model = model
    o, d = camera.rays()
    o, d = o.reshape(-1, 3).astype(np.float32), d.reshape(-1, 3).astype(np.float32)
    n = len(o)
    rgb = np.empty((n, 3), np.float32)
    alpha = np.empty(n, np.float32)
    with dr.suspend_grad():
        for s in range(0, n, batch):
            e = min(n, s + batch)
            f = lambda a: mi.Float(_aligned(a))  # noqa: E731
            oo = mi.Point3f(*[f(o[s:e, k]) for k in range(3)])
            dd = mi.Vector3f(*[f(d[s:e, k]) for k in range(3)])
            jit = mi.Float(_aligned(np.full(e - s, 0.5, np.float32)))
            L, A = integ.march(dr.ADMode.Primal, oo, dd, jit)
            dr.eval(L, A)
            rgb[s:e] = np.stack([np.asarray(L[k]) for k in range(3)], -1)
            alpha[s:e] = np.asarray(A)
    h, w = camera.height, camera.width
    return rgb.reshape(h, w, 3), alpha.reshape(h, w)

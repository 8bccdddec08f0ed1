"""The fit's parameters: numpy grids and light vectors, their stage-0 values, resampling, upload,
and the fitted :class:`~npr_mi.field.grid.Field` they become.

Layout: grids ``(Z, Y, X, C)`` float32 — ``sigma`` (C = 1), ``albedo`` (3), ``roughness`` (1),
``normal`` (3, refinement stage only); light vectors (unknown lights only) ``env`` (3 per SH
coefficient), ``sun_dir``, ``sun_E`` (3 each), ``sun_near`` (1).
"""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..field.grid import Field, as_shape, grid_shape
from ..field.normals import filtered_normals, normal_blur_voxels, smoothed_normals
from ..field.occupancy import build_occupancy
from ..field.shading_model import LIGHT_PARAMS
from ..field.sh import constant_radiance_coeffs
from ..jit import upload as _upload
from ..shading.lights import fitted_sun_light
from .config import FitConfig
from .data import FitData, jsonable
from .hull import density_scale, hull_density, visual_hull
from .losses import LUMA


def stage_shape(data: FitData, res: int) -> tuple[int, int, int]:
    """(Z, Y, X) voxels of a stage of resolution ``res`` over the data's box: ``res`` along its
    largest side, cubic voxels (:func:`~npr_mi.field.grid.grid_shape`)."""
    return grid_shape(data.bbox_min, data.bbox_max, res)


def initial_params(data: FitData, cfg: FitConfig, specular: bool, unknown_lights: bool) -> dict:
    """Numpy parameters of stage 0: σ of the visual hull, albedo (and roughness) 0.5, lights.

    σ is a world density: ``cfg.sigma_init`` (reference units, see :mod:`npr_mi.field.units`)
    times :func:`~npr_mi.fit.hull.density_scale` of the data's box, so that a scene scaled by
    ``s`` starts from the same opacity per voxel (σ / s).
    """
    shape = stage_shape(data, cfg.resolutions[0])
    hull = visual_hull(data.cameras, data.mask_views(cfg.hull_threshold), data.bbox_min, data.bbox_max, shape,
                       cfg.hull_threshold)
    sigma0 = cfg.sigma_init * density_scale(data.bbox_min, data.bbox_max)
    p = {"sigma": hull_density(hull, sigma0)[..., None],
         "albedo": np.full(shape + (3,), 0.5, np.float32)}
    if specular:
        p["roughness"] = np.full(shape + (1,), 0.5, np.float32)
    if unknown_lights:
        est = estimate_lights(data, p["sigma"][..., 0], cfg.sh_degree, cfg.fit_sun) \
            if cfg.light_init == "data" else None
        if est is None:  # light_init 'fixed', or too few usable pixels to estimate from
            est = {"env": constant_radiance_coeffs((0.5, 0.5, 0.5), cfg.sh_degree).ravel()}
            if cfg.fit_sun:
                est["sun_dir"] = np.array([0.3, 1.0, 0.4], np.float32)
                est["sun_E"] = np.array([1.5, 1.5, 1.5], np.float32)
        p.update(est)
        if cfg.fit_sun and cfg.fit_sun_distance:  # at infinity: a sun until the images say otherwise
            p["sun_near"] = np.zeros(1, np.float32)
    return p


#: Albedo the light estimate assumes (the albedo grid starts at this value).
INIT_ALBEDO = 0.5


def estimate_lights(data: FitData, sigma: np.ndarray, degree: int, sun: bool, views: int = 8,
                    res: int = 64, min_pixels: int = 64) -> dict | None:
    """Stage-0 unknown lights from the training pixels and the normals of the initial σ.

    The normals and opacity of ``sigma`` (the visual hull's density) are rendered from
    ``views`` training cameras at ``res`` pixels; on the pixels that are opaque in both the
    mask and the render, the RGB is fitted by least squares as ``a_0 + a · n`` per channel
    (a degree-1 irradiance times an albedo of :data:`INIT_ALBEDO`).  For a clamped-cosine
    sun ``E_s max(n·l, 0)`` over normals spread on the sphere, that regression gives
    ``a = ρ E_s l / (2π)`` and ``a_0 = ρ (E_a + E_s / 4) / π`` (``E_a`` the ambient
    irradiance): ``l`` is the direction of the luminance of ``a``.

    Returns
    -------
    dict or None
        ``env`` (constant band only with a sun; degree-1 bands from ``a`` without),
        ``sun_dir``, ``sun_E`` (with ``sun``) as float32 arrays, all finite and the
        irradiances positive; ``None`` when fewer than ``min_pixels`` pixels qualify or
        the fit is degenerate.
    """
    from ..field.march import render_aovs
    from ..field.sh import sh_count

    N, H, W = data.images.shape[:3]
    idx = np.unique(np.linspace(0, N - 1, min(N, int(views))).round().astype(int))
    field = Field(data.bbox_min, data.bbox_max, np.asarray(sigma, np.float32))
    X, Y = [], []
    for i in idx:
        w = int(min(res, W))
        cam = data.cameras[i].with_resolution(w)
        aov = render_aovs(field, cam, aovs=("normal", "opacity"))
        h = aov["opacity"].shape[0]
        rows = np.minimum(((np.arange(h) + 0.5) * H / h).astype(int), H - 1)
        cols = np.minimum(((np.arange(w) + 0.5) * W / w).astype(int), W - 1)
        img = data.images[i][rows][:, cols]
        n = aov["normal"]
        ok = (img[..., 3] > 0.99) & (aov["opacity"] > 0.9) & np.all(np.isfinite(n), -1) \
            & (np.linalg.norm(n, axis=-1) > 0.5) & np.all(np.isfinite(img[..., :3]), -1)
        X.append(n[ok])
        Y.append(img[..., :3][ok])
    X, Y = np.concatenate(X).astype(np.float64), np.concatenate(Y).astype(np.float64)
    if len(X) < min_pixels:
        return None
    X /= np.linalg.norm(X, axis=1, keepdims=True)
    A = np.concatenate([np.ones((len(X), 1)), X], 1)
    coef, *_ = np.linalg.lstsq(A, Y, rcond=None)  # (4, 3): a_0 and a (x, y, z) per channel
    if not np.all(np.isfinite(coef)):
        return None
    a0, a = coef[0], coef[1:]
    w = np.asarray(LUMA)
    luma = a @ w
    norm = float(np.linalg.norm(luma))
    if norm < 1e-6:
        return None
    l = luma / norm
    rho = INIT_ALBEDO
    K = sh_count(degree)
    env = np.zeros((K, 3))
    out = {}
    y00 = 0.28209479177387814
    if sun:  # grey lights (the colour goes to the albedo, as the white-balance term wants)
        E_s = np.full(3, max(2.0 * np.pi * float(l @ luma) / rho, 0.05))
        E_a = np.full(3, max(np.pi * float(a0 @ w) / rho - E_s[0] / 4.0, 0.05 * E_s[0]))
        env[0] = E_a / np.pi / y00
        out["sun_dir"] = l.astype(np.float32)
        out["sun_E"] = E_s.astype(np.float32)
    else:  # E(n) = Σ Â_l c_k Y_k(n) with Â_0 = π, Â_1 = 2π/3; Y ≈ ρ E / π
        env[0] = np.maximum(a0 / rho, 0.02) / y00
        if K > 1:
            c1 = np.pi * a / (rho * (2.0 * np.pi / 3.0) * 0.4886025119029199)  # (x, y, z) rows
            env[1], env[2], env[3] = c1[1], c1[2], c1[0]
    out["env"] = env.ravel().astype(np.float32)
    if not all(np.all(np.isfinite(v)) for v in out.values()):
        return None
    return out


def upsample(params: dict, shape) -> dict:
    """Grids of ``params`` resampled (trilinear, clamped borders) to ``shape`` ((Z, Y, X), or an
    int for a cube); vectors and the band's arrays unchanged."""
    shape = as_shape(shape)
    out = {}
    for k, v in params.items():
        if v.ndim == 4 and v.shape[:3] != shape and not k.startswith("band_"):
            t = dr.resample(mi.TensorXf(v), shape + (v.shape[3],), filter="linear",
                            boundary="nearest")
            out[k] = np.array(t, np.float32).reshape(shape + (v.shape[3],))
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
                 normal=params.get("normal"), band=band_of(params))


def band_of(params: dict):
    """The :class:`~npr_mi.field.band.Band` the parameters hold (``band_index``, ``band_shape``,
    ``band_<grid>`` atlases), or ``None``."""
    if "band_index" not in params:
        return None
    from ..field.band import BAND_GRIDS, Band

    return Band(params["band_index"].astype(np.int32), tuple(int(n) for n in params["band_shape"]),
                {k[5:]: params[k] for k in params if k[5:] in BAND_GRIDS and k.startswith("band_")})


def init_band(params: dict, data: FitData, cfg: FitConfig) -> dict:
    """The band's parameters at the start of the band stage, from the last grid stage's grids.

    Bricks (:data:`~npr_mi.field.band.BRICK`³ cells of a lattice ``cfg.band_factor`` times
    finer) are kept where σ reaches the renderer's occupancy threshold (``0.01 / diagonal``,
    dilated by a voxel of the grid: :func:`~npr_mi.field.occupancy.build_occupancy`), except
    the deep interior, where σ saturates (``normal_sigma_sat``) in a brick and all its
    neighbours.  σ's atlas is a residual on the grid's σ and starts at 0, so the band stage
    starts from exactly the last grid stage's field; an albedo atlas (``cfg.band_albedo``)
    starts at the grid's trilinear albedo at the lattice points.  ``cfg`` states densities in
    world units (:func:`~npr_mi.fit.hull.world_config`).
    """
    from scipy import ndimage

    from ..field.band import BRICK, Band, brick_grid_shape, fine_shape
    from ..field.occupancy import _pool_axis

    sigma = params["sigma"][..., 0]
    shape = fine_shape(sigma.shape, int(cfg.band_factor))
    per = max(1, BRICK // int(cfg.band_factor))  # grid voxels per brick side
    nb = brick_grid_shape(shape)
    occ = build_occupancy(sigma, factor=per, diagonal=float(np.linalg.norm(data.bbox_max - data.bbox_min)))
    unsaturated = sigma < cfg.normal_sigma_sat
    for axis in range(3):
        unsaturated = _pool_axis(unsaturated, axis, per)  # a brick with a voxel below saturation
    occ, full = _fit_shape(occ, nb), ~_fit_shape(unsaturated, nb)
    keep = occ & ~ndimage.binary_erosion(full, structure=np.ones((3, 3, 3), bool), border_value=0)
    index = np.full(nb, -1, np.int32)
    index[keep] = np.arange(int(keep.sum()), dtype=np.int32)
    band = Band(index, shape)
    out = {"band_index": index, "band_shape": np.asarray(shape, np.int64),
           "band_sigma": np.zeros(band.atlas_shape(1), np.float32)}  # a residual: exactly the grid's σ
    if "albedo" in params and cfg.band_albedo:
        u, valid = band.texel_coords()
        field = stage_field(data, {k: v for k, v in params.items() if not k.startswith("band_")})
        with dr.suspend_grad():
            a = field.texture("albedo").eval(_upload(u.astype(np.float32), mi.Point3f))
        a = np.stack([np.array(c, np.float32) for c in a], axis=1)
        out["band_albedo"] = np.where(valid[:, None], a, 0.0).reshape(band.atlas_shape(3))
    return out


def band_base(params: dict, data: FitData) -> np.ndarray:
    """The dense σ at each band texel's lattice point (flat): what σ's residual is added to."""
    u, valid = band_of(params).texel_coords()
    field = stage_field(data, {k: v for k, v in params.items() if not k.startswith("band_")})
    with dr.suspend_grad():
        s = field._sigma_fetch(_upload(u.astype(np.float32), mi.Point3f), mi.Bool(True), with_grad=False)[0]
    return np.where(valid, np.array(s, np.float32), 0.0)


def _fit_shape(a: np.ndarray, shape) -> np.ndarray:
    """``a`` cropped or edge-padded to ``shape``."""
    a = a[:shape[0], :shape[1], :shape[2]]
    pad = [(0, max(0, n - m)) for n, m in zip(shape, a.shape)]
    return np.pad(a, pad, mode="edge") if any(p[1] for p in pad) else a


def normal_grid(sigma: np.ndarray, cfg: FitConfig, blur64: float, sigma_sat: float, dtype=np.float64) -> np.ndarray:
    """The normal grid a fit derives from the (Z, Y, X) density ``sigma``.

    With ``cfg.normal_filter_passes`` > 0 the crease-preserving normals
    (:func:`~npr_mi.field.normals.filtered_normals`: the saturated occupancy blurred by
    ``cfg.normal_filter_blur``, then the bilateral passes of ``cfg.normal_filter_spread`` and
    ``cfg.normal_filter_range``); otherwise the Gaussian of ``blur64``
    (:func:`~npr_mi.field.normals.smoothed_normals`).  Blurs and spreads are voxels of a 64³
    grid, scaled to the grid's largest side; ``sigma_sat`` is in the units of ``sigma``.
    """
    R = max(sigma.shape)
    if cfg.normal_filter_passes > 0:
        return filtered_normals(sigma, normal_blur_voxels(cfg.normal_filter_blur, R), sigma_sat,
                                normal_blur_voxels(cfg.normal_filter_spread, R), cfg.normal_filter_range,
                                cfg.normal_filter_passes, dtype=dtype)
    return smoothed_normals(sigma, normal_blur_voxels(blur64, R), sigma_sat, dtype=dtype)


def band_normals(params: dict, data: FitData, cfg: FitConfig) -> np.ndarray:
    """The band's normal atlas: :func:`normal_grid` of σ on the band's lattice (``band_normal_blur``
    without the filter).

    σ on the whole lattice is :meth:`Field.lattice_sigma` (the band's in its bricks, the grid's
    trilinear value elsewhere); blurs are in world units; ``cfg`` states densities in world units.
    """
    field = stage_field(data, {k: v for k, v in params.items() if k != "band_normal"})
    dense = field.lattice_sigma()
    n = normal_grid(dense, cfg, cfg.band_normal_blur, cfg.normal_sigma_sat, dtype=np.float32)
    del dense
    field.band.set_dense("normal", n)
    return field.band.grids["normal"]


def readable_texels(sigma: np.ndarray, band=None, margin: int = 1) -> np.ndarray:
    """Texels of a dense (Z, Y, X) grid that a trilinear lookup at a point holding density can read.

    Such a point lies in a cell with a texel where σ > 0 (or in a cell a band brick covers),
    and its lookup reads the texels of that cell: those within one texel of it, along each
    axis.  ``margin`` more texels are kept on top.  Elsewhere the albedo, roughness and normal
    grids never reach a render, an AOV or an export.
    """
    from ..field.occupancy import sample_support

    reach = np.asarray(sigma) > 0
    if band is not None:
        reach = reach | band.cell_mask(reach.shape)
    for _ in range(1 + int(margin)):  # the cells a lookup reading these texels can lie in, and so on
        reach = sample_support(reach)
    return reach


def result_field(params: dict, cfg: FitConfig, data: FitData, seed: int, stats: list,
                 specular: bool) -> Field:
    """The fitted :class:`Field`: grids, occupancy and, in ``meta``, its shading state and provenance.

    ``meta["fit_config"]`` is ``cfg`` as given (densities in reference units);
    ``meta["density_scale"]`` the factor to world densities of this box
    (:func:`~npr_mi.fit.hull.density_scale`).
    """
    ks = density_scale(data.bbox_min, data.bbox_max)
    meta = {
        "fit_config": cfg.to_dict(), "seed": int(seed), "dataset_hash": data.digest(),
        "lights": jsonable(data.lights), "background": list(cfg.background),
        "specular": bool(specular), "fixed_f0": float(cfg.fixed_f0),
        "sh_degree": int(cfg.sh_degree), "fit_stats": stats, "density_scale": float(ks),
        "fit_seconds": float(sum(s["seconds"] for s in stats)),
    }
    for k in LIGHT_PARAMS:
        if k in params:
            meta[k] = np.asarray(params[k], np.float64).tolist()
    if "sun_near" in params:  # the fitted sun as the light it is (directional, or a point nearby)
        meta["sun_light"] = fitted_sun_light(params, data.bbox_min, data.bbox_max)
    sigma = params["sigma"][..., 0]
    derived = "filtered" if cfg.normal_filter_passes > 0 else "smoothed"  # how normal_grid made it
    if "normal" in params:  # the grid the refinement stage shaded with (learned if lr_normal > 0)
        normal = params["normal"].astype(np.float32)
        meta["normal_source"] = "learned" if cfg.lr_normal > 0 else derived
        meta["shaded_with_normal_grid"] = True
    elif cfg.normal_grid_blur > 0:
        normal = normal_grid(sigma, cfg, cfg.normal_grid_blur, cfg.normal_sigma_sat * ks)
        meta["normal_source"] = derived
    else:
        normal = None
    diag = float(np.linalg.norm(data.bbox_max - data.bbox_min))
    band = band_of(params)
    occ_sigma, occ_factor = sigma, 4
    if band is not None:  # occupancy of the band's lattice, cells of the same size
        from .hull import world_config

        if "band_normal" not in params:
            band.grids["normal"] = band_normals(params, data, world_config(cfg, data.bbox_min, data.bbox_max))
        occ_sigma = Field(data.bbox_min, data.bbox_max, sigma, band=band).lattice_sigma()
        occ_factor = 4 * band.shape[0] // sigma.shape[0]
        meta["band"] = {"shape": list(band.shape), "bricks": band.count, "brick": band.brick,
                        "fraction": band.fraction, "mbytes": band.nbytes() / 2 ** 20}
    # texels no lookup where the field holds density can read carry no fitted value: 0, so that
    # the file compresses (spot at 128³: 20 → 9 MB, written in 0.8 s instead of 1.3 s)
    reach = readable_texels(sigma, band)
    albedo = params.get("albedo")
    roughness = params["roughness"][..., 0] if "roughness" in params else None
    albedo, normal, roughness = (None if a is None else np.where(reach if a.ndim == 3 else reach[..., None],
                                                                 a, 0.0).astype(np.float32)
                                 for a in (albedo, normal, roughness))
    return Field(data.bbox_min, data.bbox_max, sigma, albedo=albedo, normal=normal,
                 roughness=roughness,
                 occupancy=build_occupancy(occ_sigma, factor=occ_factor, diagonal=diag), meta=meta,
                 band=band)
